"""One grasp trial: run the commanded trajectory in a cell and judge each test.

The loop is the same for both robot modes (see `cells`): every physics step the driver
gets the next commanded tcp pose, the world steps, and the step is checked (tracking
error, robot-table contact, fingers on the object during a test). At the end of closing
the finger contacts are taken; at the end of each test (after its settle) "held" is
judged and the slip measured; a trial stops at its first failure.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from pipeline.evaluate import contacts as K
from pipeline.evaluate import protocol as P
from pipeline.evaluate.cells import Cell
from pipeline.evaluate.outcome import TrialOutcome, Trajectory
from pipeline.evaluate.trajectory import Segment
from pipeline.sim import constants as C
from pipeline.sim import gripper as G
from pipeline.sim.body import object_pose
from pipeline.sim.transforms import from_pose, invert, transform_points
from pipeline.types import Mesh

log = logging.getLogger(__name__)


class _Recorder:
    """Samples the world every `every` steps (and on demand) into plain lists."""

    def __init__(self, cell: Cell, phase_names: tuple[str, ...], every: int):
        self.cell, self.every, self.names = cell, every, phase_names
        self.rows: list[tuple] = []

    def sample(self, step: int, phase: str, base_from_tcp: np.ndarray) -> None:
        c = self.cell
        self.rows.append((
            step / C.PHYSICS_HZ,
            object_pose(c.client, c.object),
            base_from_tcp,
            G.opening(c.client, c.robot.hand),
            self.names.index(phase),
            c.robot.joints(),
        ))

    def trajectory(self) -> Trajectory:
        if not self.rows:
            return Trajectory.empty()
        cols = list(zip(*self.rows))
        return Trajectory(times=np.array(cols[0]), base_from_object=np.array(cols[1]),
                          base_from_tcp=np.array(cols[2]), opening=np.array(cols[3]),
                          phase=np.array(cols[4]), arm_joints=np.array(cols[5]),
                          phase_names=self.names)


def _tcp_from_object(cell: Cell, base_from_tcp: np.ndarray) -> np.ndarray:
    return invert(base_from_tcp) @ object_pose(cell.client, cell.object)


@dataclass(frozen=True)
class _SegmentRun:
    """What one segment did: steps run, worst tracking error, robot-table contact
    steps, whether the object left the hand, and the tcp at its end ((4, 4))."""

    steps: int
    worst_mm: float
    worst_deg: float
    table_steps: int
    dropped: bool
    base_from_tcp: np.ndarray


def _run_segment(cell: Cell, seg: Segment, step: int, recorder: _Recorder) -> _SegmentRun:
    """Step through `seg` from global step `step`: command, step, check, record."""
    import pybullet as pb

    client, hand, driver = cell.client, cell.robot.hand, cell.robot
    grace = int(round(P.DROP_GRACE * C.PHYSICS_HZ))
    worst_m, worst_dot = 0.0, 1.0  # largest position error, smallest |<q_cmd, q>|
    table_steps = untouched = n = 0
    dropped = False
    actual = driver.pose()
    for position, orientation in zip(seg.positions.tolist(), seg.quaternions.tolist()):
        driver.command(position, orientation)
        pb.stepSimulation(physicsClientId=client)
        n += 1
        actual = driver.pose()
        worst_m = max(worst_m, math.dist(actual[0], position))
        worst_dot = min(worst_dot, abs(sum(a * b for a, b in zip(actual[1], orientation))))
        if K.touching(client, hand.body, cell.table):
            table_steps += 1
        if (step + n) % recorder.every == 0:
            recorder.sample(step + n, seg.name, from_pose(*actual))
        if seg.test is not None:
            touched = K.fingers_touching(client, hand, cell.object.body).any()
            untouched = 0 if touched else untouched + 1
            if untouched >= grace:  # gone from the hand: it cannot come back
                dropped = True
                break
    base_from_tcp = from_pose(*actual)
    if (step + n) % recorder.every:
        recorder.sample(step + n, seg.name, base_from_tcp)  # every segment's end is on record
    return _SegmentRun(steps=n, worst_mm=1e3 * worst_m,
                       worst_deg=math.degrees(2.0 * math.acos(min(1.0, worst_dot))),
                       table_steps=table_steps, dropped=dropped, base_from_tcp=base_from_tcp)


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


def run_trial(cell: Cell, mesh: Mesh, segments: tuple[Segment, ...], *,
              footprint: np.ndarray | None, record_every: int) -> TrialOutcome:
    """Run `segments` in `cell` on the true object `mesh` (object frame); see the module
    docstring. `footprint`: (n,) bool over `mesh` vertices or None."""
    wall_start = time.perf_counter()
    client, hand, driver = cell.client, cell.robot.hand, cell.robot
    recorder = _Recorder(cell, tuple(s.name for s in segments), record_every)
    verdicts = {test: False for test in P.TESTS}
    slip, tracking, table_steps = {}, {}, {}
    failure, grip, step = None, None, 0
    G.command_open(client, hand, C.GRIPPER_STROKE)
    recorder.sample(step, segments[0].name, from_pose(*driver.pose()))
    for i, seg in enumerate(segments):
        if seg.name == "close":
            G.command_grip(client, hand, P.GRIP_FORCE, P.GRIP_SPEED)
        run = _run_segment(cell, seg, step, recorder)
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
        slip=slip, tracking=tracking, table_contact_steps=table_steps,
        sim_seconds=step / C.PHYSICS_HZ,
        wall_seconds=time.perf_counter() - wall_start,
        protocol=P.protocol_dict(),
        trajectory=recorder.trajectory(),
    )
    log.info("%s trial: lift %s rotate %s shake %s part %s (%s); %.1f s simulated in %.2f s",
             driver.name, outcome.lift, outcome.rotate, outcome.shake, outcome.part,
             failure or "held", outcome.sim_seconds, outcome.wall_seconds)
    return outcome
