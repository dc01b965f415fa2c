"""The correspondence engine (pipeline.match): basis, descriptors, fit, refinement, validation.

Synthetic shapes with exact ground truth (pipeline.match.synthetic), each pair remeshed
independently so source and target are different triangulations.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from pipeline.errors import InvalidInputError, UnknownNameError
from pipeline.match import Correspondence, SpectralBasis, compute_basis, correspond, descriptors, fmap, refine
from pipeline.bench import synthetic as S
from pipeline.match.metrics import SourceGeodesics, geodesic_errors, mean_geodesic_error, region_accuracy
from pipeline.remesh import remesh
from pipeline.types import Mesh

N = 1000  # vertices per test mesh


def true_21(template: Mesh, t1, t2):
    return cKDTree(template.vertices[t1]).query(template.vertices[t2])[1]


@pytest.fixture(scope="module")
def tube():
    mesh, labels = S.bumpy_tube()
    src, t1 = remesh(mesh, N, seed=0)
    return mesh, labels, src, t1, SourceGeodesics(src.vertices, src.faces)


@pytest.fixture(scope="module")
def figure():
    mesh, labels = S.symmetric_figure(edge=0.05)
    src, t1 = remesh(mesh, N, seed=0)
    return mesh, labels, src, t1, SourceGeodesics(src.vertices, src.faces)


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


# --------------------------------------------------------------------------- basis


def test_basis_matches_the_sphere_spectrum_and_is_m_orthonormal(sphere):
    v, f = sphere
    b = compute_basis(v * 3.0 + 5.0, f, k=16)
    # unit area: r^2 = 1 / (4 pi), lambda_l = l (l + 1) / r^2 with multiplicity 2l + 1
    assert abs(b.evals[0]) < 1e-8
    l1, l2 = b.evals[1:4], b.evals[4:9]
    assert np.ptp(l1) / l1.mean() < 0.01 and np.ptp(l2) / l2.mean() < 0.01
    assert l1.mean() == pytest.approx(2 * 4 * np.pi, rel=0.03)
    assert l2.mean() == pytest.approx(6 * 4 * np.pi, rel=0.03)
    assert b.evals[9] > l2.max() * 1.5  # l = 3 starts well above
    gram = b.evecs.T @ (b.mass[:, None] * b.evecs)
    assert np.abs(gram - np.eye(16)).max() < 1e-8
    assert b.mass.sum() == pytest.approx(1.0)
    assert np.allclose(b.evecs[:, 0], 1.0)
    assert b.area == pytest.approx(9.0 * trimesh.Trimesh(v, f).area)


def test_basis_is_deterministic_and_round_trips_arrays(sphere):
    v, f = sphere
    b1, b2 = compute_basis(v, f, k=10), compute_basis(v, f, k=10)
    assert np.array_equal(b1.evecs, b2.evecs)
    b3 = SpectralBasis.from_arrays(b1.to_arrays())
    assert np.array_equal(b3.evecs, b1.evecs) and b3.area == b1.area


def test_wks_shape_and_normalization(figure):
    v, f = figure[2].vertices, figure[2].faces
    b = compute_basis(v, f, k=30)
    d = descriptors.wks(b, 50)
    assert d.shape == (len(v), 50) and d.dtype == np.float64
    assert (d >= 0).all()
    assert np.allclose(b.mass @ np.square(d), 1.0)
    # scale invariant: the basis lives on the unit-area mesh
    d_big = descriptors.wks(compute_basis(v * 1000.0, f, k=30), 50)
    assert np.allclose(d, d_big, atol=1e-6)
    energies, sigma = descriptors.wks_energies(b.evals, 50)
    assert energies[0] == pytest.approx(np.log(b.evals[1]))
    assert sigma == pytest.approx(descriptors.WKS_VARIANCE * (energies[1] - energies[0]))
    h = descriptors.hks(b, 20)
    assert h.shape == (len(v), 20) and np.allclose(b.mass @ np.square(h), 1.0)


# --------------------------------------------------------------------------- the fit


def test_direct_and_lbfgs_solvers_reach_the_same_map(figure):
    """The Hessian (direct) and the analytic gradient (L-BFGS) describe one energy."""
    mesh, _, src, _, _ = figure
    b = compute_basis(src.vertices, src.faces, k=20)
    tgt, _ = remesh(S.pose_figure(mesh, 0.3, -0.2), N, seed=1)
    b2 = compute_basis(tgt.vertices, tgt.faces, k=20)
    d1, d2 = descriptors.wks(b, 20), descriptors.wks(b2, 20)
    k = 12
    u1 = (src.vertices - b.centre) / np.sqrt(b.area)
    u2 = (tgt.vertices - b2.centre) / np.sqrt(b2.area)
    args = (
        fmap.project(b, d1, k), fmap.project(b2, d2, k), b.evals[:k], b2.evals[:k],
        fmap.multiplication_operators(b, d1, k), fmap.multiplication_operators(b2, d2, k),
        fmap.orientation_operators(u1, src.faces, b, d1, k), fmap.orientation_operators(u2, tgt.faces, b2, d2, k),
    )
    C_direct = fmap.fit_fmap(*args, solver="direct")
    C_lbfgs = fmap.fit_fmap(*args, solver="lbfgs", maxiter=5000)
    assert np.linalg.norm(C_direct - C_lbfgs) / np.linalg.norm(C_direct) < 1e-3
    assert np.allclose(C_direct[:, 0], np.eye(k)[:, 0])


@pytest.mark.parametrize("hole", [False, True])
def test_orientation_operators_match_the_gradient_definition(sphere, hole):
    """O_d[i, j] = sum_f area_f / 3 * sum_corners phi_i * <n x grad f_d, grad phi_j>_f,
    computed face by face from explicit gradients, equals the vectorized combinatorial
    form, on a closed surface and on one with a hole (boundary edges, where the sparse
    form's operator is no longer antisymmetric); swapping the winding flips the sign
    (the point of the term)."""
    v, f = sphere
    if hole:
        f = f[1:]  # one face fewer: three boundary edges, every vertex still in a face
    b = compute_basis(v, f, k=8)
    u = (v - b.centre) / np.sqrt(b.area)
    rng = np.random.default_rng(0)
    descr = np.column_stack([u[:, 0] * u[:, 1], np.exp(u[:, 2]), rng.standard_normal(len(v))])
    ref = np.zeros((3, 8, 8))
    for tri in f:
        p = u[tri]
        n = np.cross(p[1] - p[0], p[2] - p[0])
        area = np.linalg.norm(n) / 2
        n /= 2 * area
        # gradients of the hat functions: n x (opposite edge) / (2 area)
        grad_hat = np.cross(n, np.array([p[2] - p[1], p[0] - p[2], p[1] - p[0]])) / (2 * area)
        grad_phi = grad_hat.T @ b.evecs[tri]  # (3, k)
        grad_f = grad_hat.T @ descr[tri]  # (3, q)
        rot = np.cross(n, grad_f.T)  # (q, 3)
        ref += (area / 3) * b.evecs[tri].sum(0)[None, :, None] * (rot @ grad_phi)[:, None, :]
    ops = fmap.orientation_operators(u, f, b, descr, 8)
    assert np.abs(ops - ref).max() < 1e-10 * np.abs(ref).max()
    assert np.allclose(fmap.orientation_operators(u, f[:, ::-1], b, descr, 8), -ops)


def test_orientation_projection_penalizes_a_mirrored_map_and_keeps_a_true_one(figure):
    """On the mirror-symmetric figure: the true map commutes with the orientation
    operators far better than its mirror image; projecting the mirror map cuts its
    commutator several-fold, while the true map, projected and re-snapped by two
    full-resolution ZoomOut rounds, stays accurate and left stays left."""
    mesh, labels, src, t1, geo = figure
    tgt, t2 = remesh(S.pose_figure(mesh, 0.3, -0.2), N, seed=1)
    b1, b2 = compute_basis(src.vertices, src.faces, k=40), compute_basis(tgt.vertices, tgt.faces, k=40)
    gt = true_21(mesh, t1, t2)
    mirrored = mesh.vertices * np.array([1.0, -1.0, 1.0])  # y -> -y swaps the arms
    mirror_21 = cKDTree(mesh.vertices[t1]).query(mirrored[t2])[1]
    u1 = (src.vertices - b1.centre) / np.sqrt(b1.area)
    u2 = (tgt.vertices - b2.centre) / np.sqrt(b2.area)
    d1, d2 = descriptors.wks(b1, 8), descriptors.wks(b2, 8)
    O1 = fmap.orientation_operators(u1, src.faces, b1, d1, 40)
    O2 = fmap.orientation_operators(u2, tgt.faces, b2, d2, 40)

    def commutator(C):
        return np.linalg.norm(np.matmul(C, O1) - np.matmul(O2, C)) / np.linalg.norm(C)

    C_true = refine.p2p_to_fmap(gt, b1.evecs, b2.evecs, b2.mass)
    C_mirror = refine.p2p_to_fmap(mirror_21, b1.evecs, b2.evecs, b2.mass)
    assert commutator(C_mirror) > 3 * commutator(C_true)
    assert commutator(refine.orientation_projection(C_mirror, O1, O2, 100.0)) < 0.3 * commutator(C_mirror)
    P_true = refine.zoomout_rounds(refine.orientation_projection(C_true, O1, O2, 100.0), b1, b2, 2)
    p2p_12, p2p_21 = refine.fmap_to_p2p(P_true, b1.evecs, b2.evecs)
    assert mean_geodesic_error(geo, p2p_21, gt) < 0.02
    assert region_accuracy(p2p_12, labels[t1] == 1, labels[t2] == 1) > 0.95
    assert refine.orientation_projection(C_true, O1, O2, 0.0) is C_true


def test_fm_keeps_the_bent_cable_body_the_right_way_round():
    """A dataset pair: the cable's model (S-curve) against its omega loop, 2000 vertices.
    Where the two poses bend opposite ways, the compressed inner side matched to itself
    (a local mirror image) is the more isometric map; the orientation projection after
    ZoomOut is what keeps the body the right way round (measured 0.014 with, 0.024
    without)."""
    from pipeline.bench.match import dataset_pair, run_pair

    pair = dataset_pair("cable", 4, 2000)
    geo = SourceGeodesics(pair.source.vertices, pair.source.faces)
    args = (pair.source, pair.source_template, pair.target, pair.target_template, pair.instance_0, "fm")
    with_ = run_pair(*args, geodesics=geo, refine="zoomout")
    without = run_pair(*args, geodesics=geo, refine="zoomout", zoomout_orient=0.0)
    assert with_["mean_geodesic_error"] < 0.02
    assert with_["region_accuracy"]["plug"] > 0.95
    assert without["mean_geodesic_error"] > 1.4 * with_["mean_geodesic_error"]


def test_multiplication_operators_equal_the_explicit_product(sphere):
    """X_d = Phi^T M diag(f_d) Phi, for descriptors that are not constant."""
    v, f = sphere
    b = compute_basis(v, f, k=12)
    descr = np.random.default_rng(1).standard_normal((len(v), 3))
    ops = fmap.multiplication_operators(b, descr, 12)
    for d in range(3):
        ref = b.evecs.T @ ((b.mass * descr[:, d])[:, None] * b.evecs)
        assert np.abs(ops[d] - ref).max() < 1e-12 * np.abs(ref).max()


def test_multiplication_operator_of_a_constant_is_identity(sphere):
    v, f = sphere
    b = compute_basis(v, f, k=10)
    ops = fmap.multiplication_operators(b, np.full((len(v), 2), 3.0), 10)
    assert np.allclose(ops, 3.0 * np.eye(10), atol=1e-9)


# --------------------------------------------------------------------------- accuracy


def test_fm_on_an_isometric_bend_is_accurate(tube):
    mesh, labels, src, t1, geo = tube
    tgt, t2 = remesh(S.bend_tube(mesh, 1.0), N, seed=1)
    r = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "fm")
    err = mean_geodesic_error(geo, r.p2p_21, true_21(mesh, t1, t2))
    assert err < 0.02
    assert region_accuracy(r.p2p_12, labels[t1] == 1, labels[t2] == 1) > 0.95
    assert r.C_12.shape == (100, 100)
    assert set(r.timings) >= {"basis_1", "basis_2", "descriptors", "fit", "refine", "total"}


def test_orientation_term_keeps_left_left_on_a_mirror_symmetric_shape(figure):
    mesh, labels, src, t1, _ = figure
    left_1, right_1 = labels[t1] == 1, labels[t1] == 2
    worst_with, worst_without = 1.0, 1.0
    b1 = compute_basis(src.vertices, src.faces)
    for i, pose in enumerate(S.FIGURE_POSES):
        tgt, t2 = remesh(S.pose_figure(mesh, *pose), N, seed=i + 1)
        left_2, right_2 = labels[t2] == 1, labels[t2] == 2
        b2 = compute_basis(tgt.vertices, tgt.faces)
        for w_orient in (1.0, 0.0):
            # "without": neither the fit's term nor the projection after ZoomOut
            r = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, basis_1=b1, basis_2=b2,
                           w_orient=w_orient, zoomout_orient=100.0 * w_orient)
            acc = min(region_accuracy(r.p2p_12, left_1, left_2), region_accuracy(r.p2p_12, right_1, right_2))
            if w_orient > 0:
                worst_with = min(worst_with, acc)
            else:
                worst_without = min(worst_without, acc)
    assert worst_with >= 0.9  # every pose: left arm to left arm, right to right
    assert worst_without < 0.5  # without the term at least one pose is mirrored


def test_bcicp_and_none_refinements(figure):
    mesh, labels, src, t1, geo = figure
    tgt, t2 = remesh(S.pose_figure(mesh, *S.FIGURE_POSES[1]), N, seed=7)
    b1, b2 = compute_basis(src.vertices, src.faces), compute_basis(tgt.vertices, tgt.faces)
    gt = true_21(mesh, t1, t2)
    errs = {}
    for ref in ("bcicp", "zoomout", "none"):
        r = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "fm", basis_1=b1, basis_2=b2, refine=ref)
        errs[ref] = mean_geodesic_error(geo, r.p2p_21, gt)
        assert r.params["refine"] == ref
        json.dumps(r.params)
    assert errs["bcicp"] < 0.03 and errs["zoomout"] < 0.03
    assert errs["none"] > errs["zoomout"]  # refinement is doing something


def test_p2p_maps_agree_on_an_isometric_pair(figure):
    """Measure: mean geodesic distance (on shape 1, / sqrt(area)) between i and
    p2p_21[p2p_12[i]]; near zero when the two directions are consistent."""
    mesh, _, src, t1, geo = figure
    tgt, _ = remesh(S.pose_figure(mesh, 0.2, 0.1), N, seed=3)
    r = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "fm")
    round_trip = r.p2p_21[r.p2p_12]
    d = geo.pairs(np.arange(len(src.vertices)), round_trip) / geo.sqrt_area
    assert d.mean() < 0.02
    assert (round_trip == np.arange(len(src.vertices))).mean() > 0.3


def test_correspond_is_invariant_to_scale_and_translation(figure):
    mesh, _, src, _, _ = figure
    tgt, _ = remesh(S.pose_figure(mesh, 0.4, 0.0), N, seed=2)
    a = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "fm")
    b = correspond(src.vertices * 1000.0 + 7.0, src.faces, tgt.vertices * 0.01 - 3.0, tgt.faces, "fm")
    assert (a.p2p_21 == b.p2p_21).mean() > 0.99
    assert (a.p2p_12 == b.p2p_12).mean() > 0.99
    c = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "icp")
    d = correspond(src.vertices * 50.0 + 1.0, src.faces, tgt.vertices * 50.0 + 1.0, tgt.faces, "icp")
    assert (c.p2p_21 == d.p2p_21).mean() > 0.99


def test_given_bases_are_used_not_recomputed(figure):
    mesh, _, src, _, _ = figure
    tgt, _ = remesh(S.pose_figure(mesh, 0.1, 0.3), N, seed=4)
    b1, b2 = compute_basis(src.vertices, src.faces), compute_basis(tgt.vertices, tgt.faces)
    r = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, basis_1=b1, basis_2=b2)
    assert r.timings["basis_1"] < 1e-3 and r.timings["basis_2"] < 1e-3
    r2 = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces)
    assert np.array_equal(r.p2p_21, r2.p2p_21)
    other, _ = remesh(mesh, 900, seed=5)
    with pytest.raises(InvalidInputError, match="vertices"):
        correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, basis_1=compute_basis(other.vertices, other.faces), basis_2=b2)
    with pytest.raises(InvalidInputError, match="eigenpairs"):
        small = compute_basis(src.vertices, src.faces, k=20)
        correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, basis_1=small, basis_2=b2)


# --------------------------------------------------------------------------- validation


def test_invalid_inputs_are_rejected_with_a_message(sphere):
    v, f = sphere
    cases = [
        ((v[:, :2], f), "shape \\(n, 3\\)"),
        ((v, f[:, :2]), "shape \\(m, 3\\)"),
        ((np.where(np.arange(len(v))[:, None] == 5, np.nan, v), f), "NaN"),
        ((v, np.where(f == f.max(), len(v) + 3, f)), "face indices"),
        ((v[:4], np.array([[0, 1, 2], [0, 2, 3]])), "too few"),
        ((v, f.astype(np.float64)), "integer"),
    ]
    for (vv, ff), message in cases:
        with pytest.raises(InvalidInputError, match=message):
            correspond(vv, ff, v, f)
        with pytest.raises(ValueError):  # InvalidInputError is a ValueError
            correspond(v, f, vv, ff)
    with pytest.raises(UnknownNameError, match="fm, cpd, icp"):
        correspond(v, f, v, f, "spectral")
    with pytest.raises(InvalidInputError, match="k=700"):
        compute_basis(v, f, k=700)
    with pytest.raises(InvalidInputError, match="unknown parameter"):
        correspond(v, f, v, f, "fm", w_orientation=1.0)
    with pytest.raises(UnknownNameError, match="zoomout"):
        correspond(v, f, v, f, "fm", refine="bicp")
    with pytest.raises(InvalidInputError, match="zoomout_k"):
        correspond(v, f, v, f, "fm", k_fit=40, zoomout_k=30)


def test_fm_refuses_a_mesh_in_pieces(sphere):
    v, f = sphere
    two = (np.vstack([v, v + 3.0]), np.vstack([f, f + len(v)]))
    with pytest.raises(InvalidInputError, match="2 connected pieces"):
        correspond(v, f, *two)
    loose = (np.vstack([v, [[5.0, 0.0, 0.0]]]), f)  # one unreferenced vertex
    with pytest.raises(InvalidInputError, match="2 connected pieces"):
        correspond(*loose, v, f)


def test_a_target_wound_inward_is_not_matched_to_the_mirror_image(figure):
    mesh, labels, src, t1, _ = figure
    tgt, t2 = remesh(S.pose_figure(mesh, *S.FIGURE_POSES[2]), N, seed=3)
    b1, b2 = compute_basis(src.vertices, src.faces), compute_basis(tgt.vertices, tgt.faces)
    outward = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, basis_1=b1, basis_2=b2, refine="zoomout")
    inward = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces[:, ::-1], basis_1=b1, basis_2=b2,
                        refine="zoomout")
    np.testing.assert_array_equal(inward.p2p_12, outward.p2p_12)
    assert region_accuracy(inward.p2p_12, labels[t1] == 1, labels[t2] == 1) > 0.9  # left arm still left


def test_refine_none_gives_the_same_map_with_or_without_given_bases(figure):
    mesh, _, src, _, _ = figure
    tgt, _ = remesh(S.pose_figure(mesh, *S.FIGURE_POSES[1]), N, seed=5)
    b1, b2 = compute_basis(src.vertices, src.faces), compute_basis(tgt.vertices, tgt.faces)
    given = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, basis_1=b1, basis_2=b2, refine="none")
    computed = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, refine="none")
    np.testing.assert_array_equal(given.p2p_21, computed.p2p_21)
    assert given.params["k"] == computed.params["k"] == 100


# --------------------------------------------------------------------------- remesh, metrics


def test_remesh_gives_a_new_triangulation_with_a_correct_template_index(figure):
    mesh = figure[0]
    a, ta = remesh(mesh, 900, seed=0)
    b, tb = remesh(mesh, 900, seed=1)
    again, _ = remesh(mesh, 900, seed=0)
    assert np.array_equal(a.vertices, again.vertices) and np.array_equal(a.faces, again.faces)
    for m, t in ((a, ta), (b, tb)):
        assert abs(m.n_vertices - 900) <= 45
        tm = trimesh.Trimesh(m.vertices, m.faces, process=False)
        assert tm.is_watertight and tm.is_winding_consistent and tm.volume > 0
        assert np.degrees(tm.face_angles.min(axis=1)).min() > 5.0  # no slivers
        assert t.dtype == np.int64 and t.shape == (m.n_vertices,)
        assert np.array_equal(t, cKDTree(mesh.vertices).query(m.vertices)[1])
        edge = np.linalg.norm(mesh.vertices[mesh.faces[:, 0]] - mesh.vertices[mesh.faces[:, 1]], axis=1).mean()
        assert np.linalg.norm(m.vertices - mesh.vertices[t], axis=1).max() < edge
    # a different triangulation: vertices are not where the other mesh's are
    d = cKDTree(a.vertices).query(b.vertices)[0]
    edge_a = np.linalg.norm(a.vertices[a.faces[:, 0]] - a.vertices[a.faces[:, 1]], axis=1).mean()
    assert np.median(d) > 0.1 * edge_a
    assert a.n_vertices != mesh.n_vertices


def test_metrics_on_known_maps(figure):
    mesh, labels, src, t1, geo = figure
    n = src.n_vertices
    assert mean_geodesic_error(geo, np.arange(n), np.arange(n)) == 0.0
    nb = src.faces[:, 1]
    e = geodesic_errors(geo, nb, src.faces[:, 0])  # one edge away
    lengths = np.linalg.norm(src.vertices[src.faces[:, 0]] - src.vertices[nb], axis=1) / geo.sqrt_area
    ratio = e / lengths
    assert ratio.min() >= 1.0 - 1e-9  # never shorter than the chord
    assert np.median(ratio) < 1.02 and ratio.max() < 1.3
    part = labels[t1] == 1
    assert region_accuracy(np.arange(n), part, part) == 1.0
    assert region_accuracy(np.arange(n), part, ~part) == 0.0
    with pytest.raises(InvalidInputError):
        region_accuracy(np.arange(n), np.zeros(n, bool), part)


def test_correspondence_value_is_plain():
    r = Correspondence("fm", np.zeros(3, np.int64), np.zeros(2, np.int64), None)
    assert r.timings == {} and r.params == {}
