"""The paper's method end to end: bases -> WKS -> fitted C_12 -> refinement -> p2p maps."""

from __future__ import annotations

import logging
import time

import numpy as np

from pipeline.errors import InvalidInputError
from pipeline.match import descriptors, fmap, refine
from pipeline.match.laplacian import SpectralBasis, compute_basis

log = logging.getLogger(__name__)

REFINEMENTS = ("zoomout", "bcicp", "none")

#: Defaults of method "fm" (see the README's benchmark for why these).
DEFAULTS = {
    "k": 100,  # eigenpairs per basis (the paper's 100)
    "k_fit": 30,  # size of the fitted C_12 before refinement
    "descriptor": "wks",
    "n_descr": 50,  # the paper's 50 WKS energies
    "n_ops": 25,  # descriptors (evenly spread) used in the two operator terms
    "solver": "direct",
    "refine": "zoomout",
    "zoomout_k": 100,
    "zoomout_step": 5,
    "zoomout_samples": 1000,
    "bcicp_k": 50,
    "bcicp_iter": 4,
    **fmap.DEFAULT_WEIGHTS,
}


def _params(params: dict) -> dict:
    unknown = set(params) - set(DEFAULTS)
    if unknown:
        raise InvalidInputError(
            f"unknown parameter(s) for method 'fm': {', '.join(sorted(unknown))}; "
            f"valid: {', '.join(sorted(DEFAULTS))}"
        )
    p = {**DEFAULTS, **params}
    if p["refine"] not in REFINEMENTS:
        from pipeline.errors import UnknownNameError

        raise UnknownNameError("refinement", p["refine"], REFINEMENTS)
    if p["descriptor"] not in descriptors.DESCRIPTORS:
        from pipeline.errors import UnknownNameError

        raise UnknownNameError("descriptor", p["descriptor"], descriptors.DESCRIPTORS)
    for key in ("k", "k_fit", "n_descr", "n_ops", "zoomout_k", "zoomout_step", "zoomout_samples", "bcicp_k", "bcicp_iter"):
        v = p[key]
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
            raise InvalidInputError(f"{key} must be a positive integer, got {v!r}")
        p[key] = int(v)
    for key in fmap.DEFAULT_WEIGHTS:
        p[key] = float(p[key])
    k_needed = max(p["k_fit"], p["zoomout_k"] if p["refine"] == "zoomout" else 0,
                   p["bcicp_k"] if p["refine"] == "bcicp" else 0)
    if k_needed > p["k"]:
        raise InvalidInputError(f"the refinement needs {k_needed} eigenpairs but k={p['k']}")
    if p["k_fit"] < 2:
        raise InvalidInputError("k_fit must be at least 2")
    p["n_ops"] = min(p["n_ops"], p["n_descr"])
    return p


def _basis(given, v, f, k, name, timings):
    t = time.perf_counter()
    if given is None:
        b = compute_basis(v, f, k)
    else:
        b = given
        if not isinstance(b, SpectralBasis):
            raise InvalidInputError(f"{name} must be a SpectralBasis, got {type(b).__name__}")
        if b.n_vertices != len(v):
            raise InvalidInputError(f"{name} has {b.n_vertices} vertices, its mesh has {len(v)}")
        if b.k < k:
            raise InvalidInputError(f"{name} has {b.k} eigenpairs, the method needs {k}")
    timings[name] = time.perf_counter() - t
    return b


def match_fm(v1, f1, v2, f2, *, basis_1=None, basis_2=None, **params):
    """Returns (p2p_12, p2p_21, C_12, timings, params). Meshes are validated by the caller."""
    p = _params(params)
    timings: dict[str, float] = {}
    b1 = _basis(basis_1, v1, f1, p["k_fit"] if p["refine"] == "none" else p["k"], "basis_1", timings)
    b2 = _basis(basis_2, v2, f2, p["k_fit"] if p["refine"] == "none" else p["k"], "basis_2", timings)
    # the unit-area meshes the bases live on
    u1 = (v1 - b1.centre) / np.sqrt(b1.area)
    u2 = (v2 - b2.centre) / np.sqrt(b2.area)

    t = time.perf_counter()
    kd = min(b1.k, b2.k)
    describe = descriptors.DESCRIPTORS[p["descriptor"]]
    d1 = describe(b1, p["n_descr"], kd)
    d2 = describe(b2, p["n_descr"], kd)
    timings["descriptors"] = time.perf_counter() - t

    t = time.perf_counter()
    k = p["k_fit"]
    F, G = fmap.project(b1, d1, k), fmap.project(b2, d2, k)
    ops = np.unique(np.linspace(0, p["n_descr"] - 1, p["n_ops"]).round().astype(int))
    X = Y = O1 = O2 = None
    if p["w_dcomm"] > 0:
        X = fmap.multiplication_operators(b1, d1[:, ops], k)
        Y = fmap.multiplication_operators(b2, d2[:, ops], k)
    if p["w_orient"] > 0:
        O1 = fmap.orientation_operators(u1, f1, b1, d1[:, ops], k)
        O2 = fmap.orientation_operators(u2, f2, b2, d2[:, ops], k)
    C_12 = fmap.fit_fmap(
        F, G, b1.evals[:k], b2.evals[:k], X, Y, O1, O2,
        w_descr=p["w_descr"], w_lap=p["w_lap"], w_dcomm=p["w_dcomm"], w_orient=p["w_orient"],
        solver=p["solver"],
    )
    timings["fit"] = time.perf_counter() - t

    t = time.perf_counter()
    if p["refine"] == "zoomout":
        s1 = refine.farthest_points(u1, p["zoomout_samples"]) if p["zoomout_samples"] < len(v1) else None
        s2 = refine.farthest_points(u2, p["zoomout_samples"]) if p["zoomout_samples"] < len(v2) else None
        C_12 = refine.zoomout(C_12, b1, b2, p["zoomout_k"], step=p["zoomout_step"], sample_1=s1, sample_2=s2)
        p2p_12, p2p_21 = refine.fmap_to_p2p(C_12, b1.evecs, b2.evecs)
    elif p["refine"] == "bcicp":
        p2p_12, p2p_21 = refine.fmap_to_p2p(C_12, b1.evecs, b2.evecs)
        C_12, p2p_12, p2p_21 = refine.bcicp(
            b1, b2, u1, f1, u2, f2, p2p_12, p2p_21, k=p["bcicp_k"], n_iter=p["bcicp_iter"]
        )
    else:
        p2p_12, p2p_21 = refine.fmap_to_p2p(C_12, b1.evecs, b2.evecs)
    timings["refine"] = time.perf_counter() - t
    if p["refine"] == "none":
        p["k"] = min(b1.k, b2.k)
    return p2p_12, p2p_21, C_12, timings, p
