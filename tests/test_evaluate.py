"""The evaluate stage: the protocol's trajectory, and grasp trials in both robot modes."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_sim_shapes import box_mesh

from pipeline.errors import InvalidInputError
from pipeline.evaluate import TrialOutcome, evaluate_grasp, failed_trial
from pipeline.evaluate import contacts as K
from pipeline.evaluate import protocol as P
from pipeline.evaluate.arm_shake import plan_arm_shake
from pipeline.evaluate.trajectory import Wrist, presentation_yaws, protocol_trajectory, rotation_axis
from pipeline.objects import load_object
from pipeline.sim import Scene, convex_decomposition, placement
from pipeline.sim import constants as C
from pipeline.sim import motion as M
from pipeline.sim import robot as R
from pipeline.sim.transforms import make_transform, rotation_angle

# tcp z straight down, closing direction (tcp x) along the base y axis
DOWN_ACROSS_Y = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
BOX_HALF_WIDTH = 0.02  # the box is 40 x 40 x 120 mm, standing on the table
# the pads (60 mm long) over the box's top 55 mm, the jaws clear of its top face
BOX_GRASP_Z = 0.095


@pytest.fixture(scope="module")
def box():
    mesh = box_mesh(extents=(2 * BOX_HALF_WIDTH, 2 * BOX_HALF_WIDTH, 0.12))
    return mesh, convex_decomposition(mesh)


@pytest.fixture(scope="module")
def pliers():
    inst = load_object("pliers", 1)
    return inst, convex_decomposition(inst.mesh)


@pytest.fixture(scope="module")
def pipe():
    inst = load_object("pipe", 0)
    return inst, convex_decomposition(inst.mesh)


def box_grasp(base_from_object, offset=(0.0, 0.0)):
    """A top-down grasp across the box (offset (m) in the object's xy moves it away)."""
    return base_from_object @ make_transform(DOWN_ACROSS_Y, [offset[0], offset[1], BOX_GRASP_Z])


def handle_grasp(inst, part, base_from_object, z=0.033):
    """A top-down pinch across a pliers handle at its middle; the fingertips (30 mm below
    the tcp) clear the table by 3 mm, the pads cover the 12 mm-thick handle."""
    H = inst.mesh.vertices[inst.part_mask(part)]
    centre = H.mean(0)
    _, _, vt = np.linalg.svd(H[:, :2] - centre[:2], full_matrices=False)
    along = vt[0]
    middle = H[np.abs((H[:, :2] - centre[:2]) @ along) < 0.01].mean(0)
    x = np.array([-along[1], along[0], 0.0])  # closing across the handle
    z_axis = np.array([0.0, 0.0, -1.0])
    R = np.stack([x, np.cross(z_axis, x), z_axis], axis=1)
    return base_from_object @ make_transform(R, [middle[0], middle[1], z])


def wheel_grasp(base_from_object, closing_deg):
    """A top-down pinch on the pipe's hand-wheel rim, as the planner picks it (its first
    grasp on the model's wheel, seeds 1-3: the rim 44 mm from the wheel's axis, the
    closing direction `closing_deg` from the object's x)."""
    a = np.radians(closing_deg)
    x, z = np.array([np.cos(a), np.sin(a), 0.0]), np.array([0.0, 0.0, -1.0])
    return base_from_object @ make_transform(np.stack([x, np.cross(z, x), z], axis=1), [0.068, 0.021, 0.144])


def _tests(outcome):
    return outcome.lift, outcome.rotate, outcome.shake


def _shake_kinematics(outcome):
    """The tcp during the shake, from a trajectory recorded at every physics step:
    (positions (n, 3) from the step before it, peak speed m/s, peak acceleration m/s^2)."""
    traj = outcome.trajectory
    assert np.allclose(np.diff(traj.times), 1.0 / C.PHYSICS_HZ)  # record_hz = PHYSICS_HZ
    shaking = np.flatnonzero(np.array(traj.phases) == "shake")
    p = traj.base_from_tcp[shaking[0] - 1 : shaking[-1] + 1, :3, 3]
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) * C.PHYSICS_HZ
    a = np.linalg.norm(np.diff(p, 2, axis=0), axis=1) * C.PHYSICS_HZ**2
    return p, v.max(), a.max()


# --- the commanded trajectory (pure) ------------------------------------------------


