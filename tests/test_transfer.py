"""The transfer stage: Kabsch (eq. 2), the finger-closing model, the walk down the ranked
list with its reach and collision checks, and the local re-planning (eq. 3).

Grasps are built by hand (a top-down pinch across the pliers' left handle), and the
correspondence is exact: every deformation of a dataset object shares the template
triangulation, so p2p_12 = arange(n).
"""

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from pipeline import objects
from pipeline.errors import InvalidInputError
from pipeline.grasp import GRIPPER, GraspSet
from pipeline.sim import Scene, placement
from pipeline.sim import constants as SC
from pipeline.sim import robot as R
from pipeline.sim.transforms import invert, make_transform, rotation_angle, transform_points
from pipeline.transfer import (
    REASONS,
    TransferParams,
    TransferResult,
    finger_contacts,
    kabsch,
    surface_points,
    transfer_grasps,
)
from pipeline.transfer.replan import pattern_search

REGION = "left_handle"


# --------------------------------------------------------------------------- helpers


def pinch_pose(inst, along: float = 0.0, height: float = 0.0325) -> np.ndarray:
    """mesh_from_tcp (4, 4): a top-down pinch across the left handle's width, `along` m
    from its centre along its axis; the fingertips 2.5 mm above the table."""
    handle = inst.mesh.vertices[inst.part_mask(REGION)]
    centre = handle.mean(0)
    xy = handle[:, :2] - centre[:2]
    axis = np.linalg.eigh(xy.T @ xy)[1][:, 1]
    x = np.array([-axis[1], axis[0], 0.0])  # closing: across the handle
    z = np.array([0.0, 0.0, -1.0])  # approach: straight down
    return make_transform(np.column_stack([x, np.cross(z, x), z]), [*(centre[:2] + along * axis), height])


def grasp_set(inst, poses, contact_vertices=None) -> GraspSet:
    """A ranked GraspSet of `poses` on `inst` with its contacts from the closing model."""
    points = surface_points(inst.mesh.vertices, inst.mesh.faces, TransferParams().sample_spacing)
    tree = cKDTree(inst.mesh.vertices)
    contacts = []
    for pose in poses:
        c, hit = finger_contacts(points, pose)
        contacts.append(c if hit.all() else np.zeros((2, 3)))  # a deliberately bad grasp
    contacts = np.array(contacts)
    cv = tree.query(contacts.reshape(-1, 3))[1].reshape(-1, 2) if contact_vertices is None else contact_vertices
    g = len(poses)
    return GraspSet(np.array(poses), contacts, np.zeros((g, 2, 3)), cv,
                    np.linalg.norm(contacts[:, 0] - contacts[:, 1], axis=1), np.linspace(1.0, 0.5, g))


def run(source, target, grasps, base_from_mesh_2=None, **kw):
    """transfer_grasps from the source's left handle, exact map, source faces given."""
    kw.setdefault("faces_1", source.mesh.faces)
    return transfer_grasps(grasps, source.mesh.vertices, source.part_mask(REGION), target.mesh.vertices,
                           target.mesh.faces, np.arange(source.mesh.n_vertices),
                           placement(0) if base_from_mesh_2 is None else base_from_mesh_2, **kw)


@pytest.fixture(scope="module")
def pliers():
    return [objects.load_object("pliers", k) for k in range(5)]


@pytest.fixture(scope="module")
def scene():
    with Scene(None, gravity=False) as s:
        yield s


# --------------------------------------------------------------------------- eq. 2


def test_kabsch_recovers_a_rigid_motion_to_1e9():
    rng = np.random.default_rng(7)
    P = rng.normal(scale=0.05, size=(200, 3))
    T = make_transform(Rotation.random(random_state=3).as_matrix(), [0.3, -0.2, 0.1])
    Q = transform_points(T, P)
    assert np.abs(kabsch(P, Q) - T).max() < 1e-9
    # weights: outliers at weight 0 change nothing
    Q_bad = Q.copy()
    Q_bad[:20] += rng.normal(scale=0.05, size=(20, 3))
    w = np.r_[np.zeros(20), np.ones(180)]
    assert np.abs(kabsch(P, Q_bad, weights=w) - T).max() < 1e-9
    assert np.abs(kabsch(P, Q_bad) - T).max() > 1e-3  # ... and they do matter unweighted
    # the identity
    assert np.abs(kabsch(P, P) - np.eye(4)).max() < 1e-12


