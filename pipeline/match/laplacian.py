"""Laplace–Beltrami basis of a triangle mesh: the expensive, per-mesh part of matching.

A `SpectralBasis` depends on one mesh only, so `workers` can cache it per mesh artifact
and pass it to `correspond(..., basis_1=, basis_2=)`.

Every basis lives on the mesh *normalized to unit surface area* (and centred on its
area-weighted centroid). Eigenvalues, eigenvectors and masses are therefore comparable
between meshes of any unit and scale; `area` and `centre` record the normalization so
that lengths can be mapped back (multiply by sqrt(area)).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import robust_laplacian
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from pipeline.errors import InvalidInputError
from pipeline.geometry import face_areas

log = logging.getLogger(__name__)

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 4

#: Fewest vertices a mesh may have to be matched at all.
MIN_VERTICES = 20
#: Shift of the shift-invert eigensolver (unit-area mesh): a little below 0 so that
#: L + shift*M is positive definite although L has the constant in its kernel.
EIG_SHIFT = -1e-3
#: Mollification of robust_laplacian's intrinsic Delaunay / tufted Laplacian: repairs
#: near-degenerate triangles (relative to the mean edge length).
MOLLIFY = 1e-5
#: The interior shift (`_interior_eigenpairs`), as a fraction of Weyl's estimate of
#: lambda_(k-1) on a unit-area surface, 4 pi (k - 1): the dataset's lambda_99 lie within
#: 4 % of it (1195-1235 against 1244). The k eigenvalues nearest the shift are the k
#: lowest while the shift stays below half of lambda_(k-1); 0.3 leaves room for a
#: surface whose spectrum runs 40 % below the estimate, and the inertia certificate
#: catches the rest.
INTERIOR_SHIFT = 0.3
#: Relative residual of every eigenpair of the shift-inverted operator (ARPACK's tol).
EIG_TOL = 1e-9
#: Largest residual ||A y - lambda y|| / (|lambda| + 1) of an interior-shift eigenpair,
#: checked on the matrix itself (the factorization has no pivoting, so the Lanczos
#: residuals alone would not reveal an unstable one): the dataset's bases reach ~1e-9.
INTERIOR_RESIDUAL = 1e-6
#: Where the counts of the bases' certificate are taken (`_none_missed`): this far
#: (relative) above, and below, the largest eigenvalue found, well beyond its error
#: (~1e-12 relative); eigenvalues closer than this count as copies of one.
INERTIA_MARGIN = 1e-6
#: Largest mesh whose basis is recomputed by a dense eigensolver when the Lanczos basis
#: about the definite shift fails the same count (copies of a multiple eigenvalue
#: skipped, on shapes with exact symmetries): ~2 s at 3000 vertices on one core, n^3.
DENSE_MAX_VERTICES = 6000
#: Block size of the block Lanczos eigensolver: 4 was the fastest of 2-6 at k = 100,
#: n = 3000 (larger blocks solve faster per column but need more columns); 8, whose
#: reorthogonalization costs per block what 4's does, needed 368 columns against 304
#: and was no faster.
LANCZOS_BLOCK = 4
#: Krylov columns, in multiples of k, before the first convergence check: the dataset's
#: meshes (3000 vertices, k = 100, blocks of 4) converged after 2.44k-2.84k columns about
#: the interior shift (2.84k-3.28k about 0), so most pass the first check, at 2.72k
#: (not tuned again for the interior shift).
FIRST_CHECK = 2.7
#: Decrease of the log worst residual per block assumed after the first check (observed
#: 0.7-1.4 near convergence); later checks use the observed rate.
ASSUMED_RATE = 1.0


@dataclass(frozen=True, eq=False)
class SpectralBasis:
    """The first k Laplace–Beltrami eigenpairs of a mesh normalized to unit area.

    evals  : (k,) float64, ascending, evals[0] ~ 0
    evecs  : (n, k) float64, M-orthonormal: evecs.T @ (mass[:, None] * evecs) = I;
             evecs[:, 0] is the positive constant 1 (unit area)
    mass   : (n,) float64, lumped vertex areas of the unit-area mesh (sum 1)
    area   : float, surface area of the mesh as given (its unit squared)
    centre : (3,) float64, area-weighted centroid of the mesh as given
    """

    evals: np.ndarray
    evecs: np.ndarray
    mass: np.ndarray
    area: float
    centre: np.ndarray

    def __post_init__(self):
        for name in ("evals", "evecs", "mass", "centre"):
            a = np.ascontiguousarray(getattr(self, name), dtype=np.float64)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        n, k = self.evecs.shape
        if self.evals.shape != (k,) or self.mass.shape != (n,) or self.centre.shape != (3,):
            raise InvalidInputError(
                f"inconsistent SpectralBasis: evals {self.evals.shape}, evecs {self.evecs.shape}, "
                f"mass {self.mass.shape}, centre {self.centre.shape}"
            )

    @property
    def n_vertices(self) -> int:
        return self.evecs.shape[0]

    @property
    def k(self) -> int:
        return self.evecs.shape[1]

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays for an `.npz` artifact (no pickle); inverse of `from_arrays`."""
        return {
            "evals": np.asarray(self.evals),
            "evecs": np.asarray(self.evecs),
            "mass": np.asarray(self.mass),
            "area": np.asarray(self.area, dtype=np.float64),
            "centre": np.asarray(self.centre),
        }

    @classmethod
    def from_arrays(cls, arrays) -> "SpectralBasis":
        return cls(
            evals=arrays["evals"],
            evecs=arrays["evecs"],
            mass=arrays["mass"],
            area=float(np.asarray(arrays["area"])),
            centre=arrays["centre"],
        )


