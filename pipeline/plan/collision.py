"""Collision of the parallel gripper with the object's cloud and the table.

The gripper is the set of boxes `GripperModel.boxes(opening)` gives in the tcp frame
(palm, two jaws, two fingers). It is mirror-symmetric about the tcp's yz and xz planes, so
a point is tested in folded coordinates (|x|, |y|, z) against one box of each mirrored
pair.
A straight approach along the tcp's z sweeps each box back along -z: the pre-grasp pose
stands `sweep` metres back, and the union of the boxes over that path is each box
extended by `sweep` towards -z. Closing sweeps the inner faces of the fingers and jaws
from the open stroke to the contacts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.errors import InvalidInputError
from pipeline.grasp import GRIPPER, GripperModel

#: Bump when this module's results change (it enters the plan stage's cache key).
VERSION = 1

#: Points × poses tested per block: keeps the block's float32 coordinates (12 bytes per
#: element) and boolean temporaries in a few MB, where they are fast to make.
BLOCK_ELEMENTS = 1 << 16
#: The boxes that close (their inner faces move with the pads).
CLOSING_BOXES = ("finger", "jaw")


def folded_boxes(gripper: GripperModel, opening: float, *, margin: float = 0.0, sweep: float = 0.0,
                 names=None) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the gripper's boxes in folded tcp coordinates (|x|, |y|, z).

    opening : m between the pads; margin : m added on every side; sweep : m added towards
    -z (the approach path); names : box kinds to keep ("palm", "jaw", "finger"), all if None
    returns (lo (B, 3) float64, hi (B, 3) float64), one row per mirrored pair of boxes
    """
    lo, hi = [], []
    for name, box in gripper.boxes(opening).items():
        kind = name.split("_")[0]
        if name.endswith("_b") or (names is not None and kind not in names):
            continue  # finger b and jaw b are the mirror images of a
        c, h = np.asarray(box.centre), np.asarray(box.half)
        if c[1] != 0.0 or (c[0] != 0.0 and not name.endswith("_a")):
            raise InvalidInputError(f"gripper box {name!r} is not mirror-symmetric about the tcp's planes: "
                                    "the folded collision test does not apply")
        b_lo, b_hi = c - h, c + h
        for j in (0, 1):  # a box straddling a mirror plane folds onto its positive half
            if b_lo[j] < 0.0 < b_hi[j]:
                b_lo[j], b_hi[j] = 0.0, max(-b_lo[j], b_hi[j])
        # a negative folded lower bound means the same as 0 (|x|, |y| >= 0)
        lo.append(b_lo - margin - np.array([0.0, 0.0, sweep]))
        hi.append(b_hi + margin)
    return np.array(lo), np.array(hi)


