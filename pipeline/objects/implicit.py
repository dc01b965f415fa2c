"""Implicit modelling: signed-distance primitives and a well-shaped surface mesher.

Signed distance functions here take points (n, 3) float64 and return (n,) float64,
negative inside. Smooth unions of them make organic, watertight shapes (teddy, pipe,
pliers) without boolean slivers. `mesh_sdf` samples one on a grid, extracts the zero set
by marching cubes, and relaxes the result into near-equilateral triangles: Delaunay edge
flips, tangential smoothing and projection back onto the zero set, alternated. The
relaxation matters: the functional-map engine builds cotangent Laplacians on these meshes,
and raw marching-cubes output has needle triangles.
"""

from __future__ import annotations

import logging

import numpy as np

from pipeline.geometry import orient_outward, vertex_adjacency, vertex_normals
from pipeline.meshops import delaunay_flip_pass, largest_component

log = logging.getLogger(__name__)

#: Bump when an output changes for the same input (DATASET_VERSION too: the dataset is
#: made with this mesher).
VERSION = 1

#: Edge flips are refused across creases sharper than this, in degrees (keeps sharp features).
_FLIP_MAX_DIHEDRAL_DEG = 35.0
#: Relaxation rounds (flip + smooth + project); enough to bring the minimum angle up.
RELAX_ROUNDS = 6
#: Tangential smoothing step.
_SMOOTH_STEP = 0.6


# --- primitives -----------------------------------------------------------------------


def sphere(p: np.ndarray, center, radius: float) -> np.ndarray:
    return np.linalg.norm(p - np.asarray(center), axis=1) - radius


def ellipsoid(p: np.ndarray, center, radii) -> np.ndarray:
    """Approximate distance to an axis-aligned ellipsoid (exact on the surface, good near it)."""
    q = (p - np.asarray(center)) / np.asarray(radii)
    k0 = np.linalg.norm(q, axis=1)
    k1 = np.linalg.norm(q / np.asarray(radii), axis=1)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


def capsule(p: np.ndarray, a, b, ra: float, rb: float | None = None) -> np.ndarray:
    """Distance to a segment a→b swept by a radius going linearly from ra to rb
    (a cone with spherical ends; adequate while |ra - rb| ≪ |b - a|)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    rb = ra if rb is None else rb
    ab = b - a
    t = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1) - (ra + (rb - ra) * t)


def torus_z(p: np.ndarray, center, major: float, minor: float) -> np.ndarray:
    """Distance to a torus around the vertical axis through `center`."""
    q = p - np.asarray(center)
    return np.hypot(np.hypot(q[:, 0], q[:, 1]) - major, q[:, 2]) - minor


def rounded_cylinder(p: np.ndarray, a, b, radius: float, rounding: float) -> np.ndarray:
    """Distance to a solid cylinder on segment a→b, radius `radius`, edges rounded."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    axis = b - a
    length = np.linalg.norm(axis)
    axis = axis / length
    q = p - (a + b) / 2
    h = q @ axis
    r = np.linalg.norm(q - h[:, None] * axis, axis=1)
    dx = r - (radius - rounding)
    dy = np.abs(h) - (length / 2 - rounding)
    outside = np.hypot(np.maximum(dx, 0), np.maximum(dy, 0))
    return outside + np.minimum(np.maximum(dx, dy), 0) - rounding