def test_trajectory_is_the_protocol():
    hz = C.PHYSICS_HZ
    # closing along the base x axis, 0.1 m to the side: both presentation yaws are needed
    grasp = make_transform(DOWN_ACROSS_Y @ Rotation.from_euler("z", 90, degrees=True).as_matrix(),
                           [0.6, 0.1, 0.05])
    segs = {s.name: s for s in protocol_trajectory(grasp, hz)}
    assert list(segs) == ["approach", "close", "lift", "lift_settle", "rotate_present", "rotate",
                          "rotate_settle", "shake_present", "shake", "shake_settle"]
    assert [s.test for s in segs.values()] == [None, None] + ["lift"] * 2 + ["rotate"] * 3 + ["shake"] * 3
    # approach: from 10 cm back along -z (above, for a top-down grasp), at 10 cm/s
    approach = segs["approach"].base_from_tcp
    assert approach.shape == (hz, 4, 4)
    assert np.allclose(approach[-1], grasp)
    assert np.allclose(approach[0][:3, 3], grasp[:3, 3] + [0, 0, 0.1 - 0.1 / hz])
    # lift: 20 cm up at 10 cm/s, orientation kept
    lift = segs["lift"].base_from_tcp
    assert len(lift) == 2 * hz
    assert np.allclose(np.diff(lift[:, 2, 3]), 0.1 / hz) and np.allclose(lift[:, :2, 3], grasp[:2, 3])
    lifted = lift[-1]
    assert lifted[2, 3] == pytest.approx(grasp[2, 3] + 0.2)
    # presentation: the rotation axis is turned radial (from the base to the tcp)
    presented = segs["rotate_present"].base_from_tcp[-1]
    radial = np.array([0.6, 0.1, 0.0]) / np.linalg.norm([0.6, 0.1])
    assert abs(np.dot(rotation_axis(presented), radial)) == pytest.approx(1.0)
    assert np.allclose(presented[:3, 3], lifted[:3, 3]) and presented[2, 2] == pytest.approx(-1.0)
    # rotate: about that horizontal axis through the grasp centre, 0 -> +90 -> -90 -> 0 at 45 deg/s
    rotate = segs["rotate"].base_from_tcp
    assert len(rotate) == (90 + 180 + 90) * hz // 45
    assert np.allclose(rotate[:, :3, 3], lifted[:3, 3])  # the grasp centre stays put
    axis = rotation_axis(presented)
    assert axis[2] == 0.0 and abs(np.dot(axis, presented[:3, 0])) < 1e-12  # horizontal, ⟂ closing
    rel = Rotation.from_matrix(rotate[:, :3, :3] @ presented[:3, :3].T).as_rotvec()
    angle = np.degrees(rel @ axis)
    assert np.allclose(rel, np.radians(angle)[:, None] * axis, atol=1e-9)  # about that axis only
    assert angle.max() == pytest.approx(90.0) and angle.min() == pytest.approx(-90.0)
    assert np.argmax(angle) < np.argmin(angle) and angle[-1] == pytest.approx(0.0, abs=1e-9)
    assert np.abs(np.diff(angle)).max() == pytest.approx(45.0 / hz)
    # shake: horizontal, perpendicular to the closing direction, x = A (1 - cos wt), 3 cycles
    start = segs["shake_present"].base_from_tcp[-1]
    tangential = np.array([-radial[1], radial[0], 0.0])
    assert abs(np.dot(rotation_axis(start), tangential)) == pytest.approx(1.0)
    shake = segs["shake"].base_from_tcp
    moved = shake[:, :3, 3] - start[:3, 3]
    direction = moved[np.argmax(np.linalg.norm(moved, axis=1))].copy()
    assert np.linalg.norm(direction) == pytest.approx(0.5, abs=1e-4)  # 2 A
    direction /= np.linalg.norm(direction)
    assert direction[2] == pytest.approx(0.0) and abs(np.dot(direction, start[:3, 0])) < 1e-9
    x = np.concatenate([[0.0], moved @ direction])
    accel = np.diff(x, 2) * hz**2
    assert np.abs(accel).max() == pytest.approx(10.0, rel=0.01)  # peak A w^2 = 10 m/s^2
    peaks = np.flatnonzero((x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:]))
    assert len(peaks) == 3 and np.allclose(shake[-1], start)
    assert np.allclose(shake[:, :3, :3], start[:3, :3])
    with pytest.raises(InvalidInputError):
        protocol_trajectory(np.diag([1.0, 1.0, 2.0, 1.0]))


