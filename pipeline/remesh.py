"""Remesh a surface to about n vertices, independently of its original triangulation.

Used so that the two shapes of a matching benchmark pair are NOT one triangulation (which
would make vertex-index ground truth trivially exploitable and flatter every method):

1. midpoint subdivision until the mesh has >= 4x the requested vertices (the surface does
   not move);
2. a seeded sub-edge jitter, so that different seeds give different triangulations;
3. Open3D quadric decimation to the face count a closed surface of that Euler
   characteristic has with n vertices (F = 2n - 2 chi);
4. a few rounds of tangential relaxation (each vertex towards its neighbours' centroid
   within its tangent plane), every vertex projected back onto the original surface by
   Open3D's closest-point query: well-shaped, near-equilateral triangles on the same
   surface.

Deterministic for a given (mesh, n_vertices, seed). `template_index[i]` is the original
vertex nearest to new vertex i: ground truth for meshes derived from a template.
"""

from __future__ import annotations

import logging

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from pipeline.errors import InvalidInputError
from pipeline.geometry import euler_characteristic
from pipeline.meshops import relax_vertices
from pipeline.types import Mesh

log = logging.getLogger(__name__)

#: Bump when the output changes for the same input; it enters cache keys.
VERSION = 1

RELAX_ITERATIONS = 8
RELAX_STEP = 0.6


def _o3d(vertices, faces) -> o3d.geometry.TriangleMesh:
    return o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.array(vertices, dtype=np.float64)),
        o3d.utility.Vector3iVector(np.array(faces, dtype=np.int32)),
    )


def remesh(mesh: Mesh, n_vertices: int, *, seed: int = 0) -> tuple[Mesh, np.ndarray]:
    """(new Mesh of about n_vertices, template_index (n',) int64 nearest original vertex).

    mesh: a closed (watertight) triangle mesh; n_vertices >= 100.
    """
    if not isinstance(n_vertices, (int, np.integer)) or n_vertices < 100:
        raise InvalidInputError(f"n_vertices must be an integer >= 100, got {n_vertices!r}")
    v0 = np.asarray(mesh.vertices, dtype=np.float64)
    f0 = np.asarray(mesh.faces, dtype=np.int64)
    chi = euler_characteristic(len(v0), f0)
    om = _o3d(v0, f0)
    while len(om.vertices) < 4 * n_vertices:
        om = om.subdivide_midpoint(number_of_iterations=1)
    v = np.asarray(om.vertices).copy()
    f = np.asarray(om.triangles).copy()
    # Jitter along the surface by a fraction of the local edge so that the decimation's
    # (deterministic) collapse order differs between seeds; relaxation re-projects later.
    edge = np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1).mean()
    rng = np.random.default_rng(seed)
    v = v + rng.uniform(-0.05, 0.05, v.shape) * edge
    om = _o3d(v, f)
    target_faces = max(2 * int(n_vertices) - 2 * chi, 4)
    om = om.simplify_quadric_decimation(target_number_of_triangles=target_faces)
    om.remove_degenerate_triangles()
    om.remove_duplicated_vertices()
    om.remove_unreferenced_vertices()
    v = np.asarray(om.vertices, dtype=np.float64)
    f = np.asarray(om.triangles, dtype=np.int64)

    v = relax_vertices(v, f, Mesh(v0, f0), iterations=RELAX_ITERATIONS, step=RELAX_STEP)
    new = Mesh(v, f)
    template_index = cKDTree(v0).query(v, k=1)[1].astype(np.int64)
    log.debug("remesh: %d -> %d vertices (asked %d)", len(v0), len(v), n_vertices)
    return new, template_index

