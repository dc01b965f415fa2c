"""Local contact moments (Adjigble et al., IROS 2018): how well a flat finger fits the
surface around a point, and which pairs of points a parallel jaw can squeeze.

The zero-moment shift of a point is the mean of its neighbours within the finger's
radius minus the point: zero on a flat patch, pointing into the object on a convex bump
or an edge, and sideways near a rim. A flat finger's own shift is zero, so the LoCoMo
metric, a Gaussian of the difference of the two shifts normalized to 1 at a perfect
match, is exp(-|m|^2 / (2 sigma^2)). Near the fingertip the pad's own shift is not zero
(`finger_shift`). A grasp's probability starts from the product of its two contacts'
metrics (pipeline/plan/planner.py adds the rest).
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.spatial import cKDTree

#: Bump when this module's results change (it enters the plan stage's cache key).
VERSION = 1

#: The generic direction that decides which contact of a pair is finger a (+x of the
#: tcp): x·REFERENCE_DIRECTION > 0. Any fixed direction no contact axis is exactly
#: perpendicular to in practice works; this one keeps x towards +x of the mesh frame.
REFERENCE_DIRECTION = np.array([1.0, 1e-3, 1e-6])
#: Candidate pairs filtered per block.
PAIR_BLOCK = 32768


def zero_moment_shift(points: np.ndarray, radius: float, tree: cKDTree | None = None) -> np.ndarray:
    """(k, 3) float64: mean of each point's neighbours within `radius` (itself included)
    minus the point.

    points : (k, 3) float64; radius : m; tree : a cKDTree of `points`, if already built
    """
    points = np.asarray(points, dtype=np.float64)
    k = len(points)
    if k == 0:
        return np.zeros((0, 3))
    tree = cKDTree(points) if tree is None else tree
    pairs = tree.query_pairs(radius, output_type="ndarray")
    i = np.concatenate([pairs[:, 0], pairs[:, 1]])
    j = np.concatenate([pairs[:, 1], pairs[:, 0]])
    count = np.bincount(i, minlength=k) + 1.0
    total = np.stack([np.bincount(i, points[j, d], minlength=k) for d in range(3)], 1) + points
    return total / count[:, None] - points


def locomo_metric(shift: np.ndarray, sigma: float, finger_shift: np.ndarray | None = None) -> np.ndarray:
    """(k,) float64 in (0, 1]: the normalized Gaussian exp(-|m - m_f|^2 / (2 sigma^2)) of
    the object's zero-moment shift m against the finger's m_f (zero for a flat finger).

    shift : (k, 3) float64; sigma : m; finger_shift : (3,) or (k, 3) float64, or None
    """
    d = np.asarray(shift, dtype=np.float64)
    if finger_shift is not None:
        d = d - np.asarray(finger_shift, dtype=np.float64)
    return np.exp(-0.5 * np.einsum("ij,ij->i", d, d) / sigma**2)


def antipodal_pairs(points: np.ndarray, normals: np.ndarray, max_width: float, half_angle: float,
                    min_width: float = 0.0) -> np.ndarray:
    """(q, 2) int64 rows (a, b): pairs a parallel jaw can squeeze without slipping.

    With x = (p_a - p_b) / |p_a - p_b| (the tcp's closing axis, finger a on +x), both
    outward normals lie inside the friction cone about the line of the contacts,
    n_a·x >= cos(half_angle) and -n_b·x >= cos(half_angle), and min_width <= |p_a - p_b|
    <= max_width. Each unordered pair appears once, oriented so that
    x·REFERENCE_DIRECTION > 0, rows sorted; nothing depends on the order of the points.

    points, normals : (k, 3) float64; max_width, min_width : m; half_angle : rad
    """
    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    if len(points) < 2:
        return np.zeros((0, 2), np.int64)
    pairs = cKDTree(points).query_pairs(max_width, output_type="ndarray").astype(np.int64)
    c = np.cos(half_angle)
    # both normals within the cone about ±x puts them within twice the angle of opposite:
    # a cheap first cut that drops the many pairs on one side of the surface
    opposite = -np.cos(min(2.0 * half_angle, np.pi))
    n32 = normals.astype(np.float32)
    out = []
    for s in range(0, len(pairs), PAIR_BLOCK):  # blocks keep the gathers in the cache
        i, j = pairs[s:s + PAIR_BLOCK, 0], pairs[s:s + PAIR_BLOCK, 1]
        keep = np.einsum("ij,ij->i", n32[i], n32[j]) <= opposite + 1e-6
        i, j = i[keep], j[keep]
        d = points[i] - points[j]
        w = np.linalg.norm(d, axis=1)
        ok = w >= max(min_width, 1e-12)
        i, j, d, w = i[ok], j[ok], d[ok], w[ok]
        x = d / w[:, None]
        ni_x = np.einsum("ij,ij->i", normals[i], x)
        nj_x = np.einsum("ij,ij->i", normals[j], x)
        good = (ni_x >= c) & (nj_x <= -c)
        i, j, x = i[good], j[good], x[good]
        swap = x @ REFERENCE_DIRECTION < 0.0
        out.append(np.stack([np.where(swap, j, i), np.where(swap, i, j)], 1))
    out = np.concatenate(out) if out else np.zeros((0, 2), np.int64)
    # canonical row order: the KD-tree's pair order is an implementation detail
    return out[np.lexsort((out[:, 1], out[:, 0]))]


#: Grid step of the pad's surface samples, as a fraction of the contact radius.
PAD_SAMPLE_STEP = 1.0 / 40.0


@functools.lru_cache(maxsize=8)
def _pad_shift_table(pad_width: float, pad_length: float, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(depths (k,), shift_z (k,)): the pad's zero-moment shift along the tcp's z for a
    contact at tcp z = depth, on a grid of depths from 0 to the fingertip."""
    h = radius * PAD_SAMPLE_STEP
    y = np.arange(-pad_width / 2 + h / 2, pad_width / 2, h)
    z = np.arange(-pad_length / 2 + h / 2, pad_length / 2, h)
    yy, zz = np.meshgrid(y, z, indexing="ij")
    yy, zz = yy.ravel(), zz.ravel()
    depths = np.linspace(0.0, pad_length / 2, int(round(pad_length / 2 / h)) + 1)
    near = (yy[None] ** 2 + (zz[None] - depths[:, None]) ** 2) <= radius**2  # (k, samples)
    shift = (near * zz[None]).sum(1) / np.maximum(near.sum(1), 1) - depths
    return depths, shift


def finger_shift(gripper, depth: np.ndarray) -> np.ndarray:
    """(P,) float64: the flat pad's own zero-moment shift along the tcp's z (towards the
    palm, so <= 0) for a contact `depth` (P,) m towards the fingertip from the pads'
    centre line. Zero while the finger disk fits on the pad; it grows as the contact nears
    the fingertip, where the pad has no surface beyond the contact.
    """
    depths, shift = _pad_shift_table(float(gripper.pad_width), float(gripper.finger_length),
                                     float(gripper.contact_radius))
    return np.interp(np.abs(depth), depths, shift)
