"""The mesh stage: accuracy on scanned shapes, closedness, determinism, helpers."""

import numpy as np
import pytest
import trimesh
from test_sim_shapes import bent_tube_mesh, torus_mesh

import pipeline.mesh as M
import pipeline.meshops as meshops
from pipeline.errors import EmptyInputError, InvalidInputError
from pipeline.scan import scan
from pipeline.sim.transforms import transform_points
from pipeline.types import Mesh, PointCloud


def placed(mesh, T):
    return Mesh(transform_points(T, mesh.vertices), mesh.faces)


@pytest.fixture(scope="module")
def tube():
    """The thin-part case: a 12 mm tube lying in an S on the table, scanned (15 views)."""
    shape = bent_tube_mesh()
    s = scan(shape, seed=1)
    return shape, s, M.reconstruct(s.cloud)


def genus(mesh):
    return (2 - (mesh.n_vertices - len(mesh.faces) // 2)) // 2


def test_thin_tube_reconstruction_within_bounds(tube):
    shape, s, result = tube
    err = M.reconstruction_error(result.mesh, placed(shape, s.base_from_object))
    assert err["mean_frac"] <= 0.01
    assert err["hausdorff_frac"] <= 0.05
    assert err["mean"] < 0.001  # the tube is 12 mm thick; a millimetre is the budget
    assert result.watertight and meshops.is_watertight(result.mesh.faces)
    assert abs(result.mesh.n_vertices - 3000) <= 30
    assert genus(result.mesh) == 0 and result.stats["genus"] == 0
    assert result.stats["sliver_fraction"] < 0.005 and result.stats["min_angle_deg"] > 3.0
    assert set(result.timings) >= {"poisson", "cut", "decimate", "total"}


def test_same_input_gives_byte_identical_mesh(tube):
    _, s, first = tube
    again = M.reconstruct(PointCloud(s.cloud.points.copy(), s.cloud.normals.copy()))
    assert first.mesh.vertices.tobytes() == again.mesh.vertices.tobytes()
    assert first.mesh.faces.tobytes() == again.mesh.faces.tobytes()


def test_ring_on_the_table_keeps_its_hole():
    shape = torus_mesh()
    s = scan(shape, seed=2)
    result = M.reconstruct(s.cloud, n_vertices=2000)
    assert result.watertight and genus(result.mesh) == 1
    err = M.reconstruction_error(result.mesh, placed(shape, s.base_from_object))
    assert err["mean_frac"] <= 0.01 and err["hausdorff_frac"] <= 0.05
    assert abs(result.mesh.n_vertices - 2000) <= 20


def test_canonical_order_is_independent_of_input_order():
    tm = trimesh.creation.icosphere(subdivisions=2)
    V, F = tm.vertices, tm.faces.astype(np.int64)
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(V))
    inv = np.argsort(perm)
    F2 = inv[F][rng.permutation(len(F))]
    F2 = np.roll(F2, 1, axis=1)  # same faces, other starting corner
    a = meshops.canonical_order(V, F)
    b = meshops.canonical_order(V[perm], F2)
    assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes()
    assert meshops.is_watertight(a[1])


def test_canonical_order_tells_coincident_vertices_apart():
    # two tetrahedra touching at one point, held as two vertices at the same position
    # (what split_nonmanifold makes of a pinch): any input order gives the same bytes
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1],
                  [0, 0, 0], [-1, 0, 0], [0, -1, 0], [0, 0, -1]], dtype=np.float64)
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3],
                  [4, 5, 6], [4, 7, 5], [4, 6, 7], [5, 7, 6]], dtype=np.int64)
    ref = meshops.canonical_order(V, F)
    rng = np.random.default_rng(1)
    for _ in range(10):
        perm = rng.permutation(len(V))
        inv = np.argsort(perm)
        out = meshops.canonical_order(V[perm], inv[F][rng.permutation(len(F))])
        assert out[0].tobytes() == ref[0].tobytes() and out[1].tobytes() == ref[1].tobytes()


def test_cut_and_cap_closes_a_ring_cut_through():
    tm = trimesh.creation.torus(0.08, 0.025)
    V, F = meshops.cut_and_cap(tm.vertices, tm.faces.astype(np.int64), (0, 0, 1.0), 0.005)
    assert meshops.is_watertight(F)
    assert V[:, 2].min() >= 0.005 - 1e-12
    assert len(V) - len(F) // 2 == 0  # still a ring: genus 1
    # the box clip (manifold3d) likewise
    V2, F2, method = meshops.clip_to_box(tm.vertices, tm.faces.astype(np.int64),
                                   np.array([-1.0, -1.0, 0.005]), np.array([1.0, 1.0, 1.0]))
    assert method == "manifold3d" and meshops.is_watertight(F2)


