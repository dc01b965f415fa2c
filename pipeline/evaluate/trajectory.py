"""The commanded tcp trajectory of one grasp trial, as plain arrays (pure NumPy).

The same trajectory drives both robot modes: the floating gripper follows it on a
constraint, the arm through IK each control tick, except for the shake test, which the
arm replaces by its own plan when it gets there (`arm_shake`: the protocol's shake is
faster than the iiwa). It is sampled at the physics rate: segment k's pose i is the
command for the (i + 1)-th step of that segment, so its last pose is the segment's end
exactly. See `protocol` for what each test does and why.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.errors import InvalidInputError
from pipeline.evaluate import protocol as P
from pipeline.grasp import pregrasp_pose
from pipeline.sim import constants as C

VERSION = 2

_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True, eq=False)
class Segment:
    """A piece of the commanded trajectory.

    name          : phase name ("approach", "close", "lift", "lift_settle", ...)
    test          : the test it belongs to ("lift", "rotate", "shake") or None
    base_from_tcp : (n, 4, 4) float64, one commanded tcp pose per physics step
    joints, joint_velocities : (n, 7) float64 or None: a segment the arm executes in
                    joint space (`arm_shake`), its planned joints and their rates, which
                    put the tcp at base_from_tcp; None: the tcp pose is the command
    positions     : (n, 3) float64, the same poses in PyBullet's form (derived) ...
    quaternions   : (n, 4) float64, ... xyzw: converted once here, not every tick
    """

    name: str
    test: str | None
    base_from_tcp: np.ndarray
    joints: np.ndarray | None = None
    joint_velocities: np.ndarray | None = None
    positions: np.ndarray = field(init=False)
    quaternions: np.ndarray = field(init=False)

    def __post_init__(self):
        T = np.ascontiguousarray(self.base_from_tcp, dtype=np.float64)
        T.setflags(write=False)
        object.__setattr__(self, "base_from_tcp", T)
        object.__setattr__(self, "positions", T[:, :3, 3].copy())
        object.__setattr__(self, "quaternions", Rotation.from_matrix(T[:, :3, :3]).as_quat())
        if (self.joints is None) != (self.joint_velocities is None):
            raise InvalidInputError("a segment has both joints and joint_velocities, or neither")
        for name in ("joints", "joint_velocities"):
            a = getattr(self, name)
            if a is not None:
                a = np.ascontiguousarray(a, dtype=np.float64)
                if a.shape != (len(T), C.N_ARM_JOINTS):
                    raise InvalidInputError(f"Segment.{name} must be ({len(T)}, 7), got {a.shape}")
                a.setflags(write=False)
                object.__setattr__(self, name, a)

    @property
    def n_steps(self) -> int:
        return len(self.base_from_tcp)


def _steps(duration: float, hz: float) -> int:
    return max(1, int(round(duration * hz)))


def hold(base_from_tcp: np.ndarray, duration: float, hz: float = C.PHYSICS_HZ) -> np.ndarray:
    """(n, 4, 4): the pose repeated for `duration` s."""
    return np.repeat(np.asarray(base_from_tcp, np.float64)[None], _steps(duration, hz), axis=0)


def linear_path(start: np.ndarray, end_position, speed: float, hz: float = C.PHYSICS_HZ) -> np.ndarray:
    """(n, 4, 4): the start pose translated in a straight line to `end_position` ((3,))
    at constant `speed` (m/s), orientation kept."""
    start = np.asarray(start, np.float64)
    delta = np.asarray(end_position, np.float64) - start[:3, 3]
    n = _steps(np.linalg.norm(delta) / speed, hz)
    s = np.arange(1, n + 1) / n
    out = np.repeat(start[None], n, axis=0)
    out[:, :3, 3] = start[:3, 3] + s[:, None] * delta
    return out


def rotation_path(start: np.ndarray, axis, angles_deg, speed_deg: float,
                  hz: float = C.PHYSICS_HZ) -> np.ndarray:
    """(n, 4, 4): the start pose turned about the base-frame `axis` ((3,) unit) through
    its own origin, from 0 through each of `angles_deg` in turn at `speed_deg` (deg/s).
    The origin (the grasp centre) stays where it is."""
    start = np.asarray(start, np.float64)
    angles, previous = [], 0.0
    for target in angles_deg:
        n = _steps(abs(target - previous) / speed_deg, hz)
        angles.append(previous + (target - previous) * np.arange(1, n + 1) / n)
        previous = target
    theta = np.radians(np.concatenate(angles))
    R = Rotation.from_rotvec(theta[:, None] * np.asarray(axis, np.float64)[None]).as_matrix()
    out = np.repeat(start[None], len(theta), axis=0)
    out[:, :3, :3] = R @ start[:3, :3]
    return out


def shake_path(start: np.ndarray, direction, amplitude: float, omega: float, cycles: int,
               hz: float = C.PHYSICS_HZ) -> np.ndarray:
    """(n, 4, 4): x(t) = A (1 - cos wt) along the base-frame `direction` ((3,) unit) for
    `cycles` periods; starts and ends at the start pose, at rest."""
    start = np.asarray(start, np.float64)
    n = _steps(cycles * 2.0 * np.pi / omega, hz)
    phase = 2.0 * np.pi * cycles * np.arange(1, n + 1) / n  # = w t, ending on a whole period
    x = amplitude * (1.0 - np.cos(phase))
    out = np.repeat(start[None], n, axis=0)
    out[:, :3, 3] = start[:3, 3] + x[:, None] * np.asarray(direction, np.float64)[None]
    return out


def rotation_axis(base_from_tcp: np.ndarray) -> np.ndarray:
    """(3,) unit: the horizontal axis perpendicular to the tcp's closing direction (x).

    up × x, so its sign follows finger a's side. When the closing direction is vertical
    every horizontal axis is perpendicular to it; the approach's horizontal direction is
    taken then (it is horizontal itself, since approach ⟂ closing).
    """
    x, z = base_from_tcp[:3, 0], base_from_tcp[:3, 2]
    a = np.cross(_UP, x)
    if np.linalg.norm(a) < 1e-6:
        a = z - np.dot(z, _UP) * _UP
    return a / np.linalg.norm(a)


def _radial(base_from_tcp: np.ndarray) -> np.ndarray:
    """(3,) unit: horizontal, from the robot base's vertical axis out to the tcp."""
    r = np.array([base_from_tcp[0, 3], base_from_tcp[1, 3], 0.0])
    n = np.linalg.norm(r)
    return r / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])


