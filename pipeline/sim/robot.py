"""The KUKA iiwa with the PG 70-like gripper and the wrist camera, as one PyBullet body.

The gripper URDF (assets/pg70.urdf) is merged into pybullet_data's iiwa URDF with a
fixed joint at the flange, so arm and gripper are one rigid multibody (a fixed
constraint would let the gripper sag under a 50 N grip and a 10 m/s^2 shake). The
camera is a massless fixed link at `constants.EE_FROM_CAMERA` from the flange.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet_data

from pipeline.errors import InvalidInputError
from pipeline.sim import constants as C
from pipeline.sim.scratch import scratch_file
from pipeline.sim.transforms import from_pose, rotation_angle, to_pose

log = logging.getLogger(__name__)

VERSION = 1
ASSETS = Path(__file__).parent / "assets"

LINK_FLANGE = "iiwa_flange"
LINK_TCP = "pg70_tcp"
LINK_CAMERA = "wrist_camera_optical"
FINGER_JOINTS = ("pg70_finger_a_joint", "pg70_finger_b_joint")
FRAMES = {"flange": LINK_FLANGE, "ee": LINK_FLANGE, "tcp": LINK_TCP, "camera": LINK_CAMERA}


def _fixed_link(name: str) -> ET.Element:
    # A tiny mass keeps Bullet's multibody happy; the frame is the link's inertial
    # origin too, so PyBullet's IK (which targets the link frame) and FK agree.
    link = ET.Element("link", name=name)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz="0 0 0", rpy="0 0 0")
    ET.SubElement(inertial, "mass", value="0.001")
    ET.SubElement(inertial, "inertia", ixx="1e-9", ixy="0", ixz="0", iyy="1e-9", iyz="0", izz="1e-9")
    return link


def _fixed_joint(name: str, parent: str, child: str, T: np.ndarray) -> ET.Element:
    from scipy.spatial.transform import Rotation

    joint = ET.Element("joint", name=name, type="fixed")
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)
    rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz")
    ET.SubElement(
        joint,
        "origin",
        xyz=" ".join(f"{v:.9g}" for v in T[:3, 3]),
        rpy=" ".join(f"{v:.12g}" for v in rpy),
    )
    return joint


def merged_robot_urdf() -> str:
    """The URDF text of iiwa + flange frame + PG 70 gripper + wrist camera frame.

    Mesh paths of the iiwa are made absolute (into pybullet_data), so the text can be
    written anywhere.
    """
    iiwa_path = Path(pybullet_data.getDataPath()) / C.ROBOT_URDF
    robot = ET.parse(iiwa_path).getroot()
    for mesh in robot.iter("mesh"):
        mesh.set("filename", str((iiwa_path.parent / mesh.get("filename")).resolve()))
    flange = np.eye(4)
    flange[2, 3] = C.LINK7_FROM_FLANGE_Z
    robot.append(_fixed_link(LINK_FLANGE))
    robot.append(_fixed_joint("iiwa_flange_joint", "lbr_iiwa_link_7", LINK_FLANGE, flange))
    gripper = ET.parse(ASSETS / C.GRIPPER_URDF).getroot()
    for element in gripper:
        if element.tag in ("link", "joint", "material"):
            robot.append(element)
    robot.append(_fixed_joint("pg70_mount_joint", LINK_FLANGE, "pg70_body", np.eye(4)))
    robot.append(_fixed_link(LINK_CAMERA))
    robot.append(_fixed_joint("wrist_camera_joint", LINK_FLANGE, LINK_CAMERA, C.EE_FROM_CAMERA))
    robot.set("name", "iiwa_pg70")
    return ET.tostring(robot, encoding="unicode")


@dataclass(frozen=True)
class RobotHandles:
    """PyBullet ids of the robot body and the indices that matter.

    arm_joints    : 7 joint indices, base to wrist
    finger_joints : 2 joint indices (finger a moves along +x of the tcp, b along -x)
    links         : link name -> link index (flange, tcp, camera, every iiwa link)
    movable       : all non-fixed joint indices in PyBullet's DOF order (IK arrays)
    lower, upper  : (7,) float64 arm joint limits (rad)
    """

    body: int
    arm_joints: tuple[int, ...]
    finger_joints: tuple[int, int]
    links: dict
    movable: tuple[int, ...]
    lower: np.ndarray
    upper: np.ndarray

    def link(self, frame: str) -> int:
        """Link index of a frame name: "flange"/"ee", "tcp", "camera" or a URDF link name."""
        name = FRAMES.get(frame, frame)
        if name not in self.links:
            from pipeline.errors import UnknownNameError

            raise UnknownNameError("robot frame", frame, tuple(FRAMES) + tuple(self.links))
        return self.links[name]


def load_robot(client: int) -> RobotHandles:
    """Load the merged robot into `client` (fixed base at ROBOT_BASE_POSITION), arm at rest."""
    import pybullet as pb

    text = merged_robot_urdf()
    with scratch_file(".urdf", "robot_") as path:
        Path(path).write_text(text)
        body = pb.loadURDF(
            path,
            basePosition=C.ROBOT_BASE_POSITION,
            useFixedBase=True,
            flags=pb.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=client,
        )
    links, arm, fingers, movable, lower, upper = {}, [], {}, [], [], []
    for j in range(pb.getNumJoints(body, physicsClientId=client)):
        info = pb.getJointInfo(body, j, physicsClientId=client)
        joint_name, joint_type, link_name = info[1].decode(), info[2], info[12].decode()
        links[link_name] = j
        if joint_type != pb.JOINT_FIXED:
            movable.append(j)
        if joint_name.startswith("lbr_iiwa_joint_"):
            arm.append(j)
            lower.append(info[8])
            upper.append(info[9])
        if joint_name in FINGER_JOINTS:
            fingers[joint_name] = j
    handles = RobotHandles(
        body=body,
        arm_joints=tuple(arm),
        finger_joints=(fingers[FINGER_JOINTS[0]], fingers[FINGER_JOINTS[1]]),
        links=links,
        movable=tuple(movable),
        lower=np.array(lower),
        upper=np.array(upper),
    )
    set_arm_joints(client, handles, C.ARM_REST)
    for j in handles.finger_joints:
        pb.resetJointState(body, j, C.GRIPPER_FINGER_TRAVEL, physicsClientId=client)
    return handles


def set_arm_joints(client: int, robot: RobotHandles, joints) -> None:
    """Teleport the arm to `joints` ((7,) rad), zero velocity (no dynamics)."""
    import pybullet as pb

    joints = np.asarray(joints, dtype=np.float64)
    if joints.shape != (C.N_ARM_JOINTS,):
        raise InvalidInputError(f"arm joints must have shape (7,), got {joints.shape}")
    for j, q in zip(robot.arm_joints, joints):
        pb.resetJointState(robot.body, j, float(q), 0.0, physicsClientId=client)


def arm_joints(client: int, robot: RobotHandles) -> np.ndarray:
    """(7,) float64 current arm joint positions (rad)."""
    import pybullet as pb

    states = pb.getJointStates(robot.body, robot.arm_joints, physicsClientId=client)
    return np.array([s[0] for s in states])


def link_pose(client: int, robot: RobotHandles, frame: str = "tcp") -> np.ndarray:
    """base_from_<frame> (4, 4) by forward kinematics of the current joint state."""
    import pybullet as pb

    state = pb.getLinkState(
        robot.body, robot.link(frame), computeForwardKinematics=True, physicsClientId=client
    )
    return from_pose(state[4], state[5])  # the URDF link frame, not the inertial frame


def arm_chain_points(client: int, robot: RobotHandles, joints) -> np.ndarray:
    """(9, 3) float64 base-frame positions of the arm's chain for `joints` ((7,) rad):
    the base, the seven iiwa link origins and the tcp — a stick figure of the arm's pose
    (for recordings). The arm is left at `joints`."""
    set_arm_joints(client, robot, joints)
    names = [f"lbr_iiwa_link_{i}" for i in range(1, 8)]
    points = [np.asarray(C.ROBOT_BASE_POSITION, dtype=np.float64)]
    points += [link_pose(client, robot, name)[:3, 3] for name in names if name in robot.links]
    points.append(link_pose(client, robot, "tcp")[:3, 3])
    return np.array(points)


@dataclass(frozen=True)
class IKSolution:
    """An IK answer checked by forward kinematics.

    joints         : (7,) float64 rad, within the joint limits
    position_error : m, |FK position - target position|
    rotation_error : rad, angle between FK and target orientation
    reached        : both errors within the tolerances asked for
    """

    joints: np.ndarray
    position_error: float
    rotation_error: float
    reached: bool


def solve_ik(
    client: int,
    robot: RobotHandles,
    base_from_target: np.ndarray,
    *,
    frame: str = "tcp",
    rest=C.ARM_REST,
    position_tolerance: float = C.IK_POSITION_TOLERANCE,
    rotation_tolerance: float = np.radians(C.IK_ROTATION_TOLERANCE_DEG),
    rounds: int = 3,
) -> IKSolution:
    """Arm joints that put `frame` at `base_from_target` ((4, 4)), checked by FK.

    PyBullet's null-space IK (joint limits, rest pose `rest`) is iterated from the rest
    pose: each round starts from the last answer clipped to the limits, until FK says
    the pose is within tolerance or `rounds` are spent. The best answer is returned with
    its errors either way; the caller decides what an unreached pose means. The arm's
    joint state is restored afterwards (this is a query, not a move).
    """
    import pybullet as pb

    base_from_target = np.asarray(base_from_target, dtype=np.float64)
    if base_from_target.shape != (4, 4) or not np.isfinite(base_from_target).all():
        raise InvalidInputError("base_from_target must be a finite (4, 4) transform")
    link = robot.link(frame)
    saved = arm_joints(client, robot)
    position, orientation = to_pose(base_from_target)
    n_dof = len(robot.movable)
    arm_pos = [robot.movable.index(j) for j in robot.arm_joints]
    lower = np.full(n_dof, -10.0)
    upper = np.full(n_dof, 10.0)
    lower[arm_pos], upper[arm_pos] = robot.lower, robot.upper
    rest_full = np.zeros(n_dof)
    rest_full[arm_pos] = rest
    ranges = upper - lower
    best = None
    try:
        set_arm_joints(client, robot, np.asarray(rest, dtype=np.float64))
        for _ in range(rounds):
            # PyBullet's null-space IK finds the posture (near the rest pose, inside the
            # limits) but stalls around a millimetre; damped least-squares steps on the
            # analytic Jacobian then converge to the target.
            q_full = pb.calculateInverseKinematics(
                robot.body,
                link,
                position,
                orientation,
                lowerLimits=lower.tolist(),
                upperLimits=upper.tolist(),
                jointRanges=ranges.tolist(),
                restPoses=rest_full.tolist(),
                maxNumIterations=100,
                residualThreshold=1e-6,
                physicsClientId=client,
            )
            q = np.clip(np.asarray(q_full)[arm_pos], robot.lower, robot.upper)
            q = _refine_dls(client, robot, link, frame, base_from_target, q, arm_pos)
            set_arm_joints(client, robot, q)
            reached_T = link_pose(client, robot, frame)
            e_pos = float(np.linalg.norm(reached_T[:3, 3] - base_from_target[:3, 3]))
            e_rot = rotation_angle(reached_T[:3, :3], base_from_target[:3, :3])
            if best is None or e_pos + 0.1 * e_rot < best[1] + 0.1 * best[2]:
                best = (q, e_pos, e_rot)
            if e_pos <= 1e-5 and e_rot <= 1e-4:
                break
    finally:
        set_arm_joints(client, robot, saved)
    q, e_pos, e_rot = best
    return IKSolution(
        joints=q,
        position_error=e_pos,
        rotation_error=e_rot,
        reached=bool(e_pos <= position_tolerance and e_rot <= rotation_tolerance),
    )


def _pose_error(base_from_reached: np.ndarray, base_from_target: np.ndarray) -> np.ndarray:
    """(6,) [position error (m), rotation error as a base-frame rotation vector (rad)]."""
    from scipy.spatial.transform import Rotation

    dp = base_from_target[:3, 3] - base_from_reached[:3, 3]
    dR = base_from_target[:3, :3] @ base_from_reached[:3, :3].T
    return np.concatenate([dp, Rotation.from_matrix(dR).as_rotvec()])


def _refine_dls(client, robot, link, frame, base_from_target, q, arm_pos,
                steps: int = 40, damping: float = 1e-3) -> np.ndarray:
    """Damped least-squares IK steps from q ((7,) rad), clipped to the joint limits."""
    import pybullet as pb

    n_dof = len(robot.movable)
    zeros = [0.0] * n_dof
    fingers = [pb.getJointState(robot.body, j, physicsClientId=client)[0] for j in robot.movable]
    for _ in range(steps):
        set_arm_joints(client, robot, q)
        e = _pose_error(link_pose(client, robot, frame), base_from_target)
        if np.linalg.norm(e[:3]) < 1e-6 and np.linalg.norm(e[3:]) < 1e-5:
            break
        positions = list(fingers)
        for k, i in enumerate(arm_pos):
            positions[i] = float(q[k])
        J_lin, J_ang = pb.calculateJacobian(
            robot.body, link, [0.0, 0.0, 0.0], positions, zeros, zeros, physicsClientId=client
        )
        J = np.vstack([np.asarray(J_lin)[:, arm_pos], np.asarray(J_ang)[:, arm_pos]])
        dq = J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(6), e)
        # cap the step so a far target cannot throw the arm across its workspace
        step = np.abs(dq).max()
        if step > 0.2:
            dq *= 0.2 / step
        q = np.clip(q + dq, robot.lower, robot.upper)
    return q


def robot_contacts(client: int, robot: RobotHandles, bodies, *, margin: float = 0.0,
                   skip_links=(-1, 0)) -> list[tuple[str, int]]:
    """Robot links within `margin` (m) of any of `bodies` (ids): [(link name, body id)].

    `skip_links` leaves out the base (bolted to the table). Works on the current
    (teleported) state; no simulation step needed.
    """
    import pybullet as pb

    names = {j: n for n, j in robot.links.items()}
    hits = []
    for other in bodies:
        for pt in pb.getClosestPoints(robot.body, other, margin, physicsClientId=client):
            link = pt[3]
            if link in skip_links:
                continue
            item = (names.get(link, str(link)), other)
            if item not in hits:
                hits.append(item)
    return hits
