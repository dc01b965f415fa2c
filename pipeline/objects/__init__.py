"""The procedural deformable-object dataset (docs/architecture.md, "Dataset").

Four objects × five deformations, generated deterministically by code. Every deformation
of an object is the same template triangulation with moved vertices, so vertex i is the
same material point in all five (exact ground truth), and every vertex carries a part
label. Meshes are in metres in the object frame: resting on the table plane z = 0 with
the footprint centred on the origin.

    load_object("teddy", 3)      -> ObjectInstance
    load_object("teddy-b", 3)    -> a variant: other proportions, same triangulation
    object_info("teddy")         -> ObjectInfo
    export_object(inst, "t.ply") -> OBJ / PLY (PLY with per-vertex part colours)
    render_grid("objects.png")   -> the 4 × 5 picture in the README

Conventions per object (also in each module's docstring): the teddy faces −x, so its
own right arm and leg are at y > 0; the pliers' jaws point to +x and the left handle is
at y > 0.
"""

from __future__ import annotations

import functools
import logging
import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from pipeline.errors import InvalidInputError, UnknownNameError
from pipeline.params import Params, param
from pipeline.objects import cable, pipe, pliers, teddy, variants
from pipeline.objects.render import PART_COLORS, part_colors, render_grid
from pipeline.sim.constants import OBJECT_DENSITY
from pipeline.types import Mesh, ObjectInstance

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1

__all__ = [
    "DATASET_VERSION",
    "N_DEFORMATIONS",
    "OBJECT_NAMES",
    "PART_COLORS",
    "VARIANT_NAMES",
    "ObjectInfo",
    "base_object",
    "export_object",
    "load_object",
    "object_info",
    "region_part",
    "part_colors",
    "render_grid",
]

log = logging.getLogger(__name__)

OBJECT_NAMES: tuple[str, ...] = ("cable", "teddy", "pipe", "pliers")
#: Variants ("teddy-b"): a base object in other proportions on its own triangulation, so
#: with the base's faces, labels and exact vertex correspondence (`variants.py`). New
#: names, so no existing key changes; variants.VERSION enters the keys that use them.
VARIANT_NAMES: tuple[str, ...] = variants.VARIANT_NAMES
N_DEFORMATIONS: int = 5  # deformation 0 is the model
#: The paper's mesh size, the default of every job's meshes (scanned or remeshed).
MESH_VERTICES: int = 3000
#: Bump whenever any generated geometry or label changes: it enters cache keys.
DATASET_VERSION: int = 2

_MODULES = {"cable": cable, "teddy": teddy, "pipe": pipe, "pliers": pliers}
_EXPORT_SUFFIXES = (".obj", ".ply")
_DIGEST = re.compile(r"^[0-9a-f]{64}$")


@dataclass(frozen=True)
class ObjectInfo:
    """What the dataset says about one object (no geometry).

    part_names : the named parts, without "body"
    region_part: the part the paper's experiments grasp (the chosen region)
    deformation_descriptions : one line per deformation, index 0 the model
    density    : kg/m^3 of the simulated body (the protocol's 300 unless the object's
                 material says otherwise: the pliers are steel)
    """

    name: str
    description: str
    part_names: tuple[str, ...]
    n_vertices: int
    n_faces: int
    region_part: str
    deformation_descriptions: tuple[str, ...]
    density: float


def base_object(name: str) -> str:
    """The dataset object a name is an instance of: "teddy-b" -> "teddy", "teddy" -> "teddy".
    Raises UnknownNameError (listing objects and variants) for any other name."""
    if name in _MODULES:
        return name
    if name in variants.VARIANTS:
        return variants.VARIANTS[name].base
    raise UnknownNameError("object", name, OBJECT_NAMES + VARIANT_NAMES)


def _module(name: str):
    """The generator module of object `name`, its base's for a variant."""
    return _MODULES[base_object(name)]


def _check_deformation(deformation) -> int:
    if isinstance(deformation, bool) or not isinstance(deformation, (int, np.integer)):
        raise InvalidInputError(f"deformation must be an integer in 0..{N_DEFORMATIONS - 1}, got {deformation!r}")
    if not 0 <= int(deformation) < N_DEFORMATIONS:
        raise InvalidInputError(f"deformation must be in 0..{N_DEFORMATIONS - 1}, got {deformation}")
    return int(deformation)


@functools.lru_cache(maxsize=None)
def _template(name: str):
    if name in variants.VARIANTS:  # the base's triangulation and labels, its own model pose
        base = _template(variants.VARIANTS[name].base)
        return replace(base, vertices=_frozen(variants.deformed_vertices(name, 0)))
    return _MODULES[name].template()


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _deformed(name: str, deformation: int) -> np.ndarray:
    if name in variants.VARIANTS:
        return variants.deformed_vertices(name, deformation)
    return _MODULES[name].deformed_vertices(deformation)