def yaw_to_line(axis: np.ndarray, line: np.ndarray) -> float:
    """Signed angle (deg) in (-90, 90] about base z that turns the horizontal `axis` ((3,))
    onto the line through `line` ((3,) horizontal), either way along it."""
    phi = np.degrees(np.arctan2(np.cross(axis, line)[2], np.dot(axis, line)))
    # the line has two directions; rounded so that a quarter turn is a tie, not noise
    phi = round(float((phi + 90.0) % 180.0 - 90.0), 9)
    return 90.0 if phi == -90.0 else phi + 0.0  # (+ 0.0: no -0.0)


@dataclass(frozen=True)
class Wrist:
    """The arm's last joint (A7) at the grasp, which turns a hand about its approach:
    angle, lower, upper (rad). The presentation yaws are chosen to keep it in range."""

    angle: float
    lower: float
    upper: float


def _either_way(yaw: float) -> list[float]:
    """The yaws in [-180, 180] that turn an axis onto the same line as `yaw` does."""
    return [y for y in (yaw, yaw - 180.0, yaw + 180.0) if -180.0 <= y <= 180.0]


def presentation_yaws(base_from_tcp: np.ndarray, wrist: Wrist | None = None) -> tuple[float, float]:
    """(rotate, shake): the yaws (deg, about the vertical through the grasp centre) that
    present the lifted grasp `base_from_tcp` to the rotate test and then to the shake test.

    This is our reading of the paper's "move the manipulator to be in 90-90
    configuration and rotate": the hand is first turned to where the arm can do the
    test. The rotation axis (horizontal, perpendicular to the closing direction) is
    the approach itself for a side grasp: the ±90° turn is a roll of the wrist (A7),
    which the arm does wherever it is, so a side grasp is not turned. For a grasp from
    above (approach within PRESENT_TILT_DEG of vertical) the turn is a tilt of the
    tool: the hand yaws until the axis points radially from the robot's base, so the
    tool tilts sideways; about a tangential axis the iiwa cannot tilt it (pointing the
    tool 90° towards and away from the base at one point needs the wrist beyond its reach
    and folded past the elbow limit). Before shaking, the hand yaws until the same axis
    (the shake direction) is tangential: the protocol's default shake, which the floating
    gripper runs. The arm plans its own (`arm_shake`): no direction gives it the shake's
    1.6 m/s over 0.5 m, and the fastest it has are 10-30° off the tangent, towards its
    base. A yaw about the vertical through the grasp centre barely loads the grasp. Both
    modes run the same trajectory up to the shake, so the floating gripper turns too.

    An axis is a line, so a yaw can go either way round (φ or φ ∓ 180°). Without
    `wrist` the shortest turns are taken. With it, the turns that keep A7 inside its
    range (a yaw ψ turns A7 by about ψ · (approach · up): all of it for a vertical
    approach, none for a horizontal one): the shortest of those at least
    WRIST_MARGIN_DEG inside, else the one furthest inside.
    """
    axis = rotation_axis(base_from_tcp)
    radial = _radial(base_from_tcp)
    tangential = np.cross(_UP, radial)
    share = float(np.dot(base_from_tcp[:3, 2], _UP))  # A7 turns by yaw * share
    from_above = abs(share) >= np.cos(np.radians(P.PRESENT_TILT_DEG))
    rotate_options = _either_way(yaw_to_line(axis, radial)) if from_above else [0.0]
    candidates = []
    for rotate in rotate_options:
        for shake in _either_way(yaw_to_line(_yawed_axis(axis, rotate), tangential)):
            if wrist is None:
                room = 0.0
            else:
                a1 = wrist.angle + np.radians(rotate) * share
                a2 = a1 + np.radians(shake) * share
                room = np.degrees(min(min(a - wrist.lower, wrist.upper - a) for a in (wrist.angle, a1, a2)))
            candidates.append((room, abs(rotate) + abs(shake), rotate, shake))
    inside = [c for c in candidates if wrist is None or c[0] >= P.WRIST_MARGIN_DEG]
    # min/max keep the first of equals: the shorter way round first, ties to the + way
    best = min(inside, key=lambda c: c[1]) if inside else max(candidates, key=lambda c: c[0])
    return best[2], best[3]


