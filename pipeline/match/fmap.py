"""Fit a functional map C_12 (k2, k1) from descriptors: the paper's energy.

    E(C) = w_descr  * ||C F - G||^2                          / ||G||^2
         + w_lap    * sum_ij mask_ij C_ij^2                   / (k1 * mean(mask))
         + w_dcomm  * sum_d ||C X_d - Y_d C||^2               / sum_d (||X_d||^2 + ||Y_d||^2)
         + w_orient * sum_d ||C O1_d - O2_d C||^2             / sum_d (||O1_d||^2 + ||O2_d||^2)

F (k1, q), G (k2, q): descriptors projected on the bases; mask: Ren et al. 2019's bounded
"complex resolvent" Laplacian-commutativity mask; X_d, Y_d: multiplication by descriptor
d (Nogneng & Ovsjanikov 2017); O1_d, O2_d: the orientation operators g -> <n x grad f_d,
grad g> (Ren et al. 2018), which commute with C only for orientation-preserving maps and
so keep left from becoming right on a mirror-symmetric shape. Each term is divided by a
natural scale (its value at C = 0, at a random permutation-like C, or the operators'
norms), so the weights are comparable and meshes of any size give the same fit.

The energy is a quadratic in C. `solver="direct"` builds its Hessian (vectorized: the
descriptor-operator sum is one GEMM over all descriptors) and solves it by Cholesky:
exact and the fastest at the fit size used (k <= ~40). `solver="lbfgs"` is the
matrix-free alternative for larger k: scipy L-BFGS with the analytic gradient, warm
started from the closed-form per-row solution of the (decoupled) descriptor +
Laplacian terms. The first column of C is fixed to e_0: constants map to constants on
unit-area meshes whose first eigenvector is the constant +1.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse as sp

from pipeline.errors import InvalidInputError
from pipeline.match.laplacian import SpectralBasis

log = logging.getLogger(__name__)

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1

#: Default weights of the four terms (tuned on the dataset benchmark, see README/report).
DEFAULT_WEIGHTS = {"w_descr": 1.0, "w_lap": 1e-2, "w_dcomm": 1.0, "w_orient": 1.0}


# --------------------------------------------------------------------------- operators


def project(basis: SpectralBasis, functions: np.ndarray, k: int) -> np.ndarray:
    """(k, q) coefficients of (n, q) functions in the first k eigenvectors (M inner product)."""
    return basis.evecs[:, :k].T @ (basis.mass[:, None] * functions)


def multiplication_operators(basis: SpectralBasis, descr: np.ndarray, k: int) -> np.ndarray:
    """(q, k, k) operators X_d = Phi^T M diag(f_d) Phi of pointwise multiplication by f_d.

    X_d is symmetric, so only its upper triangle is computed, one row i at a time for all
    descriptors: (q, n) x (n, k - i) products of the weights M f_d with phi_i * phi_j.
    (Half the work of one (k, n) x (n, q k) product over the whole (n, q, k) tensor, and
    no such tensor: 18 -> 6 ms at k = 30, q = 25, n = 3000.)
    """
    phi = basis.evecs[:, :k]
    q = descr.shape[1]
    weights_T = (descr * basis.mass[:, None]).T  # (q, n)
    ops = np.empty((q, k, k))
    for i in range(k):
        ops[:, i, i:] = weights_T @ (phi[:, i:i + 1] * phi[:, i:])
        ops[:, i + 1:, i] = ops[:, i, i + 1:]
    return ops


def orientation_operators(
    vertices: np.ndarray, faces: np.ndarray, basis: SpectralBasis, descr: np.ndarray, k: int
) -> np.ndarray:
    """(q, k, k) orientation operators O_d = Phi^T M O_{f_d} Phi (Ren et al. 2018).

    O_f(g) = <n x grad f, grad g> = n . (grad f x grad g), per face, lumped to vertices
    with a third of the face area each. The sign follows the faces' winding (outward
    normals), which is the point: the operators commute with C only for maps that keep
    the orientation.

    For piecewise-linear f and g the face's area times n . (grad f x grad g) is the
    signed area of the face's image in the (f, g) plane, half of
        w_f(f, g) = f_a (g_b - g_c) + f_b (g_c - g_a) + f_c (g_a - g_b)
    over its corners (a, b, c) in winding order: no normals or gradients are needed, only
    vertex values and the winding. Lumped, O_{f_d} g at vertex u is (1/6) sum over the
    faces f of u of w_f(f_d, g), a sparse matrix K_d (n, n) applied to g, with an entry
    for every pair of vertices that share a face: K_d[u, w] = (1/6) sum over the faces
    holding both of the coefficient of g_w in w_f (f_c - f_b at corner a, and so on). So
        O_d = Phi^T K_d Phi,
    for all descriptors at once: the K_d stacked as one (n q, n) matrix, one sparse product
    with Phi and one (k, n) x (n, q k) product; the entries of all K_d come from the
    faces' (3 m, q) corner coefficients by one (nnz, 3 m) sparse summing matrix. (On a closed manifold mesh K_d
    is antisymmetric and so is O_d.) 44 -> 26 ms at k = 30, q = 25 and at k = 100, q = 8,
    n = 3000, against the two (n q, m) x (m, k) scatters of the faces' gradients this
    replaced. `vertices` is unused (kept so the signature states which mesh the faces
    belong to).
    """
    del vertices  # the formula is combinatorial given the winding
    phi = basis.evecs[:, :k]
    n, q = len(phi), descr.shape[1]
    m = len(faces)
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    # (m 3, q): the coefficient of g at each corner of each face in w_f(f_d, g)
    coef = np.stack([descr[c] - descr[b], descr[a] - descr[c], descr[b] - descr[a]], axis=1).reshape(3 * m, q)
    # every (u, w) corner pair of every face, u-major: its slot among the distinct pairs
    pairs, slot = np.unique((faces[:, :, None] * n + faces[:, None, :]).ravel(), return_inverse=True)
    corner = np.broadcast_to(np.arange(3 * m).reshape(m, 1, 3), (m, 3, 3)).ravel()  # the w's corner
    gather = sp.csr_matrix((np.full(9 * m, 1.0 / 6.0), (slot.ravel(), corner)), shape=(len(pairs), 3 * m))
    values = gather @ coef  # (nnz, q): K_d[u, w] for every pair
    u, w = np.divmod(pairs, n)
    K = sp.csr_matrix(
        (values.ravel(), ((u[:, None] * q + np.arange(q)).ravel(), np.repeat(w, q))), shape=(n * q, n)
    )  # row u q + d of K is row u of K_d
    at_vertices = K @ phi  # (n q, k)
    return (phi.T @ at_vertices.reshape(n, q * k)).reshape(k, q, k).transpose(1, 0, 2)


def resolvent_mask(evals_1: np.ndarray, evals_2: np.ndarray, gamma: float = 0.5) -> np.ndarray:
    """(k2, k1) Laplacian commutativity mask of Ren et al. 2019 ("complex resolvent").

    Bounded, unlike (lambda_i - mu_j)^2, so the term does not swamp the others at large k.
    Both spectra are scaled by one common factor.
    """
    scale = max(evals_1.max(), evals_2.max())
    lam, mu = (evals_1 / scale) ** gamma, (evals_2 / scale) ** gamma
    re1, im1 = lam / (lam**2 + 1), 1 / (lam**2 + 1)
    re2, im2 = mu / (mu**2 + 1), 1 / (mu**2 + 1)
    return np.square(re2[:, None] - re1[None, :]) + np.square(im2[:, None] - im1[None, :])


# --------------------------------------------------------------------------- the fit


def _scaled_terms(F, G, mask, X, Y, O1, O2, weights):
    """The four terms' weights divided by their natural scales (see module docstring)."""
    k1 = F.shape[0]
    mu = {
        "descr": weights["w_descr"] / max(np.square(G).sum(), 1e-300),
        "lap": weights["w_lap"] / max(k1 * mask.mean(), 1e-300),
        "dcomm": 0.0,
        "orient": 0.0,
    }
    if X is not None and weights["w_dcomm"] > 0:
        mu["dcomm"] = weights["w_dcomm"] / max(np.square(X).sum() + np.square(Y).sum(), 1e-300)
    if O1 is not None and weights["w_orient"] > 0:
        mu["orient"] = weights["w_orient"] / max(np.square(O1).sum() + np.square(O2).sum(), 1e-300)
    return mu


