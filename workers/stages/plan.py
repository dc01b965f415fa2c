"""plan: LoCoMo grasps on the source mesh's chosen region, ranked (pipeline.plan)."""

from __future__ import annotations

import time

import numpy as np

from pipeline.grasp import GraspSet
from pipeline.plan import PlanParams, plan_grasps
from pipeline.sim import constants as C
from workers.contract import Input, Stage
from workers.recording import log_grasps

#: Candidates drawn in the recording (the best ones; the artifact keeps them all).
LOGGED_GRASPS = 20


def compute(inputs, p: PlanParams):
    mesh, region = inputs["mesh"], inputs["region"]
    t = time.perf_counter()
    # the table is z = 0 in the base frame and in every object frame (objects rest on it)
    why: list[str] = []
    grasps = plan_grasps(mesh.arrays["vertices"], mesh.arrays["faces"], region.arrays["mask"],
                         table_z=C.TABLE_TOP_Z, params=p, why=why)
    return grasps.to_arrays(), {"n_grasps": len(grasps), "frame": mesh.meta["frame"],
                                "seconds": time.perf_counter() - t, **({"why_none": why[0]} if why else {})}


def summarize(artifact, inputs, p) -> dict:
    g = GraspSet.from_arrays(artifact.arrays)
    top = [{"rank": i, "score": float(g.score[i]), "width_mm": 1e3 * float(g.width[i]),
            "approach": [round(float(x), 3) for x in g.mesh_from_tcp[i][:3, 2]]} for i in range(min(3, len(g)))]
    return {"n_grasps": len(g), "seconds_computed": round(artifact.meta["seconds"], 4), "top": top,
            **({"why_none": artifact.meta["why_none"]} if artifact.meta.get("why_none") else {})}


def log(rec, artifact, inputs, ctx, hit: bool) -> None:
    from workers import entities

    g = GraspSet.from_arrays(artifact.arrays)
    n = min(LOGGED_GRASPS, len(g))
    log_grasps(rec, entities.grasps(ctx), g.mesh_from_tcp[:n], np.full(n, g.width.max(initial=0.0)),
               scores=g.score[:n])


STAGE = Stage(name="plan", version=1, params=PlanParams, inputs={"mesh": Input("mesh"), "region": Input("region")},
              produces="grasps", compute=compute, summarize=summarize, log=log, limits=(120, 180))
