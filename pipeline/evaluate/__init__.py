"""The evaluate stage: execute a grasp in PyBullet and test it (DESIGN §1, §1.1).

    outcome = evaluate_grasp(instance.mesh, base_from_object, base_from_tcp,
                             convex_parts=convex_decomposition(instance.mesh),
                             footprint=footprint)
    outcome.lift, outcome.rotate, outcome.shake, outcome.part, outcome.failure

- `protocol`   : the frozen test protocol, every constant (its own VERSION)
- `trajectory` : the commanded tcp trajectory (approach, close, lift, rotate, shake)
- `cells`      : the two robot modes, `arm` (iiwa via per-step IK) and `floating`
- `arm_shake`  : the arm's shake, planned in joint space (the iiwa cannot do the
                 protocol's 1.58 m/s: it shakes as fast as it can, never faster, recorded)
- `trial`      : the step loop that runs a trajectory and judges each test
- `contacts`   : held, finger contacts, slip, part accuracy
- `outcome`    : `TrialOutcome` (JSON summary + arrays) and `failed_trial`

One PyBullet DIRECT client per trial, created and destroyed inside `evaluate_grasp`
(floating mode opens a short-lived robot-only one first, for the arm's wrist at the
grasp); the same inputs give the same numbers (only `wall_seconds` differs).
"""

from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

from pipeline.errors import InvalidInputError
from pipeline.evaluate import protocol
from pipeline.evaluate.cells import Unreachable, arm_cell, floating_cell, grasp_wrist
from pipeline.evaluate.contacts import check_footprint
from pipeline.evaluate.outcome import ROBOTS, TrialOutcome, Trajectory, failed_trial
from pipeline.evaluate.trajectory import PHASES, protocol_trajectory
from pipeline.evaluate.trial import run_trial
from pipeline.sim import constants as C
from pipeline.sim.body import ConvexParts
from pipeline.types import Mesh

log = logging.getLogger(__name__)

VERSION = 3

__all__ = ["VERSION", "ROBOTS", "TrialOutcome", "Trajectory", "evaluate_grasp", "failed_trial", "protocol"]


def _transform(T, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise InvalidInputError(f"{name} must be a finite (4, 4) transform")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise InvalidInputError(f"{name} must be a rigid transform (orthonormal rotation)")
    return T


def evaluate_grasp(mesh: Mesh, base_from_object, base_from_tcp, *, convex_parts: ConvexParts,
                   robot: str = "arm", footprint=None, arm_joints_pregrasp=None,
                   arm_joints_grasp=None, density=None, record_hz: float = 30.0,
                   opening: float | None = None) -> TrialOutcome:
    """Run one grasp trial on the TRUE object `mesh` (object frame; the dataset
    deformation's mesh, not the scanned one) placed at `base_from_object` ((4, 4)).

    base_from_tcp       : (4, 4) the grasp (tcp z = approach, x = closing direction)
    convex_parts        : the mesh's `convex_decomposition` (its collision shape)
    robot               : "arm" (the iiwa through IK, the paper's) or "floating" (the
                          gripper alone on a constraint: grasp quality without the arm)
    footprint           : (n_vertices,) bool over the mesh's (template) vertices, or None
                          (part not judged)
    arm_joints_pregrasp, arm_joints_grasp : (7,) IK solutions from the transfer stage
                          (solved here when None; checked by FK when given). The arm
                          starts from them; the grasp joints also choose which way the
                          presentation turns go, in both modes, so that floating and arm
                          trials of one grasp run the same trajectory
    density             : kg/m^3, default OBJECT_DENSITY (300)
    record_hz           : trajectory samples per simulated second
    opening             : m, the pad-to-pad distance the fingers open to before the approach
                          (default the full stroke; the transfer stage's TransferResult.opening,
                          the grasp's width plus a clearance, lets them fit between parts)

    A grasp the arm cannot reach is a failed trial ("unreachable"), not an error.
    """
    wall_start = time.perf_counter()
    if not isinstance(mesh, Mesh):
        raise InvalidInputError(f"mesh must be a Mesh, got {type(mesh).__name__}")
    if robot not in ROBOTS:
        raise InvalidInputError(f"robot must be one of {', '.join(ROBOTS)}, got {robot!r}")
    if not isinstance(convex_parts, ConvexParts):
        raise InvalidInputError(
            "convex_parts must be the mesh's ConvexParts (pipeline.sim.convex_decomposition)")
    if not 0 < record_hz <= C.PHYSICS_HZ:
        raise InvalidInputError(f"record_hz must be in (0, {C.PHYSICS_HZ}], got {record_hz}")
    base_from_object = _transform(base_from_object, "base_from_object")
    base_from_tcp = _transform(base_from_tcp, "base_from_tcp")
    footprint = check_footprint(footprint, mesh.n_vertices)
    density = C.OBJECT_DENSITY if density is None else float(density)
    if not density > 0:
        raise InvalidInputError(f"density must be positive, got {density}")
    record_every = max(1, int(round(C.PHYSICS_HZ / record_hz)))
    opening = C.GRIPPER_STROKE if opening is None else float(opening)
    if not 0.0 < opening <= C.GRIPPER_STROKE + 1e-9:
        raise InvalidInputError(f"opening must be in (0, {C.GRIPPER_STROKE}] m, got {opening}")
    try:
        if robot == "arm":
            with arm_cell(mesh, base_from_object, base_from_tcp, convex_parts=convex_parts,
                          density=density, joints_pregrasp=arm_joints_pregrasp,
                          joints_grasp=arm_joints_grasp, opening=opening) as cell:
                segments = protocol_trajectory(base_from_tcp, wrist=cell.wrist)
                # the arm plans its own shake, which may turn where the default does not
                names = {s.name for s in segments} | {"shake_present"}
                outcome = run_trial(cell, mesh, segments, footprint=footprint, record_every=record_every,
                                    phase_names=tuple(p for p in PHASES if p in names), opening=opening)
        else:
            # the same trajectory as the arm would run up to the shake (its presentation
            # turns follow the arm's wrist at the grasp); then the protocol's own shake,
            # which the arm cannot run (it plans its own, slower: `arm_shake`)
            segments = protocol_trajectory(base_from_tcp, wrist=grasp_wrist(base_from_tcp, arm_joints_grasp))
            with floating_cell(mesh, base_from_object, base_from_tcp, convex_parts=convex_parts,
                               density=density, opening=opening) as cell:
                outcome = run_trial(cell, mesh, segments, footprint=footprint, record_every=record_every,
                                    opening=opening)
    except Unreachable as e:
        log.info("arm trial: unreachable (%s)", e)
        outcome = failed_trial("unreachable", robot)
    return dataclasses.replace(outcome, wall_seconds=time.perf_counter() - wall_start,
                               protocol={**outcome.protocol, "object_density_kg_m3": density})
