"""Rigid transforms as (4, 4) float64 matrices, and their PyBullet (position, xyzw) form.

Names follow `a_from_b`: it maps coordinates in frame b to frame a, so
`base_from_camera @ camera_from_point` composes left to right.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1


def make_transform(rotation=None, translation=None) -> np.ndarray:
    """(4, 4) float64 from a (3, 3) rotation and a (3,) translation (either may be None)."""
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = rotation
    if translation is not None:
        T[:3, 3] = translation
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform."""
    R, t = T[:3, :3], T[:3, 3]
    return make_transform(R.T, -R.T @ t)


def from_pose(position, quaternion_xyzw) -> np.ndarray:
    """(4, 4) from PyBullet's (position (3,), quaternion (x, y, z, w))."""
    return make_transform(Rotation.from_quat(quaternion_xyzw).as_matrix(), position)


def to_pose(T: np.ndarray) -> tuple[list[float], list[float]]:
    """PyBullet's (position [3], quaternion xyzw [4]) from a (4, 4) transform."""
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    return [float(x) for x in T[:3, 3]], [float(x) for x in q]


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply (4, 4) T to (n, 3) points; returns (n, 3) float64."""
    points = np.asarray(points, dtype=np.float64)
    return points @ T[:3, :3].T + T[:3, 3]


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (rad) of the relative rotation between two (3, 3) rotations."""
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def yaw_transform(yaw: float, translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(4, 4): rotation by `yaw` rad about z, then the translation."""
    c, s = np.cos(yaw), np.sin(yaw)
    return make_transform(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), translation)


def look_at(eye, target, down_hint=(0.0, 0.0, -1.0), roll: float = 0.0) -> np.ndarray:
    """base_from_camera (4, 4) for an OpenCV camera at `eye` looking at `target`.

    The image's down axis (camera y) follows `down_hint` projected onto the image plane
    (world down by default, so the table is at the bottom of the image), then the camera
    is rolled by `roll` rad about its optical axis. Looking straight along the hint falls
    back to the world x axis as the hint.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    norm = np.linalg.norm(z)
    if norm < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    z /= norm
    hint = np.asarray(down_hint, dtype=np.float64)
    y = hint - np.dot(hint, z) * z
    if np.linalg.norm(y) < 1e-6:
        hint = np.array([1.0, 0.0, 0.0])
        y = hint - np.dot(hint, z) * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    R = np.stack([x, y, z], axis=1)
    if roll:
        R = R @ Rotation.from_rotvec([0.0, 0.0, roll]).as_matrix()
    return make_transform(R, eye)
