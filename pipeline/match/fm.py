"""The paper's method end to end: bases -> WKS -> fitted C_12 -> refinement -> p2p maps.

Refinements (`refine=`):

- "zoomout": ZoomOut from k_fit to zoomout_k on farthest-point samples, the orientation
  projection (`refine.orientation_projection`), then zoomout_full rounds at full
  resolution;
- "bcicp" (default, the paper's): the same, then BCICP (Ren et al. 2018) from that map
  at bcicp_k; with shells=1 (default) also BCICP from the shell-aligned map
  (`pipeline.match.shells`) when BCICP's map stretches more than near-isometries do
  (`shells.GATE`), keeping the one of the two that stretches less;
- "none": the fitted C_12 converted to point maps.

With "bcicp" and restarts=1 (default), a final map that stretches like a wrong one
(Dirichlet energy above RESTART_GATE) is computed again from the C_12 fitted at the other
sizes of RESTART_K_FIT, and (restart_other=1, default) from the other descriptor
(RESTART_OTHER: HKS for WKS) at every size, and the map of least energy is kept.

With "bcicp" and harmonic=1 (default), between shapes that are not one shape deformed
(`harmonic.applies`: other areas or other spectra) the final map is also slid along the
limbs by harmonic landmark coordinates (`pipeline.match.harmonic`), BCICP-refined, and
kept if it stretches less by more than `harmonic.MARGIN`; then (fraction=1, default) slid
by each branch's fraction of the way from its tip to the shape's centre, and kept by the
same rule.

Why BCICP is the default (benchmark, 16 pairs at 3000 vertices, one BLAS thread): mean
error 0.0108 against ZoomOut's 0.0115, lower on the cable, pipe and pliers (teddy 0.0142
against 0.0137), smallest part accuracy 0.934 against 0.919 (the teddy's arms); on
scanned meshes 0.0179 against 0.0188 and a worst pair of 0.036 against 0.041. It costs
1.6 s a pair cold against 0.8 s, which a job that scans 15 views per shape and simulates
every trial does not feel, and a match is cached per mesh pair. ZoomOut stays the fast
path (`refine="zoomout"`) when time matters.

Why these defaults (dataset benchmark at 3000 vertices, fit + refinement, mean error per
pair): k_fit = 30 passes every pair (max 0.016), and so does 40 at +0.3 s; 20 fails the
pipe (d4 0.071), 25 and 35 each fail one pliers pair (0.036, 0.040): the fitted map's
basin still depends on its size on the pliers. The orientation projection after ZoomOut
is what keeps the bent cable's body and the teddy's arms from settling on a local mirror
image (cable 0.021 -> 0.014, teddy 0.016 -> 0.014); two full-resolution rounds take
another ~5 % off every object. BCICP starts from the ZoomOut map, not from the raw fit:
at k = 50 (the authors' size) it cannot represent the cable body's cross-section and
undoes the orientation fix, so it runs at 100; 2 outer iterations, since 4 cost 0.8 s
more for ~5 % less error.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from pipeline.errors import InvalidInputError, UnknownNameError
from pipeline.match import descriptors, fmap, harmonic, refine, shells
from pipeline.geometry import orient_outward
from pipeline.match.laplacian import SpectralBasis, compute_basis
from pipeline.params import check_unknown, integer, number

log = logging.getLogger(__name__)

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 9

REFINEMENTS = ("zoomout", "bcicp", "none")

#: Defaults of method "fm" (see the README's benchmark for why these).
DEFAULTS = {
    "k": 100,  # eigenpairs per basis (the paper's 100)
    "k_fit": 30,  # size of the fitted C_12 before refinement
    "descriptor": "wks",
    "n_descr": 50,  # the paper's 50 WKS energies
    "n_ops": 25,  # descriptors (evenly spread) used in the two operator terms
    "solver": "direct",
    "refine": "bcicp",
    "zoomout_k": 100,
    "zoomout_step": 5,
    "zoomout_samples": 1000,
    "zoomout_full": 2,  # full-resolution rounds after the sampled ZoomOut
    "zoomout_orient": 100.0,  # weight of the orientation projection after ZoomOut (0 = off)
    "orient_ops": 8,  # descriptors (evenly spread) in that projection's operators
    "orient_iter": 10,  # its conjugate-gradient iterations
    "bcicp_k": 100,
    "bcicp_iter": 2,
    # BCICP's opening ICP rounds in the functional space (the authors' code: 3). Its input
    # is the ZoomOut map, whose full-resolution rounds are such rounds already: 1 keeps
    # the mean errors (dataset 0.0108 either way, scanned 0.0170 -> 0.0172, model ->
    # variant 0.0256 -> 0.0251) at 20 % less BCICP time, but it moved 6 of Table I's 48
    # FM trials, 5 of them to a failure (part 93.75 -> 87.50; README, "Reproducing
    # Table I"), so the default stays 3
    "bcicp_smooth": 3,
    # with refine="bcicp": also the shell-aligned map (`shells`), BCICP-refined, and keep
    # whichever of the two has the lower Dirichlet energy (0 = off)
    "shells": 1,
    # with refine="bcicp": when the map stretches like a wrong one (RESTART_GATE), also
    # start from C_12 fitted at each size of RESTART_K_FIT and keep the map that
    # stretches least (0 = off)
    "restarts": 1,
    # with restarts=1: the restarts also start from the other descriptor (HKS for WKS) at
    # k_fit and each size of RESTART_K_FIT (0 = off; RESTART_OTHER says why)
    "restart_other": 1,
    # with refine="bcicp": between shapes that are not one shape deformed
    # (`harmonic.applies`) also the final map slid along the limbs by harmonic landmark
    # coordinates, BCICP-refined, kept where it stretches less by harmonic.MARGIN (0 = off)
    "harmonic": 1,
    # with refine="bcicp", after that and between the same shapes: the map slid by each
    # branch's fraction of the way from its tip to the shape's centre, BCICP-refined,
    # kept where it stretches less by harmonic.MARGIN (`harmonic.fraction_align`; 0 = off)
    "fraction": 1,
    **fmap.DEFAULT_WEIGHTS,
}


#: Restarts (`restarts=1`): a map whose Dirichlet energy (`shells.dirichlet_energy`) is
#: above RESTART_GATE is suspect - part-swapped or flipped maps tear and fold, where the
#: near-isometries of the dataset stay at 2.36-2.58 (ground truth and scans; the scanned
#: pipe's d4, bellows smoothed by the scan, at 2.78) - so the method starts again from
#: the C_12 fitted at each other size and keeps the map that stretches least. Measured on
#: the 13 pairs above the gate (scanned; README): none worse, e.g. pliers-b d0 0.436
#: (energy 2.99) -> 0.043 (k_fit 20, 2.47), pipe-b d4 0.70 -> 0.118, pipe d4 0.038 ->
#: 0.035. The fitted map's basin depends on its size (the k_fit note above), which is
#: what a restart uses. 60 joined 20 and 40 on 2026-12-24: on the scanned pipe-c d4 every
#: start at 15-40 (WKS) and 20-50 (HKS) fell into one twisted basin (error 0.112-0.116,
#: energy 2.93-3.03), WKS at 50 and 60 did not (0.030 / 0.025, energy 2.80 / 2.73); with
#: it, of the 40 scanned variant pairs only pipe-c d4 moved (0.1121 -> 0.0190), of Table
#: I's 48 scanned targets only pipe d4's three trials (0.0266 / 0.0233 / 0.0266 -> 0.0183
#: / 0.0206 / 0.0220); two more starts, 5-20 s more on a pair above the gate (README).
RESTART_GATE = 2.6
RESTART_K_FIT = (20, 40, 60)
#: The restarts' other descriptor (`restart_other=1`), from which they also start at k_fit
#: and at each size of RESTART_K_FIT. Where every WKS start lands in one wrong basin the
#: HKS (heat kernel: the same spectrum weighted by low-pass filters instead of band-pass
#: ones) can land elsewhere, and the energy judges the two: on the 8 scanned model ->
#: variant pairs above the gate, pipe-b d4 0.118 (energy 2.95) -> 0.036 (2.78), cable-c d3
#: 0.047 -> 0.022, pipe-b d3 0.031 -> 0.020, pipe-b d2 0.014 -> 0.012, the bridged
#: pliers-c d4 0.054 -> 0.030; pipe-c d3 0.0188 -> 0.0194 the one worse; the others
#: kept their WKS map. Three more starts on a pair above the gate (~2x its time; a fourth
#: since 60 joined RESTART_K_FIT).
RESTART_OTHER = {"wks": "hks", "hks": "wks"}


def _params(params: dict) -> dict:
    p = check_unknown("fm", params, DEFAULTS)
    if p["refine"] not in REFINEMENTS:
        raise UnknownNameError("refinement", p["refine"], REFINEMENTS)
    if p["descriptor"] not in descriptors.DESCRIPTORS:
        raise UnknownNameError("descriptor", p["descriptor"], descriptors.DESCRIPTORS)
    for key in (
        "k", "k_fit", "n_descr", "n_ops", "zoomout_k", "zoomout_step", "zoomout_samples",
        "orient_ops", "orient_iter", "bcicp_k", "bcicp_iter",
    ):
        p[key] = integer(key, p[key], 1)
    for key in ("zoomout_full", "bcicp_smooth"):
        p[key] = integer(key, p[key], 0)
    for key in ("shells", "restarts", "restart_other", "harmonic", "fraction"):
        p[key] = integer(key, p[key], 0)
        if p[key] > 1:
            raise InvalidInputError(f"{key} must be 0 (off) or 1 (on), got {p[key]}")
        if p["refine"] != "bcicp":
            p[key] = 0  # BCICP's candidates; say so in the parameters used (and the keys)
    if not p["restarts"]:
        p["restart_other"] = 0  # a part of the restarts
    for key in (*fmap.DEFAULT_WEIGHTS, "zoomout_orient"):
        p[key] = number(key, p[key], 0.0)
    k_needed = max(p["k_fit"], p["zoomout_k"] if p["refine"] != "none" else 0,
                   p["bcicp_k"] if p["refine"] == "bcicp" else 0)
    if k_needed > p["k"]:
        raise InvalidInputError(f"the refinement needs {k_needed} eigenpairs but k={p['k']}")
    if p["k_fit"] < 2:
        raise InvalidInputError("k_fit must be at least 2")
    if p["refine"] != "none" and p["zoomout_k"] < p["k_fit"]:
        raise InvalidInputError(f"zoomout_k ({p['zoomout_k']}) must be at least k_fit ({p['k_fit']}): ZoomOut only grows the map")
    p["n_ops"] = min(p["n_ops"], p["n_descr"])
    p["orient_ops"] = min(p["orient_ops"], p["n_descr"])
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


def _zoomout(C_12, b1, b2, u1, f1, u2, f2, d1, d2, p, timings):
    """ZoomOut on farthest-point samples up to zoomout_k, the orientation projection,
    then zoomout_full rounds at full resolution; returns C_12 (zoomout_k, zoomout_k)."""
    t = time.perf_counter()
    s1 = refine.farthest_points(u1, p["zoomout_samples"]) if p["zoomout_samples"] < len(u1) else None
    s2 = refine.farthest_points(u2, p["zoomout_samples"]) if p["zoomout_samples"] < len(u2) else None
    C_12 = refine.zoomout(C_12, b1, b2, p["zoomout_k"], step=p["zoomout_step"], sample_1=s1, sample_2=s2)
    timings["refine.zoomout"] = time.perf_counter() - t
    if p["zoomout_orient"] > 0:
        t = time.perf_counter()
        k = p["zoomout_k"]
        ops = np.unique(np.linspace(0, p["n_descr"] - 1, p["orient_ops"]).round().astype(int))
        O1 = fmap.orientation_operators(u1, f1, b1, d1[:, ops], k)
        O2 = fmap.orientation_operators(u2, f2, b2, d2[:, ops], k)
        C_12 = refine.orientation_projection(C_12, O1, O2, p["zoomout_orient"], n_iter=p["orient_iter"])
        timings["refine.orient"] = time.perf_counter() - t
    t = time.perf_counter()
    C_12 = refine.zoomout_rounds(C_12, b1, b2, p["zoomout_full"])
    timings["refine.rounds"] = time.perf_counter() - t
    return C_12


def _shells(C_12, p2p_12, p2p_21, b1, b2, u1, f1, u2, f2, d1, d2, p, threads=1, say=log.info):
    """The BCICP map or a shell-aligned one (BCICP-refined), whichever stretches least
    (`pipeline.match.shells` says why); returns (C_12, p2p_12, p2p_21, the kept map's
    Dirichlet energy). The candidates (`shells.candidates`): the shells moved by a smooth
    displacement, and between shapes of other sizes but one topology also by the rigid fit
    alone. A BCICP map that stretches no more than near-isometries do
    (`shells.GATE`) is kept without trying."""
    energy = shells.dirichlet_energy(p2p_12, p2p_21, u1, f1, u2, f2)
    if energy <= shells.GATE:
        log.debug("Dirichlet energy: bcicp %.4f, below the gate: no shell candidate", energy)
        return C_12, p2p_12, p2p_21, energy

    def candidate(smoothness):
        t12, t21 = shells.shell_align(b1, b2, u1, f1, u2, f2, p2p_12, p2p_21, d1, d2, smoothness=smoothness)
        C_s, t12, t21 = refine.bcicp(b1, b2, u1, f1, u2, f2, t12, t21, k=p["bcicp_k"], n_iter=p["bcicp_iter"],
                                     n_smooth=p["bcicp_smooth"])
        return C_s, t12, t21, shells.dirichlet_energy(t12, t21, u1, f1, u2, f2)

    best = (C_12, p2p_12, p2p_21, energy)
    smoothnesses = shells.candidates(b1.area, f1, len(u1), b2.area, f2, len(u2))
    say("the map stretches more than a near-isometry (energy %.3f > %.2f): %d shell-aligned candidate(s)",
        energy, shells.GATE, len(smoothnesses))
    for smoothness, found in zip(smoothnesses, _each(candidate, smoothnesses, threads)):
        log.debug("Dirichlet energy: bcicp %.4f, shells (smoothness %g) %.4f", energy, smoothness, found[3])
        if found[3] < best[3]:
            best = found
    return best


def _each(fn, items, threads: int):
    """fn over items, in their order: lazily in this thread, or by up to `threads` threads
    at once. The same results either way - every call is a pure function of its item -
    but on a free core about 1.7x sooner: numpy, BLAS and the KD-trees run without the GIL
    (measured on 5 restarts of a scanned pipe -> pipe-b pair, one BLAS thread each: 27.6-31.9
    s in one thread, 16.6-17.8 s in two, maps equal to the bit)."""
    if threads <= 1 or len(items) <= 1:
        return map(fn, items)
    pool = ThreadPoolExecutor(min(threads, len(items)))
    try:
        return list(pool.map(fn, items))
    finally:
        # on an error or Ctrl-C the waiting items do not start; `with` would run them all
        pool.shutdown(wait=False, cancel_futures=True)


def _start(k_fit, b1, b2, u1, f1, u2, f2, d1, d2, p, timings, threads=1, say=log.info):
    """One start: C_12 fitted at size k_fit, then the refinement; returns (C_12, p2p_12,
    p2p_21, the maps' Dirichlet energy where the shell choice computed it, else None).
    `threads`: for the shell candidates (`_each`); `say`: where the shell step's line goes."""
    energy = None
    t = time.perf_counter()
    k = k_fit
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
    if p["refine"] in ("zoomout", "bcicp"):
        C_12 = _zoomout(C_12, b1, b2, u1, f1, u2, f2, d1, d2, p, timings)
        p2p_12, p2p_21 = refine.fmap_to_p2p(C_12, b1.evecs, b2.evecs)
        if p["refine"] == "bcicp":
            t_b = time.perf_counter()
            C_12, p2p_12, p2p_21 = refine.bcicp(
                b1, b2, u1, f1, u2, f2, p2p_12, p2p_21, k=p["bcicp_k"], n_iter=p["bcicp_iter"],
                n_smooth=p["bcicp_smooth"],
            )
            timings["refine.bcicp"] = time.perf_counter() - t_b
            if p["shells"]:
                t_s = time.perf_counter()
                C_12, p2p_12, p2p_21, energy = _shells(C_12, p2p_12, p2p_21, b1, b2, u1, f1, u2, f2, d1, d2, p,
                                                          threads, say)
                timings["refine.shells"] = time.perf_counter() - t_s
    else:
        p2p_12, p2p_21 = refine.fmap_to_p2p(C_12, b1.evecs, b2.evecs)
    timings["refine"] = time.perf_counter() - t
    return C_12, p2p_12, p2p_21, energy


def _n_pieces(n: int, faces: np.ndarray) -> int:
    """`geometry.n_components(n, faces)` (isolated vertices count) from the faces' own
    edges, duplicates and all: the count needs no unique edge list, whose row sort was
    the slow part (~40 ms at 3000 vertices)."""
    a = faces.ravel()
    b = faces[:, [1, 2, 0]].ravel()
    graph = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n)).tocsr()
    return int(connected_components(graph, directed=False)[0])


