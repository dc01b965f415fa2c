"""Benchmark inputs that come through the cache (never the timed part of a benchmark).

`fmgrasp bench match --perception scan` times the correspondence cold, but its meshes
are what the scan and mesh stages produce: taking them from the artifact store means a
second benchmark run scans nothing.
"""

from __future__ import annotations

from pipeline import objects
from pipeline.match.benchmark import Pair
from pipeline.types import Mesh
from workers.stage import get_store
from workers.tasks.meshes import mesh_artifact, scan_artifact


def scanned_mesh(name: str, deformation: int, n_vertices: int, seed: int):
    """The mesh artifact a job would use for one scanned shape."""
    store = get_store()
    scan_art, _ = scan_artifact(store, {"object": name, "deformation": deformation, "views": 15, "seed": seed})
    art, _ = mesh_artifact(store, scan_art.key, {"vertices": n_vertices})
    return art


def scanned_pair(name: str, deformation: int, n_vertices: int, *, trial: int = 1) -> tuple[Pair, bool]:
    """Scanned deformation 0 (seed 0, the job's source) vs scanned `deformation` (trial
    seed), and whether scanning changed the target's topology (e.g. the closed pliers'
    touching handles bridged: a handle), which no intrinsic correspondence survives intact."""
    source = scanned_mesh(name, 0, n_vertices, 0)
    target = scanned_mesh(name, deformation, n_vertices, trial)
    pair = Pair(name, int(deformation),
                Mesh(source.arrays["vertices"], source.arrays["faces"]), source.arrays["gt_template_index"],
                Mesh(target.arrays["vertices"], target.arrays["faces"]), target.arrays["gt_template_index"],
                objects.load_object(name, 0))
    return pair, target.meta["stats"].get("genus") != true_genus(name)


def true_genus(name: str) -> int:
    """Genus of the dataset object (every deformation shares the template's)."""
    from pipeline.geometry import unique_edges

    mesh = objects.load_object(name, 0).mesh
    euler = mesh.n_vertices - len(unique_edges(mesh.faces)[0]) + len(mesh.faces)
    return (2 - euler) // 2
