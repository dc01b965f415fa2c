"""Joint skinning: smooth per-vertex weights and weighted rotations about a joint.

A joint moves a part rigidly (weight 1) and the body not at all (weight 0); the band
in between gets harmonic weights (solution of the graph Laplace equation), which are
smooth and free of spurious extrema. A vertex with weight w is rotated by w·θ about the
joint (blending the *angle*, not the matrices, so the band bends on circles instead of
collapsing the way linear blend skinning does).
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve

from pipeline.geometry import vertex_adjacency

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1


def harmonic_weights(n_vertices: int, faces: np.ndarray, one: np.ndarray, zero: np.ndarray) -> np.ndarray:
    """(n,) float64 weights: 1 on `one`, 0 on `zero` (both (n,) bool), harmonic elsewhere.

    Uses the uniform graph Laplacian (the meshes are near-uniform, and this keeps the
    weights independent of the pose). Free vertices unreachable from both sets get 0.
    """
    adj = vertex_adjacency(n_vertices, faces)
    lap = sparse.diags(np.asarray(adj.sum(1)).ravel()) - adj
    fixed = one | zero
    free = np.flatnonzero(~fixed)
    w = one.astype(np.float64)
    if len(free):
        lff = lap[free][:, free].tocsc()
        rhs = -lap[free][:, np.flatnonzero(fixed)] @ w[fixed]
        w[free] = spsolve(lff, rhs)
    return np.clip(w, 0.0, 1.0)


def rotate_weighted(vertices: np.ndarray, weights: np.ndarray, pivot, rotvec) -> np.ndarray:
    """(n, 3) float64: each vertex rotated about `pivot` by weights[i] · rotvec.

    rotvec : (3,) axis · angle in radians (right-hand rule).
    """
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(rotvec)
    if angle == 0:
        return vertices.copy()
    k = rotvec / angle
    th = weights * angle
    p = vertices - np.asarray(pivot)
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    kxp = np.cross(k, p)
    kdp = (p @ k)[:, None]
    return np.asarray(pivot) + p * c + kxp * s + k * kdp * (1 - c)
