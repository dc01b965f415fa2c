"""One Celery task per stage (DESIGN §4).

Every task has the same shape: take JSON (a context naming the job and the shape's role,
the stage parameters, upstream results carrying artifact keys), decide its output key
from those inputs, compute only on a cache miss, log to the job's Rerun recording from
the artifact (hit or miss, so every recording is complete), and return a small JSON
result (`workers.stage.result`).

Ground truth (each mesh vertex's template vertex, `gt_template_index`) travels in mesh
artifacts for evaluation only: `segment` reads it to stand in for the user's region
choice (DESIGN §1.1), `match_eval` to score a map; nothing else does.
"""

from __future__ import annotations

import time

import numpy as np

from pipeline import objects, segment as segment_stage
from pipeline import match as match_stage
from workers import entities
from workers.app import app
from workers.artifacts import Artifact
from workers.recording import heat, log_mesh, palette, position_colors, stage_recording
from workers.stage import cached, get_store, recording_part, recordings_dir, result, role_path

# Soft/hard time limits (seconds) per stage; all below app.LONGEST_TASK_S.
LIMITS = {
    "object_mesh": (300, 360),
    "segment": (120, 180),
    "basis": (300, 360),
    "match": (900, 960),
    "match_eval": (600, 660),
}


def _limits(stage: str) -> dict:
    soft, hard = LIMITS[stage]
    return {"name": f"fmgrasp.{stage}", "soft_time_limit": soft, "time_limit": hard}


def vertex_parts(mesh_art: Artifact) -> tuple[np.ndarray, tuple[str, ...]]:
    """Ground truth of a mesh artifact: each vertex's part (of its template vertex).

    For the user stand-in (region by part name) and for evaluation only (DESIGN §1.1).
    """
    return mesh_art.arrays["gt_part"], tuple(mesh_art.meta["part_names"])


def _log_mesh_artifact(ctx: dict, mesh_art: Artifact) -> None:
    parts, names = vertex_parts(mesh_art)
    with stage_recording(recordings_dir(), ctx["job_id"], "mesh", recording_part(ctx)) as rec:
        log_mesh(rec, entities.mesh(role_path(ctx)), mesh_art.arrays["vertices"], mesh_art.arrays["faces"],
                 objects.part_colors(names)[parts])


# --------------------------------------------------------------------------- mesh


@app.task(**_limits("object_mesh"))
def object_mesh(ctx: dict, spec: dict) -> dict:
    """The ground-truth surface of a dataset deformation (`--perception groundtruth`).

    spec : {"object", "deformation", "vertices": n or None (None = the template mesh
            itself), "remesh_seed"}. Remeshing to n vertices gives each shape its own
            triangulation, as a scan would (source and target are never one mesh).
    """
    t0 = time.perf_counter()
    params = {"object": spec["object"], "deformation": int(spec["deformation"]),
              "vertices": None if spec.get("vertices") is None else int(spec["vertices"]),
              "remesh_seed": int(spec.get("remesh_seed", 0))}

    from pipeline import remesh as remesh_stage  # Open3D: loaded by the task, not by `fmgrasp --help`

    def compute():
        inst = objects.load_object(params["object"], params["deformation"])
        if params["vertices"] is None:
            mesh, template = inst.mesh, np.arange(inst.mesh.n_vertices, dtype=np.int64)
        else:
            mesh, template = remesh_stage.remesh(inst.mesh, params["vertices"], seed=params["remesh_seed"])
        arrays = {"vertices": mesh.vertices, "faces": mesh.faces,
                  "gt_template_index": template, "gt_part": inst.labels[template]}
        meta = {**params, "perception": "groundtruth", "n_vertices": mesh.n_vertices, "n_faces": len(mesh.faces),
                "part_names": list(inst.part_names)}
        return arrays, meta

    version = objects.DATASET_VERSION * 1000 + remesh_stage.VERSION
    artifact, hit = cached(get_store(), "object_mesh", version, params, {}, compute)
    _log_mesh_artifact(ctx, artifact)
    return result("object_mesh", artifact, hit, t0, dict(artifact.meta), [])


# --------------------------------------------------------------------------- segment


