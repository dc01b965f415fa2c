"""Benchmark inputs that come through the cache (never the timed part of a benchmark).

`fmgrasp bench match --perception scan` times the correspondence cold, but its meshes
are what the scan and mesh stages produce: taking them from the artifact store means a
second benchmark run scans nothing.
"""

from __future__ import annotations

from pipeline import objects
from pipeline.bench.match import Pair
from pipeline.types import Mesh
from workers.executor import artifact


def scanned_mesh(name: str, deformation: int, n_vertices: int, seed: int):
    """The mesh artifact a job would use for one scanned shape."""
    scan = artifact("scan", {"object": name, "deformation": deformation, "views": 15, "seed": seed})
    return artifact("mesh", {"vertices": n_vertices}, {"scan": scan.key})


def scanned_pair(name: str, deformation: int, n_vertices: int, *, trial: int = 1) -> tuple[Pair, bool]:
    """Scanned deformation 0 (seed 0, the job's source) vs scanned `deformation` (trial
    seed), and whether scanning changed the target's topology (e.g. the closed pliers'
    touching handles bridged: a handle), which no intrinsic correspondence survives intact.
    A variant's pair (`name` "teddy-b") has its base's model as the source."""
    base = objects.base_object(name)
    source = scanned_mesh(base, 0, n_vertices, 0)
    target = scanned_mesh(name, deformation, n_vertices, trial)
    pair = Pair(name, int(deformation),
                Mesh(source.arrays["vertices"], source.arrays["faces"]), source.arrays["gt_template_index"],
                Mesh(target.arrays["vertices"], target.arrays["faces"]), target.arrays["gt_template_index"],
                objects.load_object(base, 0))
    return pair, target.meta["stats"].get("genus") != true_genus(name)


def true_genus(name: str) -> int:
    """Genus of the dataset object (every deformation shares the template's)."""
    from pipeline.geometry import genus

    mesh = objects.load_object(name, 0).mesh
    return genus(mesh.n_vertices, mesh.faces)


def model_branch(name: str, part: str, *, seed: int = 0, perception: str = "scan", n_vertices: int = 3000) -> dict:
    """The source branch a job would run for one object (mesh → segment → region → plan
    and the model's collision shape), through the cache: {"mesh", "region", "plan",
    "convex_parts"} artifacts. `seed` places (and scans) the model as a trial would."""
    if perception == "scan":
        mesh = scanned_mesh(name, 0, n_vertices, seed)
    else:
        mesh = artifact("object_mesh", {"object": name, "deformation": 0, "vertices": n_vertices,
                                        "placement_seed": seed})
    seg = artifact("segment", {}, {"mesh": mesh.key})
    region = artifact("region", {"choice": part}, {"segmentation": seg.key, "mesh": mesh.key})
    plan = artifact("plan", {}, {"mesh": mesh.key, "region": region.key})
    parts = artifact("convex_parts", {"object": name, "deformation": 0})
    return {"mesh": mesh, "region": region, "plan": plan, "convex_parts": parts}
