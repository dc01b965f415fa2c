"""Eq. 2: the rigid motion that best maps the chosen region of shape 1 onto its match on shape 2."""

from __future__ import annotations

import numpy as np

from pipeline.errors import InvalidInputError

VERSION = 1

# Below this ratio of the second to the first singular value the points lie on a line
# (or a point) and the rotation about that line is not determined by them.
_DEGENERATE = 1e-10


def kabsch(P, Q, weights=None) -> np.ndarray:
    """(4, 4) float64 T minimizing Σ_i w_i ‖R P_i + t − Q_i‖², R a proper rotation.

    P, Q    : (n, 3) float64, row i of P corresponds to row i of Q; n >= 3
    weights : (n,) float64 >= 0 (None: all 1)

    The SVD solution with its reflection fix: when the best orthogonal map would be a
    reflection (det −1, e.g. for mirrored input), the last singular direction is flipped,
    which gives the best *rotation*; det(R) is +1 always.
    """
    P = np.asarray(P, dtype=np.float64)
    Q = np.asarray(Q, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape != Q.shape:
        raise InvalidInputError(f"kabsch needs two (n, 3) arrays of one shape, got {P.shape} and {Q.shape}")
    if len(P) < 3:
        raise InvalidInputError(f"kabsch needs at least 3 point pairs, got {len(P)}")
    if not (np.isfinite(P).all() and np.isfinite(Q).all()):
        raise InvalidInputError("kabsch: points contain NaN or infinite coordinates")
    w = np.ones(len(P)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (len(P),) or not np.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
        raise InvalidInputError(f"kabsch weights must be ({len(P)},) finite, >= 0, not all 0")
    w = w / w.sum()
    p_mean, q_mean = w @ P, w @ Q
    H = (P - p_mean).T @ ((Q - q_mean) * w[:, None])  # (3, 3) cross-covariance
    U, s, Vt = np.linalg.svd(H)
    if s[1] <= _DEGENERATE * max(s[0], 1e-300):
        raise InvalidInputError("kabsch: the points are collinear (or coincide); the rotation is undetermined")
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = q_mean - R @ p_mean
    return T


def region_transform(vertices_1: np.ndarray, region_1: np.ndarray, vertices_2: np.ndarray,
                     p2p_12: np.ndarray) -> tuple[np.ndarray, float]:
    """(mesh_2_from_mesh_1 (4, 4), rms (m)): Kabsch on the pairs (V_1[region], V_2[p2p_12[region]]).

    vertices_1 : (n1, 3) float64;  region_1 : (n1,) bool;  vertices_2 : (n2, 3) float64
    p2p_12     : (n1,) int64, the target vertex matched to each source vertex
    rms        : root-mean-square residual of the pairs after the motion (how rigid the
                 region's match is)
    """
    P = vertices_1[region_1]
    Q = vertices_2[p2p_12[region_1]]
    mesh_2_from_mesh_1 = kabsch(P, Q)
    residual = P @ mesh_2_from_mesh_1[:3, :3].T + mesh_2_from_mesh_1[:3, 3] - Q
    return mesh_2_from_mesh_1, float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))


def local_transform(vertices_1: np.ndarray, region_1: np.ndarray, vertices_2: np.ndarray, p2p_12: np.ndarray,
                    centre: np.ndarray, sigma: float) -> tuple[np.ndarray, float]:
    """(mesh_2_from_mesh_1 (4, 4), weighted rms (m)): eq. 2 with the region's pairs weighted
    by a Gaussian of width `sigma` (m) about `centre` (3,), the grasp's contact midpoint.

    Why: a region that bends between model and target (an arm rotated at its shoulder) has
    no single rigid motion; the region-wide fit is then off where the fingers are by the
    bend's lever arm, while the part of the region under the fingers moves almost rigidly.
    """
    P = vertices_1[region_1]
    Q = vertices_2[p2p_12[region_1]]
    w = np.exp(-np.sum((P - np.asarray(centre, dtype=np.float64)) ** 2, axis=1) / (2.0 * sigma**2))
    if w.sum() <= 1e-12 * len(w):  # the region lies far from the grasp: fall back to the whole region
        w = np.ones(len(P))
    mesh_2_from_mesh_1 = kabsch(P, Q, w)
    residual = P @ mesh_2_from_mesh_1[:3, :3].T + mesh_2_from_mesh_1[:3, 3] - Q
    return mesh_2_from_mesh_1, float(np.sqrt(np.sum(w * np.sum(residual**2, axis=1)) / w.sum()))