def test_presentation_turns_grasps_from_above_and_spares_the_wrist():
    # closing along the radial line (base x): the axis is tangential, a quarter turn off
    lifted = make_transform(DOWN_ACROSS_Y @ Rotation.from_euler("z", 90, degrees=True).as_matrix(),
                            [0.6, 0.0, 0.3])
    assert presentation_yaws(lifted) == (90.0, 90.0)  # shortest: a tie, taken the + way
    lo, hi = -np.radians(175.0), np.radians(175.0)
    # a yaw psi turns A7 by -psi for a tool pointing down: near its lower end the wrist
    # must not turn further down, near its upper end not further up
    near_lower = presentation_yaws(lifted, Wrist(angle=lo + np.radians(60.0), lower=lo, upper=hi))
    near_upper = presentation_yaws(lifted, Wrist(angle=hi - np.radians(60.0), lower=lo, upper=hi))
    assert near_lower[0] == -90.0 and near_upper[0] == 90.0  # turned away from the near end
    for (rotate, shake), start in ((near_lower, lo + np.radians(60.0)), (near_upper, hi - np.radians(60.0))):
        path = start - np.radians(np.cumsum([rotate, shake]))
        margin = np.radians(P.WRIST_MARGIN_DEG)
        assert ((path > lo + margin) & (path < hi - margin)).all()
    # a side grasp (approach along +y, closing along x) rotates about its approach: a
    # wrist roll needs no presentation; its axis is tangential already, so no shake turn
    side = make_transform(np.stack([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]], axis=1), [0.6, 0.0, 0.3])
    assert np.allclose(rotation_axis(side), side[:3, 2])
    assert presentation_yaws(side) == (0.0, 0.0)
    names = [s.name for s in protocol_trajectory(side)]
    assert "rotate_present" not in names and "shake_present" not in names


def test_arm_chain_is_pybullets_forward_kinematics():
    chain = M.arm_chain()
    rng = np.random.default_rng(0)
    with Scene(None) as scene:
        robot = scene.robot
        for _ in range(5):
            q = rng.uniform(robot.lower, robot.upper)
            R.set_arm_joints(scene.client, robot, q)
            T, J = chain.pose_jacobian(q)
            assert np.allclose(T, R.link_pose(scene.client, robot, "tcp"), atol=1e-6)
            # the Jacobian against finite differences of the chain itself
            for j in range(7):
                dq = np.zeros(7)
                dq[j] = 1e-6
                dT = chain.pose(q + dq)
                assert np.allclose((dT[:3, 3] - T[:3, 3]) / 1e-6, J[:3, j], atol=1e-5)


