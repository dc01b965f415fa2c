"""Where the fingers touch: surface samples of a mesh, the paper's p_X on the source and
the corresponded p_Y on the target (eq. 3's inputs besides p_c)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from pipeline.grasp import GraspSet, GripperModel
from pipeline.geometry import grid_samples as surface_samples  # the one deterministic face sampler
from pipeline.transfer.fingers import closing_regions, finger_contacts
from pipeline.transfer.params import TransferParams

VERSION = 1


def surface_points(vertices: np.ndarray, faces: np.ndarray, spacing: float, order: str = "C") -> np.ndarray:
    """(n, 3) float64: a mesh's vertices plus face samples `spacing` apart, sorted
    lexicographically, so the same surface gives the same array whatever its vertex order.
    order "F" lays it out column by column (what GraspGeometry reads fastest)."""
    points = surface_samples(vertices, faces, spacing)
    return np.array(points[np.lexsort(points.T[::-1])], order=order)


class SourceContacts:
    """The paper's p_X: where the pads touch the source at g_i, and the source vertices
    c_j nearest them. KD-trees of the source's surface points and vertices, built once
    per call, so each grasp looks only at the points its pads can reach."""

    def __init__(self, vertices_1, faces_1, params: TransferParams, gripper: GripperModel):
        self.params, self.gripper = params, gripper
        self.points_1 = vertices_1 if faces_1 is None else surface_points(vertices_1, faces_1, params.sample_spacing)
        self.points_tree = cKDTree(self.points_1)
        self.vertex_tree = cKDTree(vertices_1)

    def contacts(self, mesh_1_from_tcp: np.ndarray, opening: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_X (2, 3) float64 NaN rows where a pad touches nothing, hit (2,) bool,
        c_j (2,) int64 the source vertex nearest each p_X, -1 where none)."""
        p = self.params
        reach = max(np.linalg.norm(np.abs(c) + h) for c, h in closing_regions(opening, self.gripper))
        near = np.sort(np.asarray(self.points_tree.query_ball_point(mesh_1_from_tcp[:3, 3], reach), dtype=np.int64))
        p_X, hit = finger_contacts(self.points_1[near], mesh_1_from_tcp, opening, self.gripper,
                                   band=p.contact_band, edge=p.sample_spacing)
        c = np.full(2, -1, dtype=np.int64)
        if hit.any():
            c[hit] = self.vertex_tree.query(p_X[hit])[1]
        return p_X, hit, c


def corresponded_contacts(grasps_1: GraspSet, rank: int, source, vertices_1, vertices_2, p2p_12,
                          mesh_2_from_mesh_1, opening: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p_Y (2, 3), c_j (2,) int64, p_X (2, 3)) of eq. 3 for one grasp.

    With `source` (params.source_contacts = "model"): p_X is where the pads touch the
    source at g_i (the paper's "point closest to the j-th finger"), c_j its nearest source
    vertex, and p_Y = V_2[p2p_12[c_j]] + R_21 (p_X − V_1[c_j]): the matched vertex plus the
    contact's offset from its own vertex, turned with the region, so p_Y is not rounded to
    the mesh's vertices (under an exact map p_Y is then exactly where the pads touch the
    target). A pad that touches nothing on the source keeps the planner's vertex.
    Without: c_j = GraspSet.contact_vertices and p_Y = V_2[p2p_12[c_j]] (DESIGN §1.1 as
    written), p_X NaN.
    """
    c = grasps_1.contact_vertices[rank].copy()
    p_X = np.full((2, 3), np.nan)
    offset = np.zeros((2, 3))
    if source is not None:
        p_X, hit, c_model = source.contacts(grasps_1.mesh_from_tcp[rank], opening)
        c[hit] = c_model[hit]
        offset[hit] = (p_X[hit] - vertices_1[c[hit]]) @ mesh_2_from_mesh_1[:3, :3].T
    return vertices_2[p2p_12[c]] + offset, c, p_X