def _commutator_hessian(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Hessian (k2 k1, k2 k1) of sum_d ||C X_d - Y_d C||^2 / 2 for row-major vec(C).

    = I (x) sum X X^T + sum Y^T Y (x) I - S - S^T with S = sum_d Y_d (x) X_d, whose
    entries sum_d Y_d[a, c] X_d[b, e] are one (k2^2, q) x (q, k1^2) product.
    """
    q, k1, _ = X.shape
    k2 = Y.shape[1]
    XXt = np.einsum("dij,dkj->ik", X, X)
    YtY = np.einsum("dji,djk->ik", Y, Y)
    S = (Y.reshape(q, k2 * k2).T @ X.reshape(q, k1 * k1)).reshape(k2, k2, k1, k1)
    S = S.transpose(0, 2, 1, 3).reshape(k2 * k1, k2 * k1)
    H = np.kron(np.eye(k2), XXt) + np.kron(YtY, np.eye(k1))
    H -= S
    H -= S.T
    return H


def _row_closed_form(F, G, mask, mu) -> np.ndarray:
    """Minimizer of the descriptor + Laplacian terms alone: one k1 x k1 solve per row.

    Row i: (mu_d F F^T + mu_l diag(mask_i)) c_i = mu_d F G_i^T, batched.
    """
    k2, k1 = mask.shape
    A = mu["descr"] * (F @ F.T)
    systems = np.broadcast_to(A, (k2, k1, k1)).copy()
    idx = np.arange(k1)
    systems[:, idx, idx] += mu["lap"] * mask + 1e-12
    rhs = mu["descr"] * (G @ F.T)  # (k2, k1)
    return np.linalg.solve(systems, rhs[:, :, None])[:, :, 0]


def fit_fmap(
    F: np.ndarray,
    G: np.ndarray,
    evals_1: np.ndarray,
    evals_2: np.ndarray,
    X: np.ndarray | None = None,
    Y: np.ndarray | None = None,
    O1: np.ndarray | None = None,
    O2: np.ndarray | None = None,
    *,
    w_descr: float = DEFAULT_WEIGHTS["w_descr"],
    w_lap: float = DEFAULT_WEIGHTS["w_lap"],
    w_dcomm: float = DEFAULT_WEIGHTS["w_dcomm"],
    w_orient: float = DEFAULT_WEIGHTS["w_orient"],
    solver: str = "direct",
    maxiter: int = 500,
) -> np.ndarray:
    """Minimize the module's energy; returns C_12 (k2, k1) float64.

    F : (k1, q) source descriptors in basis 1;  G : (k2, q) target descriptors in basis 2
    evals_1 : (k1,), evals_2 : (k2,)
    X, Y   : (q', k1, k1), (q', k2, k2) multiplication operators (or None: no term)
    O1, O2 : (q'', k1, k1), (q'', k2, k2) orientation operators (or None: no term)
    """
    k1, k2 = F.shape[0], G.shape[0]
    for w, name in ((w_descr, "w_descr"), (w_lap, "w_lap"), (w_dcomm, "w_dcomm"), (w_orient, "w_orient")):
        if not np.isfinite(w) or w < 0:
            raise InvalidInputError(f"{name} must be a finite weight >= 0, got {w!r}")
    if w_descr + w_lap + w_dcomm + w_orient <= 0:
        raise InvalidInputError("at least one weight must be positive")
    mask = resolvent_mask(evals_1[:k1], evals_2[:k2])
    weights = {"w_descr": w_descr, "w_lap": w_lap, "w_dcomm": w_dcomm, "w_orient": w_orient}
    mu = _scaled_terms(F, G, mask, X, Y, O1, O2, weights)

    fixed = np.zeros((k2, k1), dtype=bool)
    fixed[:, 0] = True
    c_fixed = np.zeros((k2, k1))
    c_fixed[0, 0] = 1.0

    if solver == "direct":
        n = k1 * k2
        H = np.kron(np.eye(k2), mu["descr"] * (F @ F.T))
        H[np.diag_indices(n)] += mu["lap"] * mask.ravel()
        if mu["dcomm"] > 0:
            H += mu["dcomm"] * _commutator_hessian(X, Y)
        if mu["orient"] > 0:
            H += mu["orient"] * _commutator_hessian(O1, O2)
        b = mu["descr"] * (G @ F.T).ravel()
        free = ~fixed.ravel()
        rhs = b[free] - H[np.ix_(free, ~free)] @ c_fixed.ravel()[~free]
        Hff = H[np.ix_(free, free)]
        Hff[np.diag_indices(len(Hff))] += 1e-10 * np.trace(Hff) / len(Hff)
        x = scipy.linalg.cho_solve(scipy.linalg.cho_factor(Hff, lower=False, check_finite=False), rhs)
        C = c_fixed.ravel().copy()
        C[free] = x
        return C.reshape(k2, k1)

    if solver != "lbfgs":
        raise InvalidInputError(f"unknown fmap solver {solver!r}; valid: direct, lbfgs")

    def energy_grad(c):
        C = c.reshape(k2, k1)
        R = C @ F - G
        e = 0.5 * mu["descr"] * np.square(R).sum()
        g = mu["descr"] * (R @ F.T)
        e += 0.5 * mu["lap"] * (mask * C * C).sum()
        g += mu["lap"] * mask * C
        for key, A1, A2 in (("dcomm", X, Y), ("orient", O1, O2)):
            if mu[key] > 0:
                Rc = np.matmul(C, A1) - np.matmul(A2, C)  # (q, k2, k1)
                e += 0.5 * mu[key] * np.square(Rc).sum()
                g += mu[key] * (
                    np.matmul(Rc, A1.transpose(0, 2, 1)).sum(0)
                    - np.matmul(A2.transpose(0, 2, 1), Rc).sum(0)
                )
        g[fixed] = 0.0
        return e, g.ravel()

    C0 = _row_closed_form(F, G, mask, mu)
    C0[fixed] = c_fixed[fixed]
    res = scipy.optimize.minimize(
        energy_grad, C0.ravel(), jac=True, method="L-BFGS-B",
        options={"maxiter": maxiter, "ftol": 1e-15, "gtol": 1e-12, "maxcor": 20}
    )
    log.debug("fmap lbfgs: %s in %d iterations", res.message, res.nit)
    return res.x.reshape(k2, k1)
