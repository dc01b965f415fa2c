"""The simulated cell: placement, IK, gripper force, convex decomposition, bodies."""

import numpy as np
import pybullet as pb
import pytest
from scipy.spatial import ConvexHull
from test_sim_shapes import bent_tube_mesh, box_mesh

from pipeline.errors import InvalidInputError
from pipeline.sim import ConvexParts, Scene, convex_decomposition, object_pose, placement, solve_ik
from pipeline.sim import constants as C
from pipeline.sim import gripper as G
from pipeline.sim import robot as R
from pipeline.sim.transforms import look_at, make_transform, rotation_angle


def test_placement_nominal_deterministic_and_bounded():
    nominal = placement(None)
    assert np.array_equal(nominal, placement(0))
    assert np.allclose(nominal[:3, 3], (*C.OBJECT_NOMINAL_XY, C.TABLE_TOP_Z))
    assert np.allclose(nominal[:3, :3], np.eye(3))
    shifts, yaws = [], []
    for seed in range(1, 60):
        T = placement(seed)
        assert np.array_equal(T, placement(seed))
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))
        assert T[2, 3] == C.TABLE_TOP_Z and np.isclose(T[2, 2], 1.0)  # stays on the table
        shifts.append(T[:2, 3] - nominal[:2, 3])
        yaws.append(np.degrees(np.arctan2(T[1, 0], T[0, 0])))
    shifts, yaws = np.array(shifts), np.array(yaws)
    assert np.abs(shifts).max() <= C.PLACEMENT_MAX_SHIFT
    assert np.abs(yaws).max() <= C.PLACEMENT_MAX_YAW_DEG
    # it does vary: a few mm and a few degrees
    assert np.abs(shifts).max() > 0.6 * C.PLACEMENT_MAX_SHIFT
    assert np.abs(yaws).max() > 0.6 * C.PLACEMENT_MAX_YAW_DEG
    assert not np.array_equal(placement(1), placement(2))
    with pytest.raises(InvalidInputError):
        placement(-1)


def test_ik_reaches_checked_by_fk_and_reports_unreachable():
    with Scene(None) as scene:
        target = look_at((0.55, 0.1, 0.35), C.SCAN_LOOK_AT)
        before = R.arm_joints(scene.client, scene.robot)
        sol = solve_ik(scene, target, frame="camera")
        assert sol.reached
        assert sol.position_error < 1e-4 and sol.rotation_error < 1e-3
        assert np.all(sol.joints >= scene.robot.lower) and np.all(sol.joints <= scene.robot.upper)
        # a query: the arm is where it was
        assert np.allclose(R.arm_joints(scene.client, scene.robot), before)
        R.set_arm_joints(scene.client, scene.robot, sol.joints)
        fk = R.link_pose(scene.client, scene.robot, "camera")
        assert np.linalg.norm(fk[:3, 3] - target[:3, 3]) < 1e-4
        assert rotation_angle(fk[:3, :3], target[:3, :3]) < 1e-3
        # the hand-eye transform is what the constants say
        flange = R.link_pose(scene.client, scene.robot, "ee")
        assert np.allclose(np.linalg.inv(flange) @ fk, C.EE_FROM_CAMERA, atol=1e-6)
        # 1.5 m away is out of reach: answered, not raised, with its error
        far = solve_ik(scene, make_transform(translation=(1.5, 0.0, 0.3)), frame="tcp")
        assert not far.reached and far.position_error > 0.3