def test_arm_shake_plan_is_what_the_iiwa_can_do():
    # a top-down grasp lifted at 0.6 m, its rotation axis tangential (the default shake)
    start = make_transform(DOWN_ACROSS_Y @ Rotation.from_euler("z", 90, degrees=True).as_matrix(),
                           [0.6, 0.0, 0.25])
    with Scene(None) as scene:
        robot = scene.robot
        q = R.solve_ik(scene.client, robot, start).joints
        lower, upper = robot.lower, robot.upper
    chain = M.arm_chain()
    plan = plan_arm_shake(chain, q, start, lower, upper, default_yaw_deg=0.0, default_sign=1.0)
    again = plan_arm_shake(chain, q, start, lower, upper, default_yaw_deg=0.0, default_sign=1.0)
    assert plan.record == again.record  # deterministic
    names = [s.name for s in plan.segments]
    assert names[-2:] == ["shake", "shake_settle"] and set(names) <= {"shake_present", "shake", "shake_settle"}
    m = plan.record
    assert m["amplitude_m"] == P.SHAKE_AMPLITUDE and m["omega_rad_s"] < P.SHAKE_OMEGA
    # every planned joint sample puts the tcp on the commanded pose, and no joint runs
    # faster than ARM_SPEED_MARGIN of its limit (from one step's motion to the next)
    previous = q
    limit = np.radians(P.ARM_MAX_JOINT_VELOCITY_DEG)
    for seg in plan.segments:
        for T, joints in zip(seg.base_from_tcp[::7], seg.joints[::7]):
            assert np.allclose(chain.pose(joints), T, atol=1e-5)
        steps = np.diff(np.vstack([previous, seg.joints]), axis=0) * C.PHYSICS_HZ
        assert np.allclose(steps, seg.joint_velocities)
        assert (np.abs(steps) <= 1.001 * P.ARM_SPEED_MARGIN * limit).all(), seg.name
        assert ((seg.joints >= lower) & (seg.joints <= upper)).all()
        previous = seg.joints[-1]
    shake = next(s for s in plan.segments if s.name == "shake")
    x = (shake.positions - shake.positions[-1]) @ np.array(m["direction"])
    accel = np.diff(np.concatenate([[0.0], x]), 2) * C.PHYSICS_HZ**2
    assert np.abs(accel).max() == pytest.approx(m["peak_acceleration_m_s2"], rel=0.01)
    # the direction is horizontal, perpendicular to the closing direction after the turn
    closing = shake.base_from_tcp[0][:3, 0]
    assert m["direction"][2] == 0.0 and abs(np.dot(m["direction"], closing)) < 1e-9
    assert np.linalg.norm(m["direction"]) == pytest.approx(1.0)
    assert m["present_yaw_deg"] == m["yaw_from_default_deg"]  # the default yaw is 0 here
    assert m["limited_by"].startswith("joint speed A")
    # an arm that cannot move at all (its joints pinned inside the margin) cannot shake
    pinned = plan_arm_shake(chain, q, start, q - 0.01, q + 0.01, default_yaw_deg=0.0, default_sign=1.0)
    assert pinned.failure == "shake out of reach" and pinned.segments == ()


def test_slip_is_measured_at_the_grasp_centre():
    ref = make_transform(translation=[0.0, 0.0, 0.05])  # object origin 5 cm beyond the tcp
    turned = make_transform(Rotation.from_euler("x", 10, degrees=True).as_matrix()) @ ref
    mm, deg = K.slip(ref, turned)
    assert mm == pytest.approx(0.0, abs=1e-9) and deg == pytest.approx(10.0)
    shifted = make_transform(translation=[0.003, 0.004, 0.0]) @ ref
    assert K.slip(ref, shifted) == pytest.approx((5.0, 0.0))


# --- trials ------------------------------------------------------------------------


def test_grasp_in_empty_air_misses(box):
    mesh, parts = box
    base_from_object = placement(0)
    everything = np.ones(mesh.n_vertices, dtype=bool)
    out = evaluate_grasp(mesh, base_from_object, box_grasp(base_from_object, (0.0, 0.15)),
                         convex_parts=parts, robot="floating", footprint=everything)
    assert out.failure == "missed"
    assert _tests(out) == (False, False, False)
    assert out.part is False  # no contact is in no footprint, however large
    assert np.isnan(out.contacts_object).all() and (out.contact_template_vertices == -1).all()
    assert out.grip_width < 0.001  # closed on nothing
    assert out.sim_seconds == pytest.approx(P.PREGRASP_DISTANCE / P.APPROACH_SPEED + P.CLOSE_DURATION)
    assert set(out.trajectory.phases) == {"approach", "close"} and out.slip == {}


