"""Driving the arm along a Cartesian trajectory: IK each control tick, joint position control;
or along a joint path planned ahead (`ArmChain`, `follow_path`).

`solve_ik` (robot.py) is the checked query for a pose the robot must reach exactly; it
iterates and refines and costs milliseconds. A trajectory needs an answer every physics
step, close to the last one: `track_ik` is one damped least-squares step from the
current joints with a posture term in the task's null space (~0.1 ms). Its answer is
within ~0.1 mm of a pose one step ahead; the position controller's lag is larger, and
the trial records the tracking error it actually got.

Per-step tracking cannot know whether the motion ahead is one the arm can do: a
trajectory beyond the joints' speeds is followed with saturated joints, the tcp lagging
and then catching up with jerks far harsher than the trajectory's own. A motion that
must be executed faithfully (the shake test) is planned instead: `follow_path` turns a
Cartesian path (poses along a path parameter u) into a joint path q(u) and its tangent
dq/du, from the arm's current joints, on `ArmChain` (the iiwa's forward kinematics and
Jacobian in NumPy, read from the merged URDF: no PyBullet client is touched, so planning
inside a running trial changes nothing in it). The caller then gives the path a time law
the joints can follow (`pipeline.evaluate.arm_shake`) and commands q(t) and its
velocity directly.
"""

from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from pipeline.errors import InvalidInputError
from pipeline.sim import constants as C
from pipeline.sim.robot import LINK_TCP, RobotHandles, merged_robot_urdf

VERSION = 2


def set_velocity_limits(client: int, robot: RobotHandles, max_velocity) -> None:
    """Give the arm's joints velocity limits ((7,) rad/s) that the engine enforces on
    every motion, commanded or not (the URDF's 10 rad/s is no real iiwa's)."""
    import pybullet as pb

    max_velocity = np.asarray(max_velocity, dtype=np.float64)
    if max_velocity.shape != (len(robot.arm_joints),) or (max_velocity <= 0).any():
        raise InvalidInputError(f"max_velocity must be ({len(robot.arm_joints)},) positive rad/s")
    for j, v in zip(robot.arm_joints, max_velocity):
        pb.changeDynamics(robot.body, j, maxJointVelocity=float(v), physicsClientId=client)


def _quaternion_error(target, current) -> np.ndarray:
    """(3,) rotation vector (rad, base frame) that turns `current` into `target` (xyzw)."""
    x1, y1, z1, w1 = target
    x2, y2, z2, w2 = -current[0], -current[1], -current[2], current[3]  # conjugate
    w = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
    v = np.array([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                  w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                  w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])
    if w < 0.0:  # the short way round
        w, v = -w, -v
    norm = float(np.linalg.norm(v))
    return v * (2.0 * math.atan2(norm, w) / norm) if norm > 1e-12 else 2.0 * v


