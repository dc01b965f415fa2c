"""mesh: Poisson reconstruction of a scan, decimated to the paper's 3000 vertices (pipeline.mesh).

A mesh artifact (kind "mesh") is what every later stage takes as a shape:
`vertices`, `faces` in its `frame` (meta: "base" here, the robot base frame, so
`base_from_mesh` is the identity), and for evaluation only the ground truth
`gt_template_index`, `gt_part` (each vertex's nearest template vertex on the true object,
and its part) and `base_from_object` (where the true object lay). No stage that decides anything reads the `gt_*` arrays
(docs/architecture.md, "Conventions").
"""

from __future__ import annotations

import numpy as np

from pipeline import mesh as mesh_stage
from pipeline.mesh import MeshParams
from pipeline.sim.transforms import transform_points
from pipeline.types import Mesh, PointCloud
from pipeline.types import json_safe
from workers.contract import Input, Stage
from workers.recording import log_shape_mesh


def compute(inputs, p: MeshParams):
    scan = inputs["scan"]  # the depth images are read only here, on a miss
    cloud = PointCloud(scan.arrays["points"], scan.arrays["normals"])
    r = mesh_stage.reconstruct(cloud, n_vertices=p.vertices)
    # Ground truth, for evaluation only: the true object as it was placed.
    inst = inputs.true_object(scan.meta["object"], scan.meta["deformation"], scan.meta.get("digest"))
    base_from_object = scan.arrays["base_from_object"]
    true_mesh = Mesh(transform_points(base_from_object, inst.mesh.vertices), inst.mesh.faces)
    template = mesh_stage.nearest_template_vertex(r.mesh, true_mesh.vertices)
    error = mesh_stage.reconstruction_error(r.mesh, true_mesh)
    arrays = {"vertices": r.mesh.vertices, "faces": r.mesh.faces, "base_from_mesh": np.eye(4),
              "base_from_object": base_from_object,
              "gt_template_index": template, "gt_part": inst.labels[template]}
    meta = {"object": scan.meta["object"], "deformation": scan.meta["deformation"], "seed": scan.meta["seed"],
            "perception": "scan", "frame": "base", "n_vertices": r.mesh.n_vertices,
            "n_faces": len(r.mesh.faces), "watertight": bool(r.watertight), "stats": json_safe(r.stats),
            "timings": json_safe(list(r.timings.items())), "reconstruction_error": json_safe(error),
            "part_names": list(inst.part_names),
            **({"digest": scan.meta["digest"]} if scan.meta.get("digest") else {})}
    return arrays, meta


def summarize(artifact, inputs, p) -> dict:
    return {k: v for k, v in artifact.meta.items() if k != "part_names"}


def log(rec, artifact, inputs, ctx, hit: bool) -> None:
    log_shape_mesh(rec, ctx, artifact)


STAGE = Stage(name="mesh", version=1, params=MeshParams, inputs={"scan": Input("scan")}, produces="mesh",
              compute=compute, summarize=summarize, log=log, limits=(600, 660))