def _check_surface(v, f, name):
    """One connected piece, wound outward (faces flipped, with a warning, if not)."""
    pieces = _n_pieces(len(v), f)
    if pieces != 1:
        # every extra piece adds a zero eigenvalue, which shifts the WKS energy range
        # and breaks the descriptors of the whole shape
        raise InvalidInputError(
            f"{name} has {pieces} connected pieces (unreferenced vertices count); "
            "method 'fm' needs one: keep the largest component"
        )
    f, flipped = orient_outward(v, f)
    if flipped:
        log.warning("%s is wound inward; its faces were flipped for the orientation term", name)
    return f


def match_fm(v1, f1, v2, f2, *, basis_1=None, basis_2=None, threads: int = 1, **params):
    """Returns (p2p_12, p2p_21, C_12, timings, params). Meshes are validated by the caller.

    threads : how many of the two bases, the restarts and the shell candidates may run at
              once (`_each`); the maps do not depend on it, so it is not a parameter.
    """
    threads = integer("threads", threads, 1)
    p = _params(params)
    f1 = _check_surface(v1, f1, "source mesh")
    f2 = _check_surface(v2, f2, "target mesh")
    timings: dict[str, float] = {}
    # Always k eigenpairs, whatever the refinement: the descriptors are built from the
    # first k, so a map is the same whether the caller passes (cached) bases or not.
    b1, b2 = _each(lambda a: _basis(a[0], a[1], a[2], p["k"], a[3], timings),
                   [(basis_1, v1, f1, "basis_1"), (basis_2, v2, f2, "basis_2")],
                   threads if basis_1 is None and basis_2 is None else 1)
    # the unit-area meshes the bases live on
    u1 = (v1 - b1.centre) / np.sqrt(b1.area)
    u2 = (v2 - b2.centre) / np.sqrt(b2.area)

    t = time.perf_counter()
    describe = descriptors.DESCRIPTORS[p["descriptor"]]
    d1 = describe(b1, p["n_descr"], p["k"])
    d2 = describe(b2, p["n_descr"], p["k"])
    timings["descriptors"] = time.perf_counter() - t

    C_12, p2p_12, p2p_21, energy = _start(p["k_fit"], b1, b2, u1, f1, u2, f2, d1, d2, p, timings, threads)
    if p["restarts"] and p["refine"] == "bcicp":
        t = time.perf_counter()

        def stretch(t12, t21, e):  # the shell choice has computed it, unless shells=0
            return shells.dirichlet_energy(t12, t21, u1, f1, u2, f2) if e is None else e

        energy = stretch(p2p_12, p2p_21, energy)
        if energy > RESTART_GATE:
            sizes = [k for k in RESTART_K_FIT if k <= min(p["k"], p["zoomout_k"])]
            starts = [(k, p["descriptor"], d1, d2) for k in sizes if k != p["k_fit"]]
            if p["restart_other"]:
                other = RESTART_OTHER[p["descriptor"]]
                describe_other = descriptors.DESCRIPTORS[other]
                o1, o2 = describe_other(b1, p["n_descr"], p["k"]), describe_other(b2, p["n_descr"], p["k"])
                starts += [(k, other, o1, o2) for k in dict.fromkeys([p["k_fit"], *sizes])]

            def restart(start):
                k_fit, _, e1, e2 = start
                # the restarts' own shell steps stay at debug level: one line for all of them
                C_o, t12, t21, e_o = _start(k_fit, b1, b2, u1, f1, u2, f2, e1, e2, p, {}, say=log.debug)
                return C_o, t12, t21, stretch(t12, t21, e_o)

            log.info("the map stretches like a wrong one (energy %.3f > %.1f): %d more starts",
                     energy, RESTART_GATE, len(starts))
            # kept in the starts' order, as one thread would: the least energy, the first of equals
            for (k_fit, name, _, _), (C_o, t12, t21, e_o) in zip(starts, _each(restart, starts, threads)):
                log.debug("restart %s k_fit=%d: Dirichlet energy %.4f (kept %.4f)", name, k_fit, e_o, energy)
                if e_o < energy:
                    C_12, p2p_12, p2p_21, energy = C_o, t12, t21, e_o
            log.info("restarts done: the kept map's energy %.3f", energy)
        timings["restarts"] = time.perf_counter() - t
        timings["refine"] += timings["restarts"]  # all refinement time, the restarts' own fits included
    kinds = [kind for kind in harmonic.CANDIDATES if p[kind]]
    if kinds and harmonic.applies(b1, f1, b2, f2):
        for kind in kinds:  # each from the maps the one before kept
            t = time.perf_counter()
            C_12, p2p_12, p2p_21, energy = _landmark_candidate(kind, C_12, p2p_12, p2p_21, energy, b1, b2,
                                                               u1, f1, u2, f2, p)
            timings[f"refine.{kind}"] = time.perf_counter() - t
            timings["refine"] += timings[f"refine.{kind}"]
    return p2p_12, p2p_21, C_12, timings, p


