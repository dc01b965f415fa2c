"""The matching benchmark, pure (no Celery, Rerun or cache): what `fmgrasp bench match` calls.

    rows = run_benchmark(methods=("fm", "cpd", "icp", "pyfm"), refine="zoomout", n_vertices=3000)
    print(format_table(rows))

A pair = the dataset object's deformation 0 (source, shape 1) and deformation k (target,
shape 2), each remeshed independently to about n_vertices (`pipeline.remesh`), so the two
are different triangulations. Every timing is cold: both bases and everything else are
computed inside the timed call, in this process.

Scoring is the production metric, `pipeline.match.metrics.score_map` (ground truth by
template-vertex lookup, described there).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from pipeline.errors import InvalidInputError, UnknownNameError
from pipeline.match import METHODS, correspond
from pipeline.match.laplacian import normalize_vertices
from pipeline.match.metrics import SourceGeodesics, score_map
from pipeline.match.shells import dirichlet_energy
from pipeline.params import check_unknown
from pipeline.types import Mesh, ObjectInstance

log = logging.getLogger(__name__)

BENCH_METHODS = METHODS + ("pyfm",)

#: pyFM's configuration, chosen like ours: 100 eigenpairs, 50 WKS, orientation term on,
#: the same initial size and ZoomOut schedule (to 100 in steps of 5 on 1000 samples).
PYFM_DEFAULTS = {
    "k": 100,
    "k_fit": 30,
    "n_descr": 50,
    "w_descr": 1e-1,
    "w_lap": 1e-3,
    "w_dcomm": 1.0,
    "w_orient": 1.0,
    "refine": "zoomout",
    "zoomout_k": 100,
    "zoomout_step": 5,
    "zoomout_samples": 1000,
}


@dataclass(frozen=True, eq=False)
class Pair:
    """A benchmark pair: two meshes, each vertex knowing its template vertex.

    source, target     : Mesh
    source_template    : (n1,) int64 template vertex of each source vertex
    target_template    : (n2,) int64 template vertex of each target vertex
    instance_0         : the model (deformation 0): template positions and part labels
    """

    name: str
    deformation: int
    source: Mesh
    source_template: np.ndarray
    target: Mesh
    target_template: np.ndarray
    instance_0: ObjectInstance


def dataset_pair(name: str, deformation: int, n_vertices: int = 3000, *, seed: int = 0) -> Pair:
    """Deformation 0 vs `deformation` of a dataset object, both remeshed independently.

    The source's remesh depends on (name, n_vertices, seed) only, so every pair of one
    object shares the same source mesh (its basis and geodesics can be reused).
    """
    from pipeline import objects
    from pipeline.remesh import remesh

    if name not in objects.OBJECT_NAMES:
        raise UnknownNameError("object", name, objects.OBJECT_NAMES)
    if not isinstance(deformation, (int, np.integer)) or not 0 <= deformation < objects.N_DEFORMATIONS:
        raise InvalidInputError(f"deformation must lie in [0, {objects.N_DEFORMATIONS - 1}], got {deformation!r}")
    inst_0 = objects.load_object(name, 0)
    inst_k = objects.load_object(name, int(deformation))
    source, t1 = remesh(inst_0.mesh, n_vertices, seed=seed)
    target, t2 = remesh(inst_k.mesh, n_vertices, seed=seed + 1 + int(deformation))
    return Pair(name, int(deformation), source, t1, target, t2, inst_0)


def _pyfm(v1, f1, v2, f2, **params):
    """pyFM (pyfmaps) run like ours, timed per step; returns (p2p_12, p2p_21, timings, params)."""
    from pyFM import spectral
    from pyFM.functional import FunctionalMapping
    from pyFM.mesh import TriMesh

    p = check_unknown("pyfm", params, PYFM_DEFAULTS)
    if p["refine"] not in ("zoomout", "none"):
        raise InvalidInputError(f"pyfm supports refine='zoomout' or 'none', not {p['refine']!r} (it has no BCICP)")
    timings = {}
    t0 = time.perf_counter()
    m1 = TriMesh(np.array(v1), np.array(f1), area_normalize=True, center=True)
    m2 = TriMesh(np.array(v2), np.array(f2), area_normalize=True, center=True)
    t = time.perf_counter()
    m1.process(k=p["k"], verbose=False)
    timings["basis_1"] = time.perf_counter() - t + (t - t0) / 2
    t = time.perf_counter()
    m2.process(k=p["k"], verbose=False)
    timings["basis_2"] = time.perf_counter() - t + (t - t0) / 2
    t = time.perf_counter()
    model = FunctionalMapping(m1, m2)
    model.preprocess(n_descr=p["n_descr"], descr_type="WKS", k_process=p["k"], k_descr=p["k"])
    timings["descriptors"] = time.perf_counter() - t
    t = time.perf_counter()
    model.fit(K=(p["k_fit"], p["k_fit"]), w_descr=p["w_descr"], w_lap=p["w_lap"], w_dcomm=p["w_dcomm"], w_orient=p["w_orient"])
    timings["fit"] = time.perf_counter() - t
    t = time.perf_counter()
    C = model.FM_12
    if p["refine"] == "zoomout":
        nit = max((p["zoomout_k"] - p["k_fit"]) // p["zoomout_step"], 0)
        C = model.zoomout_refine(C, nit=nit, step=p["zoomout_step"], subsample=p["zoomout_samples"])
    k2, k1 = C.shape
    p2p_21 = spectral.FM_to_p2p(C, m1.eigenvectors[:, :k1], m2.eigenvectors[:, :k2], n_jobs=1)
    p2p_12 = spectral.FM_to_p2p(C.T, m2.eigenvectors[:, :k2], m1.eigenvectors[:, :k1], n_jobs=1)
    timings["refine"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    return p2p_12, p2p_21, timings, p


def run_pair(
    source: Mesh,
    source_template,
    target: Mesh,
    target_template,
    instance_0: ObjectInstance,
    method: str,
    *,
    geodesics: SourceGeodesics | None = None,
    **params,
) -> dict:
    """Match one pair cold and score it; JSON-safe dict.

    geodesics : a `SourceGeodesics` of `source` to reuse across pairs/methods (scoring
                only; never part of the timings). Built here when None.
    Returns {"method", "params", "n_vertices": [n1, n2], "mean_geodesic_error",
    "region_accuracy": {part: fraction}, "energy": the maps' Dirichlet energy (both ways,
    unit-area meshes; `pipeline.match.shells.dirichlet_energy`), "timings": {step: seconds,
    "total": ...}}.
    """
    if method not in BENCH_METHODS:
        raise UnknownNameError("benchmark method", method, BENCH_METHODS)
    v1, f1 = source.vertices, source.faces
    v2, f2 = target.vertices, target.faces
    if method == "pyfm":
        p2p_12, p2p_21, timings, used = _pyfm(v1, f1, v2, f2, **params)
    else:
        r = correspond(v1, f1, v2, f2, method, **params)
        p2p_12, p2p_21, timings, used = r.p2p_12, r.p2p_21, dict(r.timings), r.params
    if geodesics is None:
        geodesics = SourceGeodesics(v1, f1)
    errors_2, accuracy = score_map(p2p_12, p2p_21, source_template, target_template, instance_0, geodesics)
    # the maps' stretching, on unit-area meshes as `fm` judges its candidates (its gates
    # read this number; no ground truth in it)
    u1, u2 = normalize_vertices(v1, f1)[0], normalize_vertices(v2, f2)[0]
    return {
        "method": method,
        "params": {k: (v.item() if isinstance(v, np.generic) else v) for k, v in used.items()},
        "n_vertices": [int(len(v1)), int(len(v2))],
        "mean_geodesic_error": float(errors_2.mean()),
        "region_accuracy": accuracy,
        "energy": dirichlet_energy(p2p_12, p2p_21, u1, f1, u2, f2),
        "timings": {k: float(v) for k, v in timings.items()},
    }


def run_benchmark(
    methods=("fm", "cpd", "icp", "pyfm"),
    *,
    refine: str = "zoomout",
    n_vertices: int = 3000,
    objects_: tuple[str, ...] | None = None,
    deformations=(1, 2, 3, 4),
    progress=None,
    pair_fn=None,
    **fm_params,
) -> list[dict]:
    """Every object x deformation x method; a list of rows (run_pair's dict plus
    "object", "deformation"). `refine` and fm_params go to "fm"; "pyfm" always uses its
    ZoomOut (or none when refine="none"). `progress(row)` is called after each row.
    `pair_fn(name, deformation, n_vertices) -> Pair` makes the meshes (default
    `dataset_pair`: remeshed ground truth; the CLI passes scanned meshes); its source
    must be the same mesh for every deformation of an object (geodesics are reused)."""
    pair_fn = dataset_pair if pair_fn is None else pair_fn
    from pipeline import objects

    names = objects.OBJECT_NAMES if objects_ is None else tuple(objects_)
    for m in methods:
        if m not in BENCH_METHODS:
            raise UnknownNameError("benchmark method", m, BENCH_METHODS)
    rows = []
    for name in names:
        geodesics = None
        for k in deformations:
            pair = pair_fn(name, k, n_vertices)
            if geodesics is None:
                geodesics = SourceGeodesics(pair.source.vertices, pair.source.faces)
            for m in methods:
                params = {}
                if m == "fm":
                    params = {"refine": refine, **fm_params}
                elif m == "pyfm":
                    params = {"refine": "none" if refine == "none" else "zoomout"}
                row = run_pair(
                    pair.source, pair.source_template, pair.target, pair.target_template,
                    pair.instance_0, m, geodesics=geodesics, **params,
                )
                row = {"object": name, "deformation": int(k), **row}
                if m == "fm":
                    row["method"] = f"fm+{row['params'].get('refine', refine)}"
                rows.append(row)
                log.info("%s d%d %s: error %.4f", name, k, row["method"], row["mean_geodesic_error"])
                if progress is not None:
                    progress(row)
    return rows


def format_table(rows: list[dict]) -> str:
    """Plain-text table of benchmark rows, then per-method totals (seconds per pair: mean,
    median - the steadier figure on a shared machine, where one pair can take twice its
    time - max and sum)."""
    lines = []
    header = f"{'object':<8} {'def':>3} {'method':<12} {'error':>7} {'min acc':>7} {'energy':>6}  {'bases':>6} {'descr':>6} {'fit':>6} {'refine':>6} {'total':>6}  parts"
    lines.append(header)
    lines.append("-" * len(header))
    for r in rows:
        t = r["timings"]
        acc = r["region_accuracy"]
        bases = t.get("basis_1", 0.0) + t.get("basis_2", 0.0)
        parts = " ".join(f"{k}={v:.2f}" for k, v in acc.items())
        lines.append(
            f"{r.get('object', ''):<8} {r.get('deformation', ''):>3} {r['method']:<12} "
            f"{r['mean_geodesic_error']:>7.4f} {min(acc.values(), default=float('nan')):>7.3f} "
            f"{r.get('energy', float('nan')):>6.3f}  "
            f"{bases:>6.2f} {t.get('descriptors', 0.0):>6.2f} {t.get('fit', 0.0):>6.2f} "
            f"{t.get('refine', 0.0):>6.2f} {t['total']:>6.2f}  {parts}"
        )
    lines.append("")
    lines.append(f"{'method':<12} {'pairs':>5} {'mean err':>8} {'max err':>8} {'min acc':>7} {'mean s':>7} {'median s':>8} {'max s':>7} {'sum s':>7}")
    for m, t in method_totals(rows).items():
        lines.append(
            f"{m:<12} {t['pairs']:>5} {t['mean_error']:>8.4f} {t['max_error']:>8.4f} {t['min_accuracy']:>7.3f} "
            f"{t['mean_s']:>7.2f} {t['median_s']:>8.2f} {t['max_s']:>7.2f} {t['sum_s']:>7.1f}"
        )
    return "\n".join(lines)


def method_totals(rows: list[dict]) -> dict[str, dict]:
    """Per method row (fm once per refinement): pairs, mean / max error, smallest part
    accuracy (nan without parts), and seconds per pair (mean, median, max, sum) - the
    totals `format_table` prints and `bench match --json` carries."""
    by_method: dict[str, list[dict]] = {}
    for r in rows:
        by_method.setdefault(r["method"], []).append(r)
    out = {}
    for m, rs in by_method.items():
        errs = [r["mean_geodesic_error"] for r in rs]
        accs = [a for r in rs for a in r["region_accuracy"].values()]
        tot = [r["timings"]["total"] for r in rs]
        out[m] = {"pairs": len(rs), "mean_error": float(np.mean(errs)), "max_error": float(np.max(errs)),
                  "min_accuracy": float(min(accs, default=float("nan"))), "mean_s": float(np.mean(tot)),
                  "median_s": float(np.median(tot)), "max_s": float(np.max(tot)), "sum_s": float(np.sum(tot))}
    return out
