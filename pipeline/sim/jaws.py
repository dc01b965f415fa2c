"""The PG 70's two jaws move together: a gear constraint between the finger joints.

The real PG 70 drives both jaws from one motor (a wedge-hook mechanism), so a grasped
object cannot be pushed along the closing direction: the jaws stay symmetric about the
tcp. The URDF has two independent prismatic joints, each closing force-limited; alone,
a load along the closing direction (the object's weight once a rotation turns that
direction vertical) pushes one finger open against its 50 N and the object slides up to
13 mm until the other finger hits its stop. Coupling the joints (q_a = q_b) restores the
real mechanism; the two motors then act on the one shared motion, each pad still
pressing with the commanded force in the symmetric case.
"""

from __future__ import annotations

from pipeline.sim.robot import RobotHandles

VERSION = 1

#: N: what the coupling may transmit, far above any load of a trial (the PG 70's jaws
#: are guided by steel; the grip force is 50 N).
COUPLING_MAX_FORCE = 10000.0
#: The gear constraint's error reduction: PyBullet's default (0.2) leaves the jaws ~1 mm
#: apart under a few newtons of load; 0.8 keeps them within ~0.05 mm.
COUPLING_ERP = 0.8


def couple_fingers(client: int, hand: RobotHandles) -> int:
    """Constrain finger a's and finger b's joint values to be equal; returns the
    constraint id. The fingers must be at equal openings when this is called."""
    import pybullet as pb

    a, b = hand.finger_joints
    constraint = pb.createConstraint(
        hand.body, a, hand.body, b, pb.JOINT_GEAR, [1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0],
        physicsClientId=client,
    )
    # gearRatio -1: q_a - q_b = 0 (ratio +1 would make them move in opposite senses)
    pb.changeConstraint(constraint, gearRatio=-1.0, maxForce=COUPLING_MAX_FORCE, erp=COUPLING_ERP,
                        physicsClientId=client)
    return constraint