def validate_mesh(vertices, faces, name: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """Check a raw triangle mesh and return it as (float64 (n, 3), int64 (m, 3)) arrays.

    Raises InvalidInputError naming what is wrong: shapes, dtypes, NaN/inf, face indices
    out of range, too few vertices or faces, zero area.
    """
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InvalidInputError(f"{name}: vertices must have shape (n, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise InvalidInputError(f"{name}: faces must have shape (m, 3), got {f.shape}")
    if v.dtype.kind not in "fiu":
        raise InvalidInputError(f"{name}: vertices must be real numbers, got dtype {v.dtype}")
    if f.dtype.kind not in "iu":
        raise InvalidInputError(f"{name}: faces must be integer indices, got dtype {f.dtype}")
    v = np.ascontiguousarray(v, dtype=np.float64)
    f = np.ascontiguousarray(f, dtype=np.int64)
    if len(v) < MIN_VERTICES:
        raise InvalidInputError(
            f"{name}: {len(v)} vertices is too few to match (need at least {MIN_VERTICES})"
        )
    if len(f) == 0:
        raise InvalidInputError(f"{name}: no faces")
    if not np.isfinite(v).all():
        bad = int((~np.isfinite(v)).any(axis=1).sum())
        raise InvalidInputError(f"{name}: {bad} vertices have NaN or infinite coordinates")
    if f.min() < 0 or f.max() >= len(v):
        raise InvalidInputError(
            f"{name}: face indices must lie in [0, {len(v) - 1}], got [{f.min()}, {f.max()}]"
        )
    area = face_areas(v, f).sum()
    if not area > 0:
        raise InvalidInputError(f"{name}: the surface has zero area (degenerate faces)")
    return v, f


def normalization(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, float]:
    """(centre (3,), area): area-weighted centroid and total area of a mesh."""
    a = face_areas(vertices, faces)
    centroids = vertices[faces].mean(axis=1)
    area = float(a.sum())
    return (a[:, None] * centroids).sum(0) / area, area


def normalize_vertices(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The mesh moved to its centroid and scaled to unit area: (vertices', centre, area)."""
    centre, area = normalization(vertices, faces)
    return (vertices - centre) / np.sqrt(area), centre, area


def laplacian(vertices: np.ndarray, faces: np.ndarray) -> tuple[sp.csc_matrix, np.ndarray]:
    """Cotangent stiffness L (n, n) sparse PSD and lumped mass (n,) of a mesh.

    robust_laplacian's intrinsic-Delaunay "tufted" Laplacian: equal to the cotangent
    Laplacian on a good mesh, and still PSD with positive masses on the imperfect meshes
    Poisson reconstruction produces (non-manifold edges, slivers, obtuse triangles).
    """
    L, M = robust_laplacian.mesh_laplacian(vertices, faces, mollify_factor=MOLLIFY)
    return sp.csc_matrix(L), np.asarray(M.diagonal(), dtype=np.float64)


def standard_form(vertices: np.ndarray, faces: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray, float]:
    """(A (n, n) sparse, mass (n,), centre (3,), area): the generalized problem
    L phi = lambda M phi of the unit-area mesh in symmetric standard form
    A = M^-1/2 L M^-1/2 (M is the diagonal lumped mass), whose eigenvectors y give
    phi = M^-1/2 y. Raises InvalidInputError where a vertex has no area (unreferenced)."""
    v_unit, centre, area = normalize_vertices(vertices, faces)
    L, mass = laplacian(v_unit, faces)
    if not (mass > 0).all():
        raise InvalidInputError(f"{int((mass <= 0).sum())} vertices have zero area (unreferenced?)")
    s = 1.0 / np.sqrt(mass)
    return (sp.diags(s) @ L @ sp.diags(s)).tocsr(), mass, centre, area


def _block_lanczos(solve, n: int, k: int, *, block: int, tol: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The k eigenpairs of largest magnitude of a symmetric operator by block Lanczos
    with full reorthogonalization; None when it would need more than its budget.

    solve : callable (n, b) -> (n, b), the operator applied to a block of vectors
    returns (mu (k,) by descending |mu|, Y (n, k) orthonormal columns), every pair with
    residual ||op y - mu y|| <= tol * |mu| (ARPACK's criterion).

    Why not ARPACK: on these operators (a sparse LU solve) its one-vector-at-a-time
    Lanczos spends most of its time in level-2 BLAS (reorthogonalization, Ritz vectors)
    and in single-vector triangular solves. In blocks of `block` vectors the solves and
    the reorthogonalization become level-3 (a SuperLU solve costs ~2x less per column in
    blocks of 4), which pays for the ~30 % more columns a block Krylov space needs
    (290-340 against ARPACK's 233 matrix-vector products at k = 100, n = 3000). The
    convergence check (a dense eigendecomposition of the block tridiagonal matrix, ~20
    ms) is not run every block: the worst residual falls about geometrically near the
    end, and each check predicts from the last two when the next can pass (2-3 checks a
    basis). The start block is fixed, so the result is deterministic; the eigenvectors
    agree with ARPACK's to ~1e-8 (every benchmark map came out the same).
    """
    b = block
    n_blocks = min(n // b - 1, (4 * k) // b + 2)
    if n_blocks * b < 2 * k:
        return None
    m_max = n_blocks * b
    Q = np.empty((m_max + b, n))  # rows: the orthonormal Krylov basis
    T = np.zeros((m_max, m_max))  # the operator projected on it (block tridiagonal)
    Q[:b] = np.linalg.qr(np.random.default_rng(0).standard_normal((n, b)))[0].T
    next_check = int(np.ceil(FIRST_CHECK * k / b))  # in blocks
    history: list[tuple[int, float]] = []
    for j in range(n_blocks):
        lo, hi = j * b, (j + 1) * b
        # W as rows (b, n): the row-major products below are ~1.6x faster than (n, b)
        W = solve(np.asfortranarray(Q[lo:hi].T)).T  # (b, n), C-contiguous
        # the three-term recurrence: the projection on this block and the previous one
        near = Q[max(lo - b, 0):hi]
        coef = W @ near.T  # (b, <= 2b)
        W -= coef @ near
        A_j = coef[:, -b:]
        T[lo:hi, lo:hi] = (A_j + A_j.T) / 2
        # full reorthogonalization, one classical Gram-Schmidt pass and a second one
        # only where the first removed most of a vector (DGKS, as ARPACK does)
        basis = Q[:hi]
        before = np.linalg.norm(W, axis=1)
        W -= (W @ basis.T) @ basis
        if (np.linalg.norm(W, axis=1) < 0.717 * before).any():
            W -= (W @ basis.T) @ basis
        q, R = np.linalg.qr(W.T)  # W^T = q R
        if np.abs(np.diag(R)).min() <= 1e-10 * max(np.abs(A_j).max(), 1e-300):
            return None  # (nearly) invariant subspace: leave it to ARPACK
        Q[hi:hi + b] = q.T
        if hi < m_max:
            T[hi:hi + b, lo:hi] = R
            T[lo:hi, hi:hi + b] = R.T
        if j + 1 < next_check:
            continue
        theta, S = np.linalg.eigh(T[:hi, :hi])
        # by descending magnitude; the stable sort keeps a positive definite operator's
        # order (descending) exactly as it was
        wanted = np.argsort(-np.abs(theta[::-1]), kind="stable")[:k]
        theta, S = theta[::-1][wanted], S[:, ::-1][:, wanted]
        worst = float(np.max(np.linalg.norm(R @ S[hi - b:hi], axis=0) / (tol * np.abs(theta))))
        log.debug("block lanczos: %d columns, worst residual / tol %.3g", hi, worst)
        if worst <= 1.0:
            return theta, Q[:hi].T @ S
        history.append((j + 1, np.log(worst)))
        rate = ASSUMED_RATE
        if len(history) >= 2:
            (j0, r0), (j1, r1) = history[-2:]
            rate = max((r0 - r1) / (j1 - j0), rate / 4)  # log-residual decrease per block
        next_check = j + 1 + int(np.clip(np.ceil(history[-1][1] / rate), 1, 8))
    return None


def _shifted_lu(A: sp.spmatrix, shift: float):
    """SuperLU factorization of A - shift I (A symmetric): a symmetric fill-reducing
    ordering and no pivoting (~40 % fewer nonzeros than SuperLU's default). Raises
    RuntimeError on an exactly singular pivot."""
    return sla.splu((A - shift * sp.identity(A.shape[0])).tocsc(), permc_spec="MMD_AT_PLUS_A",
                    diag_pivot_thresh=0.0, options={"SymmetricMode": True})


def _count_below(A: sp.spmatrix, tau: float) -> int | None:
    """How many eigenvalues of the symmetric A (n, n) lie below tau, by Sylvester's law
    of inertia: factorized without pivoting, A - tau I = L U with U = D L^T, and D's
    negative entries count them. None when SuperLU pivoted after all (then U's diagonal
    says nothing) or met an exactly singular pivot."""
    try:
        lu = _shifted_lu(A, tau)
    except RuntimeError:
        return None
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return None
    return int(np.count_nonzero(lu.U.diagonal() < 0))


def _top_and_margin(evals: np.ndarray) -> tuple[float, float]:
    """(the largest eigenvalue found, INERTIA_MARGIN about it in absolute terms)."""
    top = float(evals.max())
    return top, INERTIA_MARGIN * (abs(top) + 1.0)


def _count_through(A: sp.spmatrix, evals: np.ndarray) -> int | None:
    """`_count_below` just above the largest of the eigenvalues found (INERTIA_MARGIN):
    equal to len(evals) when none below them was missed and the largest is not one copy
    of a multiple eigenvalue whose other copies lie beyond k."""
    top, margin = _top_and_margin(evals)
    return _count_below(A, top + margin)


def _none_missed(A: sp.spmatrix, evals: np.ndarray) -> tuple[bool, int | None]:
    """(certified, the count of `_count_through`): whether evals (k,), eigenvalues of the
    symmetric A found with orthonormal eigenvectors, are k lowest ones.

    The count just above the largest found is k when nothing was missed. It is more
    either where copies below were skipped or where k cuts a multiple eigenvalue (the
    top cluster's other copies lie beyond k: a torus of `bench machine`, whose modes
    come in exact cos/sin pairs, at k = 100). In the second case any of the cluster's
    eigenvectors are as good as any other, so the result stands when the count just
    *below* the top cluster (the m found within INERTIA_MARGIN of the largest) is k - m:
    then every eigenvalue below the cluster was found.
    """
    k = len(evals)
    below = _count_through(A, evals)
    if below == k:
        return True, below
    if below is None or below < k:
        return False, below
    top, margin = _top_and_margin(evals)
    in_top = int(np.count_nonzero(evals >= top - margin))
    return _count_below(A, top - margin) == k - in_top, below


def _interior_eigenpairs(A: sp.spmatrix, k: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The k lowest eigenpairs (evals (k,), unsorted; Y (n, k) orthonormal) of the
    symmetric positive semidefinite A (n, n), by shift-invert about an interior shift
    sigma (`INTERIOR_SHIFT`); None where that cannot be certified.

    Why: Lanczos converges on the eigenvalues of (A - sigma)^-1 by how far the wanted
    ones stand out from the rest. About sigma ~ 0 the last wanted one, 1 / lambda_(k-1),
    is only lambda_k / lambda_(k-1) - 1 ~ 1 % above the first unwanted one; about
    sigma = 0.3 lambda_(k-1) the wanted eigenvalues lie on both sides of sigma and the
    last one (lambda_(k-1), 0.7 lambda_(k-1) away) stands ~1.4 % out. Checked after
    every block, the 44 bases of the dataset and its variants (k = 100, n = 3000) meet
    the tolerance after 244-284 Krylov columns instead of 284-328, and compute_basis
    takes 0.130 s against 0.152 s (mean of eight dataset meshes, best of 5 each, the
    certificates included; the same maps on every dataset pair).

    But the k eigenvalues nearest sigma need not be the k lowest, and a Krylov method
    can miss copies of a multiple eigenvalue (two equal spheres, k = 100: a cluster
    above sigma was skipped and lambda_99 came out 21 % too high). So two certificates
    decide whether the result stands, else the caller takes the definite shift:
    - each pair's residual ||A y - lambda y|| on A itself (`INTERIOR_RESIDUAL`): the
      factorizations have no pivoting, and an unstable one would fail this;
    - the count of eigenvalues below a point just above the largest one found
      (`_none_missed`, one more factorization, ~8 ms at n = 3000) must be k: then no
      eigenvalue below it was missed, so the k found are the k lowest (or, where k cuts
      a multiple eigenvalue, the count just below that cluster must match instead).
    """
    n = A.shape[0]
    sigma = INTERIOR_SHIFT * 4.0 * np.pi * (k - 1)
    try:
        lu = _shifted_lu(A, sigma)
    except RuntimeError:  # an exactly singular pivot
        return None
    try:
        found = _block_lanczos(lu.solve, n, k, block=LANCZOS_BLOCK, tol=EIG_TOL)
    except np.linalg.LinAlgError:  # a factorization so unstable that it made NaNs
        return None
    if found is None:
        return None
    mu, y = found
    evals = 1.0 / mu + sigma
    residual = np.linalg.norm(A @ y - y * evals, axis=0) / (np.abs(evals) + 1.0)
    if not residual.max() <= INTERIOR_RESIDUAL:
        log.debug("interior shift: residual %.3g", residual.max())
        return None
    certified, below = _none_missed(A, evals)
    if not certified:
        log.debug("interior shift: %s eigenvalues below the largest found, not %d", below, k)
        return None
    return evals, y


def _definite_eigenpairs(A: sp.spmatrix, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The k lowest eigenpairs (evals (k,), unsorted; Y (n, k)) of the symmetric positive
    semidefinite A (n, n) about a shift just below 0 (A + 1e-3 I is positive definite):
    block Lanczos, ARPACK where that declines (small meshes). Then the counts of
    `_interior_eigenpairs` (`_none_missed`): where it says copies of a multiple
    eigenvalue were skipped (a shape with exact symmetries: an icosphere at k = 30 came
    out 0.3 % of lambda_k off, two equal spheres at k = 60 1.3 %), a dense solve up to
    DENSE_MAX_VERTICES, above that a warning."""
    n = A.shape[0]
    lu = _shifted_lu(A, EIG_SHIFT)  # positive definite: no pivot can vanish
    found = _block_lanczos(lu.solve, n, k, block=LANCZOS_BLOCK, tol=EIG_TOL)
    if found is None:
        op = sla.LinearOperator((n, n), matvec=lu.solve, dtype=np.float64)
        v0 = np.random.default_rng(0).standard_normal(n)
        # ncv ~ 1.5 k was the fastest at k = 100 (fewer restarts than the default 2k + 1
        # cost less than the larger Krylov basis).
        ncv = min(n - 1, max(2 * k // 3 + k, k + 20))
        try:
            mu, y = sla.eigsh(op, k=k, which="LM", v0=v0, ncv=ncv, tol=EIG_TOL)
        except sla.ArpackNoConvergence as exc:  # pragma: no cover - pathological meshes
            raise InvalidInputError(f"the Laplacian eigensolver did not converge: {exc}") from exc
    else:
        mu, y = found
    evals = 1.0 / mu + EIG_SHIFT
    certified, below = _none_missed(A, evals)
    if certified:
        return evals, y
    if n <= DENSE_MAX_VERTICES:
        log.info("basis: %s eigenvalues below the largest of %d found (a multiple eigenvalue's copies "
                 "skipped); solving densely", below, k)
        evals, y = scipy.linalg.eigh(A.toarray(), subset_by_index=(0, k - 1), check_finite=False)
        return evals, y
    log.warning("basis: %s eigenvalues lie below the largest of the %d found, so copies of a multiple "
                "eigenvalue (a shape with exact symmetries) may be missing from it; %d vertices are too "
                "many to solve densely", below, k, n)
    return evals, y


def compute_basis(vertices, faces, k: int = 100) -> SpectralBasis:
    """The first k eigenpairs of L phi = lambda M phi on the unit-area mesh.

    vertices : (n, 3) float, any unit, position and scale
    faces    : (m, 3) int
    k        : number of eigenpairs, 2 <= k < n - 1

    Shift-invert on the symmetric standard form A = M^-1/2 L M^-1/2 (M is diagonal),
    with one sparse factorization of the shifted matrix (a symmetric fill-reducing
    ordering without pivoting: ~40 % fewer nonzeros than SuperLU's default), by block
    Lanczos (`_block_lanczos`). First about an interior shift (`_interior_eigenpairs`),
    then, where that is not certified, about a shift just below 0
    (`_definite_eigenpairs`: ARPACK where block Lanczos declines, a dense solve where
    the count shows skipped eigenvalues). At k = 100, n = 3000 on one core: ~0.13 s
    against ARPACK's 0.49 s (on a shared 2-core machine). Deterministic.
    """
    v, f = validate_mesh(vertices, faces)
    n = len(v)
    if not isinstance(k, (int, np.integer)) or isinstance(k, bool) or k < 2:
        raise InvalidInputError(f"k must be an integer >= 2, got {k!r}")
    if k >= n - 1:
        raise InvalidInputError(f"k={k} eigenpairs need more than {k + 1} vertices, mesh has {n}")
    A, mass, centre, area = standard_form(v, f)
    s = 1.0 / np.sqrt(mass)
    found = _interior_eigenpairs(A, int(k))
    if found is not None:
        evals, y = found
    else:
        evals, y = _definite_eigenpairs(A, int(k))
    order = np.argsort(evals)
    evals = np.maximum(evals[order], 0.0)
    evecs = s[:, None] * y[:, order]
    # Fix signs deterministically; the first eigenvector is the constant 1 (unit area).
    signs = np.sign(evecs[np.abs(evecs).argmax(axis=0), np.arange(k)])
    signs[0] = np.sign(evecs[:, 0].sum())
    evecs *= signs
    log.debug("basis: n=%d k=%d lambda_1=%.4g lambda_k=%.4g", n, k, evals[1], evals[-1])
    return SpectralBasis(evals=evals, evecs=evecs, mass=mass, area=area, centre=centre)
