"""The wrist-camera scan: back-projection, stitching, table removal, errors."""

import numpy as np
import pytest
from test_sim_shapes import box_mesh

from pipeline.errors import EmptyInputError, UnreachableError
from pipeline.scan import Viewpoint, scan, view_plan
from pipeline.sim import camera as cam
from pipeline.sim import constants as C
from pipeline.sim.transforms import invert, transform_points

EXTENTS = np.array([0.12, 0.08, 0.06])


def box_distance(points, base_from_object):
    """Distance (n,) of base-frame points to the surface of the box test shape."""
    local = transform_points(invert(base_from_object), points)
    half = EXTENTS / 2
    q = np.abs(local - np.array([0.0, 0.0, half[2]])) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return np.abs(outside + inside)


def view_points(view):
    points, _ = cam.backproject(view.depth, view.intrinsics, view.base_from_camera)
    return points[points[:, 2] > C.TABLE_TOP_Z + 0.003]


@pytest.fixture(scope="module")
def box_scan():
    # two views: one from the near side high up, one from the flank; exact depth
    views = [Viewpoint(180.0, 65.0, 0.45), Viewpoint(90.0, 45.0, 0.50)]
    return scan(box_mesh(tuple(EXTENTS)), views=views, seed=5, depth_noise=False, min_views=2)


def test_backprojection_recovers_the_box_faces(box_scan):
    T = box_scan.base_from_object
    assert not np.allclose(T, np.eye(4))  # a perturbed placement, unknown to the camera
    for view in box_scan.views:
        assert view.reached and view.depth.dtype == np.float32
        assert view.depth.shape == (C.CAMERA_HEIGHT, C.CAMERA_WIDTH)
        points = view_points(view)
        assert len(points) > 5000
        d = box_distance(points, T)
        assert d.max() < 0.001, f"view {view.index}: {1e3 * d.max():.2f} mm off the box"
        # the camera pose came from FK, and matches what was asked within the IK tolerance
        assert view.position_error < C.IK_POSITION_TOLERANCE
    # the stitched, down-sampled cloud stays on the box too, normals point outwards
    cloud = box_scan.cloud
    d = box_distance(cloud.points, T)
    assert np.percentile(d, 99) < 0.001
    centre = transform_points(T, np.array([[0.0, 0.0, EXTENTS[2] / 2]]))[0]
    outward = np.einsum("ij,ij->i", cloud.normals, cloud.points - centre)
    assert (outward > 0).mean() > 0.99


def test_two_views_of_the_box_stitch(box_scan):
    # both views see the top face: their points lie on one plane within 1 mm
    T = box_scan.base_from_object
    tops = []
    for view in box_scan.views:
        p = view_points(view)
        local = transform_points(invert(T), p)
        on_top = np.abs(local[:, 2] - EXTENTS[2]) < 0.002
        on_top &= np.all(np.abs(local[:, :2]) < EXTENTS[:2] / 2 - 0.003, axis=1)  # off the edges
        tops.append(p[on_top])
    a, b = tops
    assert len(a) > 1000 and len(b) > 1000
    centroid = a.mean(axis=0)
    normal = np.linalg.svd(a - centroid)[2][-1]
    gap = np.abs((b - centroid) @ normal)
    assert gap.max() < 0.001 and gap.mean() < 0.0002


def test_small_image_keeps_the_calibration():
    views = [Viewpoint(180.0, 80.0, 0.45)]
    s = scan(box_mesh(tuple(EXTENTS)), views=views, seed=0, width=160, height=120,
             depth_noise=False, min_views=1)
    d = box_distance(view_points(s.views[0]), s.base_from_object)
    assert d.max() < 0.0015  # a pixel is 4x larger here


def test_empty_scene_raises_a_clear_error():
    with pytest.raises(EmptyInputError, match="nothing above the table"):
        scan(None, views=2, width=160, height=120, min_views=1)


def test_unreachable_view_is_reported_not_dropped():
    plan = [Viewpoint(0.0, 10.0, 0.5)] + list(view_plan(2))  # far side, low: out of reach
    s = scan(box_mesh(), views=plan, width=160, height=120, min_views=2)
    assert len(s.views) == 3
    bad = s.unreachable
    assert [v.index for v in bad] == [0]
    assert not bad[0].reached and bad[0].depth is None and bad[0].joints is None
    assert "unreachable" in bad[0].reason and "IK" in bad[0].reason
    assert bad[0].position_error > C.IK_POSITION_TOLERANCE
    assert all(v.reached and v.depth is not None for v in s.views[1:])
    assert s.stats["n_reached"] == 2
    with pytest.raises(UnreachableError, match="reachable"):
        scan(box_mesh(), views=plan[:1], width=160, height=120)


def test_protocol_views_are_all_reachable_and_noise_is_seeded():
    # IK only (tiny images): all 15 views for the nominal and a perturbed placement
    for seed in (0, 11):
        s = scan(box_mesh((0.3, 0.3, 0.1)), seed=seed, width=32, height=24)
        assert not s.unreachable, [v.reason for v in s.unreachable]
        assert len(s.views) == 15
        for v in s.views:
            assert 0.3 <= np.linalg.norm(v.camera_position - np.array(C.SCAN_LOOK_AT)) <= 0.501
    a = scan(box_mesh(), views=2, seed=3, width=160, height=120, min_views=1)
    b = scan(box_mesh(), views=2, seed=3, width=160, height=120, min_views=1)
    c = scan(box_mesh(), views=2, seed=4, width=160, height=120, min_views=1)
    assert np.array_equal(a.cloud.points, b.cloud.points)
    assert np.array_equal(a.views[0].depth, b.views[0].depth)
    assert not np.array_equal(a.views[0].depth, c.views[0].depth)
