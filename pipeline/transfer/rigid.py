"""Eq. 2: the rigid motion that best maps the chosen region of shape 1 onto its match on shape 2."""

from __future__ import annotations

import numpy as np

from pipeline.geometry import kabsch

VERSION = 1


def region_transform(vertices_1: np.ndarray, region_1: np.ndarray, vertices_2: np.ndarray,
                     p2p_12: np.ndarray) -> tuple[np.ndarray, float]:
    """(mesh_2_from_mesh_1 (4, 4), rms (m)): Kabsch on the pairs (V_1[region], V_2[p2p_12[region]]).

    vertices_1 : (n1, 3) float64;  region_1 : (n1,) bool;  vertices_2 : (n2, 3) float64
    p2p_12     : (n1,) int64, the target vertex matched to each source vertex
    rms        : root-mean-square residual of the pairs after the motion (how rigid the
                 region's match is)
    """
    P = vertices_1[region_1]
    Q = vertices_2[p2p_12[region_1]]
    mesh_2_from_mesh_1 = kabsch(P, Q)
    residual = P @ mesh_2_from_mesh_1[:3, :3].T + mesh_2_from_mesh_1[:3, 3] - Q
    return mesh_2_from_mesh_1, float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))


def local_transform(vertices_1: np.ndarray, region_1: np.ndarray, vertices_2: np.ndarray, p2p_12: np.ndarray,
                    centre: np.ndarray, sigma: float) -> tuple[np.ndarray, float]:
    """(mesh_2_from_mesh_1 (4, 4), weighted rms (m)): eq. 2 with the region's pairs weighted
    by a Gaussian of width `sigma` (m) about `centre` (3,), the grasp's contact midpoint.

    Why: a region that bends between model and target (an arm rotated at its shoulder) has
    no single rigid motion; the region-wide fit is then off where the fingers are by the
    bend's lever arm, while the part of the region under the fingers moves almost rigidly.
    """
    P = vertices_1[region_1]
    Q = vertices_2[p2p_12[region_1]]
    w = np.exp(-np.sum((P - np.asarray(centre, dtype=np.float64)) ** 2, axis=1) / (2.0 * sigma**2))
    if w.sum() <= 1e-12 * len(w):  # the region lies far from the grasp: fall back to the whole region
        w = np.ones(len(P))
    mesh_2_from_mesh_1 = kabsch(P, Q, w)
    residual = P @ mesh_2_from_mesh_1[:3, :3].T + mesh_2_from_mesh_1[:3, 3] - Q
    return mesh_2_from_mesh_1, float(np.sqrt(np.sum(w * np.sum(residual**2, axis=1)) / w.sum()))
