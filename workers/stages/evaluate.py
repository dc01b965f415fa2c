"""evaluate: the transferred grasp executed on the TRUE deformed object in PyBullet and
tested (pipeline.evaluate): 50 N grip, lift, rotate, shake, part accuracy. Evaluation
only: it reads ground truth (the true object, its placement, the region's footprint)."""

from __future__ import annotations

import numpy as np

from pipeline.evaluate import evaluate_grasp, failed_trial
from pipeline.evaluate.contacts import region_footprint
from pipeline.evaluate.outcome import TrialOutcome
from pipeline.evaluate.params import EvaluateParams
from pipeline.sim.body import ConvexParts
from workers.contract import Input, Stage
from workers.stages.transfer import result_of


def compute(inputs, p: EvaluateParams):
    transfer, target, source = result_of(inputs["transfer"]), inputs["target_mesh"], inputs["source_mesh"]
    name, deformation, digest = target.meta["object"], target.meta["deformation"], target.meta.get("digest")
    if not transfer.feasible:
        outcome = failed_trial(transfer.reason, p.robot, judge_part=inputs.has_truth(digest))
    else:
        footprint = None  # an imported object without vertex correspondence: part not judged
        if inputs.has_truth(digest):
            # the source's model: with a variant as the target, the template is shared,
            # and the footprint is the source region's
            model = inputs.true_object(source.meta["object"], 0, source.meta.get("digest"))
            footprint = region_footprint(source.arrays["gt_template_index"], inputs["region"].arrays["mask"],
                                         model.mesh.vertices)
        outcome = evaluate_grasp(inputs.true_object(name, deformation, digest).mesh, target.arrays["base_from_object"],
                                 transfer.base_from_tcp, convex_parts=ConvexParts.from_arrays(inputs["convex_parts"].arrays),
                                 robot=p.robot, footprint=footprint, arm_joints_pregrasp=transfer.joints_pregrasp,
                                 arm_joints_grasp=transfer.joints_grasp, record_hz=p.record_hz,
                                 opening=transfer.opening, density=p.density)
    meta = {"outcome": outcome.to_dict(), "object": name, "deformation": deformation,
            **({"digest": digest} if digest else {}),
            "transfer": {"chosen": transfer.chosen, "reason": transfer.reason, "rejections": transfer.rejections()}}
    return outcome.arrays(), meta


def outcome_of(artifact) -> TrialOutcome:
    return TrialOutcome.from_parts(artifact.meta["outcome"], artifact.arrays)


def summarize(artifact, inputs, p) -> dict:
    o = artifact.meta["outcome"]
    return {"object": artifact.meta["object"], "deformation": artifact.meta["deformation"], "robot": o["robot"],
            **{k: o[k] for k in ("lift", "rotate", "shake", "part", "failure", "grip_width", "slip",
                                 "sim_seconds", "wall_seconds")},
            "transfer": artifact.meta["transfer"]}


def log(rec, artifact, inputs, ctx, hit: bool) -> None:
    from workers.recording import log_trial

    log_trial(rec, ctx, inputs.true_object(artifact.meta["object"], artifact.meta["deformation"],
                                          artifact.meta.get("digest")), outcome_of(artifact))


STAGE = Stage(name="evaluate", version=1, params=EvaluateParams,
              inputs={"transfer": Input("transfer"), "target_mesh": Input("mesh"), "source_mesh": Input("mesh"),
                      "region": Input("region"), "convex_parts": Input("convex_parts")},
              produces="trial", compute=compute, summarize=summarize, log=log, limits=(300, 360))
