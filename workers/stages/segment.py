"""segment: k-means segments of the mesh a job uses (pipeline.segment; the paper's N_C = 7)."""

from __future__ import annotations

from pipeline import segment as segment_stage
from pipeline.segment import SegmentParams
from workers.contract import Input, Stage
from workers.recording import log_segments


def compute(inputs, p: SegmentParams):
    mesh = inputs["mesh"]
    seg = segment_stage.segment(mesh.arrays["vertices"], p.clusters, p.seed)
    return {"labels": seg.labels, "centroids": seg.centroids}, {**p.to_dict(), "n_vertices": len(seg.labels)}


def segmentation(artifact) -> segment_stage.Segmentation:
    return segment_stage.Segmentation(artifact.arrays["labels"], artifact.arrays["centroids"])


def summarize(artifact, inputs, p: SegmentParams) -> dict:
    """The segments and, for display, which dataset parts each covers (ground truth, read
    here only to show the user what the clusters are)."""
    mesh = inputs["mesh"]
    seg = segmentation(artifact)
    rows = segment_stage.part_overlap(seg, mesh.arrays["gt_part"], tuple(mesh.meta["part_names"]))
    return {
        **p.to_dict(),
        "object": mesh.meta["object"], "deformation": mesh.meta["deformation"],
        "perception": mesh.meta["perception"], "n_vertices": len(seg.labels),
        "segments": [
            {"segment": r.segment, "vertices": r.vertices,
             "centroid": [round(float(c), 5) for c in seg.centroids[r.segment]],
             "dominant_part": r.dominant_part, "purity": round(r.purity, 4), "iou": round(r.iou, 4),
             "composition": {part: round(share, 4) for part, share in r.composition}}
            for r in rows
        ],
    }


def log(rec, artifact, inputs, ctx, hit: bool) -> None:
    log_segments(rec, ctx, inputs["mesh"], segmentation(artifact))


STAGE = Stage(name="segment", version=1, params=SegmentParams, inputs={"mesh": Input("mesh")},
              produces="segmentation", compute=compute, summarize=summarize, log=log, limits=(120, 180))
