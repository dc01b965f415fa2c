"""The fast paths of pipeline.match give the same numbers as the plain ones they replace.

No timings here (the machine is shared); see `fmgrasp bench match` for speed.
"""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.bench import synthetic as S
from pipeline.geometry import n_components, unique_edges, vertex_adjacency
from pipeline.match import compute_basis, laplacian, refine
from pipeline.match.fm import _n_pieces
from pipeline.remesh import remesh


@pytest.fixture(scope="module")
def mesh():
    m, _ = S.bumpy_tube()
    out, _ = remesh(m, 1500, seed=0)
    return out.vertices, out.faces


def test_block_lanczos_basis_equals_arpacks(mesh, monkeypatch):
    v, f = mesh
    fast = compute_basis(v, f, k=60)
    monkeypatch.setattr(laplacian, "_block_lanczos", lambda *a, **kw: None)  # ARPACK fallback
    slow = compute_basis(v, f, k=60)
    assert np.allclose(fast.evals, slow.evals, rtol=1e-9, atol=1e-9)
    # same eigenvectors, same signs (the spectrum of this mesh has no repeated eigenvalue)
    assert np.abs(fast.evecs - slow.evecs).max() < 1e-6
    gram = fast.evecs.T @ (fast.mass[:, None] * fast.evecs)
    assert np.abs(gram - np.eye(60)).max() < 1e-9


def _standard_form(v, f):
    return laplacian.standard_form(v, f)[0]


def test_interior_shift_basis_equals_the_definite_shifts(mesh, monkeypatch):
    v, f = mesh
    A = _standard_form(v, f)
    assert laplacian._interior_eigenpairs(A, 60) is not None  # this mesh takes the interior path
    interior = compute_basis(v, f, k=60)
    monkeypatch.setattr(laplacian, "_interior_eigenpairs", lambda *a, **kw: None)
    definite = compute_basis(v, f, k=60)
    assert np.allclose(interior.evals, definite.evals, rtol=1e-9, atol=1e-9)
    assert np.abs(interior.evecs - definite.evecs).max() < 1e-6


def test_interior_shift_refuses_what_it_cannot_certify(mesh, monkeypatch):
    v, f = mesh
    A = _standard_form(v, f)
    reference = compute_basis(v, f, k=60)
    # a shift near lambda_59: the 60 eigenvalues nearest it are not the 60 lowest, and
    # the inertia count (eigenvalues below the largest found) says so
    monkeypatch.setattr(laplacian, "INTERIOR_SHIFT", 0.9)
    assert laplacian._interior_eigenpairs(A, 60) is None
    assert np.allclose(compute_basis(v, f, k=60).evals, reference.evals, rtol=1e-9, atol=1e-9)  # the fallback
    # a residual bound no eigenpair meets: refused as well
    monkeypatch.setattr(laplacian, "INTERIOR_SHIFT", 0.3)
    monkeypatch.setattr(laplacian, "INTERIOR_RESIDUAL", 0.0)
    assert laplacian._interior_eigenpairs(A, 60) is None


def _two_spheres():
    """Two equal icospheres (1284 vertices): every eigenvalue has a multiplicity of
    2 (2l + 1), the hard case for a Krylov method."""
    import trimesh

    a = trimesh.creation.icosphere(3)
    b = a.copy()
    b.apply_translation((3.0, 0.0, 0.0))
    both = trimesh.util.concatenate([a, b])
    return np.asarray(both.vertices, dtype=float), np.asarray(both.faces, dtype=np.int64)


def test_interior_shift_refuses_a_spectrum_whose_multiple_eigenvalues_it_missed():
    """About the interior shift block Lanczos skipped copies of a cluster above the shift
    (lambda_99 came out 21 % too high); the count refuses that result, and the basis,
    from the definite shift, has the true spectrum."""
    v, f = _two_spheres()
    A = _standard_form(v, f)
    assert laplacian._interior_eigenpairs(A, 100) is None
    true = np.linalg.eigvalsh(A.toarray())[:100]
    assert np.abs(compute_basis(v, f, k=100).evals - true).max() < 1e-9 * true[-1]


def test_definite_shift_solves_densely_where_the_count_shows_skipped_copies(monkeypatch, caplog):
    """At k = 60 the definite shift's Lanczos also skipped copies (lambda_k 1.3 % off):
    the count sends it to the dense solver, which gets the spectrum; above the dense
    solver's size it warns instead."""
    v, f = _two_spheres()
    A = _standard_form(v, f)
    true = np.linalg.eigvalsh(A.toarray())[:60]
    monkeypatch.setattr(laplacian, "_interior_eigenpairs", lambda *a, **kw: None)
    assert np.abs(compute_basis(v, f, k=60).evals - true).max() < 1e-9 * true[-1]
    monkeypatch.setattr(laplacian, "DENSE_MAX_VERTICES", 100)
    with caplog.at_level("WARNING", logger="pipeline.match.laplacian"):
        skipped = compute_basis(v, f, k=60)
    assert "may be missing" in caplog.text
    assert np.abs(skipped.evals - true).max() > 1e-3 * true[-1]  # what the count caught


