"""The segment task: k-means segments of the mesh a job uses, and the chosen region."""

from __future__ import annotations

import time

import numpy as np

from pipeline import segment as segment_stage
from workers import entities
from workers.app import app
from workers.recording import log_mesh, palette, stage_recording
from workers.stage import cached, get_store, recording_part, recordings_dir, result, role_path, task_options
from workers.tasks.meshes import vertex_parts


@app.task(**task_options("segment"))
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