def smooth_union(d1: np.ndarray, d2: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum: a fillet of size ≈ k where the two surfaces meet."""
    if k <= 0:
        return np.minimum(d1, d2)
    h = np.maximum(k - np.abs(d1 - d2), 0.0) / k
    return np.minimum(d1, d2) - h * h * k * 0.25


def smooth_union_all(ds, k: float) -> np.ndarray:
    out = ds[0]
    for d in ds[1:]:
        out = smooth_union(out, d, k)
    return out


def smooth_subtract(d1: np.ndarray, d2: np.ndarray, k: float) -> np.ndarray:
    """d1 minus d2 (carve d2 out of d1), with a rounded edge of size ≈ k."""
    return _smooth_max(d1, -d2, k)


def _smooth_max(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    return -smooth_union(-a, -b, k)


# --- meshing --------------------------------------------------------------------------


def _grid_values(sdf, lo: np.ndarray, shape: tuple[int, int, int], h: float) -> np.ndarray:
    axes = [lo[i] + h * np.arange(shape[i]) for i in range(3)]
    out = np.empty(shape, dtype=np.float64)
    # Evaluate in x-slabs to bound memory (the SDFs allocate several temporaries per point).
    yy, zz = np.meshgrid(axes[1], axes[2], indexing="ij")
    yz = np.stack([yy.ravel(), zz.ravel()], 1)
    for i, x in enumerate(axes[0]):
        pts = np.column_stack([np.full(len(yz), x), yz])
        out[i] = sdf(pts).reshape(shape[1], shape[2])
    return out


def _project(sdf, v: np.ndarray, h: float, steps: int = 2) -> np.ndarray:
    """Newton steps of v towards the zero set along the (finite-difference) gradient."""
    eps = h * 0.25
    for _ in range(steps):
        d = sdf(v)
        g = np.empty_like(v)
        for k in range(3):
            e = np.zeros(3)
            e[k] = eps
            g[:, k] = (sdf(v + e) - sdf(v - e)) / (2 * eps)
        v = v - (d / np.maximum((g * g).sum(1), 1e-12))[:, None] * g
    return v


def relax(sdf, v: np.ndarray, f: np.ndarray, h: float, rounds: int = RELAX_ROUNDS):
    """Alternate Delaunay flips, tangential smoothing and projection onto sdf's zero set.

    v : (n, 3) float64, f : (m, 3) int64 (closed, outward). returns (v, f)
    """
    for _ in range(rounds):
        f, _ = delaunay_flip_pass(v, f, _FLIP_MAX_DIHEDRAL_DEG)
        adj = vertex_adjacency(len(v), f)  # 1-ring neighbours, entries 1.0
        deg = np.asarray(adj.sum(1)).ravel()
        lap = adj @ v / deg[:, None] - v
        nrm = vertex_normals(v, f)
        lap -= np.einsum("ij,ij->i", lap, nrm)[:, None] * nrm
        v = _project(sdf, v + _SMOOTH_STEP * lap, h)
    f, _ = delaunay_flip_pass(v, f, _FLIP_MAX_DIHEDRAL_DEG)
    return v, f


def mesh_sdf(sdf, lo, hi, spacing: float, rounds: int = RELAX_ROUNDS):
    """Watertight, well-shaped triangle mesh of sdf's zero set inside the box [lo, hi].

    sdf     : callable (n, 3) float64 → (n,) float64, negative inside
    lo, hi  : (3,) box corners, metres; the shape must lie strictly inside
    spacing : marching-cubes grid step (m); the mesh's edge length comes out close to it

    returns vertices (n, 3) float64, faces (m, 3) int64 counter-clockwise from outside
    """
    from skimage.measure import marching_cubes

    lo = np.asarray(lo, dtype=np.float64) - 2 * spacing
    hi = np.asarray(hi, dtype=np.float64) + 2 * spacing
    shape = tuple(int(np.ceil((hi[i] - lo[i]) / spacing)) + 1 for i in range(3))
    vol = _grid_values(sdf, lo, shape, spacing)
    # A tiny offset keeps the iso-level off exact grid values (which would make
    # coincident vertices and zero-area faces).
    v, f, _, _ = marching_cubes(vol, level=1e-7 * spacing, spacing=(spacing,) * 3)
    v = v.astype(np.float64) + lo
    f = f.astype(np.int64)
    v, f = largest_component(v, f)
    f, _ = orient_outward(v, f)
    log.debug("marching cubes: %d vertices, %d faces", len(v), len(f))
    v, f = relax(sdf, v, f, spacing, rounds)
    return v, f


def extrude(d2: np.ndarray, z: np.ndarray, z0: float, z1: float, rounding: float) -> np.ndarray:
    """Distance to a planar shape (2D distance d2, (n,)) extruded over z0 ≤ z ≤ z1, with
    every edge rounded by `rounding` (the outline is inset by it first, then grown back)."""
    dx = d2 + rounding
    dz = np.abs(z - 0.5 * (z0 + z1)) - (0.5 * (z1 - z0) - rounding)
    outside = np.hypot(np.maximum(dx, 0), np.maximum(dz, 0))
    return outside + np.minimum(np.maximum(dx, dz), 0) - rounding
