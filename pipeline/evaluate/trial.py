"""One grasp trial: run the commanded trajectory in a cell and judge each test.

The loop is the same for both robot modes (see `cells`): every physics step the driver
gets the next commanded tcp pose (or, for a segment planned in joint space, the next
joints), the world steps, and the step is checked (tracking error, robot-table contact,
fingers on the object during a test). At the end of closing the finger contacts are
taken; at the end of each test (after its settle) "held" is judged and the slip
measured; a trial stops at its first failure.

When the shake test begins the arm replaces the protocol's default shake segments by
its own plan (`arm_shake`: what the iiwa can do, never faster than the protocol); the
shake each trial actually ran, commanded and achieved (the tcp's peak speed and
acceleration, from its positions at every physics step), is its `shake_motion`.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.evaluate import contacts as K
from pipeline.evaluate import protocol as P
from pipeline.evaluate.cells import Cell
from pipeline.evaluate.outcome import TrialOutcome, Trajectory
from pipeline.evaluate.trajectory import Segment, rotation_axis
from pipeline.sim import constants as C
from pipeline.sim import gripper as G
from pipeline.sim.body import object_pose
from pipeline.sim.transforms import from_pose, invert, transform_points
from pipeline.types import Mesh

log = logging.getLogger(__name__)

VERSION = 2


class _Recorder:
    """Samples the world every `every` steps (and on demand) into plain lists: poses as
    PyBullet gives them, turned into matrices once, at the end (the same numbers as
    `object_pose` and `from_pose` per sample, without a Rotation per sample)."""

    def __init__(self, cell: Cell, phase_names: tuple[str, ...], every: int):
        self.cell, self.every, self.names = cell, every, phase_names
        self.rows: list[tuple] = []

    def sample(self, step: int, phase: str, tcp_pose: tuple) -> None:
        """Record the world now; `tcp_pose`: the tcp, PyBullet's (position, xyzw)."""
        import pybullet as pb

        c = self.cell
        self.rows.append((
            step / C.PHYSICS_HZ,
            pb.getBasePositionAndOrientation(c.object.body, physicsClientId=c.client),
            tcp_pose,
            G.opening(c.client, c.robot.hand),
            self.names.index(phase),
            c.robot.joints(),
        ))

    def trajectory(self) -> Trajectory:
        if not self.rows:
            return Trajectory.empty()
        cols = list(zip(*self.rows))
        com_from_object = self.cell.object.com_from_object
        return Trajectory(times=np.array(cols[0]),
                          base_from_object=np.array([T @ com_from_object for T in _matrices(cols[1])]),
                          base_from_tcp=_matrices(cols[2]), opening=np.array(cols[3]),
                          phase=np.array(cols[4]), arm_joints=np.array(cols[5]),
                          phase_names=self.names)


def _matrices(poses) -> np.ndarray:
    """(n, 4, 4) from PyBullet (position, xyzw) pairs: `from_pose` of each."""
    out = np.repeat(np.eye(4)[None], len(poses), axis=0)
    out[:, :3, :3] = Rotation.from_quat(np.array([q for _, q in poses], dtype=np.float64)).as_matrix()
    out[:, :3, 3] = [p for p, _ in poses]
    return out


def _tcp_from_object(cell: Cell, base_from_tcp: np.ndarray) -> np.ndarray:
    return invert(base_from_tcp) @ object_pose(cell.client, cell.object)


@dataclass(frozen=True)
class _SegmentRun:
    """What one segment did: steps run, worst tracking error, robot-table contact
    steps, whether the object left the hand, the tcp at its end ((4, 4)), and the tcp's
    peak speed (m/s) and acceleration (m/s^2) over the segment, from its positions at
    consecutive steps (measured for the shake only, else 0)."""

    steps: int
    worst_mm: float
    worst_deg: float
    table_steps: int
    dropped: bool
    base_from_tcp: np.ndarray
    peak_speed: float = 0.0
    peak_acceleration: float = 0.0


