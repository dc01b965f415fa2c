"""One Celery task per stage (DESIGN §4).

Every task has the same shape: take JSON (a context naming the job and the shape's
role, the stage parameters, upstream results carrying artifact keys), decide its output
key from those inputs, compute only on a cache miss, log to the job's Rerun recording
from the artifact (hit or miss, so every recording is complete), and return a small
JSON result: `{"stage", "key", "cache_hit", "seconds", "summary", "trace"}` where
`trace` lists the upstream results in order.
"""

from __future__ import annotations

import logging
import time
from typing import Any, Callable, Mapping

import numpy as np

from pipeline import objects, segment as segment_stage
from pipeline.types import Mesh
from workers import entities
from workers.app import app
from workers.artifacts import Artifact, CorruptArtifactError, LocalStore, artifact_key
from workers.recording import log_mesh, palette, stage_recording
from workers.settings import load_settings
from workers.versions import environment_versions

log = logging.getLogger(__name__)

# Soft/hard time limits (seconds) per stage; all below app.LONGEST_TASK_S.
LIMITS = {
    "object_mesh": (120, 180),
    "segment": (120, 180),
}


def get_store() -> LocalStore:
    return LocalStore(load_settings().artifacts_dir)


def cached(
    store: LocalStore,
    stage: str,
    version: int,
    params: Mapping[str, Any],
    inputs: Mapping[str, str],
    compute: Callable[[], tuple[dict[str, np.ndarray], dict[str, Any]]],
) -> tuple[Artifact, bool]:
    """The stage's artifact and whether it came from the cache.

    A damaged artifact is deleted and recomputed, never returned.
    """
    key = artifact_key(stage, version, params, inputs, environment_versions())
    if store.exists(key):
        try:
            return store.get(key), True
        except CorruptArtifactError as e:
            log.warning("%s; recomputing", e)
            store.delete(key)
    arrays, meta = compute()
    return store.put(key, stage, arrays, meta), False


def _result(stage: str, artifact: Artifact, hit: bool, t0: float, summary: dict, upstream: list[dict]) -> dict:
    trace = []
    for u in upstream:
        trace.extend(u.get("trace", []))
        trace.append({k: v for k, v in u.items() if k != "trace"})
    return {
        "stage": stage,
        "key": artifact.key,
        "cache_hit": hit,
        "seconds": round(time.perf_counter() - t0, 4),
        "summary": summary,
        "trace": trace,
    }


def _role_path(ctx: Mapping[str, Any]) -> str:
    return entities.role(ctx.get("role", "source"), ctx.get("deformation", 0), ctx.get("trial", 0))


def _part_name(ctx: Mapping[str, Any]) -> str:
    if ctx.get("role", "source") == "source":
        return "source"
    return f"target-d{int(ctx.get('deformation', 0))}-t{int(ctx.get('trial', 0))}"


def mesh_from_artifact(a: Artifact) -> Mesh:
    return Mesh(a.arrays["vertices"], a.arrays["faces"])


def vertex_parts(a: Artifact) -> tuple[np.ndarray, tuple[str, ...]]:
    """Ground truth for a mesh artifact: each vertex's part (via its nearest template vertex).

    For the user stand-in (region by part name) and for evaluation only (DESIGN §1.1).
    """
    instance = objects.load_object(a.meta["object"], 0)
    return instance.labels[a.arrays["gt_template_index"]], instance.part_names


# --------------------------------------------------------------------------- mesh


@app.task(name="fmgrasp.object_mesh", soft_time_limit=LIMITS["object_mesh"][0], time_limit=LIMITS["object_mesh"][1])
def object_mesh(ctx: dict, spec: dict) -> dict:
    """The ground-truth mesh of a dataset deformation (`--perception groundtruth`).

    spec : {"object": name, "deformation": k}
    """
    t0 = time.perf_counter()
    params = {"object": spec["object"], "deformation": int(spec["deformation"])}

    def compute():
        inst = objects.load_object(params["object"], params["deformation"])
        n = inst.mesh.n_vertices
        arrays = {
            "vertices": inst.mesh.vertices,
            "faces": inst.mesh.faces,
            "gt_template_index": np.arange(n, dtype=np.int64),
        }
        meta = {**params, "perception": "groundtruth", "n_vertices": n, "n_faces": len(inst.mesh.faces)}
        return arrays, meta

    store = get_store()
    artifact, hit = cached(store, "object_mesh", objects.DATASET_VERSION, params, {}, compute)
    role = _role_path(ctx)
    with stage_recording(load_settings().recordings_dir, ctx["job_id"], "mesh", _part_name(ctx)) as rec:
        parts, names = vertex_parts(artifact)
        log_mesh(rec, entities.mesh(role), artifact.arrays["vertices"], artifact.arrays["faces"],
                 objects.part_colors(names)[parts])
    return _result("object_mesh", artifact, hit, t0, dict(artifact.meta), [])


# --------------------------------------------------------------------------- segment


@app.task(name="fmgrasp.segment", soft_time_limit=LIMITS["segment"][0], time_limit=LIMITS["segment"][1])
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
    role = _role_path(ctx)
    with stage_recording(load_settings().recordings_dir, ctx["job_id"], "segment", _part_name(ctx)) as rec:
        colors = palette(seg.n_segments)[seg.labels]
        log_mesh(rec, entities.segments(role), mesh_art.arrays["vertices"], mesh_art.arrays["faces"], colors)
        if chosen is not None:
            highlight = np.where(seg.mask(chosen)[:, None], [230, 40, 40], [190, 190, 190]).astype(np.uint8)
            log_mesh(rec, entities.region(role), mesh_art.arrays["vertices"], mesh_art.arrays["faces"], highlight)
    return _result("segment", artifact, hit, t0, summary, [mesh_result])
