"""transfer: the source's ranked grasps onto the target through the map (pipeline.transfer):
Kabsch on the region's pairs (eq. 2), IK on the iiwa, local re-planning (eq. 3), walking
down the list until one is feasible. No feasible grasp is a result, not an error."""

from __future__ import annotations

import numpy as np

from pipeline.grasp import GraspSet
from pipeline.transfer import TransferParams, TransferResult, transfer_grasps
from workers.contract import Input, Stage
from workers.recording import log_grasps, log_mesh, place

_ARRAYS = ("mesh_2_from_mesh_1", "base_from_mesh_2", "mesh_2_from_tcp", "base_from_tcp", "joints_pregrasp",
           "joints_grasp", "contacts")


def compute(inputs, p: TransferParams):
    source, target, region = inputs["source_mesh"], inputs["target_mesh"], inputs["region"]
    grasps = GraspSet.from_arrays(inputs["grasps"].arrays)
    result = transfer_grasps(grasps, source.arrays["vertices"], region.arrays["mask"], target.arrays["vertices"],
                             target.arrays["faces"], inputs["match"].arrays["p2p_12"], target.arrays["base_from_mesh"],
                             params=p, faces_1=source.arrays["faces"])
    arrays = {name: getattr(result, name) for name in _ARRAYS if getattr(result, name) is not None}
    return arrays, {"result": result.to_dict()}


def result_of(artifact) -> TransferResult:
    return TransferResult.from_dict(artifact.meta["result"])


def summarize(artifact, inputs, p) -> dict:
    r = result_of(artifact)
    out = {"chosen": r.chosen, "reason": r.reason, "n_grasps": r.n_grasps, "tried": len(r.records),
           "rejections": r.rejections(), "region_rms_mm": 1e3 * r.region_rms}
    if r.chosen is not None:
        rec = r.chosen_record
        out |= {"replanned_mm": None if rec.delta is None else 1e3 * float(np.linalg.norm(rec.delta[:3])),
                "replanned_deg": None if rec.delta is None else float(np.degrees(np.linalg.norm(rec.delta[3:]))),
                "cost_before": rec.cost_before, "cost_after": rec.cost_after}
    return out


def log(rec, artifact, inputs, ctx, hit: bool) -> None:
    """In the target mesh's frame: every grasp as the Kabsch fit moved it (grey), the
    re-planned ones (blue) and the chosen one (green)."""
    from workers import entities

    r = result_of(artifact)
    root = entities.transfer_root(ctx)
    place(rec, root, ctx, "transfer")
    target = inputs["target_mesh"].arrays
    log_mesh(rec, f"{root}/target", target["vertices"], target["faces"], np.full((len(target["vertices"]), 3), 170, np.uint8))
    kabsch = np.array([x.mesh_2_from_tcp_kabsch for x in r.records]).reshape(-1, 4, 4)
    log_grasps(rec, f"{root}/kabsch", kabsch, [x.opening for x in r.records], color=[150, 150, 150])
    replanned = [x for x in r.records if x.mesh_2_from_tcp_replanned is not None]
    if replanned:
        log_grasps(rec, f"{root}/replanned", np.array([x.mesh_2_from_tcp_replanned for x in replanned]),
                   [x.opening for x in replanned], color=[60, 120, 230])
    if r.chosen is not None:
        log_grasps(rec, f"{root}/chosen", r.mesh_2_from_tcp[None], [r.opening], color=[40, 200, 60], radius=0.001)


STAGE = Stage(name="transfer", version=1, params=TransferParams,
              inputs={"grasps": Input("grasps"), "source_mesh": Input("mesh"), "region": Input("region"),
                      "target_mesh": Input("mesh"), "match": Input("correspondence")},
              produces="transfer", compute=compute, summarize=summarize, log=log, limits=(300, 360))
