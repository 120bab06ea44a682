"""Signed-weight Gaussian mixtures: the alpha functions of the room-level VB-POMDP.

An alpha function is ``alpha(s) = sum_j w_j N(s; mu_j, S_j)`` with real (possibly negative)
weights ``w_j`` (Porta et al. 2006; Burks & Ahmed 2017): rewards are unnormalised and the
complement likelihoods ``1 - P(o|s)`` of the backup subtract mass. ``GaussianMixture`` keeps
log-magnitudes, so alphas get their own type with linear weights. Component axis first:
``weights (K,)``, ``means (K,d)``, ``covs (K,d,d)``.

The workhorse is :func:`log_overlaps`, ``log N(mu_a; mu_b, S_a + S_b)`` for every pair, with a
Cholesky factorisation unrolled over the (small) state dimension so that NumPy works on long
contiguous vectors of pairs instead of many tiny 4x4 LAPACK calls (about 4x faster here).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from policies.mixtures.gaussian import (
    FloatArray,
    GaussianMixture,
    frozen_mixture_arrays,
    gaussian_logpdf,
)
from policies.mixtures.reduction import reduce_mixture

__all__ = [
    "SignedMixture",
    "concatenate_signed",
    "log_overlaps",
    "stacked_inner_products",
]

_LOG_2PI = float(np.log(2.0 * np.pi))
# Pairs per block of log_overlaps: each block holds ~d^2 temporaries of this length, so 64 Ki
# pairs keep the working set to a few MiB.
_BLOCK = 1 << 16


def _chol_terms(
    cov: dict[tuple[int, int], FloatArray], diff: list[FloatArray], d: int
) -> tuple[FloatArray, FloatArray]:
    """Mahalanobis terms and log-determinants of SPD matrices given by their lower entries.

    ``cov[(i, j)]`` (``i >= j``) are vectors ``(N,)`` of entries, ``diff[i]`` vectors ``(M, N)``.
    Cholesky ``S = L L^T`` column by column (Golub & Van Loan, Alg. 4.2.1), then forward
    substitution ``L z = diff``: ``diff^T S^-1 diff = |z|^2``, ``log|S| = 2 sum_i log L_ii``.
    Written entry by entry so that each NumPy call works on a long contiguous vector.
    """
    lo: dict[tuple[int, int], FloatArray] = {}
    logdet = np.zeros_like(cov[(0, 0)])
    for j in range(d):
        s = cov[(j, j)].copy()
        for k in range(j):
            s -= lo[(j, k)] * lo[(j, k)]
        if not np.all(s > 0):
            raise ValueError("covariance sum is not positive definite")
        ljj = np.sqrt(s)
        lo[(j, j)] = ljj
        logdet += np.log(s)
        inv = 1.0 / ljj
        for i in range(j + 1, d):
            acc = cov[(i, j)].copy()
            for k in range(j):
                acc -= lo[(i, k)] * lo[(j, k)]
            lo[(i, j)] = acc * inv
    maha = np.zeros_like(diff[0])
    z: list[FloatArray] = []
    for i in range(d):
        acc = diff[i].copy()
        for k in range(i):
            acc -= lo[(i, k)] * z[k]
        zi = acc / lo[(i, i)]
        z.append(zi)
        maha += zi * zi
    return maha, logdet


def log_overlaps(
    means_a: FloatArray,
    covs_a: FloatArray,
    means_b: FloatArray,
    covs_b: FloatArray,
    shifts: FloatArray | None = None,
) -> FloatArray:
    """``log N(mu_a; mu_b + t_m, S_a + S_b)`` for every pair and shift: ``(M, Ka, Kb)``.

    This is ``log integral N(x; mu_a, S_a) N(x; mu_b + t_m, S_b) dx`` (Gaussian product rule,
    docs/equations.md, "Gaussian mixtures"). ``shifts (M,d)`` (default one zero shift) share the
    covariance sum, so it is factorised once for all of them (the solver's move actions).
    """
    ka, d = means_a.shape
    kb = means_b.shape[0]
    t = np.zeros((1, d)) if shifts is None else np.atleast_2d(np.asarray(shifts, dtype=float))
    out = np.empty((t.shape[0], ka, kb))
    if ka == 0 or kb == 0:
        return out
    rows = max(1, _BLOCK // kb)
    for start in range(0, ka, rows):
        sl = slice(start, min(ka, start + rows))
        na = sl.stop - sl.start
        cov = {
            (i, j): (covs_a[sl, i, j][:, None] + covs_b[None, :, i, j]).ravel()
            for i in range(d)
            for j in range(i + 1)
        }
        diff = [
            (means_a[sl, i][:, None] - means_b[None, :, i]).ravel()[None, :] - t[:, i, None]
            for i in range(d)
        ]
        maha, logdet = _chol_terms(cov, diff, d)
        out[:, sl, :] = (-0.5 * (maha + logdet[None] + d * _LOG_2PI)).reshape(-1, na, kb)
    return out


@dataclass(frozen=True, slots=True)
class SignedMixture:
    """``alpha(s) = sum_j w_j N(s; mu_j, S_j)`` with real weights ``w_j``."""

    weights: FloatArray
    means: FloatArray
    covs: FloatArray

    def __post_init__(self) -> None:
        arrays = frozen_mixture_arrays(self, ("weights", "means", "covs"), "signed mixture")
        if not all(np.all(np.isfinite(a)) for a in arrays):
            raise ValueError("signed mixture weights, means and covariances must be finite")

    @staticmethod
    def zero(dim: int) -> SignedMixture:
        """The zero function (no mixands)."""
        return SignedMixture(np.zeros(0), np.zeros((0, dim)), np.zeros((0, dim, dim)))

    @staticmethod
    def from_mixture(gm: GaussianMixture, scale: float = 1.0) -> SignedMixture:
        """``scale * gm`` with linear weights."""
        return SignedMixture(scale * np.exp(gm.log_w), gm.means, gm.covs)

    @property
    def size(self) -> int:
        return int(self.weights.shape[0])

    @property
    def dim(self) -> int:
        return int(self.means.shape[1])

    def evaluate(self, x: ArrayLike) -> FloatArray:
        """``alpha(x_n) = sum_j w_j N(x_n; mu_j, S_j)`` at points ``x (N,d)``."""
        pts = np.atleast_2d(np.asarray(x, dtype=float))
        if self.size == 0:
            return np.zeros(pts.shape[0])
        return np.asarray(np.exp(gaussian_logpdf(pts, self.means, self.covs)) @ self.weights)

    def inner(self, belief: GaussianMixture) -> float:
        """``<alpha, b> = sum_j sum_k w_j v_k N(mu_j; m_k, S_j + P_k)`` (closed form)."""
        return float(stacked_inner_products([self], belief)[0])

    def scaled(self, factor: float) -> SignedMixture:
        """``factor * alpha``."""
        return SignedMixture(factor * self.weights, self.means, self.covs)

    def pruned(self, rel_tol: float) -> SignedMixture:
        """Drop mixands with ``|w_j| < rel_tol * sum |w|``: the sup-norm change of ``<alpha,b>``
        over normalised beliefs is at most ``rel_tol * sum|w| * max_j N_max(S_j)``, i.e. a
        relative error ``rel_tol`` of the alpha's total mass."""
        if self.size == 0:
            return self
        mag = np.abs(self.weights)
        keep = mag >= rel_tol * mag.sum()
        return SignedMixture(self.weights[keep], self.means[keep], self.covs[keep])

    def reduced(self, max_components: int, prune_rel: float = 1e-6) -> SignedMixture:
        """At most ``max_components`` mixands: Runnalls reduction of each sign's part.

        The positive and negative parts are each a positive mixture, reduced by
        :func:`policies.mixtures.reduction.reduce_mixture` (moment preserving, so each part keeps
        its
        mass, mean and covariance); the budget is split in proportion to the parts' masses,
        at least one mixand each. Reducing the parts separately never merges a positive with
        a negative mixand (which has no moment-preserving meaning); its weakness is that
        nearly cancelling parts are approximated independently.
        """
        alpha = self.pruned(prune_rel)
        if alpha.size <= max_components:
            return alpha
        pos = alpha.weights > 0
        mass_pos = float(alpha.weights[pos].sum())
        mass_neg = float(-alpha.weights[~pos].sum())
        if mass_neg == 0.0 or mass_pos == 0.0:
            caps = (max_components, max_components)
        else:
            n_pos = round(max_components * mass_pos / (mass_pos + mass_neg))
            n_pos = min(max(n_pos, 1), max_components - 1)
            caps = (n_pos, max_components - n_pos)
        parts = []
        for mask, sign, cap in ((pos, 1.0, caps[0]), (~pos, -1.0, caps[1])):
            if not np.any(mask):
                continue
            gm = GaussianMixture(
                np.log(sign * alpha.weights[mask]), alpha.means[mask], alpha.covs[mask]
            )
            parts.append(SignedMixture.from_mixture(reduce_mixture(gm, cap), sign))
        return concatenate_signed(parts, self.dim)


def concatenate_signed(parts: list[SignedMixture], dim: int) -> SignedMixture:
    """The sum of several signed mixtures (their mixands side by side)."""
    if not parts:
        return SignedMixture.zero(dim)
    return SignedMixture(
        np.concatenate([p.weights for p in parts]),
        np.concatenate([p.means for p in parts]),
        np.concatenate([p.covs for p in parts]),
    )


def stacked_inner_products(alphas: list[SignedMixture], belief: GaussianMixture) -> FloatArray:
    """``<alpha_i, b>`` for every alpha, in one vectorised pass: returns ``(len(alphas),)``.

    All mixands of all alphas are stacked and paired with the belief's mixands at once
    (``sum_j sum_k w_j v_k N(mu_j; m_k, S_j + P_k)``), then summed per alpha.
    """
    if not alphas:
        return np.zeros(0)
    stack = concatenate_signed(alphas, alphas[0].dim)
    owner = np.repeat(np.arange(len(alphas)), [a.size for a in alphas])
    per_mixand = mixand_inner_products(stack, belief)
    return np.asarray(np.bincount(owner, weights=per_mixand, minlength=len(alphas)), dtype=float)


def mixand_inner_products(alpha: SignedMixture, belief: GaussianMixture) -> FloatArray:
    """``w_j sum_k v_k N(mu_j; m_k, S_j + P_k)`` for each mixand ``j`` of ``alpha``: ``(K,)``."""
    if alpha.size == 0 or belief.size == 0:
        return np.zeros(alpha.size)
    lo = log_overlaps(alpha.means, alpha.covs, belief.means, belief.covs)[0]
    return np.asarray(alpha.weights * (np.exp(lo) @ np.exp(belief.log_w)))