def _landmark_candidate(kind, C_12, p2p_12, p2p_21, energy, b1, b2, u1, f1, u2, f2, p):
    """The final maps, or the landmark candidate `kind` ("harmonic": `harmonic.harmonic_align`,
    "fraction": `harmonic.fraction_align`) BCICP-refined where it stretches less by more
    than `harmonic.MARGIN`; returns (C_12, p2p_12, p2p_21, their energy).
    `energy`: the final maps' Dirichlet energy where computed, else None."""
    found = getattr(harmonic, f"{kind}_align")(u1, f1, u2, f2, p2p_12, p2p_21)
    if found is None:
        log.debug("%s candidate: fewer than two landmarks pair", kind)
        return C_12, p2p_12, p2p_21, energy
    t12, t21, n_landmarks = found
    # no opening ICP rounds in the functional space: with them the 25 variant pairs'
    # mean error was 0.0256 against 0.0254 (the harmonic one; docs/architecture.md, "Match")
    C_h, t12, t21 = refine.bcicp(b1, b2, u1, f1, u2, f2, t12, t21, k=p["bcicp_k"], n_iter=p["bcicp_iter"],
                                 n_smooth=0)
    if energy is None:
        energy = shells.dirichlet_energy(p2p_12, p2p_21, u1, f1, u2, f2)
    energy_h = shells.dirichlet_energy(t12, t21, u1, f1, u2, f2)
    kept = energy_h < energy - harmonic.MARGIN
    log.info("shapes of other proportions: the %s landmark candidate (%d landmarks), energy %.3f "
             "against %.3f: %s", kind, n_landmarks, energy_h, energy, "kept" if kept else "not kept")
    return (C_h, t12, t21, energy_h) if kept else (C_12, p2p_12, p2p_21, energy)
