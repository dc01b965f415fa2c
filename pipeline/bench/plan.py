"""Measure the planner on the dataset's 3000-vertex model meshes (what a CLI benchmark
can run): wall and CPU time on one thread, grasps found, the best grasp.

It reads the dataset's part labels to stand in for the user's region, so it is an
evaluation tool, never a stage (docs/architecture.md, "Conventions").
"""

from __future__ import annotations

import logging
import time

import numpy as np

from pipeline.grasp import GRIPPER, GripperModel
from pipeline.plan.params import PlanParams
from pipeline.plan.planner import plan_grasps

#: Bump when the measurement changes (not the planner: that is the planner's VERSION).
VERSION = 1

log = logging.getLogger(__name__)

#: (object, part) pairs the paper's experiments grasp.
REGIONS = (("cable", "plug"), ("teddy", "right_arm"), ("pipe", "wheel"), ("pliers", "left_handle"))


def job_mesh(name: str, part: str, n_vertices: int = 3000, seed: int = 0):
    """(vertices (n, 3), faces (m, 3), region (n,) bool) of a dataset model (deformation
    0) remeshed as a job's source mesh, the region being the part's vertices."""
    from pipeline import objects
    from pipeline.remesh import remesh

    inst = objects.load_object(name, 0)
    mesh, template = remesh(inst.mesh, n_vertices, seed=seed)
    return mesh.vertices, mesh.faces, inst.part_mask(part)[template]


def bench_plan(regions=REGIONS, *, repeats: int = 3, params: PlanParams = PlanParams(),
               gripper: GripperModel = GRIPPER) -> list[dict]:
    """Plan on each (object, part) region; one dict per region:

    {"object", "part", "vertices", "region_vertices", "grasps", "wall_s" (best of
    `repeats`), "cpu_s" (of that run), "top": {"score", "width", "contacts",
    "approach", "tilt_deg"} or None}

    BLAS and OpenMP are held to one thread while it runs (the workers' setting), so the
    numbers are what one worker process gets.
    """
    from threadpoolctl import threadpool_limits

    out = []
    with threadpool_limits(1):
        for name, part in regions:
            V, F, region = job_mesh(name, part)
            best, cpu, grasps = np.inf, np.nan, None
            for _ in range(repeats):
                t0, c0 = time.perf_counter(), time.process_time()
                grasps = plan_grasps(V, F, region, gripper=gripper, params=params)
                wall = time.perf_counter() - t0
                if wall < best:
                    best, cpu = wall, time.process_time() - c0
            top = None
            if len(grasps):
                z = grasps.mesh_from_tcp[0, :3, 2]
                top = {"score": float(grasps.score[0]), "width": float(grasps.width[0]),
                       "contacts": grasps.contacts[0].tolist(), "approach": z.tolist(),
                       "tilt_deg": float(np.degrees(np.arccos(np.clip(-z[2], -1.0, 1.0))))}
            row = {"object": name, "part": part, "vertices": len(V), "region_vertices": int(region.sum()),
                   "grasps": len(grasps), "wall_s": best, "cpu_s": cpu, "top": top}
            log.info("bench plan %s/%s: %d grasps, %.2f s wall, %.2f s cpu", name, part, len(grasps), best, cpu)
            out.append(row)
    return out


if __name__ == "__main__":  # python -m pipeline.bench.plan
    import json

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    print(json.dumps(bench_plan(), indent=1))  # noqa: T201 - a command's output
