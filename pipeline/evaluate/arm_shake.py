"""The arm's shake test: planned in joint space, never faster than the protocol's.

Why. The protocol's shake (x = A (1 - cos wt), A = 0.25 m, w = sqrt(10 / 0.25) = 6.32
rad/s) peaks at A w = 1.58 m/s. No posture of the iiwa 14 near this project's grasps
(0.5-0.8 m from its base, 0.2-0.35 m up when lifted) moves the tcp that fast along a
0.5 m horizontal line: at 0.95 of its joints' speed limits (85-135 deg/s) it manages
about 0.6 m/s tangentially (from 0.52 m out, A1 and A4 would need 1.4x and 2.5x their
limits) and 1.0-1.14 m/s at best, along a line 15-30 deg off the tangent towards the base,
so that it keeps nearly one radius and the elbow (A4) barely moves. Tracked step by step
through IK, as arm mode did up to evaluate VERSION 1, the protocol's shake drove the
joints into their limits: the tcp lagged the command by 0.17-0.40 m, fell short of the
0.5 m stroke (0.40-0.49 m), overshot to 1.8-3.2 m/s and reversed with 100-450 m/s^2
(planner sanity, 4 objects x 3 seeds; the floating gripper: 10 m/s^2). The pipe's wheel
fell out in every such trial and the pliers' handle in one of three, while the floating
gripper held them all: the test measured the arm's saturation, not the grasp.

So the arm plans its shake when the shake test starts, from its joints then. Nothing
here touches the running simulation: forward kinematics are NumPy (`motion.ArmChain`),
inverse dynamics PyBullet's separate tree. Same inputs, same plan.

1. Direction. The protocol fixes the shake as horizontal and perpendicular to the
   closing direction, after a yaw about the vertical through the grasp centre; it leaves
   the yaw free. The default yaw (the rotation axis tangential to the robot, which the
   floating gripper runs) is tried with every SHAKE_YAW_STEP_DEG from it, both ways
   round (the wrist's range decides which can be done) and both signs. Each yaw and each
   2A line is followed in joint space (`motion.follow_path`, weighted by the joints'
   speed limits, kept ARM_JOINT_MARGIN_DEG inside the joint limits). The best
   SHAKE_REFINE_CANDIDATES are then refined by halving the step SHAKE_REFINE_LEVELS times,
   since the bound peaks sharply around the line that keeps one radius. A candidate's
   speed bound is the w at which its fastest joint reaches ARM_SPEED_MARGIN of its limit
   (the tcp moves at w sqrt(x (2A - x)) at x). The chosen candidate has the full 2A
   stroke, then the highest bound (capped at the protocol's w), and among the ones within
   SHAKE_OMEGA_TIE of that, the one nearest the default direction.
2. Time law. x(t) = A (1 - cos w't) with the protocol's A and cycles, where
   w' = min(w, speed bound, torque bound). The torque bound keeps the inverse dynamics
   of the path (gravity, plus inertia that scales with w'^2) within ARM_TORQUE_MARGIN of
   the iiwa's torques; it is far above the speed bound (15-17 rad/s). The shake is never
   faster than the protocol's: its peak tcp acceleration is A w'^2 <= 10 m/s^2. When
   w' < w (always, on this arm: w' = 3.9-4.6 rad/s, 0.62-0.72 of w, peak 3.9-5.2 m/s^2)
   the trial records it in `TrialOutcome.shake_motion`: w', the time scale w'/w, the peak
   speed and acceleration, the bounding joint, the direction and the yaw. An arm result
   then says "held through the protocol's shake path, as fast as this arm can run it".
   Scaling time keeps the stroke and the cycles; scaling the amplitude down instead (to
   keep 10 m/s^2 at 1.1 m/s, A = 0.12 m) would change what the shake tests more.
3. Execution. Every step the joints get the planned sample and the step's rate
   (`cells.ArmDriver.command_joints`): through the presentation yaw (at PRESENT_SPEED_DEG,
   slower if a joint needs it), the shake and its settle. No per-step IK. The joint path
   lies on the line to ~1e-7 m, and the tcp follows the command to well under 1 mm, with
   the commanded accelerations (achieved peak within 1-7 % of A w'^2; the extra is the
   held object's swing).

Only if no direction has the full stroke (a lifted grasp at the edge of the workspace)
does the amplitude shrink, to the longest stroke any direction has (recorded). Below
SHAKE_MIN_STROKE the arm cannot shake at all and the test fails ("shake out of reach"),
a result like an unreachable grasp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.evaluate import protocol as P
from pipeline.evaluate.trajectory import Segment, rotation_axis
from pipeline.sim import constants as C
from pipeline.sim import motion as M

VERSION = 1

_UP = np.array([0.0, 0.0, 1.0])
_VMAX = np.radians(P.ARM_MAX_JOINT_VELOCITY_DEG)
_TMAX = np.asarray(P.ARM_MAX_JOINT_TORQUE, dtype=np.float64)
_WEIGHTS = _VMAX**2  # the redundancy resolution shares motion out by speed limit


@dataclass(frozen=True)
class ArmShake:
    """The arm's shake test as planned: `segments` (shake_present if the hand turns,
    shake, shake_settle; each with its joints) and `record` (JSON-safe, see
    `TrialOutcome.shake_motion`), or `failure` when the arm cannot shake at all."""

    segments: tuple[Segment, ...]
    record: dict
    failure: str | None = None


@dataclass(frozen=True)
class _Candidate:
    yaw_deg: float  # presentation yaw
    sign: float  # along +/- the presented rotation axis
    stroke: float  # m of the 2A line the arm can follow
    omega: float  # speed bound (rad/s), capped at the protocol's
    offset_deg: float  # |yaw - the default yaw|


def _yawed(start: np.ndarray, yaw: float) -> np.ndarray:
    T = start.copy()
    T[:3, :3] = Rotation.from_rotvec(yaw * _UP).as_matrix() @ start[:3, :3]
    return T


def _yaw_path(chain, q_start, start, yaw: float, lower, upper, n: int) -> M.JointPath:
    """Joints turning the hand about the vertical through the tcp by `yaw` rad, in n
    equal steps after the start (n + 1 samples)."""
    u = np.linspace(0.0, abs(yaw), n + 1)
    targets = np.array([_yawed(start, math.copysign(a, yaw)) for a in u])
    twist = np.array([0.0, 0.0, 0.0, 0.0, 0.0, math.copysign(1.0, yaw)])
    return M.follow_path(chain, q_start, u, targets, np.repeat(twist[None], len(u), 0), lower, upper,
                         weights=_WEIGHTS, margin=math.radians(P.ARM_JOINT_MARGIN_DEG))


def _line_path(chain, q_start, start, direction, length: float, lower, upper, n: int) -> tuple:
    """(s (k,), JointPath): joints along the line start + s direction, s in [0, length]."""
    s = np.linspace(0.0, length, n + 1)
    targets = np.repeat(start[None], len(s), axis=0)
    targets[:, :3, 3] += s[:, None] * direction[None]
    twist = np.concatenate([direction, np.zeros(3)])
    path = M.follow_path(chain, q_start, s, targets, np.repeat(twist[None], len(s), 0), lower, upper,
                         weights=_WEIGHTS, margin=math.radians(P.ARM_JOINT_MARGIN_DEG))
    return s[: len(path.q)], path


def _speed_bound(s, tangent, amplitude: float) -> tuple[float, int]:
    """(w, joint): the largest w at which x(t) = A (1 - cos wt) along the path keeps every
    joint within ARM_SPEED_MARGIN of its speed limit, and the joint that bounds it."""
    rate = np.sqrt(np.clip(s * (2.0 * amplitude - s), 0.0, None))  # |dx/dt| / w at x = s
    need = np.abs(tangent) * rate[:, None] / _VMAX  # (k, 7): joint speed / limit, per unit w
    worst = need.max(axis=0)
    j = int(np.argmax(worst))
    return (P.ARM_SPEED_MARGIN / worst[j] if worst[j] > 0 else math.inf), j


def _torque_bound(spline, s, dynamics, amplitude: float) -> tuple[float, int]:
    """(w, joint): the largest w whose inverse-dynamics torques along the path keep within
    ARM_TORQUE_MARGIN of the limits. tau = g(q) + w^2 h(q): velocity and acceleration of
    x = A (1 - cos wt) at x = s are w sqrt(s (2A - s)) and w^2 (A - s)."""
    limit = P.ARM_TORQUE_MARGIN * _TMAX
    best, joint = math.inf, -1
    d1, d2 = spline.derivative(1), spline.derivative(2)
    for x in s:
        q, dq, ddq = spline(x), d1(x), d2(x)
        rate2 = max(x * (2.0 * amplitude - x), 0.0)
        g = dynamics(q, np.zeros(7), np.zeros(7))
        h = dynamics(q, dq * math.sqrt(rate2), ddq * rate2 + dq * (amplitude - x)) - g
        for j in range(7):
            if abs(g[j]) >= limit[j]:
                return 0.0, j
            if abs(h[j]) > 1e-12:
                w2 = ((limit[j] if h[j] > 0 else -limit[j]) - g[j]) / h[j]
                if math.sqrt(w2) < best:
                    best, joint = math.sqrt(w2), j
    return best, joint


def _step_rates(q_before: np.ndarray, joints: np.ndarray, hz: float) -> np.ndarray:
    """(n, 7): each step's joint rate, (q_k - q_{k-1}) hz: the velocity that lands the
    joint on its next sample in one step (the engine integrates position from the new
    velocity), so the position loop has nothing left to correct. The path's own rate at
    the sample, fed forward instead, overshoots a change of acceleration (15 % at the
    shake's start)."""
    return np.diff(np.vstack([q_before[None], joints]), axis=0) * hz


def plan_arm_shake(chain: M.ArmChain, q_start, start: np.ndarray, lower, upper, *,
                   default_yaw_deg: float, default_sign: float,
                   dynamics: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None,
                   hz: float = C.PHYSICS_HZ) -> ArmShake:
    """Plan the shake test from the arm at `q_start` ((7,) rad) with the tcp at `start`
    ((4, 4), the rotate test's end, at rest); see the module docstring.

    default_yaw_deg, default_sign : the protocol's default presentation yaw and the sign
                    along the presented rotation axis (`trajectory.presentation_yaws`,
                    `trajectory.shake_direction`: what the floating gripper does)
    dynamics      : (q, dq, ddq) -> (7,) arm joint torques (Nm), the arm's inverse
                    dynamics with the hand; None skips the torque bound
    """
    start = np.asarray(start, np.float64)
    q_start = np.asarray(q_start, np.float64)
    A, omega = P.SHAKE_AMPLITUDE, P.SHAKE_OMEGA
    # the yaw sweeps, both ways round, at 1 deg: every candidate's posture comes from them
    sweeps = {way: _yaw_path(chain, q_start, start, way * math.pi, lower, upper, 180).q for way in (1.0, -1.0)}

    def candidate(yaw: float, sign: float) -> _Candidate | None:
        # the candidate's own turn: the sweep to the whole degree below it, then the rest
        way = 1.0 if yaw >= 0 else -1.0
        whole = int(math.floor(abs(yaw) + 1e-9))
        if whole >= len(sweeps[way]):
            return None  # the turn leaves the joint limits
        q_yaw, rest = sweeps[way][whole], abs(yaw) - whole
        if rest > 1e-9:
            turn = _yaw_path(chain, q_yaw, _yawed(start, math.radians(way * whole)), math.radians(way * rest),
                             lower, upper, 1)
            if not turn.complete:
                return None
            q_yaw = turn.q[-1]
        presented = _yawed(start, math.radians(yaw))
        s, path = _line_path(chain, q_yaw, presented, sign * rotation_axis(presented), 2.0 * A, lower, upper,
                             P.SHAKE_SEARCH_SAMPLES)
        stroke = float(s[-1]) if len(s) else 0.0
        bound = _speed_bound(s, path.tangent, stroke / 2.0)[0] if len(s) > 1 else 0.0
        return _Candidate(yaw, sign, stroke, min(omega, bound), abs(yaw - default_yaw_deg))

    def better(c: _Candidate) -> tuple:  # the full stroke, then speed
        return (round(c.stroke, 9), c.omega)

    step = P.SHAKE_YAW_STEP_DEG
    yaws = [default_yaw_deg + k * step for k in range(-int(360 // step), int(360 // step) + 1)]
    found = [c for y in yaws if abs(y) <= 180.0 + 1e-9
             for c in (candidate(y, default_sign), candidate(y, -default_sign)) if c is not None]
    if not found:
        return ArmShake((), {}, "shake out of reach")
    # the speed bound peaks sharply (where the line keeps one radius from the base, the
    # elbow barely moves): refine the best few by halving the step about each
    seeds = sorted(found, key=better, reverse=True)[: P.SHAKE_REFINE_CANDIDATES]
    for best in seeds:
        for level in range(1, P.SHAKE_REFINE_LEVELS + 1):
            h = step / 2**level
            for y in (best.yaw_deg - h, best.yaw_deg + h):
                c = candidate(y, best.sign) if abs(y) <= 180.0 + 1e-9 else None
                if c is not None:
                    found.append(c)
                    if better(c) > better(best):
                        best = c
    longest = max(c.stroke for c in found)
    if longest < P.SHAKE_MIN_STROKE:
        return ArmShake((), {}, "shake out of reach")
    full = [c for c in found if c.stroke >= longest - 1e-9]
    fastest = max(c.omega for c in full)
    # among the (nearly) fastest the nearest to the default direction, then the + way
    chosen = min((c for c in full if c.omega >= (1.0 - P.SHAKE_OMEGA_TIE) * fastest),
                 key=lambda c: (round(c.offset_deg, 9), c.yaw_deg < 0, c.sign != default_sign))
    return _execute(chain, q_start, start, chosen, default_yaw_deg, lower, upper, dynamics, hz)


def _execute(chain, q_start, start, chosen: _Candidate, default_yaw_deg: float, lower, upper, dynamics,
             hz) -> ArmShake:
    """The chosen candidate, followed finely and timed: the segments and the record."""
    segments = []
    q0, presented = q_start, start
    yaw = math.radians(chosen.yaw_deg)
    if abs(chosen.yaw_deg) > 1e-9:
        # the presentation: at PRESENT_SPEED_DEG, slower only if a joint would exceed its limit
        n = max(1, int(round(abs(chosen.yaw_deg) / P.PRESENT_SPEED_DEG * hz)))
        path = _yaw_path(chain, q_start, start, yaw, lower, upper, n)
        need = (np.abs(path.tangent) * math.radians(P.PRESENT_SPEED_DEG) / _VMAX).max()
        if need > P.ARM_SPEED_MARGIN:
            n = int(math.ceil(n * need / P.ARM_SPEED_MARGIN))
            path = _yaw_path(chain, q_start, start, yaw, lower, upper, n)
        targets = np.array([_yawed(start, yaw * i / n) for i in range(1, n + 1)])
        segments.append(Segment("shake_present", "shake", targets, joints=path.q[1:],
                                joint_velocities=_step_rates(path.q[0], path.q[1:], hz)))
        q0, presented = path.q[-1], targets[-1]
    direction = chosen.sign * rotation_axis(presented)
    s, path = _line_path(chain, q0, presented, direction, chosen.stroke, lower, upper, P.SHAKE_PLAN_SAMPLES)
    if len(s) < 2 or s[-1] < P.SHAKE_MIN_STROKE:
        return ArmShake((), {}, "shake out of reach")
    A = float(s[-1]) / 2.0  # the search's stroke, unless the finer path meets a limit sooner
    from scipy.interpolate import CubicHermiteSpline  # here: scipy.interpolate costs the CLI 0.6 s at start

    spline = CubicHermiteSpline(s, path.q, path.tangent, axis=0)
    omega_speed, j_speed = _speed_bound(s, path.tangent, A)
    omega_torque, j_torque = (math.inf, -1) if dynamics is None else _torque_bound(spline, s, dynamics, A)
    omega = min(P.SHAKE_OMEGA, omega_speed, omega_torque)
    if not omega > 1e-3:  # a joint at its torque standing still, or at a singularity
        return ArmShake((), {}, "shake out of reach")
    if omega >= P.SHAKE_OMEGA:
        limited_by = "protocol"
        n = max(1, int(round(P.SHAKE_CYCLES * 2.0 * math.pi / omega * hz)))  # as `shake_path`
    else:
        limited_by = (f"joint speed A{j_speed + 1}" if omega_speed <= omega_torque
                      else f"joint torque A{j_torque + 1}")
        n = int(math.ceil(P.SHAKE_CYCLES * 2.0 * math.pi / omega * hz))  # never faster than w'
    omega_run = P.SHAKE_CYCLES * 2.0 * math.pi * hz / n
    phase = 2.0 * math.pi * P.SHAKE_CYCLES * np.arange(1, n + 1) / n
    x = A * (1.0 - np.cos(phase))
    x[-1] = 0.0  # exactly back at the start
    targets = np.repeat(presented[None], n, axis=0)
    targets[:, :3, 3] += x[:, None] * direction[None]
    q0 = path.q[0]
    joints = spline(x)
    joints[-1] = q0
    segments.append(Segment("shake", "shake", targets, joints=joints,
                            joint_velocities=_step_rates(q0, joints, hz)))
    settle = max(1, int(round(P.SETTLE_DURATION * hz)))
    segments.append(Segment("shake_settle", "shake", np.repeat(presented[None], settle, axis=0),
                            joints=np.repeat(q0[None], settle, axis=0),
                            joint_velocities=np.zeros((settle, 7))))
    record = {
        "mode": "arm, joint space",
        "amplitude_m": A,
        "cycles": P.SHAKE_CYCLES,
        "omega_rad_s": omega_run,
        "time_scale": omega_run / P.SHAKE_OMEGA,
        "peak_speed_m_s": A * omega_run,
        "peak_acceleration_m_s2": A * omega_run**2,
        "limited_by": limited_by,
        "speed_bound_rad_s": float(omega_speed),
        "torque_bound_rad_s": float(omega_torque) if math.isfinite(omega_torque) else None,
        "direction": [float(v) for v in direction],
        "present_yaw_deg": float(chosen.yaw_deg),
        "sign": float(chosen.sign),
        "yaw_from_default_deg": float(chosen.yaw_deg - default_yaw_deg),
    }
    return ArmShake(tuple(segments), record)
