"""Greedy Runnalls reduction of 2-D Gaussian mixtures, compiled with Numba.

The greedy algorithm is a loop of data-dependent steps (find the cheapest pair, merge it,
update the costs that changed), so NumPy pays its per-call overhead at every merge: ~100 us
per merge here, 100 ms for 1000 -> 20 mixands. Compiled, the same loop is a few
microseconds per merge. Same algorithm and merge order as the NumPy reference
``policies.mixtures.reduction.reduce_greedy_runnalls`` (ties aside).

Runnalls (2007); docs/equations.md, "Mixture reduction": merging ``i`` and ``j`` gives

    w = w_i + w_j,  mu = (w_i mu_i + w_j mu_j) / w,
    P = (w_i P_i + w_j P_j) / w + (w_i w_j / w^2) (mu_i - mu_j)(mu_i - mu_j)^T,

at cost ``B(i,j) = 1/2 [w log|P| - w_i log|P_i| - w_j log|P_j|]``. Covariances are passed as
their three entries ``a = P00, b = P01, c = P11``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from policies.mixtures.gaussian import FloatArray, GaussianMixture


@njit(cache=True, inline="always")
def _merged(w, x, y, a, b, c, i, j):
    """Moment-matched merge of mixands i and j: weight, mean (x, y), covariance (a, b, c)."""
    wt = w[i] + w[j]
    fi = w[i] / wt
    fj = w[j] / wt
    dx = x[i] - x[j]
    dy = y[i] - y[j]
    g = fi * fj
    ma = fi * a[i] + fj * a[j] + g * dx * dx
    mb = fi * b[i] + fj * b[j] + g * dx * dy
    mc = fi * c[i] + fj * c[j] + g * dy * dy
    return wt, fi * x[i] + fj * x[j], fi * y[i] + fj * y[j], ma, mb, mc


@njit(cache=True, inline="always")
def _pair_cost(w, x, y, a, b, c, wld, i, j):
    wt, _, _, ma, mb, mc = _merged(w, x, y, a, b, c, i, j)
    det = ma * mc - mb * mb
    if det < 1e-300:
        det = 1e-300
    return 0.5 * (wt * np.log(det) - wld[i] - wld[j])


@njit(cache=True)
def _greedy(w, x, y, a, b, c, target):
    n = w.shape[0]
    wld = w * np.log(a * c - b * b)
    cost = np.empty((n, n))
    for i in range(n):
        cost[i, i] = np.inf
        for j in range(i + 1, n):
            v = _pair_cost(w, x, y, a, b, c, wld, i, j)
            cost[i, j] = v
            cost[j, i] = v
    rowarg = np.empty(n, dtype=np.int64)
    rowmin = np.empty(n)
    for r in range(n):
        col = np.argmin(cost[r])
        rowarg[r] = col
        rowmin[r] = cost[r, col]
    alive = np.ones(n, dtype=np.bool_)
    for _ in range(n - target):
        i = int(np.argmin(rowmin))
        j = int(rowarg[i])
        w[i], x[i], y[i], a[i], b[i], c[i] = _merged(w, x, y, a, b, c, i, j)
        wld[i] = w[i] * np.log(a[i] * c[i] - b[i] * b[i])
        alive[j] = False  # dead columns keep stale costs: every scan below checks alive
        rowmin[j] = np.inf
        best = np.inf
        best_k = i
        for k in range(n):
            if alive[k] and k != i:
                v = _pair_cost(w, x, y, a, b, c, wld, i, k)
                cost[i, k] = v
                cost[k, i] = v
                if v < best:
                    best = v
                    best_k = k
        rowmin[i] = best
        rowarg[i] = best_k
        for k in range(n):
            if not alive[k] or k == i:
                continue
            if rowarg[k] == i or rowarg[k] == j:  # its cheapest partner changed: rescan
                low = np.inf
                low_m = k
                for m in range(n):
                    if alive[m] and m != k and cost[k, m] < low:
                        low = cost[k, m]
                        low_m = m
                rowarg[k] = low_m
                rowmin[k] = low
            elif cost[k, i] < rowmin[k]:
                rowarg[k] = i
                rowmin[k] = cost[k, i]
    return alive


def greedy_runnalls_jit(gm: GaussianMixture, max_components: int) -> GaussianMixture:
    """Reduce a 2-D ``gm`` to at most ``max_components`` mixands by greedy Runnalls merging."""
    if gm.dim != 2:
        raise ValueError(f"greedy_runnalls_jit needs a 2-D mixture, got dimension {gm.dim}")
    if max_components < 1:
        raise ValueError(f"max_components must be at least 1, got {max_components}")
    if gm.size <= max_components:
        return gm
    top = float(gm.log_w.max())
    w = np.exp(gm.log_w - top)
    x, y = gm.means[:, 0].copy(), gm.means[:, 1].copy()
    a, b, c = gm.covs[:, 0, 0].copy(), gm.covs[:, 0, 1].copy(), gm.covs[:, 1, 1].copy()
    alive = _greedy(w, x, y, a, b, c, max_components)
    k = np.flatnonzero(alive)
    covs: FloatArray = np.stack(
        [np.stack([a[k], b[k]], -1), np.stack([b[k], c[k]], -1)], -2
    )
    return GaussianMixture(np.log(w[k]) + top, np.stack([x[k], y[k]], -1), covs)
