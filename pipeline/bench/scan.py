"""Measure scan + mesh of one dataset deformation, cold (what `fmgrasp bench scan` runs).

It reads ground truth (the placed true mesh), so it is an evaluation tool, never a stage.
"""

from __future__ import annotations

import hashlib
import logging
import time

from pipeline.mesh import reconstruct, reconstruction_error
from pipeline.scan import scan
from pipeline.sim.transforms import transform_points
from pipeline.types import Mesh

log = logging.getLogger(__name__)

SCAN_STEPS = ("scene", "ik", "render", "backproject", "filter", "downsample", "normals")
MESH_STEPS = ("poisson", "cut", "clean", "fair", "decimate", "improve", "canonical")


def measure(instance, *, seed: int = 1, n_vertices: int = 3000) -> dict:
    """Scan and mesh one ObjectInstance; errors against the placed true mesh.

    Returns {"scan": ScanResult, "mesh": MeshResult, "error": reconstruction_error(...),
    "wall": seconds, "mesh_sha256": hex digest of the mesh's vertex and face bytes}.
    """
    t0 = time.perf_counter()
    s = scan(instance, seed=seed)
    m = reconstruct(s.cloud, n_vertices=n_vertices)
    wall = time.perf_counter() - t0
    true = Mesh(transform_points(s.base_from_object, instance.mesh.vertices), instance.mesh.faces)
    err = reconstruction_error(m.mesh, true)
    # Same input, same bytes: two runs (or two machines) can compare this digest.
    digest = hashlib.sha256(m.mesh.vertices.tobytes() + m.mesh.faces.tobytes()).hexdigest()
    return {"scan": s, "mesh": m, "error": err, "wall": wall, "mesh_sha256": digest}
