"""Driving the arm along a Cartesian trajectory: IK each control tick, joint position control.

`solve_ik` (robot.py) is the checked query for a pose the robot must reach exactly; it
iterates and refines and costs milliseconds. A trajectory needs an answer every physics
step, close to the last one: `track_ik` is one damped least-squares step from the
current joints with a posture term in the task's null space (~0.1 ms). Its answer is
within ~0.1 mm of a pose one step ahead; the position controller's lag is larger, and
the trial records the tracking error it actually got.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.errors import InvalidInputError
from pipeline.sim.robot import RobotHandles

VERSION = 1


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