def test_box_grasp_passes_every_test_floating_and_is_deterministic(box):
    mesh, parts = box
    base_from_object = placement(0)
    grasp = box_grasp(base_from_object)
    out = evaluate_grasp(mesh, base_from_object, grasp, convex_parts=parts, robot="floating")
    assert _tests(out) == (True, True, True) and out.failure is None and out.part is None
    assert out.grip_width == pytest.approx(2 * BOX_HALF_WIDTH, abs=0.002)  # hull collision margin
    # finger a is on the tcp's +x = the base's +y side of the box, finger b opposite
    # (on the faces, give or take the hull's 1 mm collision margin)
    a, b = out.contacts_object
    assert a[1] == pytest.approx(BOX_HALF_WIDTH, abs=0.0015)
    assert b[1] == pytest.approx(-BOX_HALF_WIDTH, abs=0.0015)
    assert abs(a[0]) < BOX_HALF_WIDTH and 0.065 < a[2] <= 0.12 and 0.065 < b[2] <= 0.12
    assert mesh.vertices[out.contact_template_vertices][:, 1] @ [1, -1] > 0  # nearest corners, per side
    for test in P.TESTS:
        assert out.slip[test]["mm"] < 2.0 and out.slip[test]["deg"] < 3.0
    assert out.tracking["lift"]["mm"] < 3.0 and out.tracking["rotate"]["deg"] < 2.0
    assert all(v == 0 for v in out.table_contact_steps.values())
    # what the object did: lifted 20 cm, turned 90 deg both ways, carried 0.5 m by the shake
    traj = out.trajectory
    phases = np.array(traj.phases)
    z = traj.base_from_object[:, 2, 3]
    assert z[phases == "lift_settle"][-1] - z[0] == pytest.approx(P.LIFT_HEIGHT, abs=0.005)
    R0 = traj.base_from_object[phases == "lift_settle"][-1][:3, :3]
    turned = [np.degrees(rotation_angle(R0, T[:3, :3])) for T in traj.base_from_object[phases == "rotate"]]
    assert max(turned) == pytest.approx(90.0, abs=3.0)
    shaken = traj.base_from_object[phases == "shake"][:, :3, 3]
    assert np.linalg.norm(shaken - shaken[0], axis=1).max() == pytest.approx(0.5, abs=0.03)
    assert traj.times[-1] == pytest.approx(out.sim_seconds) and traj.arm_joints.shape == (len(traj.times), 0)
    # every protocol constant is in the result
    assert out.protocol == {**P.protocol_dict(), "object_density_kg_m3": 300.0}
    for key, value in {"grip_force_n": 50.0, "lift_height_m": 0.2, "lift_speed_m_s": 0.1,
                       "rotate_speed_deg_s": 45.0, "rotate_angles_deg": [90.0, -90.0, 0.0],
                       "shake_amplitude_m": 0.25, "shake_peak_acceleration_m_s2": 10.0,
                       "shake_cycles": 3, "physics_hz": 240, "solver_iterations": 150,
                       "lateral_friction": 1.0, "spinning_friction": 0.05,
                       "default_density_kg_m3": 300.0, "version": P.VERSION}.items():
        assert out.protocol[key] == value, key
    # the same inputs, the same numbers
    again = evaluate_grasp(mesh, base_from_object, grasp, convex_parts=parts, robot="floating")
    assert again.same_result(out) and again.slip == out.slip
    # a JSON summary plus arrays, and back
    summary = json.loads(json.dumps(out.to_dict(), allow_nan=False))
    assert TrialOutcome.from_parts(summary, out.arrays()).same_result(out)