@app.task(**_limits("segment"))
def segment(mesh_result: dict, ctx: dict, params: dict) -> dict:
    """k-means segments of a mesh, and the chosen region.

    params : {"clusters": int, "seed": int, "region": segment index or part name (optional)}
    """
    t0 = time.perf_counter()
    store = get_store()
    mesh_art = store.get(mesh_result["key"])
    stage_params = {"clusters": int(params.get("clusters", segment_stage.DEFAULT_CLUSTERS)),
                    "seed": int(params.get("seed", 0))}

    def compute():
        seg = segment_stage.segment(mesh_art.arrays["vertices"], stage_params["clusters"], stage_params["seed"])
        return {"labels": seg.labels, "centroids": seg.centroids}, {**stage_params, "n_vertices": len(seg.labels)}

    artifact, hit = cached(store, "segment", segment_stage.VERSION, stage_params, {"mesh": mesh_art.key}, compute)
    seg = segment_stage.Segmentation(artifact.arrays["labels"], artifact.arrays["centroids"])
    parts, part_names = vertex_parts(mesh_art)
    rows = segment_stage.part_overlap(seg, parts, part_names)
    region = params.get("region")
    chosen = None if region is None else segment_stage.choose_region(seg, region, parts, part_names)
    summary = {
        **stage_params,
        "object": mesh_art.meta["object"],
        "deformation": mesh_art.meta["deformation"],
        "perception": mesh_art.meta["perception"],
        "n_vertices": len(seg.labels),
        "region": chosen,
        "region_request": region,
        "segments": [
            {"segment": r.segment, "vertices": r.vertices,
             "centroid": [round(float(c), 5) for c in seg.centroids[r.segment]],
             "dominant_part": r.dominant_part, "purity": round(r.purity, 4), "iou": round(r.iou, 4),
             "composition": {part: round(share, 4) for part, share in r.composition}}
            for r in rows
        ],
    }
    role = role_path(ctx)
    v, f = mesh_art.arrays["vertices"], mesh_art.arrays["faces"]
    with stage_recording(recordings_dir(), ctx["job_id"], "segment", recording_part(ctx)) as rec:
        log_mesh(rec, entities.segments(role), v, f, palette(seg.n_segments)[seg.labels])
        if chosen is not None:
            highlight = np.where(seg.mask(chosen)[:, None], [230, 40, 40], [190, 190, 190]).astype(np.uint8)
            log_mesh(rec, entities.region(role), v, f, highlight)
    return result("segment", artifact, hit, t0, summary, [mesh_result])


# --------------------------------------------------------------------------- match


@app.task(**_limits("basis"))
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


@app.task(**_limits("match"))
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
    bases = {}
    if method == "fm":
        inputs |= {"source_basis": upstream[0]["key"], "target_basis": upstream[1]["key"]}
        bases = {"basis_1": match_stage.SpectralBasis.from_arrays(store.get(upstream[0]["key"]).arrays),
                 "basis_2": match_stage.SpectralBasis.from_arrays(store.get(upstream[1]["key"]).arrays)}

    def compute():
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


@app.task(**_limits("match_eval"))
def match_eval(match_result: dict, ctx: dict) -> dict:
    """Score a correspondence against ground truth (evaluation only).

    Mean geodesic error of p2p_21 on the source, normalized by sqrt(area), and region
    accuracy of every named part (fraction of its source vertices whose p2p_12 image lies
    in the true part on the target).
    """
    from pipeline.match.benchmark import ground_truth_21
    from pipeline.match.metrics import SourceGeodesics, geodesic_errors, region_accuracy

    t0 = time.perf_counter()
    store = get_store()
    corr = store.get(match_result["key"])
    mesh_1, mesh_2 = store.get(match_result["summary"]["source_mesh"]), store.get(match_result["summary"]["target_mesh"])

    def compute():
        model = objects.load_object(mesh_1.meta["object"], 0)
        t1, t2 = mesh_1.arrays["gt_template_index"], mesh_2.arrays["gt_template_index"]
        true_21 = ground_truth_21(t1, t2, model.mesh.vertices)
        errors = geodesic_errors(SourceGeodesics(mesh_1.arrays["vertices"], mesh_1.arrays["faces"]),
                                 corr.arrays["p2p_21"], true_21)
        part_1, part_2 = model.labels[t1], model.labels[t2]
        accuracy = {name: region_accuracy(corr.arrays["p2p_12"], part_1 == i, part_2 == i)
                    for i, name in enumerate(model.part_names) if i > 0 and (part_1 == i).any()}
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