def test_gripper_closes_on_a_box_with_the_commanded_force():
    with Scene(None) as scene:
        c, robot = scene.client, scene.robot
        half = 0.02
        box = pb.createMultiBody(
            0.2, pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[half] * 3, physicsClientId=c),
            -1, [0.6, 0.0, half], physicsClientId=c)
        pb.changeDynamics(box, -1, lateralFriction=C.LATERAL_FRICTION, physicsClientId=c)
        # tcp above the box centre, approach straight down, closing along the base y axis
        down = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
        grasp = make_transform(down, [0.6, 0.0, 0.036])
        sol = solve_ik(scene, grasp)
        assert sol.reached
        R.set_arm_joints(c, robot, sol.joints)
        G.hold_arm(c, robot, sol.joints)
        G.set_opening(c, robot, C.GRIPPER_STROKE)
        G.command_grip(c, robot, C.GRIPPER_FORCE)
        for _ in range(C.PHYSICS_HZ):
            pb.stepSimulation(physicsClientId=c)
        forces = G.finger_forces(c, robot, box)
        assert forces == pytest.approx([C.GRIPPER_FORCE] * 2, rel=0.05)
        assert G.opening(c, robot) == pytest.approx(2 * half, abs=1e-3)
        # lift 10 cm: the grip holds the box
        lifted = grasp.copy()
        lifted[2, 3] += 0.10
        G.hold_arm(c, robot, solve_ik(scene, lifted).joints)
        for _ in range(C.PHYSICS_HZ):
            pb.stepSimulation(physicsClientId=c)
        z = pb.getBasePositionAndOrientation(box, physicsClientId=c)[0][2]
        assert z == pytest.approx(half + 0.10, abs=0.005)
        assert G.finger_forces(c, robot, box) == pytest.approx([C.GRIPPER_FORCE] * 2, rel=0.05)
        assert G.motor_forces(c, robot) == pytest.approx([-C.GRIPPER_FORCE] * 2, rel=0.05)  # closing
        # open again: the box drops, the fingers reach the commanded width
        G.command_open(c, robot, 0.06)
        for _ in range(C.PHYSICS_HZ):
            pb.stepSimulation(physicsClientId=c)
        assert G.opening(c, robot) == pytest.approx(0.06, abs=1e-3)
        assert pb.getBasePositionAndOrientation(box, physicsClientId=c)[0][2] == pytest.approx(half, abs=0.005)
        with pytest.raises(InvalidInputError, match="opening"):
            G.command_open(c, robot, 0.1)


def test_gripper_constants_describe_the_urdf():
    import xml.etree.ElementTree as ET
    from importlib import resources

    urdf = ET.parse(resources.files("pipeline.sim") / "assets" / C.GRIPPER_URDF).getroot()
    sizes = {tuple(float(x) for x in b.get("size").split()) for b in urdf.iter("box")}
    assert (C.GRIPPER_FINGER_THICKNESS, C.GRIPPER_PAD_WIDTH, C.GRIPPER_FINGER_LENGTH) in sizes
    with Scene(None) as scene:
        flange = R.link_pose(scene.client, scene.robot, "flange")
        tcp = R.link_pose(scene.client, scene.robot, "tcp")
        # the tcp sits FLANGE_FROM_TCP_Z along the flange's z axis, mid-height of the pads
        offset = flange[:3, :3].T @ (tcp[:3, 3] - flange[:3, 3])
        assert offset == pytest.approx([0.0, 0.0, C.FLANGE_FROM_TCP_Z], abs=1e-6)


def _inside_hulls(points, hulls, tol):
    inside = np.zeros(len(points), dtype=bool)
    for h in hulls:
        eq = ConvexHull(h).equations
        inside |= (points @ eq[:, :3].T + eq[:, 3]).max(axis=1) <= tol
    return inside


def test_convex_decomposition_covers_a_thin_bent_tube():
    import trimesh

    mesh = bent_tube_mesh()
    parts = convex_decomposition(mesh)
    assert 4 <= len(parts.hulls) <= 96
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces)
    hull_volume = sum(ConvexHull(h).volume for h in parts.hulls)
    # covers the solid without bloating it (a single hull of the S-curve is ~20x)
    assert 0.98 <= hull_volume / tm.volume <= 1.3
    assert parts.max_bulge <= 0.002
    surface, _ = trimesh.sample.sample_surface_even(tm, 3000, seed=0)
    assert _inside_hulls(surface, parts.hulls, 1e-4).mean() >= 0.99
    # far outside the tube is outside the hulls
    away = surface + np.array([0.0, 0.0, 0.02])
    assert _inside_hulls(away, parts.hulls, 0.0).mean() < 0.01
    # serializable as plain arrays, same hulls back; deterministic
    again = ConvexParts.from_arrays(parts.to_arrays())
    assert all(np.array_equal(a, b) for a, b in zip(again.hulls, parts.hulls))
    assert all(np.array_equal(a, b) for a, b in zip(convex_decomposition(mesh).hulls, parts.hulls))


def test_object_body_pose_mass_and_coexisting_scenes():
    mesh = bent_tube_mesh()
    T = placement(7)
    with Scene(mesh, base_from_object=T) as a, Scene(box_mesh(), seed=3) as b:
        assert a.client != b.client
        assert np.allclose(object_pose(a.client, a.object), T, atol=1e-9)
        assert np.allclose(object_pose(b.client, b.object), placement(3), atol=1e-9)
        import trimesh

        volume = trimesh.Trimesh(mesh.vertices, mesh.faces).volume
        assert a.object.mass == pytest.approx(C.OBJECT_DENSITY * volume, rel=1e-6)
        b.close()
        # the other scene keeps working
        assert pb.getNumBodies(physicsClientId=a.client) == 3
