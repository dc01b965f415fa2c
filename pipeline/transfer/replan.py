"""Eq. 3: local re-planning of a transferred grasp.

    g'_Y = argmin  mu_1 Σ_j ‖p_c(j) − p_Y(j)‖ + mu_2 ε + Ψ

over small changes δ = (δt, δθ) of the Kabsch pose g_Y (g'_Y = g_Y · exp(δ), δt in metres
and δθ a rotation vector, both in g_Y's tcp frame, so "along the closing direction" is
δt_x). p_Y(j) is finger j's source contact carried to the target by the map
(contacts.corresponded_contacts), p_c(j) where finger j touches the target when the
fingers close at g'_Y (fingers.py),
ε = (‖δt‖² + (rotation_scale ‖δθ‖)²) / change_scale, and Ψ = penalty per failed geometric
check (gripper in the target or the table, a finger closing on nothing, a contact within
pad_margin of a fingertip) plus the penetration depth (or how far past the margin a
contact lies), so a shallow collision has a way out.

Why a pattern search: p_c is piecewise smooth at best (a pad jumps to another patch of
surface when the pose crosses an edge, and it sits on the crest of a curved surface
whatever the pose), so gradients mislead; a compass search needs nothing but cost
comparisons, is deterministic (fixed poll order, strict improvement), keeps to the
bounds of a *local* change, and needs ~50-200 evaluations of the geometric terms, each
on the target points near the gripper (about a millisecond). It starts from the better
of δ = 0 and a "slide seed", the closed-form optimum for contacts that slide with the
gripper (a flat patch), which puts it next to the answer for a plain offset.

Ψ's reachability part (IK, arm collisions: tens of milliseconds) is not evaluated inside
the search: the search starts at a pose already found reachable and moves a few mm and
degrees, so IK is checked on its result only, backing off towards the verified start
where it fails (see `pipeline.transfer.transfer_grasps`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.grasp import GRIPPER, GripperModel
from pipeline.sim import constants as SC
from pipeline.sim.transforms import invert, make_transform, transform_points
from pipeline.transfer.collide import box_corners, gripper_boxes, in_box, penetration
from pipeline.transfer.fingers import SIDES, closing_regions, contacts_in_tcp
from pipeline.transfer.params import TransferParams
from pipeline.transfer.result import CANNOT_CLOSE, FINGERTIP_CONTACT, GRIPPER_COLLISION, TABLE_COLLISION

VERSION = 2

_IMPROVEMENT = 1e-12  # a poll point must beat the incumbent by this (ties keep the incumbent)


def delta_transform(delta: np.ndarray) -> np.ndarray:
    """(4, 4) tcp_0_from_tcp of a change δ (6,) = (δt (m), δθ rotation vector (rad)).

    Rodrigues' formula: scipy's Rotation costs more than the rest of an evaluation."""
    theta = float(np.sqrt(delta[3:] @ delta[3:]))
    R = np.eye(3)
    if theta > 0.0:
        k = delta[3:] / theta
        K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        R += np.sin(theta) * K + (1.0 - np.cos(theta)) * (K @ K)
    return make_transform(R, delta[:3])


@dataclass(frozen=True, eq=False)
class PoseEval:
    """The geometric terms of eq. 3 at one pose (mesh_2 frame).

    contacts : (2, 3) float64 p_c, NaN rows for a finger closing on nothing
    hit      : (2,) bool
    residual : (2,) float64 ‖p_c(j) − p_Y(j)‖ (NaN where no hit)
    width    : m, pad-to-pad distance at contact (NaN unless both hit)
    epsilon  : ε of eq. 3 (m)
    psi      : Ψ's geometric part
    cost     : eq. 3
    failures : codes of the failed checks (TABLE_COLLISION, GRIPPER_COLLISION, CANNOT_CLOSE)
    details  : one human sentence per failure
    """

    contacts: np.ndarray
    hit: np.ndarray
    residual: np.ndarray
    width: float
    epsilon: float
    psi: float
    cost: float
    failures: tuple[str, ...]
    details: tuple[str, ...]


class GraspGeometry:
    """Eq. 3's geometric terms around one transferred grasp: built once, evaluated many times.

    points_2         : (n, 3) float64 target surface points (mesh_2 frame)
    mesh_2_from_tcp  : (4, 4) the Kabsch pose g_Y, δ = 0
    p_Y              : (2, 3) float64 the corresponded contacts (mesh_2 frame)
    base_from_mesh_2 : (4, 4) where the target lies (the table is z = 0 in the base frame)
    opening          : m, the pad-to-pad distance the fingers close from

    Per gripper box (at the grasp, and on the approach) only the points some allowed δ
    could bring into it are kept, in g_Y's tcp frame, so an evaluation costs what the
    gripper's neighbourhood holds, not the whole target.
    """

    def __init__(self, points_2, mesh_2_from_tcp, p_Y, base_from_mesh_2, opening: float,
                 params: TransferParams = TransferParams(), gripper: GripperModel = GRIPPER):
        self.mesh_2_from_tcp = np.asarray(mesh_2_from_tcp, dtype=np.float64)
        self.base_from_tcp = np.asarray(base_from_mesh_2, dtype=np.float64) @ self.mesh_2_from_tcp
        self.opening = float(opening)
        self.params, self.gripper = params, gripper
        self.box_names, self.centres, self.halves = gripper_boxes(
            opening, gripper, approach=gripper.pregrasp_distance, margin=params.collision_margin)
        # the table gets its own clearance, not the target's collision margin on top
        _, centres, halves = gripper_boxes(opening, gripper, approach=gripper.pregrasp_distance)
        self.corners = box_corners(centres, halves)
        tcp_from_mesh_2 = invert(self.mesh_2_from_tcp)
        self.p_Y_tcp = transform_points(tcp_from_mesh_2, p_Y)
        # A point p can enter a box under a change δ only if it lies within
        # |δt| + |δθ| r of it, r the box's farthest corner from the tcp (the rotation is
        # about the tcp): keep, per box, the points within that of the box.
        shift = np.sqrt(3.0) * params.max_shift
        turn = np.sqrt(3.0) * np.radians(params.max_rotation_deg)
        regions = [(c, h) for c, h in zip(self.centres, self.halves)]
        regions += closing_regions(opening, gripper)  # where the pads can meet the surface
        grown = [(c, h + shift + turn * np.linalg.norm(np.abs(c) + h)) for c, h in regions]
        # (3, n): each coordinate contiguous, which the box tests read one at a time (and
        # a (3, 3) @ (3, n) product is several times faster than (n, 3) @ (3, 3)); a
        # Fortran-ordered points_2 (surface_points(..., order="F")) is transposed for free
        local = tcp_from_mesh_2[:3, :3] @ np.asarray(points_2, dtype=np.float64).T + tcp_from_mesh_2[:3, 3:]
        masks = [in_box(local.T, c, h) for c, h in grown]
        n_boxes = len(self.centres)
        self.box_points = [np.ascontiguousarray(local[:, m]) for m in masks[:n_boxes]]
        self.contact_points = np.ascontiguousarray(local[:, np.logical_or.reduce(masks[n_boxes:])])
        self.closing_regions = regions[n_boxes:]
        self.bounds = np.r_[np.full(3, params.max_shift), np.full(3, np.radians(params.max_rotation_deg))]
        self.n_evaluations = 0

    def pose(self, delta) -> np.ndarray:
        """(4, 4) mesh_2_from_tcp of the changed grasp g_Y · exp(δ)."""
        return self.mesh_2_from_tcp @ delta_transform(np.asarray(delta, dtype=np.float64))

    def epsilon(self, delta) -> float:
        """ε of eq. 3 (m) for δ (6,)."""
        p = self.params
        return float((delta[:3] @ delta[:3] + (p.rotation_scale**2) * (delta[3:] @ delta[3:])) / p.change_scale)

    def evaluate(self, delta) -> PoseEval:
        """Eq. 3's geometric terms at g_Y · exp(δ), δ (6,)."""
        delta = np.asarray(delta, dtype=np.float64)
        self.n_evaluations += 1
        p = self.params
        tcp_0_from_tcp = delta_transform(delta)
        R, t = tcp_0_from_tcp[:3, :3], tcp_0_from_tcp[:3, 3]
        failures, details, depth = [], [], 0.0
        # the table: the lowest corner of the swept boxes, in the base frame
        base_from_tcp = self.base_from_tcp @ tcp_0_from_tcp
        lowest = float((self.corners @ base_from_tcp[2, :3] + base_from_tcp[2, 3]).min())
        below = SC.TABLE_TOP_Z + p.table_clearance - lowest
        if below > 0.0:
            failures.append(TABLE_COLLISION)
            details.append(f"the gripper comes {below * 1e3:.1f} mm too close to the table")
            depth += below
        inside = np.zeros(len(self.centres))
        for b, block in enumerate(self.box_points):
            if block.shape[1]:  # into the changed tcp frame
                inside[b] = penetration((R.T @ (block - t[:, None])).T, self.centres[b:b + 1], self.halves[b:b + 1])[0]
        if inside.max() > 0.0:
            failures.append(GRIPPER_COLLISION)
            parts = ", ".join(n for n, d in zip(self.box_names, inside) if d > 0)
            details.append(f"the open gripper meets the target, {inside.max() * 1e3:.1f} mm deep: {parts}")
            depth += float(inside.max())
        contacts_tcp, hit = contacts_in_tcp((R.T @ (self.contact_points - t[:, None])).T, self.opening,
                                          self.gripper, p.contact_band, p.sample_spacing,
                                          regions=self.closing_regions)
        width = float(contacts_tcp[0, 0] - contacts_tcp[1, 0]) if hit.all() else float("nan")
        if not hit.all() or not width <= self.gripper.stroke:
            failures.append(CANNOT_CLOSE)
            missing = " and ".join(f"finger {s}" for s, h in zip(SIDES, hit) if not h)
            verb = "close" if " and " in missing else "closes"
            details.append(f"{missing} {verb} on nothing" if missing
                           else f"the contact width {width * 1e3:.1f} mm exceeds the stroke")
        # tcp z points to the fingertips (the pads span z in [-L/2, L/2])
        past_tip = contacts_tcp[hit, 2] - (self.gripper.finger_length / 2 - p.pad_margin)
        if past_tip.size and past_tip.max() > 0.0:
            failures.append(FINGERTIP_CONTACT)
            details.append(f"a pad touches {(self.gripper.finger_length / 2 - contacts_tcp[hit, 2].max()) * 1e3:.1f} mm "
                           f"from its fingertip (at least {p.pad_margin * 1e3:.1f} mm)")
            depth += float(past_tip.max())
        contacts_0 = np.full((2, 3), np.nan)
        contacts_0[hit] = contacts_tcp[hit] @ R.T + t  # back into g_Y's tcp frame
        residual = np.linalg.norm(contacts_0 - self.p_Y_tcp, axis=1)
        eps = self.epsilon(delta)
        psi = p.penalty * (len(failures) + depth / p.change_scale)
        cost = p.mu_1 * float(np.nansum(residual)) + p.mu_2 * eps + psi
        contacts = np.full((2, 3), np.nan)
        contacts[hit] = transform_points(self.mesh_2_from_tcp, contacts_0[hit])
        return PoseEval(contacts, hit, residual, width, eps, psi, float(cost), tuple(failures), tuple(details))

    def cost(self, delta) -> float:
        return self.evaluate(delta).cost


