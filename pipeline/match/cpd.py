"""Coherent point drift baseline (Myronenko & Song 2010, via pycpd): the paper's CPD.

Fair-baseline protocol, all in one normalization (both shapes centred on their area
centroid and scaled to unit surface area, the same as the spectral side):

1. subsample each shape to `n_samples` (default 1000 <= 1500) farthest points — at
   3000 x 3000 points pycpd's dense M x M solves take over a minute a pair here;
2. optionally (`rigid_init=True`) rigid CPD first (pycpd RigidRegistration, no scaling,
   on the first RIGID_SAMPLES farthest points). Off by default: on the dataset, whose
   deformations share the object frame, the rigid stage made CPD worse (teddy d1 0.144
   -> 0.076 without it, pliers d4 0.66 -> 0.19), so the fair setting skips it;
3. non-rigid CPD (pycpd DeformableRegistration) from the rigidly aligned source, with
   alpha = 5, beta = 0.5 (in units of sqrt(area)), 150 iterations, w = 0 — chosen on the
   dataset for the lowest error (README);
4. the displacement field is evaluated at every source vertex (Gaussian kernel sum
   G(x, Y_sub) W, the CPD interpolant — not a nearest-neighbour copy) and the maps are
   nearest neighbours between moved source vertices and target vertices, both ways.
"""

from __future__ import annotations

import logging
import time

import numpy as np
from pycpd import DeformableRegistration, RigidRegistration
from scipy.spatial import cKDTree

from pipeline.errors import InvalidInputError
from pipeline.match.laplacian import normalize_vertices
from pipeline.match.refine import farthest_points

log = logging.getLogger(__name__)

RIGID_SAMPLES = 400
RIGID_ITERATIONS = 60

DEFAULTS = {
    "n_samples": 1000,
    "alpha": 5.0,
    "beta": 0.5,
    "max_iterations": 150,
    "tolerance": 1e-5,
    "rigid_init": False,
    "w": 0.0,
}


def _params(params: dict) -> dict:
    unknown = set(params) - set(DEFAULTS)
    if unknown:
        raise InvalidInputError(
            f"unknown parameter(s) for method 'cpd': {', '.join(sorted(unknown))}; valid: {', '.join(sorted(DEFAULTS))}"
        )
    p = {**DEFAULTS, **params}
    if not 10 <= int(p["n_samples"]) <= 1500:
        raise InvalidInputError(f"n_samples must lie in [10, 1500], got {p['n_samples']}")
    for key in ("alpha", "beta"):
        if not float(p[key]) > 0:
            raise InvalidInputError(f"{key} must be positive, got {p[key]}")
    if not 0 <= float(p["w"]) < 1:
        raise InvalidInputError(f"w must lie in [0, 1), got {p['w']}")
    p["n_samples"] = int(p["n_samples"])
    p["max_iterations"] = int(p["max_iterations"])
    p["alpha"], p["beta"], p["tolerance"], p["w"] = (float(p[k]) for k in ("alpha", "beta", "tolerance", "w"))
    p["rigid_init"] = bool(p["rigid_init"])
    return p


def _kernel(a: np.ndarray, b: np.ndarray, beta: float) -> np.ndarray:
    d2 = np.square(a).sum(1)[:, None] - 2 * a @ b.T + np.square(b).sum(1)[None, :]
    return np.exp(-np.maximum(d2, 0.0) / (2 * beta**2))


def match_cpd(v1, f1, v2, f2, **params):
    """Returns (p2p_12, p2p_21, timings, params). Meshes validated by the caller."""
    p = _params(params)
    timings: dict[str, float] = {}
    t = time.perf_counter()
    u1, _, _ = normalize_vertices(v1, f1)
    u2, _, _ = normalize_vertices(v2, f2)
    s1 = farthest_points(u1, p["n_samples"])
    s2 = farthest_points(u2, p["n_samples"])
    timings["subsample"] = time.perf_counter() - t

    t = time.perf_counter()
    Y = u1[s1]  # moving: the source
    X = u2[s2]  # fixed: the target
    moved_all = u1
    if p["rigid_init"]:
        # farthest-point order: any prefix is itself a well-spread sample
        reg = RigidRegistration(
            X=X[:RIGID_SAMPLES], Y=Y[:RIGID_SAMPLES], scale=False,
            max_iterations=RIGID_ITERATIONS, tolerance=p["tolerance"], w=p["w"],
        )
        reg.register()
        s, R, tr = reg.get_registration_parameters()
        moved_all = s * u1 @ R + tr
        Y = moved_all[s1]
    timings["rigid"] = time.perf_counter() - t

    t = time.perf_counter()
    reg = DeformableRegistration(
        X=X, Y=Y, alpha=p["alpha"], beta=p["beta"], max_iterations=p["max_iterations"], tolerance=p["tolerance"], w=p["w"]
    )
    reg.register()
    _, W = reg.get_registration_parameters()
    moved_all = moved_all + _kernel(moved_all, Y, p["beta"]) @ W
    timings["fit"] = time.perf_counter() - t

    t = time.perf_counter()
    p2p_12 = cKDTree(u2).query(moved_all, k=1)[1]
    p2p_21 = cKDTree(moved_all).query(u2, k=1)[1]
    timings["p2p"] = time.perf_counter() - t
    return p2p_12, p2p_21, timings, p
