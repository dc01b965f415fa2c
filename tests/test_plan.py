"""The plan stage: LoCoMo metric, antipodal pairs, gripper poses, collision, ranking.

Most tests run on boxes built here, whose answers are known in closed form (a 40 mm
box is grasped 40 mm wide across its faces; a box wider than the stroke not at all).
"""

import dataclasses
import json
import math

import numpy as np
import pytest

from pipeline.errors import InvalidInputError
from pipeline.geometry import is_closed, signed_volume
from pipeline.grasp import GRIPPER, GraspSet
from pipeline.plan import (
    PlanParams,
    antipodal_pairs,
    approach_poses,
    closing_blocked,
    gripper_collides,
    locomo_metric,
    plan_grasps,
    sample_cloud,
    zero_moment_shift,
)
from pipeline.plan.collision import CollisionCloud, first_per_cell, folded_boxes
from pipeline.plan.locomo import finger_shift

PARAMS = PlanParams()
SIGMA = PARAMS.sigma * GRIPPER.contact_radius
CONE = math.atan(PARAMS.friction_scale * GRIPPER.friction)


# --------------------------------------------------------------------------- fixtures


def box_mesh(lo, hi, step=0.004):
    """A closed, outward-wound box [lo, hi] (m) triangulated on a grid of about `step`."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    V, F = [], []
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3  # e_i x e_j = e_k
        ni = max(1, int(round((hi[i] - lo[i]) / step)))
        nj = max(1, int(round((hi[j] - lo[j]) / step)))
        u = np.linspace(lo[i], hi[i], ni + 1)
        v = np.linspace(lo[j], hi[j], nj + 1)
        uu, vv = np.meshgrid(u, v, indexing="ij")
        for side, level in ((1, hi[k]), (-1, lo[k])):
            p = np.zeros((ni + 1, nj + 1, 3))
            p[..., i], p[..., j], p[..., k] = uu, vv, level
            base = sum(len(x) for x in V)
            V.append(p.reshape(-1, 3))
            idx = base + np.arange((ni + 1) * (nj + 1)).reshape(ni + 1, nj + 1)
            a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
            tri = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
            F.append(tri if side > 0 else tri[:, ::-1])
    V, F = np.concatenate(V), np.concatenate(F)
    _, first, inverse = np.unique(np.round(V, 9), axis=0, return_index=True, return_inverse=True)
    V, F = V[first], inverse.reshape(-1)[F]
    assert is_closed(F) and signed_volume(V, F) > 0
    return V, F.astype(np.int64)


def merge(*meshes):
    Vs, Fs, n = [], [], 0
    for V, F in meshes:
        Vs.append(V)
        Fs.append(F + n)
        n += len(V)
    return np.concatenate(Vs), np.concatenate(Fs)


def surface_samples(lo, hi, step=0.001):
    """(s, 3): a dense grid on the surface of box [lo, hi], corners included."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    axes = [np.linspace(lo[d], hi[d], max(2, int(round((hi[d] - lo[d]) / step)) + 1)) for d in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    on_face = (np.isclose(g, lo) | np.isclose(g, hi)).any(1)
    return g[on_face]


def inside_gripper(points, mesh_from_tcp, opening=GRIPPER.stroke):
    """(P,) bool, computed independently of the planner: any point strictly inside any of
    the gripper's five boxes (unfolded, no margin) at each pose."""
    out = []
    for T in np.asarray(mesh_from_tcp).reshape(-1, 4, 4):
        local = (np.linalg.inv(T) @ np.c_[points, np.ones(len(points))].T).T[:, :3]
        hit = False
        for box in GRIPPER.boxes(opening).values():
            inside = (np.abs(local - np.asarray(box.centre)) < np.asarray(box.half) - 1e-9).all(1)
            hit |= bool(inside.any())
        out.append(hit)
    return np.array(out)


def lowest_gripper_z(mesh_from_tcp, opening=GRIPPER.stroke):
    """(P,) float64: the lowest box corner of the open gripper, from the boxes directly."""
    signs = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], float)
    corners = np.concatenate([np.asarray(b.centre) + signs * np.asarray(b.half)
                              for b in GRIPPER.boxes(opening).values()])
    T = np.asarray(mesh_from_tcp).reshape(-1, 4, 4)
    return np.array([(corners @ t[:3, :3].T + t[:3, 3])[:, 2].min() for t in T])


