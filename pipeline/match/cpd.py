"""Coherent point drift baseline (Myronenko & Song 2010, via pycpd): the paper's CPD.

Fair-baseline protocol, all in one normalization (both shapes centred on their area
centroid and scaled to unit surface area, the same as the spectral side):

1. subsample each shape to `n_samples` = 1000 farthest points (<= 1500: at 3000 x 3000
   points pycpd's dense M x M solves take over a minute a pair here);
2. optionally (`rigid_init=True`) rigid CPD first (pycpd RigidRegistration, no scaling,
   on the first RIGID_SAMPLES farthest points). Off by default: both shapes arrive in
   the robot's frame resting on the table, and the rigid stage made CPD worse;
3. non-rigid CPD (pycpd DeformableRegistration) with beta = 1.5 (kernel width, in units
   of sqrt(area)), alpha = 0.5 (smoothness weight), 150 iterations (it converges before),
   w = 0;
4. the displacement field is evaluated at every source vertex (Gaussian kernel sum
   G(x, Y_sub) W, the CPD interpolant — not a nearest-neighbour copy) and the maps are
   nearest neighbours between moved source vertices and target vertices, both ways.

How the settings were chosen (DATASET_VERSION 2, 3000-vertex remeshed pairs, 16 pairs;
criterion: the mean over objects of the per-object mean geodesic error, the number the
benchmark compares; one setting for all objects):

    beta  alpha   cable  teddy  pipe   pliers  criterion
    0.1   0.5     0.93   0.142  0.54   0.108   0.430
    0.2   5       0.90   0.132  0.52   0.109   0.415
    0.3   5       0.89   0.118  0.52   0.120   0.411
    0.5   5       0.84   0.078  0.45   0.108   0.369   (the previous default)
    1.0   2       0.88   0.041  0.46   0.048   0.357
    1.5   0.5     0.86   0.041  0.45   0.056   0.353   <- chosen
    1.5   1       0.88   0.043  0.45   0.052   0.354   (300 iterations: identical)
    1.5   5       1.01   0.046  0.44   0.032   0.384
    2.0   2       0.98   0.047  0.44   0.035   0.375
    3.0   2       0.98   0.068  0.44   0.041   0.382
    1.0/2 + rigid pre-alignment                        0.444
    1.0/2 + w = 0.1 (outlier weight)                   0.357
    1.0/2 + 1500 samples (3x slower)                   0.365

(the first rows ran before the pipe's bellows got different lengths; its CPD error
barely moved, 0.435 -> 0.462 at beta 1, alpha 2.) A wide kernel is what CPD needs
here: the deformations bend whole limbs and cable runs, far beyond a local drift. No
setting copes with the cable's U-bend and omega loop (errors 1.5-1.9: the two runs of
the U are matched crosswise) or the pipe's d3/d4 (0.6-0.9): a coherent displacement
field cannot unbend them.
"""

from __future__ import annotations

import logging
import time

import numpy as np
from pycpd import DeformableRegistration, RigidRegistration
from scipy.spatial import cKDTree

from pipeline.match.laplacian import normalize_vertices
from pipeline.params import check_unknown, flag, integer, number
from pipeline.match.refine import farthest_points

log = logging.getLogger(__name__)

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1

RIGID_SAMPLES = 400
RIGID_ITERATIONS = 60

DEFAULTS = {
    "n_samples": 1000,
    "alpha": 0.5,
    "beta": 1.5,
    "max_iterations": 150,
    "tolerance": 1e-5,
    "rigid_init": False,
    "w": 0.0,
}


def _params(params: dict) -> dict:
    p = check_unknown("cpd", params, DEFAULTS)
    p["n_samples"] = integer("n_samples", p["n_samples"], 10, 1500)
    p["max_iterations"] = integer("max_iterations", p["max_iterations"], 1)
    p["alpha"] = number("alpha", p["alpha"], 0.0, lo_open=True)
    p["beta"] = number("beta", p["beta"], 0.0, lo_open=True)
    p["tolerance"] = number("tolerance", p["tolerance"], 0.0, lo_open=True)
    p["w"] = number("w", p["w"], 0.0, 1.0, hi_open=True)
    p["rigid_init"] = flag("rigid_init", p["rigid_init"])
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
