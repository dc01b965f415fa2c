"""Users' objects: the catalogue under `<FMGRASP_HOME>/objects/` and their meshes in the
artifact store (docs/architecture.md, "User objects").

`fmgrasp objects import` checks and repairs the files (pipeline.objects.user), then
writes `objects/<name>/object.json` and one `d<k>.npz` per deformation (the catalogue:
what `fmgrasp cache clear` does not touch) and puts each deformation into the store as
an artifact whose key is its content digest. A job names a user object by that digest
(the `digest` parameter of the stages that read the true object), so re-importing other
files under the same name never serves stale results, and workers on other machines
read the meshes from the store they share; `ensure_in_store` puts them back if the store
was cleared since the import.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline import objects
from pipeline.errors import InvalidInputError
from pipeline.types import Mesh, ObjectInstance
from workers.artifacts import ArtifactStore, MissingArtifactError, canonical_json

#: Like a Python identifier (it names entity paths and contexts), lowercase.
NAME = re.compile(r"^[a-z][a-z0-9_]{0,31}$")
#: The artifact stage name of a user object's deformation in the store.
STAGE = "user_object"
FORMAT = 1


@dataclass(frozen=True)
class UserObject:
    """A catalogue entry: what a job needs to know without reading a mesh.

    digests    : one store key per deformation, index 0 the model
    truth      : vertex i is the same material point in every deformation (the files
                 share a vertex order), so match errors and part accuracy are computed
    labelled   : part labels were given (regions by part name, and the part column)
    """

    name: str
    description: str
    part_names: tuple[str, ...]
    density: float
    digests: tuple[str, ...]
    truth: bool
    labelled: bool
    n_vertices: int
    n_faces: int
    sources: tuple[str, ...]
    notes: tuple[tuple[str, ...], ...]

    @property
    def n_deformations(self) -> int:
        return len(self.digests)

    def to_dict(self) -> dict:
        return {"format": FORMAT, "name": self.name, "description": self.description,
                "part_names": list(self.part_names), "density": self.density, "digests": list(self.digests),
                "truth": self.truth, "labelled": self.labelled, "n_vertices": self.n_vertices,
                "n_faces": self.n_faces, "sources": list(self.sources), "notes": [list(n) for n in self.notes]}

    @classmethod
    def from_dict(cls, d: dict) -> "UserObject":
        return cls(d["name"], d["description"], tuple(d["part_names"]), float(d["density"]), tuple(d["digests"]),
                   bool(d["truth"]), bool(d["labelled"]), int(d["n_vertices"]), int(d["n_faces"]),
                   tuple(d["sources"]), tuple(tuple(n) for n in d["notes"]))


def catalogue_dir(home: Path) -> Path:
    return Path(home) / "objects"


def check_name(name: str) -> str:
    if name in objects.OBJECT_NAMES:
        raise InvalidInputError(f"{name!r} is a dataset object; choose another name")
    if not isinstance(name, str) or not NAME.match(name):
        raise InvalidInputError(f"object name {name!r}: lowercase letters, digits and '_', "
                                f"starting with a letter, at most 32 characters")
    return name


def digest_of(name: str, deformation: int, mesh: Mesh, labels: np.ndarray, part_names, density: float,
              truth: bool) -> str:
    """The store key of one deformation: sha256 over its arrays and what a stage reads."""
    h = hashlib.sha256()
    h.update(canonical_json({"stage": STAGE, "format": FORMAT, "name": name, "deformation": int(deformation),
                             "part_names": list(part_names), "density": float(density), "truth": bool(truth)}).encode())
    for a in (mesh.vertices, mesh.faces, labels):
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _arrays(mesh: Mesh, labels: np.ndarray) -> dict[str, np.ndarray]:
    return {"vertices": mesh.vertices, "faces": mesh.faces, "labels": np.asarray(labels, np.int16)}


def _meta(entry: UserObject, k: int) -> dict:
    return {"object": entry.name, "deformation": k, "part_names": list(entry.part_names), "density": entry.density,
            "truth": entry.truth}


def save(home: Path, store: ArtifactStore, entry: UserObject, instances: list[ObjectInstance], force: bool) -> Path:
    """Write the catalogue entry (whole, under a temporary name, then renamed into place)
    and put every deformation into the store."""
    root = catalogue_dir(home)
    final = root / entry.name
    if final.exists() and not force:
        raise InvalidInputError(f"object {entry.name!r} exists ({final}); pass --force to replace it")
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f".tmp-{entry.name}-{uuid.uuid4().hex}"
    tmp.mkdir()
    try:
        for k, inst in enumerate(instances):
            np.savez(tmp / f"d{k}.npz", **_arrays(inst.mesh, inst.labels))
        (tmp / "object.json").write_text(json.dumps(entry.to_dict(), indent=1) + "\n")
        if final.exists():
            trash = root / f".trash-{entry.name}-{uuid.uuid4().hex}"
            os.rename(final, trash)
            shutil.rmtree(trash, ignore_errors=True)
        os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    ensure_in_store(home, store, entry)
    return final


def load_entry(home: Path, name: str) -> UserObject | None:
    """The catalogue entry of `name`, or None if there is none."""
    path = catalogue_dir(home) / name / "object.json"
    if not NAME.match(name) or not path.is_file():
        return None
    try:
        return UserObject.from_dict(json.loads(path.read_text()))
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InvalidInputError(f"user object {name!r}: damaged catalogue entry {path} ({e}); import it again") from None


def list_entries(home: Path) -> list[UserObject]:
    root = catalogue_dir(home)
    if not root.is_dir():
        return []
    return [e for p in sorted(root.iterdir()) if p.is_dir() and not p.name.startswith(".")
            for e in [load_entry(home, p.name)] if e is not None]


def remove(home: Path, name: str) -> bool:
    d = catalogue_dir(home) / name
    if not NAME.match(name) or not d.is_dir():
        return False
    shutil.rmtree(d)
    return True


def ensure_in_store(home: Path, store: ArtifactStore, entry: UserObject) -> None:
    """Put the entry's deformations into the store where they are missing (a cleared
    store, another store): a submitter calls this before its job runs."""
    for k, key in enumerate(entry.digests):
        if store.exists(key):
            continue
        path = catalogue_dir(home) / entry.name / f"d{k}.npz"
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {n: z[n] for n in z.files}
        except (OSError, ValueError) as e:
            raise InvalidInputError(f"user object {entry.name!r}: cannot read {path} ({e}); import it again") from None
        store.put(key, STAGE, arrays, _meta(entry, k))


@functools.lru_cache(maxsize=32)
def _instance(store: ArtifactStore, digest: str) -> tuple[ObjectInstance, bool]:
    try:
        a = store.get(digest)
    except MissingArtifactError:
        raise InvalidInputError(f"user object mesh {digest[:12]}… is not in this worker's store: the worker and "
                                f"the submitter must share FMGRASP_HOME/FMGRASP_STORE, and `fmgrasp run` puts it "
                                f"back after a `cache clear`") from None
    if a.stage != STAGE:
        raise InvalidInputError(f"artifact {digest[:12]}… is a {a.stage}, not a user object")
    m = a.meta
    inst = ObjectInstance(name=m["object"], deformation=int(m["deformation"]),
                          mesh=Mesh(a.arrays["vertices"], a.arrays["faces"]), labels=a.arrays["labels"],
                          part_names=tuple(m["part_names"]))
    return inst, bool(m["truth"])


def instance(store: ArtifactStore, name: str, deformation: int, digest: str | None) -> ObjectInstance:
    """The true object a stage works on: the dataset's (digest None) or a user's."""
    if digest is None:
        return objects.load_object(name, deformation)
    return _instance(store, digest)[0]


def has_truth(store: ArtifactStore, digest: str | None) -> bool:
    """Whether vertex ground truth exists (always for the dataset)."""
    return True if digest is None else _instance(store, digest)[1]


def _same_triangulation(model: Mesh, other: Mesh, kept_model: np.ndarray, kept_other: np.ndarray) -> bool:
    """Whether `other` is `model`'s triangulation with moved vertices (winding aside)."""
    if len(kept_model) != len(kept_other) or not np.array_equal(kept_model, kept_other):
        return False
    if model.faces.shape != other.faces.shape:
        return False
    a, b = (np.unique(np.sort(m.faces, axis=1), axis=0) for m in (model, other))
    return bool(np.array_equal(a, b))


