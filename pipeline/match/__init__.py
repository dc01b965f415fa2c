"""The `match` stage: dense correspondence between a source mesh (shape 1) and a target
mesh (shape 2), by the paper's functional maps ("fm") or the CPD and ICP baselines.

Conventions (docs/architecture.md, "Conventions"): `C_12` (k2, k1) maps functions on shape 1 to shape 2;
`p2p_12[i]` is the target vertex matched to source vertex i; `p2p_21[j]` the source
vertex matched to target vertex j. Every method returns both maps.

    basis_1 = compute_basis(V1, F1)          # per mesh; cacheable (SpectralBasis.to_arrays)
    result = correspond(V1, F1, V2, F2, "fm", basis_1=basis_1, refine="zoomout")

Meshes come in any unit, position and scale: every method normalizes inside (unit area,
centred), so `correspond` is invariant to a common or separate scaling/translation of
the inputs (rotation too for "fm", which is intrinsic).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from pipeline.errors import UnknownNameError
from pipeline.match.laplacian import SpectralBasis, compute_basis, validate_mesh
from pipeline.types import json_safe
from pipeline.params import Params, param

#: Bump when results change; it enters the cache keys of match artifacts.
VERSION = 2

METHODS = ("fm", "cpd", "icp")

__all__ = ["VERSION", "METHODS", "BasisParams", "MatchParams", "SpectralBasis", "Correspondence", "compute_basis",
           "correspond", "resolve_params"]


@dataclass(frozen=True)
class Correspondence:
    """The result of `correspond`.

    method  : "fm" | "cpd" | "icp"
    p2p_12  : (n1,) int64, target vertex of each source vertex
    p2p_21  : (n2,) int64, source vertex of each target vertex
    C_12    : (k2, k1) float64 functional map, or None for cpd/icp
    timings : seconds per step (basis_1, basis_2, descriptors, fit, refine, ..., total)
    params  : JSON-safe parameters actually used
    """

    method: str
    p2p_12: np.ndarray
    p2p_21: np.ndarray
    C_12: np.ndarray | None
    timings: dict[str, float] = field(default_factory=dict)
    params: dict = field(default_factory=dict)


def correspond(
    verts_1,
    faces_1,
    verts_2,
    faces_2,
    method: str = "fm",
    *,
    basis_1: SpectralBasis | None = None,
    basis_2: SpectralBasis | None = None,
    threads: int = 1,
    **params,
) -> Correspondence:
    """Dense correspondence between shape 1 (source) and shape 2 (target).

    verts_1 : (n1, 3) float, faces_1 : (m1, 3) int — the source mesh
    verts_2 : (n2, 3) float, faces_2 : (m2, 3) int — the target mesh
    method  : "fm" (params: refine="zoomout"|"bcicp"|"none", k, k_fit, descriptor="wks"|"hks",
              n_descr, n_ops, w_descr, w_lap, w_dcomm, w_orient, solver, zoomout_k,
              zoomout_step, zoomout_samples, zoomout_full, zoomout_orient, orient_ops,
              orient_iter, bcicp_k, bcicp_iter, bcicp_smooth; see `pipeline.match.fm` and its DEFAULTS),
              "cpd" (`pipeline.match.cpd.DEFAULTS`), "icp" (`pipeline.match.icp.DEFAULTS`)
    basis_1, basis_2 : precomputed `compute_basis` of the meshes ("fm" only); not recomputed.
    threads : "fm" only: its two bases, restarts and shell candidates may run in this many
              threads at once (faster where cores are free; the maps are the same).

    Raises InvalidInputError (a ValueError) for bad meshes or parameters and
    UnknownNameError for an unknown method.
    """
    if method not in METHODS:
        raise UnknownNameError("match method", method, METHODS)
    t0 = time.perf_counter()
    v1, f1 = validate_mesh(verts_1, faces_1, "source mesh")
    v2, f2 = validate_mesh(verts_2, faces_2, "target mesh")
    if method == "fm":
        from pipeline.match.fm import match_fm

        p2p_12, p2p_21, C_12, timings, used = match_fm(v1, f1, v2, f2, basis_1=basis_1, basis_2=basis_2, threads=threads,
                                                          **params)
    elif method == "cpd":
        from pipeline.match.cpd import match_cpd

        p2p_12, p2p_21, timings, used = match_cpd(v1, f1, v2, f2, **params)
        C_12 = None
    else:
        from pipeline.match.icp import match_icp

        p2p_12, p2p_21, timings, used = match_icp(v1, f1, v2, f2, **params)
        C_12 = None
    timings["total"] = time.perf_counter() - t0
    p2p_12 = np.ascontiguousarray(p2p_12, dtype=np.int64)
    p2p_21 = np.ascontiguousarray(p2p_21, dtype=np.int64)
    for a in (p2p_12, p2p_21):
        a.setflags(write=False)
    return Correspondence(
        method=method,
        p2p_12=p2p_12,
        p2p_21=p2p_21,
        C_12=None if C_12 is None else np.asarray(C_12, dtype=np.float64),
        timings={k: float(v) for k, v in timings.items()},
        params=json_safe(used),
    )




def resolve_params(method: str, params: dict | None = None) -> dict:
    """The parameters `correspond(..., method, **params)` uses: its defaults filled in and
    every value checked (InvalidInputError / UnknownNameError otherwise); JSON-safe."""
    if method not in METHODS:
        raise UnknownNameError("match method", method, METHODS)
    if method == "fm":
        from pipeline.match.fm import _params
    elif method == "cpd":
        from pipeline.match.cpd import _params
    else:
        from pipeline.match.icp import _params
    return json_safe(_params(dict(params or {})))


@dataclass(frozen=True)
class BasisParams(Params):
    """The spectral basis of one mesh: how many Laplace–Beltrami eigenpairs (the paper's 100)."""

    k: int = param(100, lo=2, hi=1000, help="eigenpairs")


@dataclass(frozen=True)
class MatchParams(Params):
    """A correspondence method and its options (`pipeline.match.fm.DEFAULTS`,
    `cpd.DEFAULTS`, `icp.DEFAULTS` hold the defaults); `to_dict` gives every option
    resolved, so an explicit default and an omitted one are the same key."""

    method: str = param("fm", choices=METHODS, help="fm (functional maps, the paper's), cpd or icp (baselines)")
    options: dict = param({}, help="method options, e.g. {'refine': 'zoomout'}")

    def check(self) -> None:
        object.__setattr__(self, "options", resolve_params(self.method, self.options))

    def to_dict(self) -> dict:
        return {"method": self.method, "options": dict(self.options)}