def test_box_grasp_passes_every_test_arm(box):
    mesh, parts = box
    base_from_object = placement(2)
    out = evaluate_grasp(mesh, base_from_object, box_grasp(base_from_object),
                         convex_parts=parts, robot="arm", record_hz=C.PHYSICS_HZ)
    assert out.robot == "arm" and _tests(out) == (True, True, True) and out.failure is None
    assert out.grip_width == pytest.approx(2 * BOX_HALF_WIDTH, abs=0.002)  # hull collision margin
    assert all(v == 0 for v in out.table_contact_steps.values())  # the arm never hits the table
    # the arm tracks every phase closely, the shake too: it is planned in joint space
    for phase in ("approach", "lift", "rotate_present", "rotate", "shake_present", "shake"):
        if phase in out.tracking:
            assert out.tracking[phase]["mm"] < 10.0 and out.tracking[phase]["deg"] < 2.0, phase
    assert out.tracking["shake"]["mm"] < 2.0
    # the shake the arm ran: the protocol's amplitude and cycles, horizontal and
    # perpendicular to the closing direction, slower than the protocol's (no iiwa posture
    # reaches 1.58 m/s over 0.5 m), never faster, and recorded as such
    m = out.shake_motion
    assert m["amplitude_m"] == P.SHAKE_AMPLITUDE and m["cycles"] == P.SHAKE_CYCLES
    assert 0.4 * P.SHAKE_OMEGA < m["omega_rad_s"] < P.SHAKE_OMEGA and m["time_scale"] < 1.0
    assert m["limited_by"].startswith("joint speed A")
    assert m["peak_acceleration_m_s2"] == pytest.approx(P.SHAKE_AMPLITUDE * m["omega_rad_s"] ** 2)
    assert m["peak_acceleration_m_s2"] <= P.SHAKE_PEAK_ACCELERATION
    p, v_peak, a_peak = _shake_kinematics(out)
    # what the tcp did: 3 cycles, 2A out along the recorded direction ...
    d = np.array(m["direction"])
    x = (p - p[0]) @ d
    assert x.max() == pytest.approx(2 * P.SHAKE_AMPLITUDE, abs=0.002)
    assert np.linalg.norm(p - p[0] - x[:, None] * d, axis=1).max() < 0.002  # on the line
    assert len(np.flatnonzero((x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:]))) == P.SHAKE_CYCLES
    assert len(x) - 1 == round(P.SHAKE_CYCLES * 2 * np.pi / m["omega_rad_s"] * C.PHYSICS_HZ)
    closing = out.trajectory.base_from_tcp[np.array(out.trajectory.phases) == "shake"][0][:3, 0]
    assert d[2] == 0.0 and abs(d @ closing) < 1e-3
    # ... at the commanded speed and acceleration, which never exceed the protocol's
    # (before the plan, tracking the protocol's shake step by step, the saturated
    # joints reversed the tcp with 100-450 m/s^2)
    assert v_peak == pytest.approx(m["peak_speed_m_s"], rel=0.02)
    assert a_peak == pytest.approx(m["peak_acceleration_m_s2"], rel=0.05)
    assert a_peak <= 1.05 * P.SHAKE_PEAK_ACCELERATION
    assert m["achieved_peak_acceleration_m_s2"] == pytest.approx(a_peak)
    joints, times = out.trajectory.arm_joints, out.trajectory.times
    assert joints.shape == (len(times), 7)
    speed = np.abs(np.diff(joints, axis=0)) / np.diff(times)[:, None]
    limit = np.radians(P.ARM_MAX_JOINT_VELOCITY_DEG)
    assert (speed <= 1.01 * limit).all()  # the iiwa's joint speed limits hold
    for test in P.TESTS:
        assert out.slip[test]["mm"] < 2.0
    assert out.protocol == {**P.protocol_dict(), "object_density_kg_m3": 300.0}
    summary = json.loads(json.dumps(out.to_dict(), allow_nan=False))
    assert TrialOutcome.from_parts(summary, out.arrays()).same_result(out)


def test_pipe_wheel_holds_through_the_arm_shake_as_floating(pipe):
    """The planner's grasp on the pipe's wheel held in every floating trial and fell out
    in every arm trial during the shake, when the arm tracked the protocol's shake step by
    step with saturated joints (peak tcp acceleration 240 m/s^2); shaken as the arm can
    (planned, at most the protocol's 10 m/s^2) it holds in both modes."""
    inst, parts = pipe
    base_from_object = placement(1)
    grasp = wheel_grasp(base_from_object, 54.6)
    arm = evaluate_grasp(inst.mesh, base_from_object, grasp, convex_parts=parts, robot="arm",
                         record_hz=C.PHYSICS_HZ)
    floating = evaluate_grasp(inst.mesh, base_from_object, grasp, convex_parts=parts, robot="floating",
                              record_hz=C.PHYSICS_HZ)
    assert _tests(floating) == (True, True, True)
    assert _tests(arm) == (True, True, True) and arm.failure is None
    assert arm.slip["shake"]["mm"] < 20.0 and arm.slip["shake"]["deg"] < 30.0
    assert all(v == 0 for v in arm.table_contact_steps.values())
    for out in (arm, floating):
        _, _, a_peak = _shake_kinematics(out)
        assert a_peak <= 1.07 * P.SHAKE_PEAK_ACCELERATION, out.robot
    assert floating.shake_motion["time_scale"] == pytest.approx(1.0, abs=1e-3)
    assert arm.shake_motion["time_scale"] < 1.0


def test_too_heavy_a_box_drops_during_the_lift(box):
    mesh, parts = box
    base_from_object = placement(0)
    # 1e5 kg/m^3: 19 kg, more than two 50 N pads with friction 1 can hold
    out = evaluate_grasp(mesh, base_from_object, box_grasp(base_from_object), convex_parts=parts,
                         robot="floating", density=1e5)
    assert out.failure == "dropped during lift"
    assert _tests(out) == (False, False, False)
    assert np.isfinite(out.contacts_object).all()  # it was gripped, then slipped
    assert out.slip["lift"]["mm"] > 20.0 and set(out.slip) == {"lift"}
    assert out.sim_seconds <= (P.PREGRASP_DISTANCE / P.APPROACH_SPEED + P.CLOSE_DURATION
                               + P.LIFT_HEIGHT / P.LIFT_SPEED + P.SETTLE_DURATION + 1e-9)