def track_ik(client: int, robot: RobotHandles, position, orientation, link: int, rest,
             *, damping: float = 0.01, posture_gain: float = 0.05) -> np.ndarray:
    """(7,) float64 arm joints for the next control tick towards the pose (`position`
    (3,), `orientation` xyzw (4,): PyBullet's form, since this runs every tick) of
    `link`: one damped least-squares step from the current joint state, plus a pull
    towards the posture `rest` ((7,) rad) projected into the task's null space, clipped
    to the joint limits.

    Why not PyBullet's `calculateInverseKinematics`: without null-space terms its
    minimum-norm steps let a 7-joint arm drift, over a long trajectory, into joint
    limits (a ±90° turn then misses by cm); with them (rest pose, ranges) the pull to
    the rest pose is not confined to the null space and costs the tcp up to 0.3 m when
    the pose is far from it; and its `currentPositions` seed misbehaves on this merged
    robot. Here the posture term cannot move the tcp.
    """
    import pybullet as pb

    states = pb.getJointStates(robot.body, robot.movable, physicsClientId=client)
    all_q = [s[0] for s in states]
    arm_pos = [robot.movable.index(j) for j in robot.arm_joints]
    q = np.array([all_q[i] for i in arm_pos])
    link_state = pb.getLinkState(robot.body, link, computeForwardKinematics=True, physicsClientId=client)
    error = np.concatenate([np.subtract(position, link_state[4]),
                            _quaternion_error(orientation, link_state[5])])
    zeros = [0.0] * len(all_q)
    J_lin, J_ang = pb.calculateJacobian(robot.body, link, [0.0, 0.0, 0.0], all_q, zeros, zeros,
                                        physicsClientId=client)
    J = np.vstack([np.asarray(J_lin)[:, arm_pos], np.asarray(J_ang)[:, arm_pos]])
    J_pinv = J.T @ np.linalg.inv(J @ J.T + damping**2 * np.eye(6))
    null = np.eye(len(q)) - J_pinv @ J
    dq = J_pinv @ error + null @ (posture_gain * (np.asarray(rest, np.float64) - q))
    return np.clip(q + dq, robot.lower, robot.upper)


def command_arm(client: int, robot: RobotHandles, joints, *, max_velocity, max_torque,
                velocities=None, position_gain: float = 0.1) -> None:
    """Motor command: joint position control to `joints` ((7,) rad) with each joint's
    speed capped at `max_velocity` ((7,) rad/s) and torque at `max_torque` ((7,) Nm);
    `velocities` ((7,) rad/s) is the feed-forward target velocity (default 0), and
    `position_gain` PyBullet's position gain (its default 0.1; velocity gain 1)."""
    import pybullet as pb

    joints = np.asarray(joints, dtype=np.float64)
    velocities = np.zeros(len(joints)) if velocities is None else np.asarray(velocities, np.float64)
    for k, j in enumerate(robot.arm_joints):
        pb.setJointMotorControl2(
            robot.body, j, pb.POSITION_CONTROL,
            targetPosition=float(joints[k]), targetVelocity=float(velocities[k]),
            force=float(max_torque[k]), maxVelocity=float(max_velocity[k]),
            positionGain=position_gain, velocityGain=1.0, physicsClientId=client,
        )


# --- planned joint paths -----------------------------------------------------------