def inside_gripper_folded(points, T, lo, hi):
    """(P,) bool: the folded-box test written out point by point, pose by pose."""
    out = []
    for t in T:
        local = (points - t[:3, 3]) @ t[:3, :3]
        local[:, :2] = np.abs(local[:, :2])
        out.append(any(((local >= l) & (local <= h)).all(1).any() for l, h in zip(lo, hi)))
    return np.array(out)


BOX_LO, BOX_HI = (-0.020, -0.035, 0.0), (0.020, 0.035, 0.030)  # 40 mm across x, 70 along y


@pytest.fixture(scope="module")
def box40():
    V, F = box_mesh(BOX_LO, BOX_HI)
    return V, F, plan_grasps(V, F)


# --------------------------------------------------------------------------- LoCoMo


def test_zero_moment_shift_vanishes_on_a_plane_and_points_inward_on_a_sphere():
    r = GRIPPER.contact_radius
    g = np.arange(-0.05, 0.0501, 0.002)
    plane = np.stack(np.meshgrid(g, g, [0.0], indexing="ij"), -1).reshape(-1, 3)
    inner = (np.abs(plane[:, :2]) < 0.05 - r - 1e-9).all(1)  # a full finger disk around it
    assert np.abs(zero_moment_shift(plane, r)[inner]).max() < 1e-12

    # uniform points on a sphere of radius R: the neighbours within r form a cap of height
    # r^2 / 2R whose mean depth is half that, along the inward normal
    R, n = 0.03, 8000
    k = np.arange(n) + 0.5
    phi, theta = np.arccos(1 - 2 * k / n), np.pi * (1 + 5**0.5) * k
    u = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
    shift = zero_moment_shift(R * u, r)
    along = np.einsum("ij,ij->i", shift, u)
    np.testing.assert_allclose(along, -r**2 / (4 * R), rtol=0.05)
    assert np.linalg.norm(shift - along[:, None] * u, axis=1).max() < 3e-4  # nothing sideways


def test_locomo_metric_is_high_on_a_flat_face_low_on_an_edge_lowest_at_a_corner():
    V, F = box_mesh((0, 0, 0), (0.04, 0.04, 0.04))
    cloud = sample_cloud(V, F, PARAMS.voxel)
    metric = locomo_metric(zero_moment_shift(cloud.points, GRIPPER.contact_radius), SIGMA)
    p = cloud.points
    d_face = np.sort(np.minimum(p, 0.04 - p), axis=1)  # distance to the nearest, 2nd, 3rd face
    face = d_face[:, 1] > 0.015  # a face centre: far from every edge
    edge = (d_face[:, 1] < 0.002) & (d_face[:, 2] > 0.015)  # mid-edge
    corner = d_face[:, 2] < 0.003
    assert face.sum() > 20 and edge.sum() > 10 and corner.sum() >= 8
    assert metric[face].min() > 0.95
    assert metric[edge].max() < 0.5
    assert metric[corner].max() < metric[edge].min()
    assert metric.max() <= 1.0 and locomo_metric(np.zeros((1, 3)), SIGMA)[0] == 1.0


def test_the_pad_loses_support_only_within_a_finger_radius_of_its_tip():
    L, r = GRIPPER.finger_length, GRIPPER.contact_radius
    depth = np.array([0.0, L / 2 - r - 1e-4, L / 2 - r / 2, L / 2])
    s = finger_shift(GRIPPER, depth)
    assert abs(s[0]) < 1e-9 and abs(s[1]) < 1e-5  # the finger disk fits on the pad
    assert s[3] < s[2] < -1e-4  # beyond that the support shifts towards the palm
    # at the very tip the support is a half disk: its centroid is 4r / 3π back
    assert s[3] == pytest.approx(-4 * r / (3 * np.pi), rel=0.02)


def test_alignment_falls_with_the_normals_angle_to_the_closing_axis():
    from pipeline.plan.planner import alignment

    x = np.tile([1.0, 0.0, 0.0], (3, 1))
    t = math.radians(10.0)
    n_a = np.array([[1.0, 0, 0], [math.cos(t), math.sin(t), 0], [math.cos(t), math.sin(t), 0]])
    n_b = np.array([[-1.0, 0, 0], [-1.0, 0, 0], [-math.cos(t), math.sin(t), 0]])  # parallel / wedge
    got = alignment(n_a, n_b, x, PlanParams(alignment_sigma_deg=10.0))
    np.testing.assert_allclose(got, [1.0, math.exp(-0.5), math.exp(-1.0)], rtol=1e-12)