def test_a_multiple_eigenvalue_cut_by_k_is_certified_without_the_dense_solve(monkeypatch):
    """A regular torus's modes come in exact cos/sin pairs, and at k = 30 the pair
    lambda_29 = lambda_30 is cut by k: the count above the largest found is k + 1 with
    nothing missed. The certificate tells that from skipped copies (the count below the
    top cluster), so the Lanczos basis stands - the dense solve is not called - and it is
    the true spectrum."""
    from pipeline.bench.machine import torus

    v, f = torus(30, 20)
    A = _standard_form(v, f)
    true = np.linalg.eigvalsh(A.toarray())
    assert abs(true[30] - true[29]) < 1e-9 * true[29]  # the cut pair
    assert laplacian._count_through(A, true[:30]) == 31
    found = laplacian._interior_eigenpairs(A, 30)
    assert found is not None
    assert np.abs(np.sort(found[0]) - true[:30]).max() < 1e-9 * true[29]
    # a set that skipped a copy below the top is still refused
    assert not laplacian._none_missed(A, np.delete(true[:31], 20))[0]

    def no_dense(*a, **kw):
        raise AssertionError("the dense solver was called")

    monkeypatch.setattr(laplacian.scipy.linalg, "eigh", no_dense)
    monkeypatch.setattr(laplacian, "_interior_eigenpairs", lambda *a, **kw: None)
    assert np.abs(compute_basis(v, f, k=30).evals - true[:30]).max() < 1e-9 * true[29]  # definite path too


def test_block_lanczos_is_deterministic_and_declines_small_problems(mesh):
    v, f = mesh
    a, b = compute_basis(v, f, k=40), compute_basis(v, f, k=40)
    assert np.array_equal(a.evecs, b.evecs) and np.array_equal(a.evals, b.evals)
    assert laplacian._block_lanczos(lambda x: x, 30, 10, block=4, tol=1e-9) is None


def test_fast_edges_adjacency_and_pieces_equal_geometry(mesh):
    v, f = mesh
    n = len(v)
    assert np.array_equal(refine.mesh_edges(n, f), unique_edges(f)[0])
    assert (refine._Surface(v, f).adj != vertex_adjacency(n, f)).nnz == 0
    assert _n_pieces(n, f) == n_components(n, f) == 1
    f2 = np.vstack([f, f[:5] + n])  # a second piece and isolated vertices
    assert _n_pieces(2 * n, f2) == n_components(2 * n, f2)


def test_coverage_count_equals_unique():
    T = np.random.default_rng(0).integers(0, 500, 800)
    assert refine._n_covered(T, 600) == len(np.unique(T))


def _fix_outliers_by_sparse_indexing(T, src, dst, max_fraction=0.08):
    """The plain form of refine._fix_outliers (sparse fancy indexing and argmax)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    bad = refine._torn_vertices(T, src, dst)
    if not bad.any():
        return T
    keep = ~bad
    a, b = src.edges[:, 0], src.edges[:, 1]
    sel = keep[a] & keep[b]
    g = sp.coo_matrix((np.ones(sel.sum()), (a[sel], b[sel])), shape=(src.n, src.n))
    _, comp = connected_components(g, directed=False)
    sizes = np.bincount(comp)
    main = int(np.argmax(sizes))
    wrong = ((comp != main) & (sizes[comp] < max_fraction * src.n)) | bad
    good = (comp == main) & ~bad
    adj_good = src.adj[wrong][:, good]
    has = np.asarray(adj_good.sum(1)).ravel() > 0
    if not has.any():
        return T
    rows = np.flatnonzero(wrong)[has]
    first_good = np.asarray(adj_good[has].argmax(axis=1)).ravel()
    T = T.copy()
    T[rows] = T[np.flatnonzero(good)[first_good]]
    return T


def test_fix_outliers_equals_the_sparse_indexing_form(mesh):
    v, f = mesh
    s = refine._Surface(v, f)
    rng = np.random.default_rng(1)
    for fraction in (0.01, 0.05, 0.2):
        T = np.arange(s.n)
        noisy = rng.random(s.n) < fraction
        T[noisy] = rng.integers(0, s.n, noisy.sum())
        assert np.array_equal(refine._fix_outliers(T, s, s), _fix_outliers_by_sparse_indexing(T, s, s))


def test_ring2_bit_table_answers_as_the_sorted_keys(mesh, monkeypatch):
    """BCICP's "within two rings" lookups by the bit table equal the binary search of the
    2-ring's keys (the path of meshes above RING2_BITS_MAX), and so do the smoothing
    step's allowed candidates and its result, on a map with torn patches."""
    v, f = mesh
    s = refine._Surface(v, f)
    assert s.ring2_bits is not None
    monkeypatch.setattr(refine, "RING2_BITS_MAX", 0)
    plain = refine._Surface(v, f)
    assert plain.ring2_bits is None
    rng = np.random.default_rng(2)
    a, b = rng.integers(0, s.n, 5000), rng.integers(0, s.n, 5000)
    b[:2500] = plain.ring2.indices[rng.integers(0, plain.ring2.nnz, 2500)]  # many hits as well
    hits = s.in_ring2(a, b)
    assert np.array_equal(hits, plain.in_ring2(a, b))
    assert np.array_equal(hits, refine._within(plain.ring2, a, b))
    assert 0 < hits.sum() < len(hits)
    T = np.arange(s.n)
    noisy = rng.random(s.n) < 0.05
    T[noisy] = rng.integers(0, s.n, noisy.sum())
    for everywhere in (False, True):
        smooth_bits = refine._smooth_torn(T, s, s, everywhere=everywhere)
        smooth_plain = refine._smooth_torn(T, plain, plain, everywhere=everywhere)
        assert np.array_equal(smooth_bits, smooth_plain)
        assert (smooth_bits != T).any()