def test_the_box_clip_of_a_surface_manifold3d_refuses_cuts_plane_by_plane():
    """manifold3d raises on an open or non-manifold surface (a one-view scan's Poisson
    surface was one: `fmgrasp scan --views 1` crashed); the clip falls back to the planes."""
    sphere = trimesh.creation.icosphere(subdivisions=2)
    V, F = np.asarray(sphere.vertices), np.asarray(sphere.faces, dtype=np.int64)[1:]  # a hole
    V2, F2, method = meshops.clip_to_box(V, F, np.array([-2.0, -2.0, -0.5]), np.array([2.0, 2.0, 2.0]))
    assert method == "planes"
    assert V2[:, 2].min() == pytest.approx(-0.5) and len(F2) > len(F) // 2


def test_split_nonmanifold_separates_bubbles_touching_at_a_vertex():
    a = trimesh.creation.box(extents=(1, 1, 1))
    b = trimesh.creation.box(extents=(1, 1, 1))
    b.apply_translation([1, 1, 1])  # shares the corner (0.5, 0.5, 0.5)
    V = np.concatenate([a.vertices, b.vertices])
    F = np.concatenate([a.faces, b.faces + len(a.vertices)]).astype(np.int64)
    V, F = meshops.merge_close_vertices(V, F)
    assert len(V) == 15
    V2, F2 = meshops.split_nonmanifold(V, F)
    assert len(V2) == 16 and meshops.connected_faces(F2, len(V2)).max() == 1


def test_bad_input_raises_clear_errors():
    few = PointCloud(np.zeros((10, 3)), np.tile([0.0, 0.0, 1.0], (10, 1)))
    with pytest.raises(EmptyInputError, match="at least"):
        M.reconstruct(few)
    with pytest.raises(InvalidInputError):
        M.reconstruct(few, n_vertices=10)
    with pytest.raises(InvalidInputError):
        M.reconstruct("not a cloud")


def test_ground_truth_helpers(tube):
    shape, s, result = tube
    true = placed(shape, s.base_from_object)
    exact = M.reconstruction_error(true, true)
    assert exact["mean"] < 1e-6 and exact["hausdorff"] < 1e-6
    lifted = Mesh(true.vertices + [0.0, 0.0, 0.002], true.faces)
    off = M.reconstruction_error(lifted, true)
    assert off["hausdorff"] == pytest.approx(0.002, abs=2e-4)
    idx = M.nearest_template_vertex(result.mesh, true.vertices)
    assert idx.shape == (result.mesh.n_vertices,) and idx.dtype == np.int64
    assert np.linalg.norm(result.mesh.vertices - true.vertices[idx], axis=1).max() < 0.01
    assert np.array_equal(M.nearest_template_vertex(true, true.vertices), np.arange(true.n_vertices))


def test_unsupported_balloon_goes_to_a_membrane():
    tm = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    V = tm.vertices.copy()
    F = tm.faces.astype(np.int64)
    top = np.argmax(V[:, 2])
    ring = np.flatnonzero(V[:, 2] > 0.045)  # a cap around the top vertex
    V[ring] *= 1.5  # Poisson's balloon: no sample out there
    samples = np.delete(tm.vertices, ring, axis=0)
    V2, moved = meshops.fair_unsupported(V, F, samples, reach=0.004)
    assert set(np.flatnonzero(moved)) == set(ring)
    assert np.linalg.norm(V2[top]) < 0.052  # pulled back to about the sphere
    assert np.array_equal(V2[~moved], V[~moved]) and meshops.is_watertight(F)


def test_poissons_native_warnings_go_to_the_log_and_other_output_back_to_stderr(capfd, caplog):
    """PoissonRecon writes its warning blocks to fd 2 from C++ (they reached users in the
    middle of the stage list); they are logged at DEBUG, anything else is kept."""
    import logging
    import os

    with caplog.at_level(logging.DEBUG, logger="pipeline.mesh"), M._native_warnings_to_log():
        os.write(2, b"[WARNING] /src/FEMTree.IsoSurface.specialized.inl (Line 1858)\n"
                    b"          Extract\n          bad average roots: 3\nsomeone else's line\n")
    assert capfd.readouterr().err == "someone else's line\n"
    assert "PoissonRecon: Extract bad average roots: 3" in caplog.messages