def test_centre_of_mass_of_a_solid_from_its_cloud():
    from pipeline.plan.cloud import centre_of_mass

    V, F = box_mesh((-0.06, -0.015, 0.0), (0.02, 0.015, 0.03))
    np.testing.assert_allclose(centre_of_mass(sample_cloud(V, F, PARAMS.voxel)), [-0.02, 0.0, 0.015], atol=2e-4)
    # an inside-out copy is re-wound, not read as a negative volume
    np.testing.assert_allclose(centre_of_mass(sample_cloud(V, F[:, ::-1], PARAMS.voxel)), [-0.02, 0.0, 0.015],
                               atol=2e-4)


# --------------------------------------------------------------------------- antipodal pairs


def test_antipodal_pairs_on_two_parallel_faces_within_the_stroke_only():
    g = np.arange(-0.01, 0.0101, 0.005)
    face = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    for gap, expected in ((0.04, True), (0.07, False)):
        a = np.c_[np.full(len(face), gap / 2), face]  # faces x = ±gap/2, normals outward
        b = np.c_[np.full(len(face), -gap / 2), face]
        pts = np.concatenate([b, a])
        nrm = np.concatenate([np.tile([-1.0, 0, 0], (len(b), 1)), np.tile([1.0, 0, 0], (len(a), 1))])
        pairs = antipodal_pairs(pts, nrm, max_width=0.056, half_angle=CONE)
        if not expected:
            assert len(pairs) == 0
            continue
        # finger a on +x: the pair's first point is on the x = +gap/2 face
        assert (pts[pairs[:, 0], 0] > 0).all() and (pts[pairs[:, 1], 0] < 0).all()
        d = pts[pairs[:, 0]] - pts[pairs[:, 1]]
        cos = d[:, 0] / np.linalg.norm(d, axis=1)
        assert cos.min() >= math.cos(CONE) - 1e-12
        # every pair in the cone is found: lateral offset <= gap tan(cone)
        lateral = np.linalg.norm(face[:, None] - face[None], axis=2)
        assert len(pairs) == int((lateral <= gap * math.tan(CONE) + 1e-12).sum())
        # normals pointing towards each other (an inside grasp) are no pair
        assert len(antipodal_pairs(pts, -nrm, 0.056, CONE)) == 0


# --------------------------------------------------------------------------- collision


def test_gripper_collides_with_points_in_its_boxes_and_with_the_table():
    down = np.diag([1.0, -1.0, -1.0, 1.0])  # tcp z points down, x along +x
    down[:3, 3] = (0.0, 0.0, 0.1)
    q = GRIPPER.stroke / 2
    palm_point = down[:3, 3] + np.array([0, 0, GRIPPER.palm_gap + 0.02])
    finger_point = down[:3, 3] + np.array([q + GRIPPER.finger_thickness / 2, 0, 0])
    between = down[:3, 3]
    assert gripper_collides(palm_point[None], down, GRIPPER.stroke)[0]
    assert gripper_collides(finger_point[None], down, GRIPPER.stroke)[0]
    assert not gripper_collides(between[None], down, GRIPPER.stroke)[0]
    # a point 5 cm above the palm is hit only by the approach from 10 cm back
    above = down[:3, 3] + np.array([0, 0, GRIPPER.palm_gap + GRIPPER.palm_size[2] + 0.05])
    assert not gripper_collides(above[None], down, GRIPPER.stroke)[0]
    assert gripper_collides(above[None], down, GRIPPER.stroke, sweep=0.1)[0]
    # fingertips at 0.1 - L/2 = 7 cm: above a table at 6.9 cm, not one at 7.1 cm
    tip = 0.1 - GRIPPER.finger_length / 2
    none = np.zeros((0, 3))
    assert not gripper_collides(none, down, GRIPPER.stroke, table_z=tip - 0.001)[0]
    assert gripper_collides(none, down, GRIPPER.stroke, table_z=tip + 0.001)[0]
    assert gripper_collides(none, down, GRIPPER.stroke, table_z=tip - 0.001, clearance=0.002)[0]


