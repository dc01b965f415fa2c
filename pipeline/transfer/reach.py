"""Can the arm get there: IK for the pre-grasp and the grasp, joint limits, arm collisions.

One `Reach` per transfer call, over one PyBullet `Scene` (the robot and the table). A pose
beyond the arm's reach sphere is refused without IK; otherwise IK takes ~8 ms (one round
of `pipeline.sim.solve_ik`; its full three only after a near miss), ~17 ms to give up.
The target enters the scene as its convex hull, a static body, for the arm's links only;
the gripper against the target is the exact box test of collide.py, which a hull would
make far too coarse.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from pipeline.grasp import GRIPPER, GripperModel, pregrasp_pose
from pipeline.sim import solve_ik
from pipeline.sim import robot as R
from pipeline.transfer.params import TransferParams
from pipeline.transfer.result import APPROACH_SWINGS_ARM, ARM_COLLISION, JOINT_LIMITS, UNREACHABLE

VERSION = 1

log = logging.getLogger(__name__)

# The arm links checked against table and target. lbr_iiwa_link_1 sits on the base (its
# contact with the table is the base's own); the gripper's links are checked by
# collide.py's boxes, and the flange, tcp and camera frames have no collision shape.
ARM_LINKS = tuple(f"lbr_iiwa_link_{i}" for i in range(2, 8))
NEAR_MISS = 4.0  # an IK miss within this many tolerances gets solve_ik's full rounds


@dataclass(frozen=True, eq=False)
class ReachCheck:
    """The arm's answer for one grasp pose.

    reason          : None (reachable) or UNREACHABLE / JOINT_LIMITS / APPROACH_SWINGS_ARM / ARM_COLLISION
    detail          : a human sentence
    joints_pregrasp : (7,) float64 rad (NaN when IK was not tried)
    joints_grasp    : (7,) float64 rad
    ik_errors       : (4,) float64 [pre-grasp position m, rotation rad, grasp position m,
                      rotation rad]; NaN where not computed
    """

    reason: str | None
    detail: str
    joints_pregrasp: np.ndarray
    joints_grasp: np.ndarray
    ik_errors: np.ndarray


class Reach:
    """IK and arm-collision queries for grasp poses in the robot base frame.

    scene       : a `pipeline.sim.Scene` (entered); its arm state is restored on close
    hull_points : (n, 3) float64 target points in the base frame (for its convex hull)
    """

    def __init__(self, scene, hull_points, params: TransferParams = TransferParams(),
                 gripper: GripperModel = GRIPPER):
        self.scene, self.params, self.gripper = scene, params, gripper
        self.client, self.robot = scene.client, scene.robot
        self._saved = R.arm_joints(self.client, self.robot)
        arm = {self.robot.links[name] for name in ARM_LINKS if name in self.robot.links}
        self._skip = tuple(sorted({-1, *self.robot.links.values()} - arm))
        self.shoulder, self.reach = self._reach_sphere()
        self.hull = self._add_hull(np.asarray(hull_points, dtype=np.float64))

    def _reach_sphere(self) -> tuple[np.ndarray, float]:
        """(centre (3,), radius m): the tcp can be nowhere farther than `radius` from the
        first link's origin. Each link's origin is fixed in its parent link, so the chain
        of origins has constant segment lengths and their sum bounds the distance (the
        triangle inequality); a target beyond it needs no IK to be called unreachable
        (IK takes ~80 ms to give up on one)."""
        chain = [R.link_pose(self.client, self.robot, f"lbr_iiwa_link_{i}")[:3, 3] for i in range(1, 8)]
        chain.append(R.link_pose(self.client, self.robot, "tcp")[:3, 3])
        return chain[0], float(sum(np.linalg.norm(b - a) for a, b in zip(chain, chain[1:])))

    def _add_hull(self, points: np.ndarray) -> int | None:
        import pybullet as pb  # loaded (quietly) by the entered Scene

        try:
            vertices = points[ConvexHull(points).vertices]
        except (QhullError, ValueError):  # flat or too few points: nothing for an arm to hit
            log.warning("target has no convex hull; the arm is checked against the table only")
            return None
        shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=vertices.tolist(), physicsClientId=self.client)
        return pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape, physicsClientId=self.client)

    def close(self) -> None:
        import pybullet as pb

        if self.hull is not None and self.scene.client is not None:
            pb.removeBody(self.hull, physicsClientId=self.client)
            self.hull = None
        if self.scene.client is not None:
            R.set_arm_joints(self.client, self.robot, self._saved)

    def __enter__(self) -> "Reach":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _collisions(self, joints: np.ndarray) -> list[str]:
        R.set_arm_joints(self.client, self.robot, joints)
        bodies = [self.scene.table] + ([self.hull] if self.hull is not None else [])
        names = {self.scene.table: "the table", self.hull: "the target"}
        hits = R.robot_contacts(self.client, self.robot, bodies, margin=self.params.arm_clearance,
                                skip_links=self._skip)
        return [f"{link} near {names[body]}" for link, body in hits]

    def _ik(self, base_from_target: np.ndarray, tol: dict, **kw):
        """solve_ik with one round first, and its usual three only for a near miss (within
        NEAR_MISS times the tolerances). On 1485 pre-grasps of transferred planner grasps
        (all objects and deformations) one round and three reached exactly the same ones;
        a clear miss costs ~17 ms instead of ~50."""
        sol = solve_ik(self.scene, base_from_target, rounds=1, **tol, **kw)
        near = (sol.position_error <= NEAR_MISS * tol["position_tolerance"]
                and sol.rotation_error <= NEAR_MISS * tol["rotation_tolerance"])
        if not sol.reached and near:
            sol = solve_ik(self.scene, base_from_target, **tol, **kw)
        return sol

    def check(self, base_from_tcp: np.ndarray) -> ReachCheck:
        """Pre-grasp (back along −z by the gripper's pregrasp_distance) and grasp, in that
        order, the grasp's IK seeded with the pre-grasp's posture so the two belong to one
        straight approach."""
        p = self.params
        tol = {"position_tolerance": p.position_tolerance,
               "rotation_tolerance": np.radians(p.rotation_tolerance_deg)}
        errors = np.full(4, np.nan)
        nan7 = np.full(7, np.nan)
        base_from_pregrasp = pregrasp_pose(base_from_tcp, self.gripper.pregrasp_distance)
        for label, T in (("pre-grasp", base_from_pregrasp), ("grasp", base_from_tcp)):
            distance = float(np.linalg.norm(T[:3, 3] - self.shoulder))
            if distance > self.reach:
                return ReachCheck(UNREACHABLE, f"the {label} is {distance:.2f} m from the arm's first joint, "
                                  f"beyond its {self.reach:.2f} m reach", nan7, nan7, errors)
        pre = self._ik(base_from_pregrasp, tol)
        errors[:2] = pre.position_error, pre.rotation_error
        if not pre.reached:
            return ReachCheck(UNREACHABLE, _miss("pre-grasp", pre), pre.joints, nan7, errors)
        grasp = self._ik(base_from_tcp, tol, rest=tuple(pre.joints))
        errors[2:] = grasp.position_error, grasp.rotation_error
        q_pre, q_grasp = pre.joints, grasp.joints
        if not grasp.reached:
            return ReachCheck(UNREACHABLE, _miss("grasp", grasp), q_pre, q_grasp, errors)
        lower, upper = self.robot.lower - 1e-9, self.robot.upper + 1e-9
        if not all(np.all((q >= lower) & (q <= upper)) for q in (q_pre, q_grasp)):
            return ReachCheck(JOINT_LIMITS, "an IK answer lies outside the joint limits", q_pre, q_grasp, errors)
        step = float(np.abs(q_grasp - q_pre).max())
        if step > p.max_joint_step:
            return ReachCheck(APPROACH_SWINGS_ARM,
                              f"the approach changes a joint by {step:.2f} rad (> {p.max_joint_step:.2f})",
                              q_pre, q_grasp, errors)
        try:
            for label, q in (("pre-grasp", q_pre), ("grasp", q_grasp)):
                hits = self._collisions(q)
                if hits:
                    return ReachCheck(ARM_COLLISION, f"at the {label}: {', '.join(hits)}", q_pre, q_grasp, errors)
        finally:
            R.set_arm_joints(self.client, self.robot, self._saved)
        return ReachCheck(None, "", q_pre, q_grasp, errors)


def _miss(label: str, sol) -> str:
    return (f"{label} IK misses by {sol.position_error * 1e3:.1f} mm and "
            f"{np.degrees(sol.rotation_error):.1f} deg")
