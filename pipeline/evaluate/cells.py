"""The two robot modes of a trial: a cell (one PyBullet client) and a driver for its tcp.

- `arm`: the robot cell of `pipeline.sim.Scene` (table, iiwa + PG 70, object). The tcp
  trajectory is followed through IK every physics step (`pipeline.sim.motion.track_ik`,
  seeded from the current joints) under joint position control, with the iiwa 14's
  joint speed and torque limits, so what the hand does is what the arm can do; the
  trial records how far that is from what was commanded. The shake test is the
  exception: the protocol's shake is faster than the iiwa, and tracking it step by step
  saturated the joints and shook the object far harder than the protocol does, so the
  driver plans it in joint space when it starts (`ArmDriver.plan_shake`, `arm_shake`)
  and executes the plan's joints directly.
- `floating`: table, object and the gripper alone on a fixed constraint
  (`pipeline.sim.floating`) driven along the same tcp trajectory (the protocol's shake
  included, at its full speed), to judge the grasp without the arm's limits. The
  constraint follows a moving target 4 steps late (17 ms, PyBullet's multibody
  constraint correction; 0.5 % of the shake's amplitude).

In both the jaws are coupled as on the real PG 70 (`pipeline.sim.jaws`).

A driver has `name`, `hand` (RobotHandles with the finger joints), `command(position,
orientation)` (the tcp pose for the next step, PyBullet's form: it runs every tick),
`pose()` (the tcp now, same form) and `joints()`; the arm's also `command_joints(q, dq)`
and `plan_shake(start, default_yaw_deg, default_sign)`. Each cell owns its client and
disconnects it on exit.
"""

from __future__ import annotations

import contextlib
import logging
from dataclasses import dataclass

import numpy as np

from pipeline.errors import InvalidInputError
from pipeline.evaluate import protocol as P
from pipeline.evaluate.arm_shake import ArmShake, plan_arm_shake
from pipeline.evaluate.trajectory import Wrist
from pipeline.grasp import pregrasp_pose
from pipeline.sim import constants as C
from pipeline.sim import quiet_pybullet
from pipeline.sim import floating as F
from pipeline.sim import jaws
from pipeline.sim import gripper as G
from pipeline.sim import motion as M
from pipeline.sim import robot as R
from pipeline.sim.body import ConvexParts, ObjectBody, create_object_body
from pipeline.sim.scene import Scene, add_table
from pipeline.sim.transforms import rotation_angle
from pipeline.types import Mesh

log = logging.getLogger(__name__)

VERSION = 2

_ARM_MAX_VELOCITY = np.radians(P.ARM_MAX_JOINT_VELOCITY_DEG)
_ARM_MAX_TORQUE = np.asarray(P.ARM_MAX_JOINT_TORQUE, dtype=np.float64)


@dataclass(frozen=True)
class Cell:
    """A trial's world: client id, table body id, the object, the robot driver, and
    (arm mode) the arm's wrist at the grasp, which the trajectory's presentation uses."""

    client: int
    table: int
    object: ObjectBody
    robot: object
    wrist: Wrist | None = None


