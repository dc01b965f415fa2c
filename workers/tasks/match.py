"""The match tasks: a spectral basis per mesh, the correspondence, and its score."""

from __future__ import annotations

import time

import numpy as np

from pipeline import match as match_stage, objects
from workers import entities
from workers.app import app
from workers.recording import heat, log_mesh, position_colors, stage_recording
from workers.stage import cached, get_store, recording_part, recordings_dir, result, task_options


@app.task(**task_options("basis"))
def basis(mesh_result: dict, ctx: dict, params: dict) -> dict:
    """The Laplace–Beltrami basis of one mesh (cached per mesh: every pair reuses it).

    params : {"k": eigenpairs}
    """
    t0 = time.perf_counter()
    store = get_store()
    mesh_art = store.get(mesh_result["key"])
    k = int(params.get("k", 100))

    def compute():
        t = time.perf_counter()
        b = match_stage.compute_basis(mesh_art.arrays["vertices"], mesh_art.arrays["faces"], k=k)
        return b.to_arrays(), {"k": k, "n_vertices": int(len(b.mass)), "seconds": time.perf_counter() - t}

    artifact, hit = cached(store, "basis", match_stage.VERSION, {"k": k}, {"mesh": mesh_art.key}, compute)
    summary = {"k": k, "mesh_key": mesh_art.key, "seconds_computed": round(artifact.meta["seconds"], 4)}
    return result("basis", artifact, hit, t0, summary, [mesh_result])


def _mesh_keys(upstream: list[dict]) -> tuple[str, str]:
    """The source and target mesh keys, whether the upstream results are meshes or bases."""
    return tuple(u["summary"].get("mesh_key", u["key"]) for u in upstream)  # type: ignore[return-value]


@app.task(**task_options("match"))
def match(upstream: list[dict], ctx: dict, params: dict) -> dict:
    """Correspondence between the source (shape 1) and target (shape 2) meshes.

    upstream : [source result, target result] — bases for "fm", meshes otherwise
    params   : {"method": "fm"|"cpd"|"icp", ...method parameters (e.g. refine)}
    """
    t0 = time.perf_counter()
    store = get_store()
    method = params.get("method", "fm")
    method_params = {k: v for k, v in params.items() if k != "method"}
    key_1, key_2 = _mesh_keys(upstream)
    mesh_1, mesh_2 = store.get(key_1), store.get(key_2)
    inputs = {"source_mesh": key_1, "target_mesh": key_2}
    if method == "fm":
        inputs |= {"source_basis": upstream[0]["key"], "target_basis": upstream[1]["key"]}

    def compute():
        bases = {}
        if method == "fm":  # read only on a miss
            bases = {"basis_1": match_stage.SpectralBasis.from_arrays(store.get(upstream[0]["key"]).arrays),
                     "basis_2": match_stage.SpectralBasis.from_arrays(store.get(upstream[1]["key"]).arrays)}
        c = match_stage.correspond(mesh_1.arrays["vertices"], mesh_1.arrays["faces"],
                                   mesh_2.arrays["vertices"], mesh_2.arrays["faces"],
                                   method, **bases, **method_params)
        arrays = {"p2p_12": c.p2p_12, "p2p_21": c.p2p_21}
        if c.C_12 is not None:
            arrays["C_12"] = c.C_12
        return arrays, {"method": method, "params": c.params, "timings": c.timings}

    artifact, hit = cached(store, "match", match_stage.VERSION, {"method": method, **method_params}, inputs, compute)
    v1, f1 = mesh_1.arrays["vertices"], mesh_1.arrays["faces"]
    v2, f2 = mesh_2.arrays["vertices"], mesh_2.arrays["faces"]
    colors_1 = position_colors(v1)
    shift = _side_by_side(v1, v2)
    d, t = int(ctx.get("deformation", 0)), int(ctx.get("trial", 0))
    with stage_recording(recordings_dir(), ctx["job_id"], f"match_{method}", recording_part(ctx)) as rec:
        log_mesh(rec, entities.match_source(method, d, t), v1, f1, colors_1)
        log_mesh(rec, entities.match_target_colored(method, d, t), v2 + shift, f2,
                 colors_1[artifact.arrays["p2p_21"]])
    summary = {"method": method, "params": artifact.meta["params"], "timings": artifact.meta["timings"],
               "source_mesh": key_1, "target_mesh": key_2}
    return result("match", artifact, hit, t0, summary, upstream)


def _side_by_side(v1: np.ndarray, v2: np.ndarray) -> np.ndarray:
    """(3,) offset that puts the target beside the source in the viewer."""
    return np.array([0.0, (v1[:, 1].max() - v2[:, 1].min()) + 0.05, 0.0])


@app.task(**task_options("match_eval"))
def match_eval(match_result: dict, ctx: dict) -> dict:
    """Score a correspondence against ground truth (evaluation only).

    Mean geodesic error of p2p_21 on the source, normalized by sqrt(area), and region
    accuracy of every named part (fraction of its source vertices whose p2p_12 image lies
    in the true part on the target).
    """
    from pipeline.match.benchmark import score_map
    from pipeline.match.metrics import SourceGeodesics

    t0 = time.perf_counter()
    store = get_store()
    corr = store.get(match_result["key"])
    mesh_1, mesh_2 = store.get(match_result["summary"]["source_mesh"]), store.get(match_result["summary"]["target_mesh"])

    def compute():
        errors, accuracy = score_map(corr.arrays["p2p_12"], corr.arrays["p2p_21"], mesh_1.arrays["gt_template_index"],
                                     mesh_2.arrays["gt_template_index"], objects.load_object(mesh_1.meta["object"], 0),
                                     SourceGeodesics(mesh_1.arrays["vertices"], mesh_1.arrays["faces"]))
        return {"errors_2": errors}, {"mean_geodesic_error": float(errors.mean()), "region_accuracy": accuracy}

    inputs = {"match": corr.key, "source_mesh": mesh_1.key, "target_mesh": mesh_2.key}
    artifact, hit = cached(store, "match_eval", match_stage.VERSION, {}, inputs, compute)
    method = corr.meta["method"]
    d, t = int(ctx.get("deformation", 0)), int(ctx.get("trial", 0))
    v1, v2 = mesh_1.arrays["vertices"], mesh_2.arrays["vertices"]
    with stage_recording(recordings_dir(), ctx["job_id"], f"match_eval_{method}", recording_part(ctx)) as rec:
        log_mesh(rec, entities.match_error(method, d, t), v2 + _side_by_side(v1, v2), mesh_2.arrays["faces"],
                 heat(artifact.arrays["errors_2"], vmax=0.1))
    summary = {**dict(artifact.meta), "method": method, "match_params": corr.meta["params"],
               "timings": corr.meta["timings"], "object": mesh_1.meta["object"],
               "deformation": mesh_2.meta["deformation"], "perception": mesh_2.meta["perception"],
               "n_vertices": [mesh_1.meta["n_vertices"], mesh_2.meta["n_vertices"]]}
    return result("match_eval", artifact, hit, t0, summary, [match_result])
