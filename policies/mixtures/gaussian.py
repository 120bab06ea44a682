"""Gaussian mixtures with log-space weights, component axis first.

A mixture is ``sum_k w_k N(x; mu_k, Sigma_k)`` stored as ``log_w (K,)``, ``means (K, d)`` and
``covs (K, d, d)``. Weights need not sum to one (alpha functions of a POMDP are unnormalised
mixtures); functions that need a density say so and normalise.

Equations follow docs/equations.md, "Gaussian mixtures", and Runnalls (2007) for moments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

_LOG_2PI = float(np.log(2.0 * np.pi))


def log_sum_exp(a: ArrayLike, axis: int | None = None) -> FloatArray:
    """``log sum_i exp(a_i)`` along ``axis`` (all elements for None), stable for -inf entries.

    Written out because scipy's ``logsumexp`` costs ~0.3 ms per call in its array-API
    dispatch, more than a whole mixture operation on the fusion's hot path.
    """
    arr = np.asarray(a, dtype=float)
    amax = np.max(arr, axis=axis, keepdims=True)
    amax = np.where(np.isfinite(amax), amax, 0.0)
    with np.errstate(divide="ignore"):  # an all -inf slice is an empty sum: log 0 = -inf
        out = np.log(np.sum(np.exp(arr - amax), axis=axis))
    return np.asarray(out + (np.squeeze(amax) if axis is None else np.squeeze(amax, axis)))


def frozen_mixture_arrays(
    obj: object, names: tuple[str, str, str], kind: str
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The (K,), (K,d), (K,d,d) weight, mean and covariance fields ``names`` of the frozen
    dataclass ``obj`` as read-only float arrays, set back on it; ``ValueError`` on other
    shapes, naming ``kind``."""
    w, mu, s = (np.asarray(getattr(obj, n), dtype=float) for n in names)
    if w.ndim != 1 or mu.ndim != 2 or s.ndim != 3:
        raise ValueError(
            f"{kind} shapes must be (K,), (K,d), (K,d,d); got {w.shape}, {mu.shape}, {s.shape}"
        )
    k, d = mu.shape
    if w.shape[0] != k or s.shape != (k, d, d):
        raise ValueError(f"inconsistent {kind} shapes {w.shape}, {mu.shape}, {s.shape}")
    for name, arr in zip(names, (w, mu, s), strict=True):
        arr.setflags(write=False)
        object.__setattr__(obj, name, arr)
    return w, mu, s


@dataclass(frozen=True, slots=True)
class GaussianMixture:
    """An immutable Gaussian mixture; ``log_w`` may be unnormalised."""

    log_w: FloatArray
    means: FloatArray
    covs: FloatArray

    def __post_init__(self) -> None:
        frozen_mixture_arrays(self, ("log_w", "means", "covs"), "mixture")

    @property
    def size(self) -> int:
        """Number of mixands K."""
        return int(self.log_w.shape[0])

    @property
    def dim(self) -> int:
        """State dimension d."""
        return int(self.means.shape[1])

    @property
    def weights(self) -> FloatArray:
        """Linear weights ``exp(log_w)`` (unnormalised)."""
        return np.exp(self.log_w)

    @property
    def log_total(self) -> float:
        """``log sum_k w_k``: the mixture's integral."""
        return float(log_sum_exp(self.log_w))

    def normalized(self) -> GaussianMixture:
        """The same mixture with weights summing to one."""
        return GaussianMixture(self.log_w - self.log_total, self.means, self.covs)


def from_weights(weights: ArrayLike, means: ArrayLike, covs: ArrayLike) -> GaussianMixture:
    """Build a mixture from linear (non-negative) weights."""
    w = np.asarray(weights, dtype=float)
    if np.any(w < 0):
        raise ValueError("from_weights needs non-negative weights; use log_w for signed mixtures")
    with np.errstate(divide="ignore"):
        return GaussianMixture(np.log(w), np.asarray(means, float), np.asarray(covs, float))


def gaussian(mean: ArrayLike, cov: ArrayLike) -> GaussianMixture:
    """A single normalised Gaussian as a one-mixand mixture."""
    mu = np.atleast_1d(np.asarray(mean, dtype=float))
    sigma = np.asarray(cov, dtype=float).reshape(mu.size, mu.size)
    return GaussianMixture(np.zeros(1), mu[None, :], sigma[None, :, :])


def concatenate(parts: list[GaussianMixture]) -> GaussianMixture:
    """Union of the mixands of several mixtures (weights kept as they are)."""
    return GaussianMixture(
        np.concatenate([p.log_w for p in parts]),
        np.concatenate([p.means for p in parts]),
        np.concatenate([p.covs for p in parts]),
    )


def gaussian_logpdf(x: FloatArray, means: FloatArray, covs: FloatArray) -> FloatArray:
    """``log N(x_n; mu_k, Sigma_k)`` for points ``x (N,d)``: returns ``(N, K)``.

    ``-1/2 (|L_k^-1 (x - mu_k)|^2 + log|Sigma_k| + d log 2 pi)`` with ``Sigma_k = L_k L_k^T``;
    the whitening is one batched matrix product per mixand (BLAS), not a solve per point.
    """
    chol = np.linalg.cholesky(covs)  # (K,d,d)
    d = means.shape[1]
    white = np.linalg.inv(chol)  # (K,d,d): L^-1, triangular
    diff = x[None, :, :] - means[:, None, :]  # (K,N,d)
    z = diff @ np.swapaxes(white, 1, 2)  # (K,N,d): rows (L^-1 diff)^T
    maha = np.einsum("knd,knd->nk", z, z)
    log_det = 2.0 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
    return np.asarray(-0.5 * (maha + log_det[None, :] + d * _LOG_2PI))


