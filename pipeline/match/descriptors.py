"""Spectral point descriptors: wave kernel signature (the paper's) and heat kernel signature.

Both are computed from a `SpectralBasis` alone (so they are isometry invariant and need
no geometry), vectorized over energies/times: one (n, k) x (k, q) product.
"""

from __future__ import annotations

import numpy as np

from pipeline.errors import InvalidInputError
from pipeline.match.laplacian import SpectralBasis

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1

#: Aubry et al. 2011 (wks.m): sigma = WKS_VARIANCE * (energy step).
WKS_VARIANCE = 6.0


def _check(basis: SpectralBasis, n: int, k: int | None) -> int:
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise InvalidInputError(f"the number of descriptors must be a positive integer, got {n!r}")
    k = basis.k if k is None else int(k)
    if not 3 <= k <= basis.k:
        raise InvalidInputError(f"descriptor k must lie in [3, {basis.k}], got {k}")
    return k


def wks_energies(evals: np.ndarray, n_energies: int) -> tuple[np.ndarray, float]:
    """(energies (q,), sigma): log-energies and their spread, after Aubry et al. 2011.

    Energies are spaced evenly on [log lambda_1, log lambda_max / 1.02] and sigma is
    WKS_VARIANCE times the spacing (the authors' wks.m). lambda_0 = 0 is left out.
    """
    log_e = np.log(np.maximum(evals[1:], 1e-12))
    e_min, e_max = log_e[0], log_e[-1] / 1.02 if log_e[-1] > 0 else log_e[-1]
    if e_max <= e_min:
        e_max = log_e[-1]
    energies = np.linspace(e_min, e_max, n_energies)
    step = (e_max - e_min) / max(n_energies - 1, 1)
    return energies, WKS_VARIANCE * step


def l2_normalize(descr: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """Scale each column of (n, q) to unit L2 norm under the lumped mass."""
    norms = np.sqrt(mass @ np.square(descr))
    return descr / np.where(norms > 0, norms, 1.0)


def wks(basis: SpectralBasis, n_energies: int = 50, k: int | None = None) -> np.ndarray:
    """Wave kernel signature, (n, n_energies) float64, each column of unit L2 norm.

    WKS(x, e) = sum_j phi_j(x)^2 exp(-(e - log lambda_j)^2 / 2 sigma^2) / C_e with C_e the
    sum of the exponentials (Aubry et al. 2011), then every energy's column normalized to
    unit L2 norm on the (unit-area) surface so that all energies weigh alike in the fit.
    """
    k = _check(basis, n_energies, k)
    evals = basis.evals[:k]
    energies, sigma = wks_energies(evals, n_energies)
    log_e = np.log(np.maximum(evals[1:], 1e-12))
    coefs = np.exp(-np.square(energies[None, :] - log_e[:, None]) / (2 * sigma**2))  # (k-1, q)
    coefs /= coefs.sum(axis=0, keepdims=True)
    descr = np.square(basis.evecs[:, 1:k]) @ coefs
    return l2_normalize(descr, basis.mass)


def hks(basis: SpectralBasis, n_times: int = 50, k: int | None = None) -> np.ndarray:
    """Heat kernel signature, (n, n_times) float64, each column of unit L2 norm.

    HKS(x, t) = sum_j exp(-lambda_j t) phi_j(x)^2 at times logarithmically spaced over
    [4 ln 10 / lambda_max, 4 ln 10 / lambda_1] (Sun et al. 2009), column-normalized.
    """
    k = _check(basis, n_times, k)
    evals = basis.evals[:k]
    lam1, lam_max = max(evals[1], 1e-12), max(evals[-1], 1e-12)
    times = np.geomspace(4 * np.log(10) / lam_max, 4 * np.log(10) / lam1, n_times)
    coefs = np.exp(-evals[:, None] * times[None, :])  # (k, q)
    descr = np.square(basis.evecs[:, :k]) @ coefs
    return l2_normalize(descr, basis.mass)


DESCRIPTORS = {"wks": wks, "hks": hks}