def _yawed_axis(axis: np.ndarray, yaw_deg: float) -> np.ndarray:
    return Rotation.from_rotvec(np.radians(yaw_deg) * _UP).apply(axis)


def shake_direction(base_from_tcp: np.ndarray) -> np.ndarray:
    """(3,) unit: horizontal, perpendicular to the closing direction (the rotation axis up
    to sign), signed so that the far end of the 2A excursion is the nearer of the two to
    the robot's base axis (the arm's reach; the floating gripper does not care). Ties keep
    the rotation axis's sign. The default shake's; the arm plans its own (`arm_shake`),
    preferring this one among equally fast."""
    d = rotation_axis(base_from_tcp)
    p = np.array([base_from_tcp[0, 3], base_from_tcp[1, 3], 0.0])
    reach = 2.0 * P.SHAKE_AMPLITUDE
    if np.linalg.norm(p + reach * d) > np.linalg.norm(p - reach * d) + 1e-6:
        d = -d
    return d


def protocol_trajectory(base_from_tcp: np.ndarray, hz: float = C.PHYSICS_HZ,
                        wrist: Wrist | None = None) -> tuple[Segment, ...]:
    """The trial's commanded tcp trajectory for the grasp `base_from_tcp` ((4, 4));
    `wrist`: the arm's A7 at the grasp, if known (see `presentation_yaws`).

    Segments, in order (a presentation yaw of 0 deg has no segment):
    approach (pre-grasp -> grasp), close (hold), lift, lift_settle, rotate_present (yaw),
    rotate (0 -> +90 -> -90 -> 0 deg), rotate_settle, shake_present (yaw), shake,
    shake_settle.
    """
    grasp = np.asarray(base_from_tcp, np.float64)
    if grasp.shape != (4, 4) or not np.isfinite(grasp).all():
        raise InvalidInputError("base_from_tcp must be a finite (4, 4) transform")
    R = grasp[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise InvalidInputError("base_from_tcp must be a rigid transform (orthonormal rotation)")
    pre = pregrasp_pose(grasp, P.PREGRASP_DISTANCE)
    approach = linear_path(pre, grasp[:3, 3], P.APPROACH_SPEED, hz)
    lifted = grasp.copy()
    lifted[2, 3] += P.LIFT_HEIGHT
    lift = linear_path(grasp, lifted[:3, 3], P.LIFT_SPEED, hz)
    yaw_rotate, yaw_shake = presentation_yaws(lifted, wrist)
    segments = [
        Segment("approach", None, approach),
        Segment("close", None, hold(grasp, P.CLOSE_DURATION, hz)),
        Segment("lift", "lift", lift),
        Segment("lift_settle", "lift", hold(lifted, P.SETTLE_DURATION, hz)),
    ]
    current = lifted
    if abs(yaw_rotate) > 1e-9:
        present = rotation_path(current, _UP, [yaw_rotate], P.PRESENT_SPEED_DEG, hz)
        segments.append(Segment("rotate_present", "rotate", present))
        current = present[-1]
    rotate = rotation_path(current, rotation_axis(current), P.ROTATE_ANGLES_DEG, P.ROTATE_SPEED_DEG, hz)
    current = rotate[-1]
    segments += [Segment("rotate", "rotate", rotate),
                 Segment("rotate_settle", "rotate", hold(current, P.SETTLE_DURATION, hz))]
    if abs(yaw_shake) > 1e-9:
        present = rotation_path(current, _UP, [yaw_shake], P.PRESENT_SPEED_DEG, hz)
        segments.append(Segment("shake_present", "shake", present))
        current = present[-1]
    shake = shake_path(current, shake_direction(current), P.SHAKE_AMPLITUDE, P.SHAKE_OMEGA,
                       P.SHAKE_CYCLES, hz)
    segments += [Segment("shake", "shake", shake),
                 Segment("shake_settle", "shake", hold(shake[-1], P.SETTLE_DURATION, hz))]
    return tuple(segments)


PHASES = ("approach", "close", "lift", "lift_settle", "rotate_present", "rotate", "rotate_settle",
          "shake_present", "shake", "shake_settle")
