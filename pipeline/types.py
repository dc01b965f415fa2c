"""Plain values that cross stage boundaries.

They hold numpy arrays with fixed dtypes and are immutable (arrays are made read-only),
so a stage cannot change its caller's data behind its back. Conversion to and from the
artifact store lives in `workers`, not here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.errors import InvalidInputError

#: Bump when a value's checks or conversion change.
VERSION = 1


def json_safe(value: Any) -> Any:
    """`value` with numpy inside turned into plain JSON values, recursively.

    dict -> dict with str keys; list / tuple -> list; ndarray -> nested lists; numpy
    scalar -> its Python int / float / bool / str; a non-finite float (NaN, inf, which
    JSON has no spelling for) -> None. Anything else is returned as it is.
    """
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _frozen(array, dtype, name: str, width: int | None = None) -> np.ndarray:
    a = np.ascontiguousarray(array, dtype=dtype)
    if width is not None and (a.ndim != 2 or a.shape[1] != width):
        raise InvalidInputError(f"{name} must have shape (n, {width}), got {a.shape}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh in metres.

    vertices : (n, 3) float64
    faces    : (m, 3) int64, indices into vertices, counter-clockwise seen from outside
    """

    vertices: np.ndarray
    faces: np.ndarray

    def __post_init__(self):
        v = _frozen(self.vertices, np.float64, "vertices", 3)
        f = _frozen(self.faces, np.int64, "faces", 3)
        if not np.isfinite(v).all():
            raise InvalidInputError("vertices contain NaN or infinite coordinates")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise InvalidInputError(
                f"face indices must lie in [0, {len(v) - 1}], got [{f.min()}, {f.max()}]"
            )
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def bbox_diagonal(self) -> float:
        return float(np.linalg.norm(self.vertices.max(0) - self.vertices.min(0)))


@dataclass(frozen=True, eq=False)
class PointCloud:
    """Points with outward unit normals, in the robot base frame (metres).

    points  : (n, 3) float64
    normals : (n, 3) float64, unit length
    """

    points: np.ndarray
    normals: np.ndarray

    def __post_init__(self):
        p = _frozen(self.points, np.float64, "points", 3)
        n = _frozen(self.normals, np.float64, "normals", 3)
        if len(p) != len(n):
            raise InvalidInputError(f"{len(p)} points but {len(n)} normals")
        object.__setattr__(self, "points", p)
        object.__setattr__(self, "normals", n)


@dataclass(frozen=True, eq=False)
class ObjectInstance:
    """One deformation of a dataset object: its mesh and per-vertex part labels.

    Every deformation of an object is the same template triangulation with moved
    vertices, so vertex i is the same material point in all of them (exact ground truth).

    mesh       : Mesh in the object frame: resting on the table plane z = 0, its
                 footprint centred on the origin (the scene places it in the robot base frame)
    labels     : (n,) int16, index into part_names; 0 is "body" (no named part)
    part_names : ("body", "plug", ...)
    """

    name: str
    deformation: int
    mesh: Mesh
    labels: np.ndarray
    part_names: tuple[str, ...]

    def __post_init__(self):
        labels = _frozen(self.labels, np.int16, "labels")
        if labels.shape != (self.mesh.n_vertices,):
            raise InvalidInputError(
                f"labels must have shape ({self.mesh.n_vertices},), got {labels.shape}"
            )
        object.__setattr__(self, "labels", labels)

    def part_mask(self, part: str) -> np.ndarray:
        """(n,) bool: the vertices labelled `part`."""
        from pipeline.errors import UnknownNameError

        if part not in self.part_names:
            raise UnknownNameError("part", part, self.part_names[1:])
        return self.labels == self.part_names.index(part)
