"""region: the chosen segment, as an artifact of its own (what plan and transfer take).

Chosen by index (the user's click), or by a dataset part name standing in for the user:
the segment of highest IoU with that part — the only place outside evaluation that
reads part labels (docs/architecture.md, "Conventions").
"""

from __future__ import annotations

import numpy as np

from pipeline import segment as segment_stage
from pipeline.segment import RegionParams
from workers.contract import Input, Stage
from workers.recording import log_region
from workers.stages.segment import segmentation


def compute(inputs, p: RegionParams):
    seg = segmentation(inputs["segmentation"])
    if isinstance(p.choice, int):
        index, how, iou = segment_stage.choose_region(seg, p.choice), "index", None
    else:
        mesh = inputs["mesh"]
        parts, names = mesh.arrays["gt_part"], tuple(mesh.meta["part_names"])
        index = segment_stage.choose_region(seg, p.choice, parts, names)
        row = segment_stage.part_overlap(seg, parts, names)[index]
        how, iou = "part name (the segment of highest IoU)", dict(row.composition).get(p.choice)
    mask = seg.mask(index)
    arrays = {"mask": mask, "vertices": np.flatnonzero(mask).astype(np.int64)}
    meta = {"choice": p.choice, "segment": int(index), "how": how, "part_share": iou,
            "n_vertices": int(mask.sum()), "n_mesh_vertices": int(len(mask))}
    return arrays, meta


def summarize(artifact, inputs, p) -> dict:
    return dict(artifact.meta)


def log(rec, artifact, inputs, ctx, hit: bool) -> None:
    log_region(rec, ctx, inputs["mesh"], artifact.arrays["mask"])


STAGE = Stage(name="region", version=1, params=RegionParams,
              inputs={"segmentation": Input("segmentation"), "mesh": Input("mesh")},
              produces="region", compute=compute, summarize=summarize, log=log, limits=(60, 120))