def test_closing_is_blocked_by_a_point_beyond_the_contact_in_the_pads_way():
    down = np.diag([1.0, -1.0, -1.0, 1.0])
    width = 0.03
    contact_side = np.array([[width / 2 + 0.001, 0.0, 0.0]])  # within the tolerance
    beyond = np.array([[width / 2 + 0.01, 0.005, -0.02]])  # in the pad's footprint
    aside = np.array([[width / 2 + 0.01, GRIPPER.pad_width, 0.0]])  # off the pad
    assert not closing_blocked(contact_side, down, width, tolerance=0.002)[0]
    assert closing_blocked(beyond, down, width, tolerance=0.002)[0]
    assert closing_blocked(-beyond, down, width, tolerance=0.002)[0]  # finger b's side
    assert not closing_blocked(aside, down, width, tolerance=0.002)[0]


def test_the_cascaded_collision_cloud_answers_as_the_full_cloud():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.2, 0.2, size=(60, 3))
    T = np.tile(np.eye(4), (300, 1, 1))
    Q = np.linalg.qr(rng.normal(size=(300, 3, 3)))[0]
    Q[:, :, 2] *= np.sign(np.linalg.det(Q))[:, None]  # proper rotations
    T[:, :3, :3] = Q
    T[:, :3, 3] = rng.uniform(-0.1, 0.1, size=(300, 3))
    lo, hi = folded_boxes(GRIPPER, GRIPPER.stroke, margin=0.003, sweep=0.1)
    full = CollisionCloud.build(pts).hits(T, lo, hi)
    cascade = CollisionCloud.build(pts, [0.2, 0.1]).hits(T, lo, hi)
    np.testing.assert_array_equal(cascade, full)
    assert 0.1 < full.mean() < 0.9  # both answers occur
    np.testing.assert_array_equal(full, inside_gripper_folded(pts, T, lo, hi))
    assert len(first_per_cell(pts, 0.2)) <= 8 < len(first_per_cell(pts, 0.1)) < len(pts)


# --------------------------------------------------------------------------- plan_grasps on boxes


def test_a_40mm_box_is_grasped_40mm_wide_across_opposite_faces(box40):
    V, F, g = box40
    assert isinstance(g, GraspSet) and len(g) >= 20
    # contacts may be offset within the cone as long as the pads still meet the faces
    # first; the best are square across
    assert (g.width >= 0.040 - 1e-9).all() and (g.width <= 0.040 / math.cos(math.radians(13))).all()
    np.testing.assert_allclose(g.width[:3], 0.040, atol=3e-4)
    # finger a on the +x face, finger b on the -x face, both well inside the faces
    np.testing.assert_allclose(g.contacts[:, 0, 0], 0.020, atol=5e-4)
    np.testing.assert_allclose(g.contacts[:, 1, 0], -0.020, atol=5e-4)
    x = g.mesh_from_tcp[:, :3, 0]
    assert (np.einsum("ij,ij->i", g.contact_normals[:, 0], x) >= math.cos(CONE)).all()
    assert (-np.einsum("ij,ij->i", g.contact_normals[:, 1], x) >= math.cos(CONE)).all()
    # flat faces: the normals are the faces' and the tcp lies midway between the pads
    np.testing.assert_allclose(g.contact_normals[:, 0], np.tile([1.0, 0, 0], (len(g), 1)), atol=1e-9)
    tcp_in_contacts = np.einsum("gij,gj->gi", g.mesh_from_tcp[:, :3, :3].transpose(0, 2, 1),
                                g.contacts.mean(1) - g.mesh_from_tcp[:, :3, 3])
    np.testing.assert_allclose(tcp_in_contacts[:, :2], 0.0, atol=1e-12)
    depth = tcp_in_contacts[:, 2]
    assert (depth >= -1e-12).all() and (depth <= GRIPPER.finger_length / 2 - PARAMS.pad_margin + 1e-12).all()
    # ranked, rotations proper, from above within the tilt limit
    assert (np.diff(g.score) <= 0).all() and (g.score > 0).all() and (g.score <= 1).all()
    R = g.mesh_from_tcp[:, :3, :3]
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    assert (-g.mesh_from_tcp[:, 2, 2] >= math.cos(math.radians(PARAMS.max_tilt_deg)) - 1e-9).all()
    # the best is a straight top-down pinch near the middle of the box
    assert -g.mesh_from_tcp[0, 2, 2] > math.cos(math.radians(1.0))
    assert np.abs(g.contacts[0].mean(0)[1]) < 0.01
    # contact_vertices are the nearest mesh vertices of the contacts
    for k in (0, 1):
        d = np.linalg.norm(V[None] - g.contacts[:, k, None], axis=2)
        np.testing.assert_array_equal(g.contact_vertices[:, k], d.argmin(1))