class ArmDriver:
    """The iiwa's tcp following a commanded trajectory through per-step IK."""

    name = "arm"

    def __init__(self, client: int, robot: R.RobotHandles, start_joints: np.ndarray):
        self.client, self.hand = client, robot
        self._tcp_link = robot.link("tcp")
        R.set_arm_joints(client, robot, start_joints)
        M.set_velocity_limits(client, robot, _ARM_MAX_VELOCITY)
        self._previous = np.asarray(start_joints, dtype=np.float64)
        # the posture IK keeps (in the null space): the one the trial starts from
        self._rest = self._previous.copy()
        M.command_arm(client, robot, self._previous, max_velocity=_ARM_MAX_VELOCITY,
                      max_torque=_ARM_MAX_TORQUE)

    def command(self, position, orientation) -> None:
        """Aim for the tcp pose (PyBullet form) at the next step."""
        q = M.track_ik(self.client, self.hand, position, orientation, self._tcp_link, self._rest)
        # feed-forward the joint path's own velocity, so the position loop only corrects
        # (pure position control lags a moving target by several steps)
        velocity = np.clip((q - self._previous) * C.PHYSICS_HZ, -_ARM_MAX_VELOCITY, _ARM_MAX_VELOCITY)
        self._previous = q
        M.command_arm(self.client, self.hand, q, max_velocity=_ARM_MAX_VELOCITY,
                      max_torque=_ARM_MAX_TORQUE, velocities=velocity,
                      position_gain=P.ARM_POSITION_GAIN)

    def command_joints(self, joints, velocities) -> None:
        """Move to the planned joints ((7,) rad) in the next step at `velocities` ((7,)
        rad/s, the step's own rate: (joints - last joints) * hz): a planned joint path, no IK.

        The motor's target position is the last planned sample, where the joints should
        be now: PyBullet's position motor asks for velocity target + gain * (target
        position - position) / dt, so with the next sample as the target the step's
        displacement would count twice (1.3x the velocity at gain 0.3) and every change
        of acceleration would overshoot (by 15-30 % at the shake's start). So the feed-
        forward carries the motion and the position term only corrects the lag."""
        M.command_arm(self.client, self.hand, self._previous, max_velocity=_ARM_MAX_VELOCITY,
                      max_torque=_ARM_MAX_TORQUE, velocities=velocities,
                      position_gain=P.ARM_POSITION_GAIN)
        self._previous = np.asarray(joints, dtype=np.float64)

    def plan_shake(self, start: np.ndarray, default_yaw_deg: float, default_sign: float) -> ArmShake:
        """The shake test planned from the arm's last commanded joints, the tcp at rest at
        `start` ((4, 4)); the protocol's default shake (the floating gripper's) turns by
        `default_yaw_deg` and shakes along `default_sign` x the turned rotation axis, which
        the plan prefers among equally fast (`arm_shake.plan_arm_shake`)."""
        return plan_arm_shake(M.arm_chain(), self._previous, start, self.hand.lower, self.hand.upper,
                              default_yaw_deg=default_yaw_deg, default_sign=default_sign,
                              dynamics=self._inverse_dynamics)

    def _inverse_dynamics(self, q, dq, ddq) -> np.ndarray:
        """(7,) arm torques (Nm) for joints, rates, accelerations ((7,) each), the fingers as
        they are now and still. PyBullet's inverse-dynamics tree: the simulation's state is
        not touched."""
        import pybullet as pb

        hand = self.hand
        positions = [s[0] for s in pb.getJointStates(hand.body, hand.movable, physicsClientId=self.client)]
        velocities, accelerations = [0.0] * len(positions), [0.0] * len(positions)
        arm = [hand.movable.index(j) for j in hand.arm_joints]
        for k, i in enumerate(arm):
            positions[i], velocities[i], accelerations[i] = float(q[k]), float(dq[k]), float(ddq[k])
        tau = pb.calculateInverseDynamics(hand.body, positions, velocities, accelerations,
                                          physicsClientId=self.client)
        return np.array([tau[i] for i in arm])

    def pose(self) -> tuple:
        """The tcp now, PyBullet's (position, xyzw), by forward kinematics."""
        import pybullet as pb

        state = pb.getLinkState(self.hand.body, self._tcp_link, computeForwardKinematics=True,
                                physicsClientId=self.client)
        return state[4], state[5]

    def joints(self) -> np.ndarray:
        return R.arm_joints(self.client, self.hand)


class FloatingDriver:
    """The gripper alone, its tcp pulled along the commanded trajectory by a constraint."""

    name = "floating"

    def __init__(self, client: int, base_from_tcp: np.ndarray, opening: float = C.GRIPPER_STROKE):
        self.client = client
        self._gripper = F.load_floating_gripper(client, base_from_tcp, max_force=P.FLOATING_MAX_FORCE,
                                                opening=opening)
        self.hand = self._gripper.hand
        jaws.couple_fingers(client, self.hand)

    def command(self, position, orientation) -> None:
        """Aim for the tcp pose (PyBullet form) at the next step."""
        F.drive_tcp(self.client, self._gripper, position, orientation, P.FLOATING_MAX_FORCE)

    def pose(self) -> tuple:
        """The tcp now, PyBullet's (position, xyzw)."""
        return F.tcp_pose(self.client, self._gripper)

    def joints(self) -> np.ndarray:
        return np.zeros(0)


