"""Pruning of negligible mixands and spatial pre-reduction of mixtures too large to reduce at once.

Steps 2 and 4 of policies.mixtures.reduction.reduce_mixture (docs/equations.md,
"Mixture reduction": prune negligible weights first; pre-cluster large mixtures, then run
Runnalls per cluster):

* :func:`_prune` merges every mixand holding less than ``prune_rel`` of the total weight into
  its cheapest partner under Runnalls' cost, with the moment-preserving merge (A. R. Runnalls
  (2007), IEEE Trans. Aerospace and Electronic Systems 43(3), eqs. 2-4), so the mixture's mass,
  mean and covariance are unchanged.
* :func:`_reduce_large` splits a mixture too large for one ``n x n`` cost matrix into balanced
  spatial blocks (recursive median bisection, :func:`_kd_blocks`, rather than k-means, which
  can leave one huge cluster), reduces each with exact greedy (policies.mixtures.runnalls_batched)
  and
  finishes with one global pass: an approximation, still moment preserving.

Internal helpers only (no public API).
"""

from __future__ import annotations

import numpy as np

from policies.mixtures.gaussian import FloatArray
from policies.mixtures.runnalls_batched import _greedy_batched
from policies.mixtures.runnalls_kernels import IntArray, _concat, _Mixands, _pair_costs


def _prune(m: _Mixands, prune_rel: float) -> _Mixands:
    """Merge every mixand with ``w_i < prune_rel * sum w`` into its cheapest surviving partner.

    The partner is ``argmin_j B(i, j)`` over the survivors, i.e. the merge greedy Runnalls would
    make for it (its cost is ``O(w_i)``, so greedy takes it among the first); each survivor
    absorbs all mixands assigned to it in one moment-preserving merge (:func:`merge_moments`
    equations), so the mixture's mass, mean and covariance are unchanged. The heaviest mixand
    always survives.
    """
    small = m.w < prune_rel * m.w.sum()
    small[int(np.argmax(m.w))] = False
    if not small.any():
        return m
    surv = np.flatnonzero(~small)
    pruned = np.flatnonzero(small)
    partner = surv[np.argmin(_pair_costs(m.take(pruned), m.take(surv)), axis=1)]
    group = np.arange(m.w.shape[0])
    group[pruned] = partner
    # Grouped moment-preserving merge (Runnalls 2007, eqs. 2-4), two-pass for accuracy.
    n = m.w.shape[0]
    w_g = np.bincount(group, weights=m.w, minlength=n)
    mu_g = np.zeros_like(m.mu)
    np.add.at(mu_g, group, m.w[:, None] * m.mu)
    mu_g[surv] /= w_g[surv, None]
    diff = m.mu - mu_g[group]
    wcov_g = np.zeros_like(m.wcov)
    np.add.at(wcov_g, group, m.wcov + m.w[:, None, None] * diff[:, :, None] * diff[:, None, :])
    w_s = np.asarray(w_g[surv], dtype=float)
    return _Mixands.from_moments(w_s, mu_g[surv], wcov_g[surv] / w_s[:, None, None])


def _kd_blocks(mu: FloatArray, max_size: int) -> list[IntArray]:
    """Split points into spatial blocks of at most ``max_size`` by recursive median bisection
    along the widest axis. Deterministic and balanced (k-means can leave one huge cluster,
    which would defeat the memory bound)."""
    out: list[IntArray] = []
    stack = [np.arange(mu.shape[0])]
    while stack:
        idx = stack.pop()
        if idx.size <= max_size:
            out.append(idx)
            continue
        pts = mu[idx]
        axis = int(np.argmax(np.ptp(pts, axis=0)))
        order = idx[np.argsort(pts[:, axis], kind="stable")]
        half = order.size // 2
        stack.extend([order[half:], order[:half]])
    return out


def _reduce_large(m: _Mixands, target: int, max_exact: int) -> _Mixands:
    """Pre-clustering for mixtures too large for one cost matrix (an approximation).

    Splits the means into spatial blocks of <= ``max_exact`` mixands, reduces each block with
    exact greedy Runnalls to its share (proportional to its size) of
    ``max(target, max_exact // 2)``, and finishes with one exact global greedy pass. Merges
    across block boundaries are deferred to the final pass, so the result can differ from (be
    slightly worse than) global greedy; it is still moment preserving.
    """
    while m.w.shape[0] > target:
        n = m.w.shape[0]
        if n <= max_exact:
            return _greedy_batched(m, target)
        goal = max(target, max_exact // 2)
        blocks = _kd_blocks(m.mu, max_exact)
        sizes = np.array([blk.size for blk in blocks])
        raw = sizes * goal / n
        share = np.floor(raw).astype(int)
        rest = goal - int(share.sum())
        share[np.argsort(share - raw, kind="stable")[:rest]] += 1
        share = np.clip(share, 1, sizes)
        parts = [_greedy_batched(m.take(blk), int(s)) if s < blk.size else m.take(blk)
                 for blk, s in zip(blocks, share, strict=True)]
        m = _concat(parts)
        if m.w.shape[0] >= n:  # cannot happen with max_exact >= 2; guards an endless loop
            break
    return m