def pattern_search(cost, x0, steps, min_steps, bounds, max_evaluations: int) -> tuple[np.ndarray, float, int]:
    """Compass search: (x (d,), cost(x), evaluations).

    cost      : callable (d,) -> float
    x0, steps, min_steps, bounds : (d,) float64; |x_i| <= bounds_i
    Each round polls x ± steps_i e_i for every coordinate, in a fixed order, and moves to
    the best poll point that beats x by more than a tie tolerance; a round without one
    halves every step; the search ends when every step is below its minimum or the
    evaluations are spent. Deterministic.
    """
    x = np.array(x0, dtype=np.float64)
    steps = np.array(steps, dtype=np.float64)
    min_steps, bounds = np.asarray(min_steps, dtype=np.float64), np.asarray(bounds, dtype=np.float64)
    fx, n = cost(x), 1
    while n < max_evaluations and np.any(steps >= min_steps):
        best_x, best_f = None, fx - _IMPROVEMENT
        for i in range(len(x)):
            if steps[i] < min_steps[i]:
                continue
            for sign in (1.0, -1.0):
                y = x.copy()
                y[i] = np.clip(x[i] + sign * steps[i], -bounds[i], bounds[i])
                if y[i] == x[i] or n >= max_evaluations:
                    continue
                fy = cost(y)
                n += 1
                if fy < best_f:
                    best_x, best_f = y, fy
        if best_x is None:
            steps = steps / 2.0
        else:
            x, fx = best_x, best_f
    return x, fx, n


