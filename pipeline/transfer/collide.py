"""The gripper's boxes against the target's surface points and the table plane.

Pure geometry in the tcp frame; the boxes come from `GripperModel.boxes(opening)`, the
single description of the gripper's shape (docs/architecture.md, "Frames").
"""

from __future__ import annotations

import numpy as np

from pipeline.grasp import GRIPPER, GripperModel

VERSION = 1

_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)


def gripper_boxes(opening: float, gripper: GripperModel = GRIPPER, *, approach: float = 0.0,
                  margin: float = 0.0) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """(names, centres (k, 3), halves (k, 3)) float64 in the tcp frame.

    Every box of the gripper with its fingers `opening` apart, grown by `margin` (m) on
    every side; with `approach` > 0 (m) also, per box, the volume it sweeps on the
    straight way back to the pre-grasp along −z, as a box of its own named
    "<box> on the approach" (kept apart from the box at the grasp, so that a test near
    the grasp need not look at points far up the approach path).
    """
    boxes = gripper.boxes(opening)
    names = list(boxes)
    centres = [np.asarray(boxes[n].centre, dtype=np.float64) for n in names]
    halves = [np.asarray(boxes[n].half, dtype=np.float64) + margin for n in names]
    if approach > 0.0:
        for n, c, h in list(zip(names, centres, halves)):
            names.append(f"{n} on the approach")
            # z from the box's far face back by `approach`: the sweep minus the box itself
            centres.append(c - [0.0, 0.0, h[2] + approach / 2.0])
            halves.append(np.array([h[0], h[1], approach / 2.0]))
    return tuple(names), np.array(centres), np.array(halves)


def penetration(points_tcp: np.ndarray, centres: np.ndarray, halves: np.ndarray) -> np.ndarray:
    """(k,) float64: per box, how deep the deepest point lies inside it (m; 0 when none does).

    points_tcp : (n, 3) float64 (column access is fastest on a Fortran-ordered array,
                 e.g. the transpose of a (3, n) one); centres, halves : (k, 3) float64
                 axis-aligned boxes. A point's depth is its distance to the nearest face.
    """
    out = np.zeros(len(centres))
    if len(points_tcp) == 0:
        return out
    x, y, z = points_tcp[:, 0], points_tcp[:, 1], points_tcp[:, 2]
    for b, (c, h) in enumerate(zip(centres, halves)):
        slack = np.minimum(np.minimum(h[0] - np.abs(x - c[0]), h[1] - np.abs(y - c[1])), h[2] - np.abs(z - c[2]))
        out[b] = max(float(slack.max()), 0.0)
    return out


def in_box(points: np.ndarray, centre: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(n,) bool: points (n, 3) inside (or on) the axis-aligned box (centre, half)."""
    return ((np.abs(points[:, 0] - centre[0]) <= half[0]) & (np.abs(points[:, 1] - centre[1]) <= half[1])
            & (np.abs(points[:, 2] - centre[2]) <= half[2]))


def box_corners(centres: np.ndarray, halves: np.ndarray) -> np.ndarray:
    """(8 k, 3) float64: the corners of k axis-aligned boxes."""
    return (centres[:, None, :] + halves[:, None, :] * _CORNERS[None, :, :]).reshape(-1, 3)
