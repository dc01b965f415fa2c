"""Rigid ICP baseline (Besl & McKay 1992, via Open3D point-to-point): the paper's ICP.

Fair-baseline protocol, in the unit-area normalization of the other methods:

1. start pose: centroids aligned, rotation identity. Both shapes arrive in the robot's
   base frame resting on the table (a trial moves the target by a few mm and degrees,
   docs/architecture.md, "Conventions"), so that is the informed start. With `try_flips=True` the source's
   principal axes rotated onto the target's, for each of the 4 proper sign choices of
   the (sign-ambiguous) axes, are tried as well, and the pose with the smallest
   symmetric mean closest-point distance wins: the option for shapes in unknown frames.
   It is off by default because on deformed shapes that distance cannot tell a flipped
   pose from the right one: on the dataset benchmark (3000 vertices, 16 pairs, radius
   0.5) it picked a flipped pose on 8 pairs, and the mean of the per-object mean errors
   rose from 0.39 to 0.54 (teddy 0.10 -> 0.31, pliers 0.10 -> 0.32), no object better off;
2. Open3D point-to-point ICP over all vertices from each start, correspondence radius
   0.2 sqrt(area), 100 iterations. Chosen on the benchmark by the mean of the per-object
   mean errors: radius 0.2 -> 0.377, 0.3 -> 0.412, 0.5 -> 0.388, 1.0 -> 0.385 (0.2 is
   best on the cable and the pipe, worse on the pliers); 300 iterations changed nothing;
3. both maps by nearest neighbour between the aligned source and the target.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from pipeline.match.laplacian import normalize_vertices
from pipeline.params import check_unknown, flag, integer, number

log = logging.getLogger(__name__)

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1

DEFAULTS = {"max_distance": 0.2, "max_iterations": 100, "try_flips": False}


def _params(params: dict) -> dict:
    p = check_unknown("icp", params, DEFAULTS)
    p["max_distance"] = number("max_distance", p["max_distance"], 0.0, lo_open=True)
    p["max_iterations"] = integer("max_iterations", p["max_iterations"], 1)
    p["try_flips"] = flag("try_flips", p["try_flips"])
    return p


def _axes(points: np.ndarray) -> np.ndarray:
    """(3, 3) principal axes as columns, largest variance first, right-handed."""
    _, vecs = np.linalg.eigh(np.cov(points.T))
    vecs = vecs[:, ::-1]
    if np.linalg.det(vecs) < 0:
        vecs[:, 2] *= -1
    return vecs


def _cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(points, dtype=np.float64)))


def start_rotations(u1: np.ndarray, u2: np.ndarray, try_flips: bool = False) -> list[np.ndarray]:
    """Candidate (3, 3) rotations taking the centred source towards the centred target:
    the identity, and with try_flips the principal-axes alignments of the 4 proper sign
    choices."""
    rots = [np.eye(3)]
    if try_flips:
        a1, a2 = _axes(u1), _axes(u2)
        for fl in [(1, 1, 1), (-1, -1, 1), (-1, 1, -1), (1, -1, -1)]:
            rots.append(a2 @ np.diag(fl) @ a1.T)
    return rots


def match_icp(v1, f1, v2, f2, **params):
    """Returns (p2p_12, p2p_21, timings, params). Meshes validated by the caller."""
    p = _params(params)
    timings: dict[str, float] = {}
    t = time.perf_counter()
    u1, _, _ = normalize_vertices(v1, f1)
    u2, _, _ = normalize_vertices(v2, f2)
    src, dst = _cloud(u1), _cloud(u2)
    tree_2 = cKDTree(u2)
    criteria = o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=p["max_iterations"])
    estimation = o3d.pipelines.registration.TransformationEstimationPointToPoint()
    best, best_cost = np.eye(4), np.inf
    starts = start_rotations(u1, u2, p["try_flips"])
    for R in starts:
        init = np.eye(4)
        init[:3, :3] = R
        res = o3d.pipelines.registration.registration_icp(src, dst, p["max_distance"], init, estimation, criteria)
        T = np.asarray(res.transformation)
        if len(starts) == 1:  # nothing to choose between: no cost to compute
            best = T
            break
        moved = u1 @ T[:3, :3].T + T[:3, 3]
        cost = tree_2.query(moved, k=1)[0].mean() + cKDTree(moved).query(u2, k=1)[0].mean()
        if cost < best_cost:
            best, best_cost = T, cost
    timings["fit"] = time.perf_counter() - t
    t = time.perf_counter()
    moved = u1 @ best[:3, :3].T + best[:3, 3]
    p2p_12 = tree_2.query(moved, k=1)[1]
    p2p_21 = cKDTree(moved).query(u2, k=1)[1]
    timings["p2p"] = time.perf_counter() - t
    return p2p_12, p2p_21, timings, p