def log_density(gm: GaussianMixture, x: ArrayLike) -> FloatArray:
    """``log p(x) = logsumexp_k (log w_k + log N(x; mu_k, Sigma_k))`` at points ``x (N,d)``."""
    pts = np.atleast_2d(np.asarray(x, dtype=float))
    return log_sum_exp(gm.log_w[None, :] + gaussian_logpdf(pts, gm.means, gm.covs), axis=1)


def density(gm: GaussianMixture, x: ArrayLike) -> FloatArray:
    """Mixture density (unnormalised if the weights are) at points ``x (N,d)``."""
    return np.exp(log_density(gm, x))


def moments(gm: GaussianMixture) -> tuple[FloatArray, FloatArray]:
    """Mean and covariance of the normalised mixture.

    ``mu = sum w_k mu_k``, ``P = sum w_k (Sigma_k + (mu_k - mu)(mu_k - mu)^T)`` (law of total
    covariance).
    """
    w = np.exp(gm.log_w - gm.log_total)
    mu = w @ gm.means
    diff = gm.means - mu
    cov = np.einsum("k,kij->ij", w, gm.covs) + np.einsum("k,ki,kj->ij", w, diff, diff)
    return mu, cov


def marginal(gm: GaussianMixture, dims: ArrayLike) -> GaussianMixture:
    """Marginal over the state components ``dims``: select rows/columns of each mixand."""
    idx = np.asarray(dims, dtype=int)
    return GaussianMixture(gm.log_w, gm.means[:, idx], gm.covs[:, idx[:, None], idx[None, :]])


def _pairwise_log_overlap(
    means_a: FloatArray, covs_a: FloatArray, means_b: FloatArray, covs_b: FloatArray
) -> FloatArray:
    """``log N(mu_a; mu_b, Sigma_a + Sigma_b)`` for every pair: returns ``(Ka, Kb)``.

    This is ``log integral N(x; mu_a, Sigma_a) N(x; mu_b, Sigma_b) dx`` (Gaussian product rule).
    """
    s = covs_a[:, None, :, :] + covs_b[None, :, :, :]
    diff = means_a[:, None, :] - means_b[None, :, :]
    chol = np.linalg.cholesky(s)
    z = np.linalg.solve(chol, diff[..., None])[..., 0]
    d = means_a.shape[1]
    log_det = 2.0 * np.log(np.diagonal(chol, axis1=2, axis2=3)).sum(axis=2)
    return np.asarray(-0.5 * (np.einsum("abd,abd->ab", z, z) + log_det + d * _LOG_2PI))


def inner_product(f: GaussianMixture, g: GaussianMixture) -> float:
    """``<f, g> = integral f g dx = sum_k sum_l w_k v_l N(mu_k; mu_l, Sigma_k + Sigma_l)``.

    Signed weights are not supported here (log weights are magnitudes); see
    docs/equations.md, "Signed mixtures" (policies.mixtures.signed).
    """
    return float(np.exp(log_inner_product(f, g)))


def log_inner_product(f: GaussianMixture, g: GaussianMixture) -> float:
    """``log <f, g>`` computed stably in log space."""
    lo = _pairwise_log_overlap(f.means, f.covs, g.means, g.covs)
    return float(log_sum_exp(f.log_w[:, None] + g.log_w[None, :] + lo))


def integral_squared_difference(f: GaussianMixture, g: GaussianMixture) -> float:
    """``ISD(f, g) = <f,f> - 2<f,g> + <g,g>`` (Williams & Maybeck 2003), exact in closed form."""
    return max(0.0, inner_product(f, f) - 2.0 * inner_product(f, g) + inner_product(g, g))


def predict(
    gm: GaussianMixture,
    transition: ArrayLike,
    offset: ArrayLike,
    process_cov: ArrayLike,
) -> GaussianMixture:
    """Push a mixture through ``s' = A s + delta + w``, ``w ~ N(0, Q)``.

    Each mixand maps to ``N(A mu + delta, A Sigma A^T + Q)`` (Chapman-Kolmogorov for linear
    Gaussian dynamics; docs/equations.md, "Prediction").
    """
    a = np.asarray(transition, dtype=float)
    delta = np.asarray(offset, dtype=float)
    q = np.asarray(process_cov, dtype=float)
    means = gm.means @ a.T + delta
    covs = np.einsum("ij,kjl,ml->kim", a, gm.covs, a) + q
    return GaussianMixture(gm.log_w, means, covs)


def sample(gm: GaussianMixture, n: int, rng: np.random.Generator) -> FloatArray:
    """Draw ``n`` points from the normalised mixture."""
    w = np.exp(gm.log_w - gm.log_total)
    counts = rng.multinomial(n, w / w.sum())
    out = [
        rng.multivariate_normal(gm.means[k], gm.covs[k], size=c) for k, c in enumerate(counts) if c
    ]
    pts = np.concatenate(out) if out else np.empty((0, gm.dim))
    return np.asarray(rng.permutation(pts))