def import_files(home: Path, store: ArtifactStore, name: str, model: Path, deformed: list[Path], *,
                 labels: Path | None = None, density: float | None = None, units: str = "m",
                 description: str = "", force: bool = False, progress=None) -> UserObject:
    """Read, check and repair the model and its deformed meshes, then `save` them.

    Every file is prepared alike (pipeline.objects.user.prepare_mesh); the labels file
    gives one label per vertex of the model file. Ground truth (`truth`) holds when every
    deformed mesh is the model's triangulation with moved vertices (same vertices kept,
    same faces): a file with the same vertex count in another order has other faces, so
    it is never taken for a corresponding one.
    """
    from pipeline.meshio import read_mesh
    from pipeline.objects.user import parse_labels, prepare_mesh
    from pipeline.objects.validate import support_margin
    from pipeline.sim.constants import OBJECT_DENSITY

    check_name(name)
    if (catalogue_dir(home) / name).exists() and not force:  # before reading (seconds on large files); `save` again
        raise InvalidInputError(f"object {name!r} exists ({catalogue_dir(home) / name}); pass --force to replace it")
    if not 1 <= len(deformed) <= objects.N_DEFORMATIONS - 1:
        raise InvalidInputError(f"give 1 to {objects.N_DEFORMATIONS - 1} deformed meshes, got {len(deformed)}")
    density = OBJECT_DENSITY if density is None else float(density)
    if not 10.0 <= density <= 25_000.0:
        raise InvalidInputError(f"--density {density:g} kg/m^3 is outside 10-25000")
    meshes, notes, kepts = [], [], []
    for path in [model, *deformed]:
        if progress:
            progress(f"reading {path}")
        V, F = read_mesh(path)
        mesh, n, kept = prepare_mesh(V, F, units=units, name=Path(path).name)
        margin = support_margin(mesh.vertices, mesh.faces)
        if margin < 0:  # told, not refused: a scan or a trial of it starts with the object settling
            n = [*n, "rests unstably as placed: its centre of mass lies "
                 + ("over no support area" if np.isinf(margin) else f"{-1000 * margin:.1f} mm outside its support")
                 + " on the table, so it may tip over when the simulation places it"]
        meshes.append(mesh)
        notes.append(tuple(n))
        kepts.append(kept)
    if labels is not None:
        try:
            text = Path(labels).read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise InvalidInputError(f"--labels {labels}: cannot read ({e})") from None
        file_labels, part_names = parse_labels(text, len(kepts[0]), Path(labels).name)
        model_labels = np.zeros(meshes[0].n_vertices, np.int16)
        ok = kepts[0] >= 0
        model_labels[kepts[0][ok]] = file_labels[ok]
    else:
        part_names, model_labels = ("body",), np.zeros(meshes[0].n_vertices, np.int16)
    truth = all(_same_triangulation(meshes[0], m, kepts[0], k) for m, k in zip(meshes[1:], kepts[1:]))
    instances = [ObjectInstance(name=name, deformation=k, mesh=m,
                                labels=model_labels if truth else np.zeros(m.n_vertices, np.int16),
                                part_names=tuple(part_names)) for k, m in enumerate(meshes)]
    digests = tuple(digest_of(name, k, inst.mesh, inst.labels, part_names, density, truth)
                    for k, inst in enumerate(instances))
    entry = UserObject(name=name, description=description or f"imported from {Path(model).name}",
                       part_names=tuple(part_names), density=density, digests=digests, truth=truth,
                       labelled=labels is not None, n_vertices=meshes[0].n_vertices, n_faces=len(meshes[0].faces),
                       sources=tuple(str(Path(p).resolve()) for p in [model, *deformed]), notes=tuple(notes))
    save(home, store, entry, instances, force)
    return entry