def _run_segment(cell: Cell, seg: Segment, step: int, recorder: _Recorder) -> _SegmentRun:
    """Step through `seg` from global step `step`: command, step, check, record."""
    import pybullet as pb

    client, hand, driver = cell.client, cell.robot.hand, cell.robot
    body, table = cell.object.body, cell.table
    grace = int(round(P.DROP_GRACE * C.PHYSICS_HZ))
    worst_m, worst_dot = 0.0, 1.0  # largest position error, smallest |<q_cmd, q>|
    table_steps = untouched = n = 0
    dropped = False
    actual = driver.pose()
    measure = seg.name == "shake"
    hz = float(C.PHYSICS_HZ)
    peak_v = peak_a = 0.0
    before, last = None, actual[0]  # the tcp's positions two steps and one step back
    joints = (None,) * seg.n_steps if seg.joints is None else zip(seg.joints, seg.joint_velocities)
    for position, orientation, planned in zip(seg.positions.tolist(), seg.quaternions.tolist(), joints):
        if planned is None:
            driver.command(position, orientation)
        else:
            driver.command_joints(*planned)
        pb.stepSimulation(physicsClientId=client)
        n += 1
        actual = driver.pose()
        if measure:
            p = actual[0]
            peak_v = max(peak_v, math.dist(p, last) * hz)
            if before is not None:
                peak_a = max(peak_a, math.hypot(*(a - 2.0 * b + c for a, b, c in zip(p, last, before))) * hz * hz)
            before, last = last, p
        worst_m = max(worst_m, math.dist(actual[0], position))
        worst_dot = min(worst_dot, abs(sum(a * b for a, b in zip(actual[1], orientation))))
        touched, on_table = K.step_contacts(client, hand, body, table)  # one contact query
        if on_table:
            table_steps += 1
        if (step + n) % recorder.every == 0:
            recorder.sample(step + n, seg.name, actual)
        if seg.test is not None:
            untouched = 0 if touched else untouched + 1
            if untouched >= grace:  # gone from the hand: it cannot come back
                dropped = True
                break
    base_from_tcp = from_pose(*actual)
    if (step + n) % recorder.every:
        recorder.sample(step + n, seg.name, actual)  # every segment's end is on record
    return _SegmentRun(steps=n, worst_mm=1e3 * worst_m,
                       worst_deg=math.degrees(2.0 * math.acos(min(1.0, worst_dot))),
                       table_steps=table_steps, dropped=dropped, base_from_tcp=base_from_tcp,
                       peak_speed=peak_v, peak_acceleration=peak_a)


@dataclass(frozen=True)
class _Grip:
    """The grasp as closed: both fingers on the object?, contacts ((2, 3) object frame,
    NaN rows for none), their nearest mesh vertices ((2,) int64, -1 for none), the
    opening (m) and the slip reference tcp_from_object ((4, 4))."""

    both_touching: bool
    contacts_object: np.ndarray
    vertices: np.ndarray
    width: float
    tcp_from_object: np.ndarray


def _grip(cell: Cell, mesh: Mesh, base_from_tcp: np.ndarray) -> _Grip:
    client, hand, obj = cell.client, cell.robot.hand, cell.object
    object_from_base = invert(object_pose(client, obj))
    contacts_object = transform_points(object_from_base, K.finger_contacts(client, hand, obj.body))
    return _Grip(
        both_touching=bool(K.fingers_touching(client, hand, obj.body).all()),
        contacts_object=contacts_object,
        vertices=K.nearest_vertices(mesh.vertices, contacts_object),
        width=G.opening(client, hand),
        tcp_from_object=_tcp_from_object(cell, base_from_tcp),
    )


def _ends_test(segments: tuple[Segment, ...], i: int) -> bool:
    """Whether segment i is the last of its test (where "held" is judged)."""
    following = segments[i + 1].test if i + 1 < len(segments) else None
    return segments[i].test is not None and following != segments[i].test


def _nominal_shake(start: np.ndarray, segments: tuple[Segment, ...]) -> dict:
    """The shake_motion record of the protocol's own shake segments (the floating
    gripper's; the arm's plan prefers its yaw and sign), as `arm_shake` writes the arm's.
    `start`: the tcp before them ((4, 4))."""
    by_name = {seg.name: seg for seg in segments}
    yaw, presented = 0.0, start
    if "shake_present" in by_name:
        turn = by_name["shake_present"].base_from_tcp
        presented = turn[-1]
        # the way round from the turn's first step (a half turn reads as +-180 either way)
        yaw = abs(_yaw_deg(start, presented)) * (1.0 if _yaw_deg(start, turn[0]) >= 0.0 else -1.0)
    shake = by_name["shake"].base_from_tcp
    moved = shake[:, :3, 3] - presented[:3, 3]
    far = int(np.argmax(np.linalg.norm(moved, axis=1)))
    A = float(np.linalg.norm(moved[far])) / 2.0
    direction = moved[far] / (2.0 * A)
    omega = P.SHAKE_CYCLES * 2.0 * math.pi * C.PHYSICS_HZ / len(shake)
    return {"mode": "floating, cartesian", "amplitude_m": A, "cycles": P.SHAKE_CYCLES,
            "omega_rad_s": omega, "time_scale": omega / P.SHAKE_OMEGA,
            "peak_speed_m_s": A * omega, "peak_acceleration_m_s2": A * omega**2,
            "limited_by": "protocol", "direction": [float(v) for v in direction], "present_yaw_deg": yaw,
            "sign": 1.0 if float(direction @ rotation_axis(presented)) >= 0.0 else -1.0}