def test_no_grasp_collides_with_the_box_or_the_table_at_grasp_or_pregrasp(box40):
    V, F, g = box40
    poses = approach_poses(g)
    cloud = sample_cloud(V, F, PARAMS.voxel)
    for name in ("grasp", "pregrasp"):
        T = poses[name]
        assert not gripper_collides(cloud.points, T, GRIPPER.stroke, table_z=0.0).any()
        # independently: the box's surface (1 mm grid, corners included) is outside every
        # gripper box, and the gripper's lowest corner is above the table
        assert not inside_gripper(surface_samples(BOX_LO, BOX_HI), T).any()
        assert (lowest_gripper_z(T) >= PARAMS.table_clearance - 1e-9).all()
    # and along the whole approach
    assert not gripper_collides(cloud.points, g.mesh_from_tcp, GRIPPER.stroke, table_z=0.0,
                                sweep=GRIPPER.pregrasp_distance).any()
    np.testing.assert_allclose(poses["grasp"][:, :3, 3] - poses["pregrasp"][:, :3, 3],
                               GRIPPER.pregrasp_distance * g.mesh_from_tcp[:, :3, 2], atol=1e-12)
    np.testing.assert_allclose(poses["postgrasp"][:, 2, 3] - poses["grasp"][:, 2, 3], GRIPPER.lift_height)


def test_a_low_wall_beside_the_box_leaves_only_grasps_that_clear_it(box40):
    _, _, free = box40
    wall_lo, wall_hi = (0.040, -0.060, 0.0), (0.060, 0.060, 0.020)  # 20 mm from the +x face
    V, F = merge(box_mesh(BOX_LO, BOX_HI), box_mesh(wall_lo, wall_hi))
    region = np.zeros(len(V), bool)
    region[: len(box_mesh(BOX_LO, BOX_HI)[0])] = True
    g = plan_grasps(V, F, region)
    assert len(g) >= 5
    wall = surface_samples(wall_lo, wall_hi)
    # some grasps of the free box would hit the wall (so the test can fail) ...
    assert inside_gripper(wall, free.mesh_from_tcp).any()
    # ... none of these does, at the grasp, at the pre-grasp, or in between
    poses = approach_poses(g)
    for name in ("grasp", "pregrasp"):
        assert not inside_gripper(wall, poses[name]).any()
    for s in np.linspace(0, GRIPPER.pregrasp_distance, 6):
        T = g.mesh_from_tcp.copy()
        T[:, :3, 3] -= s * T[:, :3, 2]
        assert not inside_gripper(wall, T).any()
    assert region[g.contact_vertices].all()


def test_every_contact_lies_in_the_region_and_an_empty_region_gives_no_grasps():
    V, F = box_mesh(BOX_LO, BOX_HI)
    half = V[:, 1] > 0.005
    g = plan_grasps(V, F, half)
    assert len(g) > 5 and half[g.contact_vertices].all()
    assert (g.contacts[:, :, 1] > 0.005 - PARAMS.voxel).all()
    why = []
    empty = plan_grasps(V, F, np.zeros(len(V), bool), why=why)
    assert len(empty) == 0 and empty.mesh_from_tcp.shape == (0, 4, 4) and empty.contact_vertices.shape == (0, 2)
    assert why == ["the region is empty"]  # what `run` prints beside "0 ranked grasps"


@pytest.mark.parametrize("size_x", [0.058, 0.080])
def test_a_box_wider_than_the_stroke_is_never_grasped(size_x):
    # 58 mm leaves less than the stroke margin on each side of a 68 mm stroke; 80 mm is wider
    # than the stroke. Every other extent is wider too, so no pinch exists at all.
    V, F = box_mesh((-size_x / 2, -0.045, 0.0), (size_x / 2, 0.045, 0.075), step=0.006)
    why = []
    assert len(plan_grasps(V, F, why=why)) == 0
    assert len(why) == 1 and "within the gripper's 68 mm stroke" in why[0], why
    assert GRIPPER.stroke - 2 * PARAMS.stroke_margin < size_x


