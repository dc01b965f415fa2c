"""Planner sanity without transfer: the model's own best grasp, executed on the model.

The target is the model itself, as it was scanned (the same mesh, the identity map): the
ranked grasps go through the transfer stage's reach and collision checks (which, with the
identity map, change nothing but skip what the arm cannot reach) and the first feasible
one is tested in PyBullet on the true model at the scan's placement, in each robot mode,
twice (the two runs must agree to the bit). It reads ground truth (the true object, the
region's footprint), so it is an evaluation tool, never a stage.
"""

from __future__ import annotations

import time

import numpy as np

from pipeline.evaluate import evaluate_grasp, failed_trial
from pipeline.evaluate.contacts import region_footprint
from pipeline.grasp import GraspSet
from pipeline.sim.body import ConvexParts
from pipeline.transfer import transfer_grasps
from pipeline.types import ObjectInstance

VERSION = 1


def self_trials(vertices, faces, region, grasps: GraspSet, template, model: ObjectInstance,
                base_from_mesh, base_from_object, parts: ConvexParts, *, robots=("floating", "arm"),
                repeats: int = 2, density: float | None = None) -> list[dict]:
    """One row per robot mode: {"robot", "rank" (of the grasp used, None if none was
    feasible), "lift", "rotate", "shake", "part", "failure", "wall_s" (each run),
    "identical" (every run gave the same outcome, trajectory included)}.

    vertices, faces : the job's model mesh (its frame; `base_from_mesh` places it);
    region : (n,) bool; template : (n,) int, each vertex's template vertex (ground truth)
    """
    n = len(vertices)
    chosen = transfer_grasps(grasps, vertices, region, vertices, faces, np.arange(n), base_from_mesh, faces_1=faces)
    footprint = region_footprint(template, region, model.mesh.vertices)
    rows = []
    for robot in robots:
        outcomes, walls = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            if chosen.feasible:
                o = evaluate_grasp(model.mesh, base_from_object, chosen.base_from_tcp, convex_parts=parts, robot=robot,
                                   footprint=footprint, arm_joints_pregrasp=chosen.joints_pregrasp,
                                   arm_joints_grasp=chosen.joints_grasp, opening=chosen.opening,
                                   density=density)
            else:
                o = failed_trial(chosen.reason, robot)
            walls.append(time.perf_counter() - t0)
            outcomes.append(o)
        o = outcomes[0]
        rows.append({"robot": robot, "rank": chosen.chosen, "lift": o.lift, "rotate": o.rotate, "shake": o.shake,
                     "part": o.part, "failure": o.failure, "wall_s": walls, "sim_s": o.sim_seconds,
                     "identical": all(o.same_result(x) for x in outcomes[1:]),
                     "slip": o.slip, "rejected": chosen.rejections()})
    return rows