def test_part_accuracy_from_the_finger_contacts(pliers):
    inst, parts = pliers
    base_from_object = placement(3)
    footprint = inst.part_mask("left_handle")
    on = evaluate_grasp(inst.mesh, base_from_object, handle_grasp(inst, "left_handle", base_from_object),
                        convex_parts=parts, robot="floating", footprint=footprint)
    off = evaluate_grasp(inst.mesh, base_from_object, handle_grasp(inst, "right_handle", base_from_object),
                         convex_parts=parts, robot="floating", footprint=footprint)
    assert on.lift and off.lift  # both grasps hold the pliers
    assert on.part is True and off.part is False
    names = inst.part_names
    assert [names[inst.labels[v]] for v in on.contact_template_vertices] == ["left_handle"] * 2
    assert [names[inst.labels[v]] for v in off.contact_template_vertices] == ["right_handle"] * 2
    # the contacts lie on the handle's surface: top-down pinch, within its 12 mm thickness
    assert ((on.contacts_object[:, 2] > 0.0) & (on.contacts_object[:, 2] < 0.013)).all()
    V = inst.mesh.vertices[on.contact_template_vertices]
    assert np.linalg.norm(V - on.contacts_object, axis=1).max() < 0.005
    # finger a on the +x (closing direction) side, the contacts one grip width apart along it
    object_from_tcp = np.linalg.inv(base_from_object) @ handle_grasp(inst, "left_handle", base_from_object)
    across = (on.contacts_object[0] - on.contacts_object[1]) @ object_from_tcp[:3, 0]
    assert across == pytest.approx(on.grip_width, abs=0.004)  # pads sink ~1-3 mm into hull edges


def test_failed_trial_fails_everything():
    out = failed_trial("no kinematically feasible grasp", "floating")
    assert _tests(out) == (False, False, False) and out.part is False
    assert out.failure == "no kinematically feasible grasp" and out.robot == "floating"
    assert out.protocol == P.protocol_dict()
    summary = json.loads(json.dumps(out.to_dict(), allow_nan=False))
    assert summary["contacts_object"] == [[None] * 3] * 2 and summary["grip_width"] is None
    assert TrialOutcome.from_parts(summary, out.arrays()).same_result(out)
    with pytest.raises(InvalidInputError):
        failed_trial("", "arm")


def test_unreachable_grasp_is_a_failed_trial_and_bad_input_an_error(box):
    mesh, parts = box
    base_from_object = placement(0)
    far = make_transform(DOWN_ACROSS_Y, [1.4, 0.0, 0.1])
    out = evaluate_grasp(mesh, base_from_object, far, convex_parts=parts, robot="arm")
    assert out.failure == "unreachable" and _tests(out) == (False, False, False) and out.part is False
    grasp = box_grasp(base_from_object)
    with pytest.raises(InvalidInputError, match="robot"):
        evaluate_grasp(mesh, base_from_object, grasp, convex_parts=parts, robot="gantry")
    with pytest.raises(InvalidInputError, match="footprint"):
        evaluate_grasp(mesh, base_from_object, grasp, convex_parts=parts, footprint=np.ones(3, bool))
    with pytest.raises(InvalidInputError, match="arm_joints_grasp"):
        evaluate_grasp(mesh, base_from_object, grasp, convex_parts=parts, arm_joints_grasp=np.zeros(7))
    with pytest.raises(InvalidInputError, match="convex_parts"):
        evaluate_grasp(mesh, base_from_object, grasp, convex_parts=None)


@pytest.mark.slow
def test_pliers_handle_in_arm_mode_is_deterministic(pliers):
    inst, parts = pliers
    base_from_object = placement(3)
    grasp = handle_grasp(inst, "left_handle", base_from_object)
    kw = dict(convex_parts=parts, robot="arm", footprint=inst.part_mask("left_handle"))
    out = evaluate_grasp(inst.mesh, base_from_object, grasp, **kw)
    assert out.lift and out.part is True
    assert all(v == 0 for v in out.table_contact_steps.values())
    assert evaluate_grasp(inst.mesh, base_from_object, grasp, **kw).same_result(out)