def test_kabsch_never_returns_a_reflection():
    rng = np.random.default_rng(1)
    P = rng.normal(scale=0.05, size=(100, 3)) * [3.0, 2.0, 1.0]
    mirror = np.diag([-1.0, 1.0, 1.0])
    Q = P @ mirror.T  # the best orthogonal map is the mirror itself (det -1)
    T = kabsch(P, Q)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0, abs=1e-12)
    assert np.abs(T[:3, :3] @ T[:3, :3].T - np.eye(3)).max() < 1e-12
    cost = np.sum((transform_points(T, P) - Q) ** 2)
    # it is the best proper rotation: no random rotation (with its best translation) does better
    for Rm in Rotation.random(2000, random_state=2).as_matrix():
        t = Q.mean(0) - Rm @ P.mean(0)
        assert cost <= np.sum((P @ Rm.T + t - Q) ** 2) + 1e-12
    # a flat set's mirror image is a 180° turn: fitted exactly, by a rotation
    flat = P * [1.0, 1.0, 0.0]
    T_flat = kabsch(flat, flat @ mirror.T)
    assert np.linalg.det(T_flat[:3, :3]) == pytest.approx(1.0, abs=1e-12)
    assert np.abs(transform_points(T_flat, flat) - flat @ mirror.T).max() < 1e-12


def test_kabsch_refuses_what_determines_no_rotation():
    line = np.outer(np.linspace(0, 1, 10), [1.0, 2.0, 3.0])
    with pytest.raises(InvalidInputError, match="collinear"):
        kabsch(line, line + 1.0)
    with pytest.raises(InvalidInputError, match="at least 3"):
        kabsch(np.eye(3)[:2], np.eye(3)[:2])
    with pytest.raises(InvalidInputError):
        kabsch(np.zeros((5, 3)), np.zeros((4, 3)))
    with pytest.raises(InvalidInputError):
        kabsch(np.eye(3), np.eye(3), weights=[1.0, -1.0, 1.0])


# --------------------------------------------------------------------------- the finger model


