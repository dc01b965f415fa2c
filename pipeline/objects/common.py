"""Pieces every object generator shares: the template record and table placement."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1


@dataclass(frozen=True, eq=False)
class Template:
    """The one triangulation every deformation of an object shares.

    vertices   : (n, 3) float64, the model pose (deformation 0) before table placement
    faces      : (m, 3) int64, counter-clockwise seen from outside
    labels     : (n,) int16, index into part_names
    part_names : ("body", ...)
    """

    vertices: np.ndarray
    faces: np.ndarray
    labels: np.ndarray
    part_names: tuple[str, ...]


def rest_on_table(vertices: np.ndarray) -> np.ndarray:
    """(n, 3) float64: `vertices` translated so min z = 0 and the xy bounding box is
    centred on the origin (the object frame, docs/architecture.md, "Frames")."""
    lo, hi = vertices.min(0), vertices.max(0)
    shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    return vertices + shift