def test_grasps_prefer_the_region_centre_and_the_side_nearer_the_centre_of_mass():
    # a 120 mm bar, 30 mm across y: every pinch across it is as flat as any other
    V, F = box_mesh((-0.060, -0.015, 0.0), (0.060, 0.015, 0.030))
    whole = plan_grasps(V, F)
    assert abs(whole.contacts[0].mean(0)[0]) < 0.006  # the middle, not an end
    # the +x half as the region: its centroid is at x ≈ 33 mm (the end face counts), the
    # bar's centre of mass at x = 0: the lever term pulls the grasps towards x = 0
    half = V[:, 0] > 0.0

    def median_x(**kw):
        # no margin: the border of the region is x = 0, where the margin would cut 10 mm
        g = plan_grasps(V, F, half, params=PlanParams(region_margin=0.0, **kw))
        return float(np.median(g.contacts[:10, :, 0].mean(1)))

    centred, default, strong = median_x(lever_sigma=1e3), median_x(), median_x(lever_sigma=1.0)
    assert abs(centred - 0.033) < 0.004  # the region's centroid alone
    assert strong < default - 0.002 < centred - 0.004
    assert strong > 0.015  # still not at the region's end


def test_near_copies_are_dropped_even_with_the_fingers_swapped(box40):
    _, _, g = box40
    c, z = g.contacts, g.mesh_from_tcp[:, :3, 2]
    sep = PARAMS.min_separation
    for i in range(len(g)):
        for j in range(i):
            same = np.linalg.norm(c[i] - c[j], axis=1).max() < sep
            swapped = np.linalg.norm(c[i] - c[j][::-1], axis=1).max() < sep
            assert not ((same or swapped) and z[i] @ z[j] > math.cos(math.pi / PARAMS.orientations))
    assert len(plan_grasps(*box40[:2], params=PlanParams(min_separation=0.0))) == PARAMS.max_grasps


def test_results_are_deterministic_and_do_not_depend_on_vertex_or_face_order(box40):
    V, F, g = box40
    rng = np.random.default_rng(7)
    perm = rng.permutation(len(V))
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(V))
    F2 = inv[F][rng.permutation(len(F))]
    F2 = np.roll(F2, 1, axis=1)  # every face starts at another corner (winding kept)
    region = V[:, 1] > -0.01
    g1 = plan_grasps(V, F, region)
    g2 = plan_grasps(V[perm], F2, region[perm])
    assert len(g1) > 5
    for name in ("mesh_from_tcp", "contacts", "contact_normals", "width", "score"):
        np.testing.assert_array_equal(getattr(g2, name), getattr(g1, name), err_msg=name)
    np.testing.assert_array_equal(g2.contact_vertices, inv[g1.contact_vertices])
    again = plan_grasps(V, F, region)
    for name, a in g1.to_arrays().items():
        assert a.tobytes() == getattr(again, name).tobytes(), name


def test_pliers_handle_gets_top_down_pinches_across_the_handle():
    from pipeline import objects
    from pipeline.remesh import remesh

    inst = objects.load_object("pliers", 0)
    mesh, template = remesh(inst.mesh, 3000, seed=0)
    region = inst.part_mask("left_handle")[template]
    g = plan_grasps(mesh.vertices, mesh.faces, region)
    # a 13 mm plate: the pads reach its sides only near their tips, between the grip ridges
    assert len(g) >= 15
    assert region[g.contact_vertices].all()
    top = g.mesh_from_tcp[0]
    assert -top[2, 2] > math.cos(math.radians(5))  # straight down onto the flat pliers
    assert abs(top[2, 0]) < 0.05  # closing horizontally, across the handle
    assert 0.010 < g.width[0] < 0.025  # the handle is ~17 mm wide, 13 mm thick
    assert (lowest_gripper_z(g.mesh_from_tcp) >= PARAMS.table_clearance - 1e-9).all()
    # a permuted copy of this mesh gives the same grasps (real mesh: ties are rare)
    rng = np.random.default_rng(1)
    perm = rng.permutation(mesh.n_vertices)
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    g2 = plan_grasps(mesh.vertices[perm], inv[mesh.faces], region[perm])
    np.testing.assert_array_equal(g2.mesh_from_tcp, g.mesh_from_tcp)
    np.testing.assert_array_equal(g2.contact_vertices, inv[g.contact_vertices])


