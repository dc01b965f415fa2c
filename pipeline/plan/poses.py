"""Gripper poses from a pair of contacts and the finger geometry.

A pair fixes the tcp's x axis (from finger b's contact to finger a's) and the midpoint
of the contacts. The approach z turns about x; `orientations` directions are tried, the
first the most downward one, and those that come from above are kept. Along z the tcp
stands back from the contacts' midpoint by at least the depth that keeps every gripper
box above the table, the contacts then lying on the pads between their centre line and
the fingertips.
"""

from __future__ import annotations

import numpy as np

from pipeline.grasp import GripperModel
from pipeline.plan.collision import box_corners

#: Bump when this module's results change (it enters the plan stage's cache key).
VERSION = 1

DOWN = np.array([0.0, 0.0, -1.0])


def most_downward_approach(x: np.ndarray) -> np.ndarray:
    """(q, 3) float64 unit vectors perpendicular to each unit x (q, 3), as close to straight
    down as possible; for a vertical x, the mesh frame's +x made perpendicular."""
    z = DOWN - (x @ DOWN)[:, None] * x
    n = np.linalg.norm(z, axis=1)
    flat = n < 1e-9
    if flat.any():
        ref = np.array([1.0, 0.0, 0.0])
        alt = ref - (x[flat] @ ref)[:, None] * x[flat]
        z[flat], n[flat] = alt, np.linalg.norm(alt, axis=1)
    return z / n[:, None]


def approaches_from_above(x: np.ndarray, orientations: int, max_tilt: float):
    """The approach directions about each closing axis that come from above.

    x : (q, 3) float64 unit closing axes; orientations : K, tried at 2πk/K about x from
    the most downward direction; max_tilt : rad, largest angle from straight down
    returns (pair (n,) int64 index into x, k (n,) int64 orientation index, z (n, 3)
    float64 unit approach directions, each perpendicular to its x)
    """
    z0 = most_downward_approach(x)
    w = np.cross(x, z0)
    phi = 2.0 * np.pi * np.arange(orientations) / orientations
    up = -(np.cos(phi)[None] * z0[:, 2:3] + np.sin(phi)[None] * w[:, 2:3])  # cos of the tilt, (q, K)
    pair, k = np.nonzero(up >= np.cos(max_tilt) - 1e-12)
    z = np.cos(phi[k])[:, None] * z0[pair] + np.sin(phi[k])[:, None] * w[pair]
    return pair, k, z


def frames(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(n, 3, 3) float64 rotations with columns (x, y = z × x, z) from unit x ⟂ z (n, 3)."""
    return np.stack([x, np.cross(z, x), z], axis=-1)


def tcp_depth(midpoint_z: np.ndarray, R: np.ndarray, gripper: GripperModel, table_z: float,
              clearance: float) -> np.ndarray:
    """(P,) float64: the smallest depth d >= 0 at which the gripper, open at full stroke,
    with its tcp at midpoint - d z, keeps every box corner `clearance` above the table
    (the contacts then sit d towards the fingertips from the pads' centre line).

    midpoint_z : (P,) the contacts' midpoint heights; R : (P, 3, 3) with z pointing down
    (R[:, 2, 2] < 0); table_z, clearance : m
    """
    corners = box_corners(gripper, gripper.stroke)  # the open boxes reach widest
    low = np.einsum("ck,pk->pc", corners, R[:, 2, :]).min(1)  # lowest corner below the tcp
    need = table_z + clearance - midpoint_z - low
    return np.maximum(0.0, need / -R[:, 2, 2])


def make_poses(x: np.ndarray, z: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(P, 4, 4) float64 mesh_from_tcp with axes x, z (P, 3) (y = z × x) at origin (P, 3)."""
    T = np.zeros((len(x), 4, 4))
    T[:, :3, :3] = frames(x, z)
    T[:, :3, 3] = origin
    T[:, 3, 3] = 1.0
    return T
