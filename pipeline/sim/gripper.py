"""Commanding the PG 70-like gripper and measuring what it does.

Each finger is a prismatic joint (0 at the centre plane, 34 mm open) driven by its own
motor. Closing is force-controlled: a velocity motor towards the centre whose force is
capped at the grip force, so once the pads touch the object each presses with exactly
that force (a real PG 70's current-limited grip). Opening is position-controlled.
"""

from __future__ import annotations

import numpy as np

from pipeline.errors import InvalidInputError
from pipeline.sim import constants as C
from pipeline.sim.robot import RobotHandles

VERSION = 1


def set_opening(client: int, robot: RobotHandles, width: float = C.GRIPPER_STROKE) -> None:
    """Teleport the fingers to a pad-to-pad `width` (m), no dynamics."""
    import pybullet as pb

    if not 0.0 <= width <= C.GRIPPER_STROKE + 1e-9:
        raise InvalidInputError(f"gripper opening must be in [0, {C.GRIPPER_STROKE}] m, got {width}")
    for j in robot.finger_joints:
        pb.resetJointState(robot.body, j, width / 2.0, 0.0, physicsClientId=client)


def opening(client: int, robot: RobotHandles) -> float:
    """Current pad-to-pad distance (m)."""
    import pybullet as pb

    states = pb.getJointStates(robot.body, robot.finger_joints, physicsClientId=client)
    return float(sum(s[0] for s in states))


def command_open(client: int, robot: RobotHandles, width: float = C.GRIPPER_STROKE,
                 force: float = C.GRIPPER_MAX_FORCE) -> None:
    """Motor command: move both fingers to a pad-to-pad `width` (m), force-limited."""
    import pybullet as pb

    if not 0.0 <= width <= C.GRIPPER_STROKE + 1e-9:
        raise InvalidInputError(f"gripper opening must be in [0, {C.GRIPPER_STROKE}] m, got {width}")
    for j in robot.finger_joints:
        pb.setJointMotorControl2(
            robot.body, j, pb.POSITION_CONTROL, targetPosition=width / 2.0,
            force=force, maxVelocity=0.1, physicsClientId=client,
        )


def command_grip(client: int, robot: RobotHandles, force: float = C.GRIPPER_FORCE,
                 speed: float = 0.05) -> None:
    """Motor command: close both fingers at `speed` (m/s) with each pad's force capped at
    `force` (N), so a grasped object is squeezed with `force`."""
    import pybullet as pb

    if not 0.0 < force <= C.GRIPPER_MAX_FORCE:
        raise InvalidInputError(f"grip force must be in (0, {C.GRIPPER_MAX_FORCE}] N, got {force}")
    for j in robot.finger_joints:
        pb.setJointMotorControl2(
            robot.body, j, pb.VELOCITY_CONTROL, targetVelocity=-abs(speed),
            force=force, physicsClientId=client,
        )


def hold_arm(client: int, robot: RobotHandles, joints, force: float = 300.0) -> None:
    """Motor command: hold the arm at `joints` ((7,) rad) with position control."""
    import pybullet as pb

    joints = np.asarray(joints, dtype=np.float64)
    pb.setJointMotorControlArray(
        robot.body, list(robot.arm_joints), pb.POSITION_CONTROL,
        targetPositions=joints.tolist(), forces=[force] * len(robot.arm_joints),
        physicsClientId=client,
    )


def finger_forces(client: int, robot: RobotHandles, body: int) -> np.ndarray:
    """(2,) float64: total contact normal force (N) of finger a and finger b on `body`."""
    import pybullet as pb

    out = np.zeros(2)
    for k, link in enumerate(robot.finger_joints):  # joint index == child link index
        for pt in pb.getContactPoints(robot.body, body, linkIndexA=link, physicsClientId=client):
            out[k] += pt[9]
    return out


def motor_forces(client: int, robot: RobotHandles) -> np.ndarray:
    """(2,) float64: force (N) each finger motor applied in the last step."""
    import pybullet as pb

    states = pb.getJointStates(robot.body, robot.finger_joints, physicsClientId=client)
    return np.array([s[3] for s in states])