@pytest.mark.slow
@pytest.mark.parametrize("name, part", [("cable", "plug"), ("teddy", "right_arm"), ("pipe", "wheel"),
                                        ("pliers", "left_handle")])
def test_every_dataset_region_gets_dozens_of_grasps_from_above(name, part):
    from pipeline import objects
    from pipeline.remesh import remesh

    inst = objects.load_object(name, 0)
    mesh, template = remesh(inst.mesh, 3000, seed=0)
    region = inst.part_mask(part)[template]
    g = plan_grasps(mesh.vertices, mesh.faces, region)
    assert len(g) >= 15
    assert region[g.contact_vertices].all()
    assert (g.width <= GRIPPER.stroke - 2 * PARAMS.stroke_margin).all()
    assert (-g.mesh_from_tcp[:, 2, 2] >= math.cos(PARAMS.max_tilt) - 1e-9).all()  # from above
    cloud = sample_cloud(mesh.vertices, mesh.faces, PARAMS.voxel)
    assert not gripper_collides(cloud.points, g.mesh_from_tcp, GRIPPER.stroke, table_z=0.0,
                                sweep=GRIPPER.pregrasp_distance).any()
    assert not inside_gripper(mesh.vertices, approach_poses(g)["pregrasp"]).any()


# --------------------------------------------------------------------------- inputs and parameters


def test_bad_inputs_raise_invalid_input_error():
    V, F = box_mesh(BOX_LO, BOX_HI, step=0.01)
    bad = V.copy()
    bad[3, 1] = np.nan
    cases = [
        dict(vertices=bad, faces=F),
        dict(vertices=V[:, :2], faces=F),
        dict(vertices=V, faces=F[:, :2]),
        dict(vertices=V, faces=F.astype(float)),
        dict(vertices=V, faces=F + len(V)),
        dict(vertices=V, faces=-F - 1),
        dict(vertices=V, faces=F, region=np.ones(len(V) - 1, bool)),
        dict(vertices=V, faces=F, region=np.ones(len(V), int)),
        dict(vertices=V, faces=F, table_z=float("nan")),
        dict(vertices=V, faces=F, params={"voxel": 0.003}),
        dict(vertices=V, faces=F, params=PlanParams(voxel=0.012)),  # no neighbours in a finger disk
    ]
    for kwargs in cases:
        V_, F_ = kwargs.pop("vertices"), kwargs.pop("faces")
        with pytest.raises(InvalidInputError):
            plan_grasps(V_, F_, **kwargs)


@pytest.mark.parametrize("field, value", [
    ("voxel", 0.0), ("voxel", -0.003), ("voxel", float("nan")), ("sigma", 0.0), ("orientations", 2.5),
    ("orientations", 0), ("orientations", True), ("max_grasps", 0), ("friction_scale", 1.5),
    ("max_tilt_deg", 90.0), ("table_clearance", -0.001), ("depths", 0), ("centre_sigma", float("inf")),
    ("voxel", "3 mm")])
def test_plan_params_refuse_bad_values(field, value):
    with pytest.raises(InvalidInputError):
        PlanParams(**{field: value})


def test_plan_params_are_json_with_their_defaults():
    p = PlanParams()
    d = dataclasses.asdict(p)
    assert json.loads(json.dumps(d)) == d == p.to_dict()
    assert PlanParams.from_dict(d) == p
    assert PlanParams.from_dict({"orientations": 8}).orientations == 8
    with pytest.raises(InvalidInputError):
        PlanParams.from_dict({"radius": 0.01})  # the finger radius is the gripper's


def test_bench_plan_reports_time_grasps_and_the_best_grasp_per_region():
    from pipeline.bench.plan import bench_plan

    (row,) = bench_plan((("pliers", "left_handle"),), repeats=1)
    assert row["object"] == "pliers" and row["vertices"] >= 2900 and row["region_vertices"] > 100
    assert row["grasps"] >= 15 and 0.0 < row["wall_s"] < 30.0
    assert row["top"]["tilt_deg"] < 5.0 and 0.010 < row["top"]["width"] < 0.025
    json.dumps(row)  # plain values only