@functools.lru_cache(maxsize=None)
def _load(name: str, deformation: int) -> ObjectInstance:
    tpl = _template(name)
    verts = tpl.vertices if deformation == 0 else _deformed(name, deformation)
    return ObjectInstance(
        name=name,
        deformation=deformation,
        mesh=Mesh(verts, tpl.faces),
        labels=tpl.labels,
        part_names=tpl.part_names,
    )


def load_object(name: str, deformation: int) -> ObjectInstance:
    """Deformation `deformation` (0 = model) of dataset object or variant `name`.
    Deterministic and cached: repeated calls return the same (immutable) instance.

    Raises UnknownNameError (listing the valid names) or InvalidInputError (bad index).
    """
    _module(name)
    return _load(name, _check_deformation(deformation))


def region_part(name: str) -> str:
    """The part of object `name` the paper's Table I grasps; cheap (builds no mesh)."""
    return _module(name).REGION_PART


def object_info(name: str) -> ObjectInfo:
    """Name, description, parts, sizes and deformation descriptions of object `name`
    (a variant: its own description; the base's parts, region, density and poses)."""
    mod = _module(name)
    tpl = _template(name)
    return ObjectInfo(
        name=name,
        description=variants.VARIANTS[name].description if name in variants.VARIANTS else mod.DESCRIPTION,
        part_names=tuple(tpl.part_names[1:]),
        n_vertices=len(tpl.vertices),
        n_faces=len(tpl.faces),
        region_part=mod.REGION_PART,
        deformation_descriptions=tuple(mod.DEFORMATION_DESCRIPTIONS),
        density=float(getattr(mod, "DENSITY", OBJECT_DENSITY)),
    )


def export_object(instance: ObjectInstance, path) -> None:
    """Write `instance` as .obj or .ply (chosen by suffix); a .ply also carries
    per-vertex RGB colours by part (`part_colors`)."""
    import trimesh

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in _EXPORT_SUFFIXES:
        raise InvalidInputError(f"export format must be one of {', '.join(_EXPORT_SUFFIXES)}, got {path.name!r}")
    tm = trimesh.Trimesh(
        vertices=np.asarray(instance.mesh.vertices), faces=np.asarray(instance.mesh.faces), process=False
    )
    if suffix == ".ply":
        rgb = part_colors(instance.part_names)[instance.labels]
        tm.visual = trimesh.visual.ColorVisuals(tm, vertex_colors=np.column_stack([rgb, np.full(len(rgb), 255, np.uint8)]))
    path.parent.mkdir(parents=True, exist_ok=True)
    tm.export(path)
    log.info("exported %s deformation %d to %s", instance.name, instance.deformation, path)


@dataclass(frozen=True)
class ObjectParams(Params):
    """Which dataset shape a stage works on: an object and one of its deformations."""

    object: str = param(help="dataset object: " + ", ".join(OBJECT_NAMES) + ", a variant ("
                        + ", ".join(VARIANT_NAMES) + "), or an imported one")
    deformation: int = param(0, lo=0, hi=N_DEFORMATIONS - 1, help="deformation, 0 = the model")
    digest: str | None = param(None, help="an imported object's mesh: its store key (None: the dataset's)")

    def check(self) -> None:
        if self.digest is None:
            _module(self.object)  # UnknownNameError listing the valid names
        elif not _DIGEST.match(self.digest):
            raise InvalidInputError(f"digest must be 64 lowercase hex digits, got {self.digest!r}")

    def to_dict(self) -> dict:
        # a dataset shape's parameters stay what they were before imported objects, so
        # its cache keys (and the caches users hold) do not change
        d = super().to_dict()
        if d["digest"] is None:
            del d["digest"]
        return d


@dataclass(frozen=True)
class ObjectMeshParams(ObjectParams):
    """A dataset shape's true surface as a job's mesh (`--perception groundtruth`):
    remeshed to `vertices` (None: the template mesh itself) with its own seed, so that
    source and target are never one triangulation, and placed on the table as its trial
    places it (the robot knows the true surface where it lies)."""

    vertices: int | None = param(MESH_VERTICES, lo=100, hi=200_000,
                                 help="vertices of the remeshed surface; None = the template mesh as is")
    remesh_seed: int = param(0, lo=0, help="seed of the remeshing (source and targets differ)")
    placement_seed: int = param(0, lo=0, help="trial seed of its placement on the table (0 = nominal)")