def test_finger_contacts_on_a_box():
    """A 40 x 20 x 30 mm box (world x, y, z) pinched from above across its 20 mm side."""
    box = trimesh.creation.box(extents=(0.04, 0.02, 0.03))
    points = surface_points(np.asarray(box.vertices), np.asarray(box.faces), 0.002)
    down = np.column_stack([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # tcp x = world y
    contacts, hit = finger_contacts(points, make_transform(down, [0.0, 0.0, 0.0]))
    assert hit.all()
    # the pads meet the two y faces; each contact is the centre of the touched patch
    assert np.allclose(contacts, [[0.0, 0.01, 0.0], [0.0, -0.01, 0.0]], atol=1e-9)
    # off centre by 3 mm along the closing direction: both still touch, where the faces are
    contacts, hit = finger_contacts(points, make_transform(down, [0.0, -0.003, 0.0]))
    assert hit.all() and np.allclose(contacts[:, 1], [0.01, -0.01], atol=1e-9)
    # the box entirely on finger a's side: finger b closes on nothing
    contacts, hit = finger_contacts(points, make_transform(down, [0.0, -0.02, 0.0]))
    assert hit.tolist() == [True, False] and np.isnan(contacts[1]).all()
    assert contacts[0, 1] == pytest.approx(0.01, abs=1e-9)
    # the pads only reach 30 mm down from the tcp: 50 mm above the box, nothing is touched
    _, hit = finger_contacts(points, make_transform(down, [0.0, 0.0, 0.05 + 0.015]))
    assert not hit.any()


# --------------------------------------------------------------------------- eq. 3


def test_pattern_search_finds_a_known_minimum():
    target = np.array([0.003, -0.001, 0.0, 0.02, 0.0, -0.01])
    weights = np.array([1.0, 1.0, 1.0, 0.05, 0.05, 0.05])
    x, fx, n = pattern_search(lambda x: float(np.sum(weights * np.abs(x - target))), np.zeros(6),
                              np.r_[[0.002] * 3, [0.035] * 3], np.r_[[0.00025] * 3, [0.004] * 3],
                              np.r_[[0.008] * 3, [0.1] * 3], 1000)
    assert np.abs(x - target)[:3].max() <= 0.00025 and np.abs(x - target)[3:].max() <= 0.004
    assert n < 1000


def bar_mesh():
    """A 100 x 20 x 15 mm bar on the table (object frame), faces cut to <= 2 mm triangles,
    so a pad on a side face touches a flat patch and slides with the gripper."""
    box = trimesh.creation.box(extents=(0.1, 0.02, 0.015))
    v, f = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, max_edge=0.002)
    bar = trimesh.Trimesh(v, f, process=True)
    bar.apply_translation([0.0, 0.0, 0.0075])
    return np.asarray(bar.vertices), np.asarray(bar.faces)


@pytest.mark.parametrize("offset", [0.004, 0.010])
def test_eq3_follows_a_known_offset_of_p_Y_as_far_as_its_weights_say(scene, offset):
    """p_Y moved `offset` along the bar (tcp y, the pads' width) from where the pads touch.
    Eq. 3 with ε quadratic trades 2 mu_1 |d − δ| against mu_2 δ² / change_scale: it
    follows p_Y fully up to mu_1 change_scale / mu_2 = 5 mm, and not much beyond."""
    params = TransferParams()
    cap = params.mu_1 * params.change_scale / params.mu_2
    V, F = bar_mesh()
    down = np.column_stack([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # closing across the bar
    pose = make_transform(down, [0.0, 0.0, 0.034])
    points = surface_points(V, F, params.sample_spacing)
    contacts, hit = finger_contacts(points, pose)
    assert hit.all() and np.allclose(np.abs(contacts[:, 1]), 0.01, atol=params.contact_band)
    # the source grasp's contact vertices: those nearest the contacts moved along the bar
    cv = cKDTree(V).query(contacts + pose[:3, 1] * offset)[1]
    grasps = GraspSet(pose[None], contacts[None], np.zeros((1, 2, 3)), cv[None], np.array([0.02]), np.ones(1))
    # p_Y from the given contact vertices (with "model" they would be recomputed, and the
    # offset would vanish)
    res = transfer_grasps(grasps, V, np.ones(len(V), bool), V, F, np.arange(len(V)), placement(0), scene=scene,
                          params=TransferParams(source_contacts="planner"))
    assert res.chosen == 0
    r = res.records[0]
    d = r.residual_before.mean()
    assert abs(d - offset) < 0.001  # the vertex grid is 2 mm
    assert r.cost_after < r.cost_before
    assert abs(r.delta[0]) < 0.0005  # no reason to move along the closing direction
    assert np.allclose((invert(pose) @ res.mesh_2_from_tcp)[:3, 3], r.delta[:3], atol=1e-12)
    if d < cap:  # followed all the way
        assert abs(r.delta[1] - d) < 0.0007 and r.residual_after.max() < 0.0005
    else:  # followed as far as the weights allow: ~5 mm, plus a slight tilt of the pads
        assert abs(r.delta[1] - cap) < 0.0005
        assert d - cap - 0.002 < r.residual_after.min() and r.residual_after.max() < d - cap + 0.0005


def rod_mesh(radius: float = 0.006):
    """A 100 mm rod of `radius` lying on the table along x (object frame), <= 2 mm triangles."""
    rod = trimesh.creation.cylinder(radius=radius, height=0.1, sections=64)
    rod.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    v, f = trimesh.remesh.subdivide_to_size(rod.vertices, rod.faces, max_edge=0.002)
    return np.asarray(v) + [0.0, 0.0, radius], np.asarray(f)


def test_eq3_never_leaves_a_pad_touching_at_its_fingertip(scene):
    """A rod pinched from above, the fingertips 6 mm below its equator; p_Y (map error)
    on its upper half, 50 degrees up. Eq. 3 lifts the grasp towards p_Y: without the
    planner's fingertip rule until the pads hold the rod by their last millimetre (how a
    re-planned pliers grasp dropped in Table I); with it, never closer than pad_margin.
    A start too near the fingertips is moved out, or refused when it may not move."""
    r = 0.010
    V, F = rod_mesh(r)
    down = np.column_stack([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # closing across the rod

    def transferred(below: float, **kw):
        pose = make_transform(down, [0.0, 0.0, r - below + GRIPPER.finger_length / 2])
        contacts, hit = finger_contacts(surface_points(V, F, TransferParams().sample_spacing), pose)
        assert hit.all()
        up = np.radians(50.0)
        p_Y = np.column_stack([np.zeros(2), np.sign(contacts[:, 1]) * r * np.cos(up), np.full(2, r + r * np.sin(up))])
        cv = cKDTree(V).query(p_Y)[1]
        grasps = GraspSet(pose[None], contacts[None], np.zeros((1, 2, 3)), cv[None], np.array([2 * r]), np.ones(1))
        params = TransferParams(source_contacts="planner", mu_1=1.0, **kw)
        res = transfer_grasps(grasps, V, np.ones(len(V), bool), V, F, np.arange(len(V)), placement(0), scene=scene,
                              params=params)
        if res.chosen is None:
            return res, None
        return res, GRIPPER.finger_length / 2 - transform_points(invert(res.mesh_2_from_tcp), res.contacts)[:, 2]

    margin = TransferParams().pad_margin
    res, tip = transferred(0.006, pad_margin=0.0)
    assert res.chosen == 0 and res.records[0].delta[2] < -0.003  # lifted, towards p_Y
    assert tip.max() < 0.5 * margin  # held by the fingertips
    res, tip = transferred(0.006)
    assert res.chosen == 0 and tip.min() >= margin
    # the fingertips at the equator: the search climbs out of it, downwards (tcp +z)
    res, tip = transferred(0.0)
    assert res.records[0].cost_before >= 1.0  # Ψ: the start fails the rule
    assert res.chosen == 0 and res.records[0].delta[2] > 0.0 and tip.min() >= margin
    res, _ = transferred(0.0, max_shift=0.0, max_rotation_deg=0.0)
    assert res.chosen is None and res.records[0].reason == "fingertip_contact"
    assert "from its fingertip" in res.records[0].detail


def test_a_very_large_mu2_leaves_the_grasp_unchanged(pliers, scene):
    """The same p_Y offset on the pliers' handle: with the paper's weights the grasp moves
    towards it, with mu_2 = 1e6 it stays exactly where Kabsch put it."""
    source = pliers[0]
    pose = pinch_pose(source)
    exact = grasp_set(source, [pose])
    shifted = cKDTree(source.mesh.vertices).query(exact.contacts[0] + pose[:3, 1] * 0.004)[1]
    grasps = grasp_set(source, [pose], contact_vertices=shifted[None])
    planner = TransferParams(source_contacts="planner")
    moving = run(source, pliers[1], grasps, scene=scene, params=planner)
    m = moving.records[0]
    assert moving.chosen == 0 and m.delta.any() and m.cost_after < m.cost_before
    stiff = run(source, pliers[1], grasps, scene=scene, params=planner.replace(mu_2=1e6))
    s = stiff.records[0]
    assert stiff.chosen == 0 and not s.delta.any()
    assert np.array_equal(stiff.mesh_2_from_tcp, s.mesh_2_from_tcp_kabsch)
    assert np.array_equal(s.residual_after, s.residual_before) and s.residual_before.sum() > 0.003
    assert s.cost_after == s.cost_before


def test_p_Y_comes_from_where_the_pads_touch_the_source(pliers, scene):
    """A planner's contact vertex 4 mm from where the pad really touches: by default
    (source_contacts "model", the paper's p_X) p_Y is where the pads touch, so under the
    exact map of a rigidly moved handle there is nothing to re-plan; "planner" takes the
    given vertex and sees the 4 mm."""
    source = pliers[0]
    pose = pinch_pose(source)
    exact = grasp_set(source, [pose])
    shifted = cKDTree(source.mesh.vertices).query(exact.contacts[0] + pose[:3, 1] * 0.004)[1]
    grasps = grasp_set(source, [pose], contact_vertices=shifted[None])
    model = run(source, pliers[1], grasps, scene=scene).records[0]
    assert np.abs(model.p_X - exact.contacts[0]).max() < 1e-9  # the closing model on the source
    assert model.contact_vertices_1 != tuple(shifted)
    assert model.residual_before.max() < 1e-6 and not model.delta.any()
    given = run(source, pliers[1], grasps, scene=scene, params=TransferParams(source_contacts="planner")).records[0]
    assert given.contact_vertices_1 == tuple(shifted) and np.isnan(given.p_X).all()
    assert given.residual_before.min() > 0.003


# --------------------------------------------------------------------------- the walk down the list


def test_walks_down_the_list_recording_why_each_grasp_failed(pliers, scene):
    source = pliers[0]
    pose = pinch_pose(source)
    far = pose.copy()
    far[0, 3] += 2.0  # 2 m further out: beyond the arm's reach
    below = pose.copy()
    below[:3, :3] = pose[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # approaching from below the table
    below[2, 3] = 0.0065
    above = pose.copy()
    above[2, 3] = 0.12  # the pads close 6 cm above the handle
    res = run(source, pliers[1], grasp_set(source, [far, below, above, pose]), base_from_mesh_2=placement(5),
              scene=scene)
    reasons = [r.reason for r in res.records]
    assert res.chosen == 3 and reasons[3] is None and res.reason is None
    assert reasons[0] == "unreachable" and "beyond its" in res.records[0].detail  # no IK needed to tell
    assert "IK misses" in res.records[1].detail or reasons[1] != "unreachable"
    assert np.isnan(res.records[0].ik_errors_kabsch).all() and res.records[1].ik_errors_kabsch[0] > 0.1
    assert reasons[1] in ("unreachable", "arm_collision", "table_collision")
    assert reasons[2] == "cannot_close" and "finger a and finger b close on nothing" in res.records[2].detail
    assert set(reasons[:3]) <= set(REASONS)
    assert res.rejections() == {reasons[0]: 1 + (reasons[1] == reasons[0]), reasons[2]: 1,
                                **({} if reasons[1] == reasons[0] else {reasons[1]: 1})}


def test_reach_flags_an_arm_that_would_touch_the_table(pliers, scene):
    """A horizontal approach 2 cm above the table puts the wrist on the table top: IK
    reaches it, the arm check refuses it; a top-down approach is fine."""
    from pipeline.transfer.reach import Reach

    hull = transform_points(placement(0), pliers[0].mesh.vertices)
    horizontal = Rotation.from_euler("y", 90, degrees=True).as_matrix()  # tcp z = base +x
    with Reach(scene, hull) as reach:
        low = reach.check(make_transform(horizontal, [0.6, 0.0, 0.02]))
        assert low.reason == "arm_collision" and "near the table" in low.detail
        assert low.ik_errors[[0, 2]].max() < 0.005  # reached: it is the arm, not the IK
        top = reach.check(make_transform(np.diag([1.0, -1.0, -1.0]), [0.6, 0.0, 0.05]))
        assert top.reason is None and np.isfinite(top.joints_grasp).all()
        assert np.abs(top.joints_grasp - top.joints_pregrasp).max() < TransferParams().max_joint_step


def test_gripper_that_would_hit_a_neighbouring_part_is_rejected(pliers, scene):
    """On the nearly closed pliers the right handle lies where the fully open finger a
    must go; on the closed ones the fully open fingers reach past both handles and pinch
    them together, where fingers opened just wider than the handle land on the other one."""
    source = pliers[0]
    grasps = grasp_set(source, [pinch_pose(source)])
    fully_open = TransferParams(opening_clearance=None)
    res = run(source, pliers[3], grasps, scene=scene, params=fully_open)
    assert res.chosen is None
    r = res.records[0]
    assert r.reason == "gripper_collision" and "finger_a" in r.detail
    assert r.mesh_2_from_tcp_replanned is not None  # re-planning tried to get out of it
    both = run(source, pliers[4], grasps, scene=scene, params=fully_open)
    assert both.chosen == 0 and both.opening == GRIPPER.stroke
    assert both.records[0].residual_after[0] > 0.01  # finger a is on the other handle
    narrow = run(source, pliers[4], grasps, scene=scene, params=TransferParams(opening_clearance=0.015))
    assert narrow.records[0].opening == pytest.approx(grasps.width[0] + 0.03)
    assert narrow.chosen is None and narrow.records[0].reason == "gripper_collision"
    # the default opens 8 mm beyond the grasp on each side: where the handles are ~20 mm
    # apart (d3) the fingers fit between them
    default = run(source, pliers[3], grasps, scene=scene)
    assert default.records[0].opening == pytest.approx(grasps.width[0] + 0.016)


def test_no_feasible_grasp_is_a_failed_result_not_an_error(pliers, scene):
    source = pliers[0]
    grasps = grasp_set(source, [pinch_pose(source, along=a) for a in (-0.02, 0.0, 0.02)])
    far_away = placement(0)
    far_away[0, 3] += 2.0
    res = run(source, pliers[1], grasps, base_from_mesh_2=far_away, scene=scene)
    assert res.chosen is None and not res.feasible
    assert res.reason == "no feasible grasp among the 3 tried of 3: 3 unreachable"
    assert [r.reason for r in res.records] == ["unreachable"] * 3
    assert res.mesh_2_from_tcp is None and res.joints_grasp is None
    # max_grasps bounds the walk
    short = run(source, pliers[1], grasps, base_from_mesh_2=far_away, scene=scene,
                params=TransferParams(max_grasps=2))
    assert len(short.records) == 2 and short.reason.startswith("no feasible grasp among the 2 tried of 3")
    # nothing planned: a result too
    empty = run(source, pliers[1], GraspSet.empty(), scene=scene)
    assert empty.chosen is None and empty.reason == "no grasps to transfer" and empty.records == ()


# --------------------------------------------------------------------------- transfers


def test_identity_map_on_the_same_mesh_keeps_the_grasp(pliers):
    source = pliers[0]
    pose = pinch_pose(source)
    grasps = grasp_set(source, [pose])
    # scene=None: one is made and closed inside; faces_1: the source contacts on the same
    # surface samples as the target's
    res = run(source, source, grasps, base_from_mesh_2=placement(0), faces_1=source.mesh.faces)
    assert np.abs(res.mesh_2_from_mesh_1 - np.eye(4)).max() < 1e-9 and res.region_rms < 1e-12
    r = res.records[0]
    assert np.abs(r.mesh_2_from_tcp_kabsch - pose).max() < 1e-9
    # p_c is where p_Y is: nothing for eq. 3 to improve, the grasp is the original
    assert res.chosen == 0 and r.residual_before.max() < 1e-12 and not r.delta.any()
    assert np.abs(res.mesh_2_from_tcp - pose).max() < 1e-9
    assert np.abs(res.contacts - grasps.contacts[0]).max() < 1e-9
    assert res.opening == pytest.approx(grasps.width[0] + 0.016)  # the default: 8 mm beyond each contact
    # source contacts from its vertices alone: p_Y off by sub-millimetres, and so is the grasp
    coarse = run(source, source, grasps, base_from_mesh_2=placement(0), faces_1=None)
    assert coarse.chosen == 0 and coarse.records[0].residual_before.max() < 0.002
    assert np.linalg.norm(coarse.mesh_2_from_tcp[:3, 3] - pose[:3, 3]) < 0.0015
    assert np.degrees(rotation_angle(coarse.mesh_2_from_tcp[:3, :3], pose[:3, :3])) < 2.0


@pytest.mark.parametrize("deformation, seed", [(1, 3), (2, 8)])
def test_transfer_to_a_deformed_pliers_reaches_the_grasp(pliers, scene, deformation, seed):
    source, target = pliers[0], pliers[deformation]
    grasps = grasp_set(source, [pinch_pose(source)])
    base_from_mesh_2 = placement(seed)
    res = run(source, target, grasps, base_from_mesh_2=base_from_mesh_2, scene=scene)
    assert res.chosen == 0
    # the handle moved rigidly with the hinge: Kabsch explains it to well under a millimetre
    assert res.region_rms < 0.001
    handle_1 = source.mesh.vertices[source.part_mask(REGION)]
    handle_2 = target.mesh.vertices[target.part_mask(REGION)]
    assert np.abs(transform_points(res.mesh_2_from_mesh_1, handle_1) - handle_2).max() < 0.003
    assert np.rad2deg(rotation_angle(res.mesh_2_from_mesh_1[:3, :3], np.eye(3))) > 5.0  # it did turn
    # the fingers touch where the source's contacts went
    r = res.records[0]
    assert r.residual_after.max() < 0.002
    assert np.allclose(res.base_from_tcp, base_from_mesh_2 @ res.mesh_2_from_tcp, atol=1e-12)
    # the IK answers put the tcp there (checked here by forward kinematics), inside the limits
    for joints, want in ((res.joints_grasp, res.base_from_tcp),
                         (res.joints_pregrasp, res.base_from_tcp @ make_transform(None, [0, 0, -0.1]))):
        assert np.all(joints >= scene.robot.lower) and np.all(joints <= scene.robot.upper)
        R.set_arm_joints(scene.client, scene.robot, joints)
        fk = R.link_pose(scene.client, scene.robot, "tcp")
        assert np.linalg.norm(fk[:3, 3] - want[:3, 3]) < 0.005
        assert np.degrees(rotation_angle(fk[:3, :3], want[:3, :3])) < 3.0
    R.set_arm_joints(scene.client, scene.robot, np.array(SC.ARM_REST))


def test_permuted_target_gives_the_same_grasp(pliers, scene):
    """Vertex order means nothing: the target's vertices permuted (faces and p2p_12
    remapped) give the same chosen pose, and the same input twice the same result."""
    source, target = pliers[0], pliers[2]
    grasps = grasp_set(source, [pinch_pose(source, along=-0.015), pinch_pose(source)])
    base_from_mesh_2 = placement(11)
    a = run(source, target, grasps, base_from_mesh_2=base_from_mesh_2, scene=scene)
    perm = np.random.default_rng(0).permutation(target.mesh.n_vertices)
    new_index = np.empty_like(perm)
    new_index[perm] = np.arange(len(perm))
    b = transfer_grasps(grasps, source.mesh.vertices, source.part_mask(REGION), target.mesh.vertices[perm],
                        new_index[target.mesh.faces], new_index[np.arange(source.mesh.n_vertices)],
                        base_from_mesh_2, scene=scene, faces_1=source.mesh.faces)
    assert a.chosen == b.chosen == 0
    assert np.array_equal(a.mesh_2_from_tcp, b.mesh_2_from_tcp)
    assert np.array_equal(a.joints_grasp, b.joints_grasp)
    assert np.array_equal(a.records[0].delta, b.records[0].delta)
    again = run(source, target, grasps, base_from_mesh_2=base_from_mesh_2, scene=scene)
    assert json.dumps(again.to_dict()) == json.dumps(a.to_dict())


# --------------------------------------------------------------------------- the value and its checks


def test_result_round_trips_through_json_and_npz(pliers, scene, tmp_path):
    source = pliers[0]
    pose = pinch_pose(source)
    far = pose.copy()
    far[0, 3] += 2.0  # unreachable: rejected before re-planning, so it has no p_c, no δ
    res = run(source, pliers[1], grasp_set(source, [far, pose]), scene=scene)
    d = res.to_dict()
    text = json.dumps(d, allow_nan=False)  # NaN (no contact) written as null
    back = TransferResult.from_dict(json.loads(text))
    assert json.dumps(back.to_dict(), allow_nan=False) == text
    assert back.chosen == 1 and np.array_equal(back.base_from_tcp, res.base_from_tcp)
    assert np.isnan(back.records[0].p_c_before).all()
    assert d["params"] == TransferParams().to_dict() and d["version"] == 1
    arrays = res.to_arrays()
    np.savez(tmp_path / "t.npz", **arrays)
    with np.load(tmp_path / "t.npz", allow_pickle=False) as z:
        assert z["records/mesh_2_from_tcp_kabsch"].shape == (2, 4, 4)
        assert np.isnan(z["records/delta"][0]).all() and np.array_equal(z["records/rank"], [0, 1])
        assert np.array_equal(z["joints_grasp"], res.joints_grasp)


def test_the_callers_scene_is_left_as_it_was(pliers, scene):
    import pybullet as pb

    source = pliers[0]
    R.set_arm_joints(scene.client, scene.robot, np.array(SC.ARM_REST) + 0.1)
    before = R.arm_joints(scene.client, scene.robot)
    bodies = pb.getNumBodies(physicsClientId=scene.client)
    run(source, pliers[1], grasp_set(source, [pinch_pose(source)]), scene=scene)
    assert np.array_equal(R.arm_joints(scene.client, scene.robot), before)
    assert pb.getNumBodies(physicsClientId=scene.client) == bodies  # the target's hull is gone
    R.set_arm_joints(scene.client, scene.robot, np.array(SC.ARM_REST))


def test_params_are_checked():
    assert TransferParams().mu_1 == 0.2 and TransferParams().mu_2 == 0.8
    assert TransferParams.from_dict(TransferParams().to_dict()) == TransferParams()
    for bad in ({"mu_1": float("nan")}, {"mu_2": -1.0}, {"max_grasps": 2.5}, {"max_grasps": True},
                {"position_tolerance": 0.0}, {"opening_clearance": "wide"}, {"shift_step": 0.0001}):
        with pytest.raises(InvalidInputError):
            TransferParams(**bad)
    with pytest.raises(InvalidInputError, match="unknown"):
        TransferParams.from_dict({"mu3": 1.0})
    assert TransferParams(opening_clearance=None).opening_clearance is None


def test_bad_input_is_an_error_with_a_message(pliers):
    source = pliers[0]
    grasps = grasp_set(source, [pinch_pose(source)])
    n = source.mesh.n_vertices
    V, F, region = source.mesh.vertices, source.mesh.faces, source.part_mask(REGION)
    cases = [
        ((grasps, V, region, V, F, np.full(n, n), placement(0)), "p2p_12"),
        ((grasps, V, region[:-1], V, F, np.arange(n), placement(0)), "region_1"),
        ((grasps, V, np.zeros(n, bool), V, F, np.arange(n), placement(0)), "at least 3"),
        ((grasps, V, region, V, F, np.arange(n).astype(float), placement(0)), "p2p_12"),
        ((grasps, V, region, V, F, np.arange(n), 2.0 * placement(0)), "rigid"),
        ((grasps.to_arrays(), V, region, V, F, np.arange(n), placement(0)), "GraspSet"),
    ]
    for args, match in cases:
        with pytest.raises(InvalidInputError, match=match):
            transfer_grasps(*args)


def test_the_local_fit_follows_the_part_of_a_bent_region_under_the_fingers():
    """A region of two rigid halves, one rotated 40 degrees at the joint (an arm at its
    shoulder): the fit weighted about the grasp recovers that half's motion; the
    region-wide fit (eq. 2) is off there by the bend's lever arm."""
    from pipeline.transfer.rigid import local_transform, region_transform
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    upper = rng.uniform([-0.06, -0.01, -0.01], [0.0, 0.01, 0.01], (300, 3))   # stays
    lower = rng.uniform([0.0, -0.01, -0.01], [0.06, 0.01, 0.01], (300, 3))    # rotates about the joint
    V1 = np.vstack([upper, lower])
    R = Rotation.from_euler("z", 40, degrees=True).as_matrix()
    V2 = np.vstack([upper, lower @ R.T])
    region = np.ones(len(V1), dtype=bool)
    p2p = np.arange(len(V1))
    grasp_centre = np.array([0.045, 0.0, 0.0])  # on the rotated half
    T_local, _ = local_transform(V1, region, V2, p2p, grasp_centre, sigma=0.01)
    T_region, _ = region_transform(V1, region, V2, p2p)
    moved = lambda T: T[:3, :3] @ grasp_centre + T[:3, 3]
    truth = R @ grasp_centre
    assert np.linalg.norm(moved(T_local) - truth) < 0.002
    assert np.linalg.norm(moved(T_region) - truth) > 2 * np.linalg.norm(moved(T_local) - truth) + 0.003
    np.testing.assert_allclose(local_transform(V1, region, V1, p2p, grasp_centre, 0.01)[0], np.eye(4), atol=1e-9)