def _origin(element) -> np.ndarray:
    """(4, 4) of a URDF <origin> (xyz, rpy = fixed-axis roll, pitch, yaw); identity if absent."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    if element is not None:
        T[:3, :3] = Rotation.from_euler("xyz", [float(v) for v in element.get("rpy", "0 0 0").split()]).as_matrix()
        T[:3, 3] = [float(v) for v in element.get("xyz", "0 0 0").split()]
    return T


class ArmChain:
    """The iiwa's forward kinematics to one link of the merged robot (default the tcp),
    in NumPy: `pose(q)` and `pose_jacobian(q)` for the 7 arm joints (rad), in the base
    frame. The same numbers as PyBullet's FK of `pipeline.sim.robot.load_robot`'s body
    (to ~1e-7 m; the Jacobian to ~1e-15), without a client. Only revolute arm joints and
    fixed joints may lie between the root and the link."""

    def __init__(self, link: str = LINK_TCP):
        root = ET.fromstring(merged_robot_urdf())
        by_child = {j.find("child").get("link"): j for j in root.iter("joint")}
        chain, name = [], link
        while name in by_child:
            joint = by_child[name]
            chain.append(joint)
            name = joint.find("parent").get("link")
        chain.reverse()
        base = np.eye(4)
        base[:3, 3] = C.ROBOT_BASE_POSITION
        fixed = base
        self._steps = []  # per arm joint: (parent-side rotation (9,), translation (3,), +-1 about z)
        for joint in chain:
            T = fixed @ _origin(joint.find("origin"))
            if joint.get("type") == "fixed":
                fixed = T
                continue
            if joint.get("type") not in ("revolute", "continuous"):
                raise InvalidInputError(f"ArmChain: joint {joint.get('name')} is {joint.get('type')}")
            axis = np.array([float(v) for v in joint.find("axis").get("xyz").split()])
            axis /= np.linalg.norm(axis)
            if abs(abs(axis[2]) - 1.0) > 1e-12:  # the iiwa's are all z; a general axis:
                # a constant rotation putting z on it, folded into the origin
                from scipy.spatial.transform import Rotation

                align = Rotation.align_vectors([axis], [[0.0, 0.0, 1.0]])[0].as_matrix()
                T = T @ _as_transform(align)
                axis = np.array([0.0, 0.0, 1.0])
                fixed = _as_transform(align.T)
            else:
                fixed = np.eye(4)
            self._steps.append((tuple(T[:3, :3].ravel()), tuple(T[:3, 3]), float(np.sign(axis[2]))))
        self._tool = fixed
        if len(self._steps) != C.N_ARM_JOINTS:
            raise InvalidInputError(f"ArmChain: {len(self._steps)} revolute joints to {link}, expected 7")

    def _frames(self, q):
        """(base_from_link (4, 4), joint origins (7, 3), joint axes (7, 3)) at `q`.

        Plain floats, row-major 3x3: ~4x faster than NumPy on these tiny matrices, and
        planning calls it thousands of times per trial."""
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
        px = py = pz = 0.0
        points, axes = [], []
        for (o, t, z_sign), angle in zip(self._steps, q):
            px, py, pz = (px + r00 * t[0] + r01 * t[1] + r02 * t[2], py + r10 * t[0] + r11 * t[1] + r12 * t[2],
                          pz + r20 * t[0] + r21 * t[1] + r22 * t[2])
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
                r00 * o[0] + r01 * o[3] + r02 * o[6], r00 * o[1] + r01 * o[4] + r02 * o[7],
                r00 * o[2] + r01 * o[5] + r02 * o[8],
                r10 * o[0] + r11 * o[3] + r12 * o[6], r10 * o[1] + r11 * o[4] + r12 * o[7],
                r10 * o[2] + r11 * o[5] + r12 * o[8],
                r20 * o[0] + r21 * o[3] + r22 * o[6], r20 * o[1] + r21 * o[4] + r22 * o[7],
                r20 * o[2] + r21 * o[5] + r22 * o[8])
            points.append((px, py, pz))
            axes.append((r02 * z_sign, r12 * z_sign, r22 * z_sign))
            c, s = math.cos(angle), math.sin(angle) * z_sign  # about the joint's z
            r00, r01, r10, r11, r20, r21 = (c * r00 + s * r01, c * r01 - s * r00, c * r10 + s * r11,
                                            c * r11 - s * r10, c * r20 + s * r21, c * r21 - s * r20)
        R = np.array([[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]])
        T = np.eye(4)
        T[:3, :3] = R @ self._tool[:3, :3]
        T[:3, 3] = np.array([px, py, pz]) + R @ self._tool[:3, 3]
        return T, np.array(points), np.array(axes)

    def pose(self, q) -> np.ndarray:
        """(4, 4) base_from_link at joints `q` ((7,) rad)."""
        return self._frames(np.asarray(q, np.float64))[0]

    def pose_jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """((4, 4) base_from_link, (6, 7) Jacobian [linear; angular], base frame) at `q`."""
        T, points, a = self._frames(np.asarray(q, np.float64))
        b = T[:3, 3] - points
        J = np.empty((6, len(a)))
        J[0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]  # axis x (tcp - joint)
        J[1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
        J[2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
        J[3:] = a.T
        return T, J


@functools.lru_cache(maxsize=4)
def arm_chain(link: str = LINK_TCP) -> ArmChain:
    """The (cached) ArmChain to `link`: the URDF is read once per process."""
    return ArmChain(link)


def _as_transform(R: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    return T


def pose_error(base_from_target: np.ndarray, base_from_link: np.ndarray) -> np.ndarray:
    """(6,) [position error (m), rotation vector (rad, base frame) from the link's
    orientation to the target's] (rotations under 180 deg)."""
    R = base_from_target[:3, :3] @ base_from_link[:3, :3].T
    w = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = float(np.linalg.norm(w))
    angle = math.atan2(s, 0.5 * (np.trace(R) - 1.0))
    rotvec = w * (angle / s) if s > 1e-12 else w
    return np.concatenate([base_from_target[:3, 3] - base_from_link[:3, 3], rotvec])


@dataclass(frozen=True)
class JointPath:
    """A Cartesian path turned into joints by `follow_path`.

    q        : (k, 7) rad, the joints at the first k path samples (k = n when `complete`)
    tangent  : (k, 7) dq/du, the joints' rate along the path parameter
    complete : every sample was reached, inside the joint limits (less the margin)
    """

    q: np.ndarray
    tangent: np.ndarray
    complete: bool


def follow_path(chain: ArmChain, q_start, u, targets: np.ndarray, twists: np.ndarray, lower, upper, *,
                weights=None, margin: float = 0.0, tolerance: float = 1e-7,
                max_iterations: int = 8, max_correction: float = 0.1) -> JointPath:
    """Joints along a Cartesian path, from `q_start` ((7,) rad, near `targets[0]`).

    u       : (n,) increasing path parameters of the samples
    targets : (n, 4, 4) base_from_link, the path at u
    twists  : (n, 6) d(pose)/du at u, [linear; angular] base frame
    lower, upper : (7,) joint limits (rad); `margin` (rad) keeps the path inside them
    weights : (7,) joint weights of the redundancy resolution, default ones: every step
              is the weighted least-norm one, W J^T (J W J^T)^-1, so with weights
              v_max^2 the path shares the motion out over the joints in proportion to
              their speed limits (the iiwa has one redundant joint)

    Each sample: a predictor step along the last tangent, then Newton steps until the
    pose is within `tolerance` (m, rad); the tangent is W J^T (J W J^T)^-1 twist there.
    It stops at the first sample it cannot reach (a singularity, out of reach), that
    lies outside the limits, or whose joints the Newton steps moved more than
    `max_correction` (rad) from the prediction (a jump to another branch near a
    singularity: not a path the joints can follow).
    """
    u = np.asarray(u, np.float64)
    targets = np.asarray(targets, np.float64)
    twists = np.asarray(twists, np.float64)
    W = np.ones(C.N_ARM_JOINTS) if weights is None else np.asarray(weights, np.float64)
    lo, hi = np.asarray(lower, np.float64) + margin, np.asarray(upper, np.float64) - margin
    q = np.asarray(q_start, np.float64).copy()
    qs, tangents = [], []
    for k in range(len(u)):
        if k:
            q = q + tangents[-1] * (u[k] - u[k - 1])  # predictor
        predicted = q
        reached = False
        try:
            for _ in range(max_iterations):
                T, J = chain.pose_jacobian(q)
                e = pose_error(targets[k], T)
                if np.abs(e).max() <= tolerance:
                    reached = True
                    break
                JW = J * W
                q = q + JW.T @ np.linalg.solve(JW @ J.T + 1e-12 * np.eye(6), e)
            if reached:
                JW = J * W
                tangent = JW.T @ np.linalg.solve(JW @ J.T, twists[k])
        except np.linalg.LinAlgError:  # exactly singular: no way on from here
            reached = False
        if not reached or (q < lo).any() or (q > hi).any() or np.abs(q - predicted).max() > max_correction:
            break
        qs.append(q.copy())
        tangents.append(tangent)
    shape = (-1, C.N_ARM_JOINTS)
    return JointPath(np.array(qs).reshape(shape), np.array(tangents).reshape(shape), len(qs) == len(u))
