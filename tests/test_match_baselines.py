"""CPD and ICP baselines, and the pure benchmark runner (on a synthetic stand-in object)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from pipeline.errors import InvalidInputError, UnknownNameError
from pipeline.match import correspond
from pipeline.bench import synthetic as S
from pipeline.bench.match import format_table, run_pair
from pipeline.match.metrics import ground_truth_21
from pipeline.match.metrics import SourceGeodesics, mean_geodesic_error
from pipeline.remesh import remesh
from pipeline.types import Mesh, ObjectInstance

N = 1000


@pytest.fixture(scope="module")
def rigid_pair():
    """The figure and a rigid motion of it: 30 degrees about a tilted axis and a
    translation of 10 % of its size, remeshed independently."""
    mesh, labels = S.symmetric_figure(edge=0.05)
    src, t1 = remesh(mesh, N, seed=0)
    R = Rotation.from_rotvec(np.radians(30.0) * np.array([1.0, 1.0, 0.0]) / np.sqrt(2)).as_matrix()
    shift = 0.1 * mesh.bbox_diagonal * np.array([0.6, -0.8, 0.0])
    moved = Mesh(mesh.vertices @ R.T + shift, mesh.faces)
    tgt, t2 = remesh(moved, N, seed=1)
    gt = cKDTree(mesh.vertices[t1]).query(mesh.vertices[t2])[1]
    return mesh, labels, src, t1, tgt, t2, gt, SourceGeodesics(src.vertices, src.faces)


@pytest.mark.parametrize("method", ["icp", "cpd"])
def test_baseline_recovers_a_rigid_motion(rigid_pair, method):
    _, _, src, _, tgt, _, gt, geo = rigid_pair
    # CPD's rigid stage is off by default (it hurt on the dataset's same-frame pairs);
    # a pure rigid motion is what it is for.
    params = {"rigid_init": True} if method == "cpd" else {}
    r = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, method, **params)
    assert r.C_12 is None
    assert r.p2p_12.shape == (src.n_vertices,) and r.p2p_21.shape == (tgt.n_vertices,)
    assert mean_geodesic_error(geo, r.p2p_21, gt) < 0.01
    json.dumps(r.params)
    assert r.timings["total"] > 0


def test_icp_tries_the_principal_axis_flips():
    """A 180-degree turn about the vertical axis is out of plain ICP's reach; the flipped
    principal-axes starts (try_flips, off by default: the dataset's shapes share a frame)
    find it."""
    mesh, _ = S.bumpy_tube()
    src, t1 = remesh(mesh, N, seed=0)
    R = Rotation.from_rotvec([0.0, 0.0, np.pi]).as_matrix()
    tgt, t2 = remesh(Mesh(mesh.vertices @ R.T, mesh.faces), N, seed=1)
    gt = cKDTree(mesh.vertices[t1]).query(mesh.vertices[t2])[1]
    geo = SourceGeodesics(src.vertices, src.faces)
    with_flips = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "icp", try_flips=True)
    without = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "icp")
    assert mean_geodesic_error(geo, with_flips.p2p_21, gt) < 0.015
    assert mean_geodesic_error(geo, without.p2p_21, gt) > 0.1


def test_baseline_parameters_are_validated(rigid_pair):
    _, _, src, _, tgt, _, _, _ = rigid_pair
    with pytest.raises(InvalidInputError, match="n_samples"):
        correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "cpd", n_samples=5000)
    with pytest.raises(InvalidInputError, match="unknown parameter"):
        correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "icp", refine="zoomout")
    bad = [("cpd", {"n_samples": 500.7}, "n_samples must be an integer"),  # not cut to 500
           ("cpd", {"tolerance": float("nan")}, "tolerance must be a finite"),
           ("cpd", {"max_iterations": -1}, "max_iterations must be an integer >= 1"),
           ("icp", {"max_iterations": -5}, "max_iterations"),
           ("icp", {"max_distance": float("inf")}, "max_distance"),
           ("icp", {"try_flips": "yes"}, "try_flips must be true or false")]
    for method, params, message in bad:
        with pytest.raises(InvalidInputError, match=message):
            correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, method, **params)


def test_run_pair_and_table_on_a_stand_in_object(rigid_pair):
    mesh, labels, src, t1, _, _, _, geo = rigid_pair
    inst = ObjectInstance("figure", 0, mesh, labels, ("body", "left_arm", "right_arm"))
    tgt, t2 = remesh(S.pose_figure(mesh, *S.FIGURE_POSES[2]), N, seed=9)
    rows = []
    for method, params in (("fm", {"refine": "zoomout"}), ("icp", {}), ("pyfm", {})):
        row = run_pair(src, t1, tgt, t2, inst, method, geodesics=geo, **params)
        json.dumps(row)
        assert set(row["region_accuracy"]) == {"left_arm", "right_arm"}
        assert row["timings"]["total"] >= row["timings"].get("fit", 0.0)
        rows.append({"object": "figure", "deformation": 2, **row})
    fm, icp, pyfm = rows
    assert fm["mean_geodesic_error"] < 0.03 and min(fm["region_accuracy"].values()) > 0.9
    assert fm["mean_geodesic_error"] < icp["mean_geodesic_error"]
    assert pyfm["timings"]["basis_1"] > 0 and pyfm["mean_geodesic_error"] < 0.2  # ran, not garbage
    # the maps' stretching: a near-isometry's is a little above the identity's 2
    assert 2.0 < fm["energy"] < 2.6 and all(np.isfinite(r["energy"]) for r in rows)
    table = format_table(rows)
    assert "pyfm" in table and "left_arm=" in table and table.count("\n") >= 7
    assert f"{fm['energy']:.3f}" in table
    with pytest.raises(UnknownNameError):
        run_pair(src, t1, tgt, t2, inst, "sinkhorn")
    with pytest.raises(InvalidInputError, match="BCICP"):
        run_pair(src, t1, tgt, t2, inst, "pyfm", refine="bcicp")


def test_ground_truth_by_template_lookup():
    x0 = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    # source vertices carry templates 0, 2, 3; target vertices 1 (nearest on source: 0 or 2), 3, 2
    gt = ground_truth_21(np.array([0, 2, 3]), np.array([3, 2, 0]), x0)
    assert list(gt) == [2, 1, 0]
    with pytest.raises(InvalidInputError):
        ground_truth_21(np.array([0, 9]), np.array([0]), x0)


def test_table_totals_give_the_median_beside_the_mean():
    """One slow pair moves the mean, not the median (the steadier timing figure)."""
    rows = [
        {"object": "o", "deformation": d, "method": "fm+zoomout", "mean_geodesic_error": 0.01,
         "region_accuracy": {"part": 1.0}, "energy": 2.4, "timings": {"total": t}}
        for d, t in ((1, 1.0), (2, 1.0), (3, 10.0))
    ]
    total = format_table(rows).splitlines()[-1].split()
    assert total[0] == "fm+zoomout" and total[1] == "3"
    assert total[5:9] == ["4.00", "1.00", "10.00", "12.0"]  # mean, median, max, sum