def box_corners(gripper: GripperModel, opening: float) -> np.ndarray:
    """(8 B, 3) float64: the corners of every gripper box in the tcp frame."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    return np.concatenate([np.asarray(b.centre) + signs * np.asarray(b.half)
                           for b in gripper.boxes(opening).values()])


def lowest_point(mesh_from_tcp: np.ndarray, corners_tcp: np.ndarray, sweep: float = 0.0) -> np.ndarray:
    """(P,) float64: the lowest mesh-frame z any of the corners reaches, at the pose and at
    the pose moved `sweep` back along its -z (a straight path's extremes are its ends).

    mesh_from_tcp : (P, 4, 4); corners_tcp : (c, 3) in the tcp frame
    """
    T = np.asarray(mesh_from_tcp, dtype=np.float64).reshape(-1, 4, 4)
    z = T[:, 2, 3][:, None] + np.einsum("ck,pk->pc", corners_tcp, T[:, 2, :3])
    low = z.min(1)
    return np.minimum(low, low - sweep * T[:, 2, 2])


def _tcp_rows(mesh_from_tcp: np.ndarray) -> np.ndarray:
    """(P, 3, 4) float32: the rows of every pose's tcp_from_mesh [R^T | -R^T t], so that
    rows @ [p; 1] gives a pose's tcp coordinates of p."""
    R, t = mesh_from_tcp[:, :3, :3], mesh_from_tcp[:, :3, 3]
    Rt = np.transpose(R, (0, 2, 1))
    return np.concatenate([Rt, -np.einsum("pjk,pk->pj", Rt, t)[:, :, None]], axis=2).astype(np.float32)


def _homogeneous(points: np.ndarray) -> np.ndarray:
    """(4, n) float32 [p; 1], C-contiguous (the GEMM below is several times faster so)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return np.ascontiguousarray(np.vstack([p.T, np.ones((1, len(p)))]), dtype=np.float32)


def _hits(ph: np.ndarray, rows: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(P,) bool: any of the points ph (4, n) inside any box (lo, hi (P, B, 3)) in the
    folded tcp coordinates of the poses rows (P, 3, 4); boxes are tested in order and a
    pose leaves at its first hit."""
    P, n_pts = len(rows), ph.shape[1]
    out = np.zeros(P, bool)
    if P == 0 or n_pts == 0:
        return out
    step = max(1, BLOCK_ELEMENTS // n_pts)
    for s in range(0, P, step):
        idx = np.arange(s, min(s + step, P))
        n = len(idx)
        local = rows[idx].transpose(1, 0, 2).reshape(3 * n, 4) @ ph  # (3 n, points): x rows, y rows, z rows
        X, Y, Z = np.abs(local[:n]), np.abs(local[n:2 * n]), local[2 * n:]
        for b in range(lo.shape[1]):
            l, h = lo[idx, b, :, None], hi[idx, b, :, None]  # one bound per pose row
            inside = X <= h[:, 0]
            if (l[:, 0] > 0).any():  # folded lower bounds <= 0 hold for every point
                inside &= X >= l[:, 0]
            inside &= Y <= h[:, 1]
            if (l[:, 1] > 0).any():
                inside &= Y >= l[:, 1]
            inside &= Z >= l[:, 2]
            inside &= Z <= h[:, 2]
            hit = inside.any(1)
            if hit.any():
                out[idx[hit]] = True
                keep = ~hit
                idx, X, Y, Z = idx[keep], X[keep], Y[keep], Z[keep]
                if len(idx) == 0:
                    break
    return out


@dataclass(frozen=True, eq=False)
class CollisionCloud:
    """A cloud prepared for many box tests: the full cloud and nested subsets of it, one
    point per coarser cell, coarsest first. A hit on a subset is a hit on the cloud, so a
    pose goes on to the next, denser level only while it has none; the answer is that of
    the full cloud.

    levels : tuple of (4, n_l) float32 homogeneous points, the last one all of them
    """

    levels: tuple

    @classmethod
    def build(cls, points: np.ndarray, cells=()) -> "CollisionCloud":
        """points : (n, 3) float64; cells : sizes (m) of the subsets' cells, any order."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        subsets = [points[first_per_cell(points, c)] for c in sorted(cells, reverse=True)]
        return cls(tuple(_homogeneous(p) for p in subsets + [points]))

    def hits(self, mesh_from_tcp: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """(P,) bool: whether any point lies in any box, in each pose's folded tcp
        coordinates (|x|, |y|, z), computed in float32 (0.1 µm at a metre).

        mesh_from_tcp : (P, 4, 4); lo, hi : (B, 3) boxes shared by every pose, or
        (P, B, 3) one set per pose. Boxes are tested in order: the most rejecting first.
        """
        T = np.asarray(mesh_from_tcp, dtype=np.float64).reshape(-1, 4, 4)
        P = len(T)
        lo = np.broadcast_to(np.asarray(lo, np.float32), (P,) + np.shape(lo)[-2:])
        hi = np.broadcast_to(np.asarray(hi, np.float32), (P,) + np.shape(hi)[-2:])
        rows = _tcp_rows(T)
        out = np.zeros(P, bool)
        todo = np.arange(P)
        for ph in self.levels:
            if len(todo) == 0:
                break
            hit = _hits(ph, rows[todo], lo[todo], hi[todo])
            out[todo[hit]] = True
            todo = todo[~hit]
        return out


def first_per_cell(points: np.ndarray, cell: float) -> np.ndarray:
    """(c,) int64 sorted indices: the first point (in the points' order) of each occupied
    cubic cell of size `cell` (m)."""
    key = np.floor(np.asarray(points) / cell).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return np.sort(first)


def points_in_boxes(points: np.ndarray, mesh_from_tcp: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(P,) bool: whether any point lies in any box, in each pose's folded tcp coordinates
    (|x|, |y|, z).

    points : (n, 3) float64 in the mesh frame; mesh_from_tcp : (P, 4, 4)
    lo, hi : (B, 3) boxes shared by every pose, or (P, B, 3) one set per pose
    """
    return CollisionCloud.build(points).hits(mesh_from_tcp, lo, hi)


def gripper_collides(points: np.ndarray, mesh_from_tcp: np.ndarray, opening: float,
                     gripper: GripperModel = GRIPPER, table_z: float | None = None, *,
                     sweep: float = 0.0, margin: float = 0.0, clearance: float = 0.0) -> np.ndarray:
    """(P,) bool: the gripper, pads `opening` apart, at each pose (and along the straight
    path from `sweep` metres back along -z) has a point of the cloud inside a box
    inflated by `margin`, or a box corner below table_z + clearance (no table if None).

    points : (n, 3) float64 in the mesh frame; mesh_from_tcp : (4, 4) or (P, 4, 4)
    """
    T = np.asarray(mesh_from_tcp, dtype=np.float64).reshape(-1, 4, 4)
    lo, hi = folded_boxes(gripper, opening, margin=margin, sweep=sweep)
    hit = points_in_boxes(np.asarray(points, dtype=np.float64), T, lo, hi)
    if table_z is not None:
        hit |= lowest_point(T, box_corners(gripper, opening), sweep) < table_z + clearance
    return hit


def closing_boxes(gripper: GripperModel, width: np.ndarray, tolerance: float,
                  margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The space the inner faces of fingers and jaws sweep while closing from the open
    stroke to `width`, stopping `tolerance` short of the contacts, grown by `margin` along
    y and z (a fingertip's edge touches too), in folded coordinates.

    width : (P,) float64 m; returns (lo (P, B, 3), hi (P, B, 3))
    """
    lo, hi = folded_boxes(gripper, gripper.stroke, margin=margin, names=CLOSING_BOXES)
    width = np.asarray(width, dtype=np.float64).reshape(-1)
    lo = np.repeat(lo[None], len(width), 0)
    hi = np.repeat(hi[None], len(width), 0)
    lo[:, :, 0] = width[:, None] / 2 + tolerance
    hi[:, :, 0] = gripper.stroke / 2
    return lo, hi


def closing_blocked(points: np.ndarray, mesh_from_tcp: np.ndarray, width, gripper: GripperModel = GRIPPER,
                    tolerance: float = 0.0, margin: float = 0.0) -> np.ndarray:
    """(P,) bool: while the pads close from the stroke to `width` (at the contacts), some
    point stands in their way more than `tolerance` before the contacts, or within
    `margin` of the closing fingers' edges: they would touch there first.

    points : (n, 3) float64; mesh_from_tcp : (P, 4, 4); width : scalar or (P,) m
    """
    T = np.asarray(mesh_from_tcp, dtype=np.float64).reshape(-1, 4, 4)
    w = np.broadcast_to(np.asarray(width, dtype=np.float64), (len(T),))
    lo, hi = closing_boxes(gripper, w, tolerance, margin)
    return points_in_boxes(np.asarray(points, dtype=np.float64), T, lo, hi)
