"""The PG 70-like gripper alone, carried by a fixed constraint (no arm).

It isolates grasp quality from the arm: the tcp goes exactly where it is told (to the
constraint's stiffness), with the same fingers, motors and friction as on the iiwa. The
gripper is assets/pg70.urdf loaded as a free body; a fixed constraint between its base
link and the world is moved every tick with `drive_tcp`.

A constraint's frames are relative to the link's centre of mass, not to the link frame
(IK's): the constraint pivot is put at the tcp, so its child frame *is* base_from_tcp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.sim import constants as C
from pipeline.sim.robot import ASSETS, FINGER_JOINTS, LINK_TCP, RobotHandles
from pipeline.sim.transforms import from_pose, invert, make_transform, to_pose

VERSION = 1


@dataclass(frozen=True)
class FloatingGripper:
    """PyBullet ids of a floating gripper.

    hand          : RobotHandles of the gripper body (no arm joints), so that
                    `pipeline.sim.gripper`'s finger commands work on it unchanged
    constraint    : the fixed constraint's id
    com_from_tcp  : (4, 4), the tcp in the base link's centre-of-mass frame
    com_from_tcp_pose : the same as PyBullet's (position, xyzw), for per-tick composition
    """

    hand: RobotHandles
    constraint: int
    com_from_tcp: np.ndarray
    com_from_tcp_pose: tuple


def _handles(client: int, body: int) -> RobotHandles:
    import pybullet as pb

    links, fingers, movable = {}, {}, []
    for j in range(pb.getNumJoints(body, physicsClientId=client)):
        info = pb.getJointInfo(body, j, physicsClientId=client)
        links[info[12].decode()] = j
        if info[2] != pb.JOINT_FIXED:
            movable.append(j)
        if info[1].decode() in FINGER_JOINTS:
            fingers[info[1].decode()] = j
    return RobotHandles(
        body=body, arm_joints=(), finger_joints=(fingers[FINGER_JOINTS[0]], fingers[FINGER_JOINTS[1]]),
        links=links, movable=tuple(movable), lower=np.zeros(0), upper=np.zeros(0),
    )


def load_floating_gripper(client: int, base_from_tcp: np.ndarray, *, max_force: float,
                          opening: float = C.GRIPPER_STROKE) -> FloatingGripper:
    """Load the gripper with its tcp at `base_from_tcp` ((4, 4)), fingers `opening` (m)
    apart, held by a fixed constraint of strength `max_force` (N)."""
    import pybullet as pb

    body = pb.loadURDF(str(ASSETS / C.GRIPPER_URDF), useFixedBase=False,
                       flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client)
    hand = _handles(client, body)
    # as loaded: the base's pose is its centre-of-mass frame, a link state its URDF frame
    world_from_com = from_pose(*pb.getBasePositionAndOrientation(body, physicsClientId=client))
    tcp_state = pb.getLinkState(body, hand.links[LINK_TCP], physicsClientId=client)
    world_from_tcp = from_pose(tcp_state[4], tcp_state[5])
    com_from_tcp = invert(world_from_com) @ world_from_tcp
    base_from_com = np.asarray(base_from_tcp, np.float64) @ invert(com_from_tcp)
    position, orientation = to_pose(base_from_com)
    pb.resetBasePositionAndOrientation(body, position, orientation, physicsClientId=client)
    for j in hand.finger_joints:
        pb.resetJointState(body, j, opening / 2.0, 0.0, physicsClientId=client)
        # the same contact model as the fingers on the iiwa (Scene)
        pb.changeDynamics(body, j, lateralFriction=C.LATERAL_FRICTION,
                          spinningFriction=C.SPINNING_FRICTION, frictionAnchor=1,
                          physicsClientId=client)
    tcp_position, tcp_orientation = to_pose(base_from_tcp)
    constraint = pb.createConstraint(
        body, -1, -1, -1, pb.JOINT_FIXED, [0.0, 0.0, 0.0],
        parentFramePosition=[float(v) for v in com_from_tcp[:3, 3]],
        childFramePosition=tcp_position,
        parentFrameOrientation=to_pose(make_transform(com_from_tcp[:3, :3]))[1],
        childFrameOrientation=tcp_orientation,
        physicsClientId=client,
    )
    pb.changeConstraint(constraint, maxForce=max_force, physicsClientId=client)
    return FloatingGripper(hand=hand, constraint=constraint, com_from_tcp=com_from_tcp,
                           com_from_tcp_pose=to_pose(com_from_tcp))


def drive_tcp(client: int, gripper: FloatingGripper, position, orientation, max_force: float) -> None:
    """Move the constraint's target to the tcp pose (`position` (3,), `orientation` xyzw
    (4,), PyBullet's form: this runs every tick); the next step pulls the gripper there."""
    import pybullet as pb

    pb.changeConstraint(gripper.constraint, jointChildPivot=position,
                        jointChildFrameOrientation=orientation, maxForce=max_force,
                        physicsClientId=client)


def tcp_pose(client: int, gripper: FloatingGripper) -> tuple[tuple, tuple]:
    """The tcp now, in PyBullet's (position (3,), orientation xyzw (4,)) form."""
    import pybullet as pb

    position, orientation = pb.getBasePositionAndOrientation(gripper.hand.body, physicsClientId=client)
    return pb.multiplyTransforms(position, orientation, *gripper.com_from_tcp_pose)
