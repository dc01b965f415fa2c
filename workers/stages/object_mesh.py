"""object_mesh: a dataset shape's true surface, remeshed (`--perception groundtruth`).

The same kind of artifact as `mesh` (see workers/stages/mesh.py), in the object frame
(meta "frame": "object"), placed on the table by its trial's placement: `base_from_mesh`
(what the robot knows) = `base_from_object` (the truth, for evaluation).
"""

from __future__ import annotations

import numpy as np

from pipeline.objects import ObjectMeshParams
from pipeline.sim.body import placement
from workers.contract import Stage
from workers.recording import log_shape_mesh


def compute(inputs, p: ObjectMeshParams):
    from pipeline import remesh as remesh_stage  # Open3D: loaded on a miss, not by every command

    inst = inputs.true_object(p.object, p.deformation, p.digest)
    if p.vertices is None:
        mesh, template = inst.mesh, np.arange(inst.mesh.n_vertices, dtype=np.int64)
    else:
        mesh, template = remesh_stage.remesh(inst.mesh, p.vertices, seed=p.remesh_seed)
    base_from_object = placement(p.placement_seed)
    arrays = {"vertices": mesh.vertices, "faces": mesh.faces, "base_from_mesh": base_from_object,
              "base_from_object": base_from_object, "gt_template_index": template, "gt_part": inst.labels[template]}
    meta = {**p.to_dict(), "perception": "groundtruth", "frame": "object", "n_vertices": mesh.n_vertices,
            "n_faces": len(mesh.faces), "part_names": list(inst.part_names)}
    return arrays, meta


def summarize(artifact, inputs, p) -> dict:
    return {k: v for k, v in artifact.meta.items() if k != "part_names"}


def log(rec, artifact, inputs, ctx, hit: bool) -> None:
    log_shape_mesh(rec, ctx, artifact)


STAGE = Stage(name="object_mesh", version=1, params=ObjectMeshParams, inputs={}, produces="mesh",
              compute=compute, summarize=summarize, log=log, limits=(300, 360))