@contextlib.contextmanager
def floating_cell(mesh: Mesh, base_from_object: np.ndarray, base_from_tcp: np.ndarray, *,
                  convex_parts: ConvexParts, density: float, opening: float = C.GRIPPER_STROKE):
    """Table, object and floating gripper (tcp at the pre-grasp, fingers `opening` apart) in a new
    DIRECT client, with the physics of `pipeline.sim` (DESIGN §1.1); yields a Cell."""
    pb = quiet_pybullet()  # the process's first pybullet import may be this one

    client = pb.connect(pb.DIRECT)
    try:
        pb.setPhysicsEngineParameter(fixedTimeStep=1.0 / C.PHYSICS_HZ,
                                     numSolverIterations=C.SOLVER_ITERATIONS, physicsClientId=client)
        pb.setGravity(0.0, 0.0, C.GRAVITY, physicsClientId=client)
        table = add_table(client)
        obj = create_object_body(client, mesh, base_from_object, parts=convex_parts, density=density)
        driver = FloatingDriver(client, pregrasp_pose(base_from_tcp, P.PREGRASP_DISTANCE), opening)
        yield Cell(client=client, table=table, object=obj, robot=driver)
    finally:
        pb.disconnect(physicsClientId=client)


class Unreachable(Exception):
    """The arm cannot put the tcp at the pre-grasp or the grasp (a result, not an error)."""


def _start_joints(scene: Scene, base_from_target: np.ndarray, joints, rest, what: str) -> np.ndarray:
    """(7,) joints for a start pose: the caller's (checked by FK) or solved here."""
    if joints is None:
        kw = {} if rest is None else {"rest": rest}
        sol = R.solve_ik(scene.client, scene.robot, base_from_target, frame="tcp", **kw)
        if not sol.reached:
            raise Unreachable(f"{what}: IK misses by {1e3 * sol.position_error:.1f} mm, "
                              f"{np.degrees(sol.rotation_error):.1f} deg")
        return sol.joints
    joints = np.asarray(joints, dtype=np.float64)
    if joints.shape != (C.N_ARM_JOINTS,) or not np.isfinite(joints).all():
        raise InvalidInputError(
            f"arm_joints_{what} must be 7 finite joint angles, got shape {joints.shape}")
    saved = R.arm_joints(scene.client, scene.robot)
    R.set_arm_joints(scene.client, scene.robot, joints)
    reached = R.link_pose(scene.client, scene.robot, "tcp")
    R.set_arm_joints(scene.client, scene.robot, saved)
    e_pos = float(np.linalg.norm(reached[:3, 3] - base_from_target[:3, 3]))
    e_rot = np.degrees(rotation_angle(reached[:3, :3], base_from_target[:3, :3]))
    if e_pos > P.ARM_START_TOLERANCE or e_rot > P.ARM_START_ROTATION_TOLERANCE_DEG:
        raise InvalidInputError(
            f"arm_joints_{what} put the tcp {1e3 * e_pos:.1f} mm, {e_rot:.1f} deg away from the "
            f"{what} pose; they must be an IK solution of it")
    return joints


def _wrist(robot: R.RobotHandles, joints: np.ndarray) -> Wrist:
    return Wrist(angle=float(joints[-1]), lower=float(robot.lower[-1]), upper=float(robot.upper[-1]))


def grasp_wrist(base_from_tcp: np.ndarray, joints_grasp=None) -> Wrist | None:
    """The arm's wrist at the grasp, for a trial without the arm (floating mode), found
    exactly as `arm_cell` finds it (the caller's joints checked by FK, or IK), so both
    modes run the same trajectory; None when the arm cannot reach the grasp."""
    with Scene(None) as scene:
        try:
            return _wrist(scene.robot, _start_joints(scene, base_from_tcp, joints_grasp, None, "grasp"))
        except Unreachable:
            return None


@contextlib.contextmanager
def arm_cell(mesh: Mesh, base_from_object: np.ndarray, base_from_tcp: np.ndarray, *,
             convex_parts: ConvexParts, density: float, joints_pregrasp=None, joints_grasp=None,
             opening: float = C.GRIPPER_STROKE):
    """The Scene with the arm at the pre-grasp (fingers `opening` apart), driven by an ArmDriver;
    yields a Cell. Raises Unreachable when IK cannot reach the pre-grasp or the grasp."""
    with Scene(mesh, base_from_object=base_from_object, convex_parts=convex_parts,
               density=density) as scene:
        pre = pregrasp_pose(base_from_tcp, P.PREGRASP_DISTANCE)
        q_grasp = _start_joints(scene, base_from_tcp, joints_grasp, None, "grasp")
        # the pre-grasp posture near the grasp's, so the approach is a short joint motion
        q_pre = _start_joints(scene, pre, joints_pregrasp, q_grasp, "pregrasp")
        G.set_opening(scene.client, scene.robot, opening)
        jaws.couple_fingers(scene.client, scene.robot)
        driver = ArmDriver(scene.client, scene.robot, q_pre)
        yield Cell(client=scene.client, table=scene.table, object=scene.object, robot=driver,
                   wrist=_wrist(scene.robot, q_grasp))