def _yaw_deg(start: np.ndarray, T: np.ndarray) -> float:
    """The yaw (deg, about base z) from `start`'s orientation to `T`'s."""
    R = T[:3, :3] @ start[:3, :3].T
    return float(np.degrees(np.arctan2(R[1, 0], R[0, 0])))


def run_trial(cell: Cell, mesh: Mesh, segments: tuple[Segment, ...], *,
              footprint: np.ndarray | None, record_every: int,
              phase_names: tuple[str, ...] | None = None, opening: float = C.GRIPPER_STROKE) -> TrialOutcome:
    """Run `segments` in `cell` on the true object `mesh` (object frame); see the module
    docstring. `footprint`: (n,) bool over `mesh` vertices or None; `phase_names`: the
    recorded trajectory's phase names (default the segments'; a driver that plans its own
    shake may add shake_present)."""
    wall_start = time.perf_counter()
    client, hand, driver = cell.client, cell.robot.hand, cell.robot
    names = tuple(s.name for s in segments) if phase_names is None else tuple(phase_names)
    recorder = _Recorder(cell, names, record_every)
    verdicts = {test: False for test in P.TESTS}
    slip, tracking, table_steps, shake_motion = {}, {}, {}, {}
    failure, grip, step = None, None, 0
    G.command_open(client, hand, opening)
    recorder.sample(step, segments[0].name, driver.pose())
    i = 0
    while i < len(segments):
        seg = segments[i]
        if seg.test == "shake" and not shake_motion:
            start = segments[i - 1].base_from_tcp[-1]  # the rotate test's end, at rest
            shake_motion = _nominal_shake(start, segments[i:])
            if hasattr(driver, "plan_shake"):  # the arm: its own shake, from where it is
                plan = driver.plan_shake(start, shake_motion["present_yaw_deg"], shake_motion["sign"])
                if plan.failure is not None:
                    mm, deg = K.slip(grip.tcp_from_object, _tcp_from_object(cell, from_pose(*driver.pose())))
                    slip["shake"] = {"mm": mm, "deg": deg}
                    failure = plan.failure
                    break
                segments = segments[:i] + plan.segments
                seg = segments[i]
                shake_motion = dict(plan.record)
        if seg.name == "close":
            G.command_grip(client, hand, P.GRIP_FORCE, P.GRIP_SPEED)
        run = _run_segment(cell, seg, step, recorder)
        if seg.name == "shake":
            shake_motion["achieved_peak_speed_m_s"] = run.peak_speed
            shake_motion["achieved_peak_acceleration_m_s2"] = run.peak_acceleration
        step += run.steps
        tracking[seg.name] = {"mm": run.worst_mm, "deg": run.worst_deg}
        table_steps[seg.name] = run.table_steps
        if seg.name == "close":
            grip = _grip(cell, mesh, run.base_from_tcp)
            if not grip.both_touching:
                failure = "missed"
                break
        if run.dropped or _ends_test(segments, i):
            held = not run.dropped and K.is_held(client, hand, cell.object.body, cell.table)
            mm, deg = K.slip(grip.tcp_from_object, _tcp_from_object(cell, run.base_from_tcp))
            slip[seg.test] = {"mm": mm, "deg": deg}
            verdicts[seg.test] = held
            if not held:
                failure = f"dropped during {seg.test}"
                break
        i += 1
    no_contacts = np.full((2, 3), np.nan), np.full(2, -1, dtype=np.int64)
    contacts_object, vertices = (grip.contacts_object, grip.vertices) if grip else no_contacts
    outcome = TrialOutcome(
        robot=driver.name,
        lift=verdicts["lift"], rotate=verdicts["rotate"], shake=verdicts["shake"],
        part=K.part_hit(footprint, vertices),
        failure=failure,
        contacts_object=contacts_object,
        contact_template_vertices=vertices,
        grip_width=grip.width if grip else math.nan,
        slip=slip, tracking=tracking, table_contact_steps=table_steps, shake_motion=shake_motion,
        sim_seconds=step / C.PHYSICS_HZ,
        wall_seconds=time.perf_counter() - wall_start,
        protocol=P.protocol_dict(),
        trajectory=recorder.trajectory(),
    )
    log.info("%s trial: lift %s rotate %s shake %s part %s (%s); %.1f s simulated in %.2f s",
             driver.name, outcome.lift, outcome.rotate, outcome.shake, outcome.part,
             failure or "held", outcome.sim_seconds, outcome.wall_seconds)
    return outcome
