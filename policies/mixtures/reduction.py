"""Gaussian mixture reduction: Runnalls' (2007) greedy merging, with pruning and a fast path.

A mixture ``sum_k w_k N(x; mu_k, P_k)`` (``policies.mixtures.gaussian.GaussianMixture``, log-space
weights) is reduced to at most ``K`` mixands by repeatedly merging the pair whose merge costs the
least (docs/equations.md, "Mixture reduction"; A. R. Runnalls, "Kullback-Leibler approach to
Gaussian mixture reduction", IEEE Trans. Aerospace and Electronic Systems 43(3), 2007):

* Moment-preserving merge of a set ``S`` (Runnalls 2007, eqs. 2-4)::

      w = sum_S w_i,   mu = sum_S w_i mu_i / w,
      P = sum_S w_i (P_i + (mu_i - mu)(mu_i - mu)^T) / w;

  for a pair this is ``P = (w_i P_i + w_j P_j)/w + (w_i w_j / w^2) (mu_i - mu_j)(mu_i - mu_j)^T``.
* Merge cost, Runnalls' upper bound on the Kullback-Leibler discrimination of the merged mixture
  from the original (Runnalls 2007, Theorem 3)::

      B(i, j) = 1/2 [ w log|P_ij| - w_i log|P_i| - w_j log|P_j| ]   (w = w_i + w_j).

  ``B >= 0`` by concavity of ``log det``, and ``B`` scales linearly with the weights, so the
  greedy order does not depend on the mixture's total weight.

Two reducers are provided:

* :func:`reduce_greedy_runnalls` is the plain reference (the yardstick): a full cost matrix, the
  global argmin each step, and only the merged mixand's row/column recomputed.
* :func:`reduce_mixture` is the production reducer. It prunes negligible mixands (merging them
  into their cheapest partner, so moments are kept), then runs an *exact* batched form of the same
  greedy algorithm: each round commits a run of disjoint cheapest pairs whose greedy order
  provably cannot change (policies.mixtures.runnalls_batched). With pruning off it returns
  bit-for-bit
  the reference's mixture. Only mixtures larger than ``max_exact`` (where an ``n x n`` cost
  matrix would be too big) are split spatially first, which is an approximation
  (policies.mixtures.prune_and_cluster).

Ties between equal costs are broken the same way in both reducers: the pair ``(i, j)``, ``i < j``,
that comes first in row-major order of the cost matrix, and a merged pair lands in slot ``i``.
The shared merge and cost kernels are in policies.mixtures.runnalls_kernels.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from policies.mixtures.gaussian import FloatArray, GaussianMixture, log_sum_exp
from policies.mixtures.prune_and_cluster import _prune, _reduce_large
from policies.mixtures.runnalls_jit import greedy_runnalls_jit
from policies.mixtures.runnalls_kernels import (
    _cost_matrix,
    _logdet,
    _merge_pairs,
    _Mixands,
    _pair_costs,
)

__all__ = ["merge_moments", "reduce_greedy_runnalls", "reduce_mixture", "runnalls_cost"]


#: Default relative pruning threshold of :func:`reduce_mixture`. A mixand holding less than a
#: millionth of the total mass changes any probability the planner reads by < 1e-6, far below
#: the error of the reduction itself (hundreds of mixands merged into tens), yet it would cost a
#: full row of the pairwise cost matrix. Pruned mixands are merged into their cheapest partner
#: (moment preserving), so pruning never moves the mean or covariance of the mixture; it only
#: replaces the first few (near-zero cost) greedy merges with a one-shot assignment.
DEFAULT_PRUNE_REL = 1e-6

#: Above this many mixands (after pruning) the ``n x n`` cost matrix (8 n^2 bytes: 32 MiB at 2048)
#: is not built; the mixture is split into spatial blocks first (see :func:`_reduce_large`).
DEFAULT_MAX_EXACT = 2048


# --------------------------------------------------------------------------------------------
# Public building blocks
# --------------------------------------------------------------------------------------------


def merge_moments(
    log_w: ArrayLike, means: ArrayLike, covs: ArrayLike
) -> tuple[float, FloatArray, FloatArray]:
    """Moment-preserving merge of mixands ``(log_w (m,), means (m,d), covs (m,d,d))``.

    Returns ``(log w, mu, P)`` with (Runnalls 2007, eqs. 2-4; docs/equations.md,
    "Mixture reduction")::

        w = sum_i w_i,   mu = sum_i w_i mu_i / w,
        P = sum_i w_i (P_i + (mu_i - mu)(mu_i - mu)^T) / w.

    The merged Gaussian has the same mass, mean and covariance as the set it replaces, so the
    mixture's first two moments are unchanged. Weights are magnitudes (densities): at least one
    must be positive.
    """
    lw = np.asarray(log_w, dtype=float).reshape(-1)
    mu = np.asarray(means, dtype=float)
    p = np.asarray(covs, dtype=float)
    if mu.ndim != 2 or p.shape != (mu.shape[0], mu.shape[1], mu.shape[1]) or lw.size != len(mu):
        raise ValueError(f"merge_moments needs (m,), (m,d), (m,d,d); got {lw.shape}, {mu.shape}, "
                         f"{p.shape}")
    log_total = float(log_sum_exp(lw)) if lw.size else -np.inf
    if not np.isfinite(log_total):
        raise ValueError("merge_moments needs at least one mixand with positive, finite weight")
    f = np.exp(lw - log_total)
    mean = f @ mu / f.sum()
    diff = mu - mean
    cov = (np.einsum("k,kij->ij", f, p) + np.einsum("k,ki,kj->ij", f, diff, diff)) / f.sum()
    return log_total, mean, 0.5 * (cov + cov.T)


def runnalls_cost(
    log_w_i: ArrayLike,
    mean_i: ArrayLike,
    cov_i: ArrayLike,
    log_w_j: ArrayLike,
    mean_j: ArrayLike,
    cov_j: ArrayLike,
) -> FloatArray:
    """Runnalls' merge cost ``B(i,j) = 1/2 [w log|P_ij| - w_i log|P_i| - w_j log|P_j|]``.

    ``w = w_i + w_j`` and ``P_ij`` is the moment-preserving merge (:func:`merge_moments`);
    ``B`` is Runnalls' (2007, Theorem 3) upper bound on the KL discrimination between the mixture
    before and after the merge. Vectorised: weights ``(...)``, means ``(..., d)`` and covariances
    ``(..., d, d)`` broadcast against each other, e.g. ``(K,1)`` against ``(1,K)`` for a cost
    matrix. Weights are given in log space (as in ``GaussianMixture``); the cost is in the linear
    weights' units (it scales with them), so compare costs of one mixture only. Clipped at 0
    (the exact value is non-negative; round-off can make it ``-1e-17``).
    """
    lwi = np.asarray(log_w_i, dtype=float)
    lwj = np.asarray(log_w_j, dtype=float)
    mi = np.asarray(mean_i, dtype=float)
    mj = np.asarray(mean_j, dtype=float)
    pi = np.asarray(cov_i, dtype=float)
    pj = np.asarray(cov_j, dtype=float)
    wi, wj = np.exp(lwi), np.exp(lwj)
    w = wi + wj
    fi, fj = wi / w, wj / w
    diff = mi - mj
    pm = (fi[..., None, None] * pi + fj[..., None, None] * pj
          + (fi * fj)[..., None, None] * diff[..., :, None] * diff[..., None, :])
    cost = 0.5 * (w * _logdet(pm) - wi * _logdet(pi) - wj * _logdet(pj))
    return np.asarray(np.maximum(cost, 0.0))


# --------------------------------------------------------------------------------------------
# Reducers
# --------------------------------------------------------------------------------------------


def _check_target(max_components: int) -> int:
    k = int(max_components)
    if k != max_components or k < 1:
        raise ValueError(f"max_components must be a positive integer, got {max_components!r}")
    return k


def _working_copy(gm: GaussianMixture) -> tuple[_Mixands, float, FloatArray]:
    """Normalised linear weights, centred means; also the log total weight and the centre.

    Mixands whose weight underflows to 0 relative to the total (``log_w = -inf`` or more than
    ~745 nats below it) carry no mass in float64 and are dropped: no moment changes.
    """
    log_total = gm.log_total
    if not np.isfinite(log_total):
        raise ValueError("cannot reduce a mixture whose total weight is zero or not finite")
    w = np.exp(gm.log_w - log_total)
    keep = np.flatnonzero(w > 0.0)
    w = w[keep]
    centre = np.asarray(w @ gm.means[keep] / w.sum())
    return _Mixands.from_moments(w, gm.means[keep] - centre, gm.covs[keep]), log_total, centre


def _to_mixture(m: _Mixands, log_total: float, centre: FloatArray) -> GaussianMixture:
    return GaussianMixture(np.log(m.w) + log_total, m.mu + centre, m.covs())


def reduce_greedy_runnalls(gm: GaussianMixture, max_components: int) -> GaussianMixture:
    """Plain greedy Runnalls (2007) reduction to at most ``max_components`` mixands.

    Repeatedly merges the globally cheapest pair under
    ``B(i,j) = 1/2 [w log|P_ij| - w_i log|P_i| - w_j log|P_j|]`` with the moment-preserving
    merge (module docstring), recomputing only the merged mixand's row of costs. ``O(n^2)`` per
    merge (a global argmin over the cost matrix): simple and obviously correct, the yardstick
    for :func:`reduce_mixture`. Returns ``gm`` itself if it is already small enough. Mass, mean
    and covariance of the mixture are preserved up to round-off.
    """
    target = _check_target(max_components)
    if gm.size <= target:
        return gm
    m, log_total, centre = _working_copy(gm)
    n = m.w.shape[0]
    cost = _cost_matrix(m)
    alive = np.ones(n, dtype=bool)
    for _ in range(n - target):
        # Row-major argmin of the symmetric matrix: the pair (i, j), i < j, first in order.
        i, j = divmod(int(np.argmin(cost)), n)
        merged = _merge_pairs(m, np.array([i]), np.array([j]))
        m.put(np.array([i]), merged)
        alive[j] = False
        cost[j, :] = np.inf
        cost[:, j] = np.inf
        live = np.flatnonzero(alive)
        row = _pair_costs(merged, m.take(live))[0]
        cost[i, live] = row
        cost[live, i] = row
        cost[i, i] = np.inf
    return _to_mixture(m.take(np.flatnonzero(alive)), log_total, centre)


def reduce_mixture(
    gm: GaussianMixture,
    max_components: int,
    *,
    prune_rel: float = DEFAULT_PRUNE_REL,
    max_exact: int = DEFAULT_MAX_EXACT,
) -> GaussianMixture:
    """Production mixture reduction to at most ``max_components`` mixands (Runnalls 2007).

    1. Returns ``gm`` itself if ``gm.size <= max_components``.
    2. Pruning: mixands with weight below ``prune_rel`` times the total are merged into their
       cheapest partner under Runnalls' cost (:func:`_prune`), not dropped, so mass, mean and
       covariance are kept exactly (round-off only). ``prune_rel=0`` disables it.
    3. Greedy Runnalls merging of the cheapest pair under
       ``B(i,j) = 1/2 [w log|P_ij| - w_i log|P_i| - w_j log|P_j|]`` with the moment-preserving
       merge, run in exact batches (:func:`_greedy_batched`): the merge sequence is the plain
       greedy one, and with ``prune_rel=0`` the result is bit-identical to
       :func:`reduce_greedy_runnalls`.
    4. Only if more than ``max_exact`` mixands remain after pruning is the mixture first split
       into spatial blocks reduced separately (:func:`_reduce_large`; approximate, bounds the
       memory of the ``8 n^2``-byte cost matrix).

    2-D mixtures (the robber belief) take the compiled plain greedy algorithm instead
    (policies.mixtures.runnalls_jit): same merge sequence, faster than any of the above, no pruning.

    Deterministic (no random state). Any dimension ``d`` (closed-form BLAS kernel for d = 2,
    vectorised elimination otherwise). Weights must be magnitudes (densities); the result is
    in log space with the input's total weight.
    """
    target = _check_target(max_components)
    if not 0.0 <= prune_rel < 1.0:
        raise ValueError(f"prune_rel must be in [0, 1), got {prune_rel!r}")
    if max_exact < 2:
        raise ValueError(f"max_exact must be at least 2, got {max_exact!r}")
    if gm.size <= target:
        return gm
    if gm.dim == 2:  # the robber belief: plain greedy, compiled (no pruning needed)
        return greedy_runnalls_jit(gm, target)
    m, log_total, centre = _working_copy(gm)
    if prune_rel > 0.0:
        m = _prune(m, prune_rel)
    if m.w.shape[0] > target:
        m = _reduce_large(m, target, max_exact)
    return _to_mixture(m, log_total, centre)