def slide_seed(geometry: GraspGeometry, at_start: PoseEval, params: TransferParams) -> np.ndarray:
    """(6,) δ: the translation across the pads (tcp y, z) that eq. 3 would choose if the
    contacts slid with the gripper, as they do on a flat patch: for a mean offset d
    between p_c and p_Y the optimum of 2 mu_1 |d − δ| + mu_2 δ² / change_scale is
    δ = d min(1, mu_1 change_scale / (mu_2 |d|)). Zero when a finger touches nothing.
    Along x (the closing direction) the contacts do not follow the gripper at all."""
    delta = np.zeros(6)
    if not at_start.hit.all():
        return delta
    contacts_tcp = transform_points(invert(geometry.mesh_2_from_tcp), at_start.contacts)
    d = (geometry.p_Y_tcp - contacts_tcp).mean(axis=0)[1:]
    size = float(np.linalg.norm(d))
    if size > 0.0:
        cap = params.mu_1 * params.change_scale / params.mu_2 if params.mu_2 > 0 else np.inf
        delta[1:3] = d * min(1.0, cap / size)
    return np.clip(delta, -geometry.bounds, geometry.bounds)


def replan_grasp(geometry: GraspGeometry, params: TransferParams = TransferParams()) -> tuple[np.ndarray, PoseEval]:
    """(δ (6,), PoseEval at δ): eq. 3 minimized by pattern search, started from the
    better of δ = 0 and the slide seed (which puts it next to the optimum of a plain
    offset, where the steps of a search from 0 could stall on the sampled surface).
    From an infeasible start the same search looks for a way out (Ψ falls with the
    penetration depth); repairs on the dataset's planner grasps took up to ~400
    evaluations, and cutting them short only sent the walk further down the list."""
    steps = np.r_[np.full(3, params.shift_step), np.full(3, np.radians(params.rotation_step_deg))]
    min_steps = np.r_[np.full(3, params.min_shift_step), np.full(3, np.radians(params.min_rotation_step_deg))]
    start = np.zeros(6)
    at_start = geometry.evaluate(start)
    seed = slide_seed(geometry, at_start, params)
    if seed.any() and geometry.cost(seed) < at_start.cost - _IMPROVEMENT:
        start = seed
    delta, _, _ = pattern_search(geometry.cost, start, steps, min_steps, geometry.bounds,
                                 max(1, params.max_evaluations - geometry.n_evaluations))
    return delta, geometry.evaluate(delta)
