"""Gaussian mixture reduction: Runnalls' (2007) greedy merging, with pruning and a fast path.

A mixture ``sum_k w_k N(x; mu_k, P_k)`` (``policies.gaussian_mixture.GaussianMixture``, log-space
weights) is reduced to at most ``K`` mixands by repeatedly merging the pair whose merge costs the
least (ALGORITHMS.md, "Mixture reduction"; A. R. Runnalls, "Kullback-Leibler approach to Gaussian
mixture reduction", IEEE Trans. Aerospace and Electronic Systems 43(3), 2007):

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
  provably cannot change (see :func:`_greedy_batched`). With pruning off it returns bit-for-bit
  the reference's mixture. Only mixtures larger than ``max_exact`` (where an ``n x n`` cost
  matrix would be too big) are split spatially first, which is an approximation.

Ties between equal costs are broken the same way in both reducers: the pair ``(i, j)``, ``i < j``,
that comes first in row-major order of the cost matrix, and a merged pair lands in slot ``i``.
"""

from __future__ import annotations

import heapq

import numpy as np
from numpy.typing import ArrayLike, NDArray

from policies.gaussian_mixture import FloatArray, GaussianMixture, log_sum_exp
from policies.runnalls_jit import greedy_runnalls_jit

__all__ = ["merge_moments", "reduce_greedy_runnalls", "reduce_mixture", "runnalls_cost"]

IntArray = NDArray[np.intp]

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

# Pair-cost evaluations are done in blocks of about this many pairs so that the dozen temporaries
# of the vectorised kernel stay in the L2 cache (64 Ki doubles = 512 KiB each).
_BLOCK_PAIRS = 1 << 14


# --------------------------------------------------------------------------------------------
# Public building blocks
# --------------------------------------------------------------------------------------------


def merge_moments(
    log_w: ArrayLike, means: ArrayLike, covs: ArrayLike
) -> tuple[float, FloatArray, FloatArray]:
    """Moment-preserving merge of mixands ``(log_w (m,), means (m,d), covs (m,d,d))``.

    Returns ``(log w, mu, P)`` with (Runnalls 2007, eqs. 2-4; ALGORITHMS.md)::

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
# Internal vectorised kernels (shared by both reducers, so their costs are bit-identical)
# --------------------------------------------------------------------------------------------


def _logdet(covs: FloatArray) -> FloatArray:
    """``log|P|`` of SPD matrices ``(..., d, d)``; closed form for d <= 2."""
    d = covs.shape[-1]
    if d == 1:
        return np.asarray(np.log(covs[..., 0, 0]))
    if d == 2:
        return np.asarray(
            np.log(covs[..., 0, 0] * covs[..., 1, 1] - covs[..., 0, 1] * covs[..., 1, 0])
        )
    return np.asarray(np.linalg.slogdet(covs)[1])


class _Mixands:
    """Working copy of a mixture in linear weights, with the per-mixand terms of ``B``.

    ``w (n,)`` are weights normalised to sum to one, ``mu`` means relative to the mixture mean
    (centring keeps the bilinear 2-D kernel free of cancellation from a far origin),
    ``wcov = w P`` (a merged pair's weighted covariance is a plain sum plus the spread term) and
    ``wl = w log|P|`` (the mixand's own term of ``B``). For d = 2, ``feat`` holds the row and
    column features of :func:`_features_2d`; column features are stored transposed,
    ``(K, n)``, because BLAS multiplies a contiguous right operand twice as fast.
    """

    __slots__ = ("feat", "mu", "w", "wcov", "wl")

    def __init__(
        self,
        w: FloatArray,
        mu: FloatArray,
        wcov: FloatArray,
        wl: FloatArray,
        feat: tuple[FloatArray, FloatArray] | None = None,
    ) -> None:
        self.w, self.mu, self.wcov, self.wl = w, mu, wcov, wl
        if feat is None and mu.shape[1] == 2:
            feat = _features_2d(w, mu, wcov)
        self.feat = feat

    @classmethod
    def from_moments(cls, w: FloatArray, mu: FloatArray, covs: FloatArray) -> _Mixands:
        return cls(w, mu, w[:, None, None] * covs, w * _logdet(covs))

    @classmethod
    def empty(cls, n: int, d: int) -> _Mixands:
        feat = None
        if d == 2:
            feat = (np.empty((n, 22)), np.empty((22, n)))
        return cls(np.empty(n), np.empty((n, d)), np.empty((n, d, d)), np.empty(n), feat)

    def take(self, idx: IntArray | slice) -> _Mixands:
        f = self.feat
        feat = None if f is None else (f[0][idx], f[1][:, idx])
        return _Mixands(self.w[idx], self.mu[idx], self.wcov[idx], self.wl[idx], feat)

    def put(self, slots: IntArray | slice, other: _Mixands) -> None:
        """Overwrite ``slots`` with the mixands of ``other`` (in order)."""
        self.w[slots], self.mu[slots] = other.w, other.mu
        self.wcov[slots], self.wl[slots] = other.wcov, other.wl
        if self.feat is not None and other.feat is not None:
            self.feat[0][slots], self.feat[1][:, slots] = other.feat[0], other.feat[1]

    def covs(self) -> FloatArray:
        return np.asarray(self.wcov / self.w[:, None, None])


def _concat(parts: list[_Mixands]) -> _Mixands:
    n = sum(p.w.shape[0] for p in parts)
    out = _Mixands.empty(n, parts[0].mu.shape[1])
    lo = 0
    for p in parts:
        out.put(slice(lo, lo + p.w.shape[0]), p)
        lo += p.w.shape[0]
    return out


def _features_2d(w: FloatArray, mu: FloatArray, wcov: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Features making the 2-D pair kernel one small matrix product (BLAS).

    With ``W = w P = [[a, b], [b, c]]``, ``S = W_i + W_j``, ``d = mu_i - mu_j`` and
    ``w = w_i + w_j``, the matrix determinant lemma gives
    ``w^3 |P_ij| = w det S + w_i w_j d^T adj(S) d``, and both terms are bilinear in
    (features of i, features of j):

    * ``det S = det W_i + det W_j + a_i c_j + c_i a_j - 2 b_i b_j``;
    * ``adj S = adj W_i + adj W_j`` (``adj`` is linear for 2x2), so with ``A = adj W`` and
      ``r = mu^T A mu``, ``q = d^T adj(S) d = r_i + r_j + mu_j^T A_i mu_j + mu_i^T A_j mu_i
      - 2 (A_i mu_i).mu_j - 2 mu_i.(A_j mu_j)``;
    * ``w det S = w_i det S + det S w_j`` and ``w_i w_j q`` scale the row or column features.

    Returns ``(row (n, 22), col (22, n))`` with ``row[i] @ col[:, j] = w^3 |P_ij|``.
    """
    n = mu.shape[0]
    a, b, c = wcov[:, 0, 0], wcov[:, 0, 1], wcov[:, 1, 1]
    x, y = mu[:, 0], mu[:, 1]
    ax, ay = c * x - b * y, a * y - b * x  # A mu, A = adj(W) = [[c, -b], [-b, a]]
    det_r, det_c = np.empty((n, 5)), np.empty((5, n))  # det S = det_r[i] . det_c[:, j]
    det_r[:, 0] = det_c[1] = a * c - b * b
    det_r[:, 1] = det_c[0] = 1.0
    det_r[:, 2] = det_c[3] = a
    det_r[:, 3] = det_c[2] = c
    det_r[:, 4] = b
    det_c[4] = -2.0 * b
    q_r, q_c = np.empty((n, 12)), np.empty((12, n))  # q = q_r[i] . q_c[:, j]
    q_r[:, 0] = q_c[1] = x * ax + y * ay
    q_r[:, 1] = q_c[0] = 1.0
    q_r[:, 2] = q_c[5] = c
    q_r[:, 3] = q_c[6] = -2.0 * b
    q_r[:, 4] = q_c[7] = a
    q_r[:, 5] = q_c[2] = x * x
    q_r[:, 6] = q_c[3] = x * y
    q_r[:, 7] = q_c[4] = y * y
    q_r[:, 8], q_r[:, 9] = -2.0 * ax, -2.0 * ay
    q_c[8], q_c[9] = x, y
    q_r[:, 10], q_r[:, 11] = -2.0 * x, -2.0 * y
    q_c[10], q_c[11] = ax, ay
    row = np.concatenate([w[:, None] * det_r, det_r, w[:, None] * q_r], axis=1)
    col = np.concatenate([det_c, w[None, :] * det_c, w[None, :] * q_c], axis=0)
    return row, col


def _merge_pairs(m: _Mixands, a: IntArray, b: IntArray) -> _Mixands:
    """Moment-preserving merges of the pairs ``(a[r], b[r])``: Runnalls (2007) eqs. 2-4.

    Written symmetrically in ``a`` and ``b`` (sums, and ``d d^T`` is even in ``d``) so that
    merging ``(i, j)`` or ``(j, i)`` gives bit-identical mixands.
    """
    wa, wb = m.w[a], m.w[b]
    w = wa + wb
    iw = 1.0 / w
    mu = (wa[:, None] * m.mu[a] + wb[:, None] * m.mu[b]) * iw[:, None]
    diff = m.mu[a] - m.mu[b]
    # w P = w_a P_a + w_b P_b + (w_a w_b / w) d d^T
    spread = (wa * wb * iw)[:, None, None] * (diff[:, :, None] * diff[:, None, :])
    wcov = m.wcov[a] + m.wcov[b] + spread
    return _Mixands(w, mu, wcov, w * _logdet(wcov * iw[:, None, None]))


def _pair_costs(r: _Mixands, c: _Mixands) -> FloatArray:
    """``2 B(i, j)`` for every row mixand ``i`` of ``r`` and column mixand ``j`` of ``c``: (R, C).

    The factor 1/2 of ``B`` is dropped and round-off below 0 is not clipped (only the order
    matters inside the reducers). Evaluated in blocks of rows so the temporaries stay in cache
    and each BLAS call stays below OpenBLAS' multithreading threshold (on this loaded 2-core
    machine threaded small GEMMs were measured 30x slower). A single row is padded to two:
    OpenBLAS sends one-row products to gemv, which rounds differently from gemm, and every cost
    must be bit-identical however it is batched, so that the batched reducer reproduces the
    reference exactly.
    """
    n_r, n_c = r.w.shape[0], c.w.shape[0]
    if n_r == 1:
        return _pair_costs(r.take(np.array([0, 0])), c)[:1]
    out = np.empty((n_r, n_c))
    step = max(2, _BLOCK_PAIRS // max(n_c, 1))
    with np.errstate(divide="ignore"):
        for r0 in range(0, n_r, step):
            r1 = min(n_r, r0 + step)
            if r1 - r0 == 1:  # keep every block at >= 2 rows (see above)
                r0 -= 1
            _pair_costs_into(r.take(slice(r0, r1)), c, out[r0:r1])
    return out


def _pair_costs_into(r: _Mixands, c: _Mixands, out: FloatArray) -> None:
    """Kernel of :func:`_pair_costs` for one block, written into ``out`` (R, C).

    ``P_ij = (w_i P_i + w_j P_j)/w + f_i f_j d d^T`` (``f = w_./w``, ``d = mu_i - mu_j``), and
    ``2 B = w log|P_ij| - w_i log|P_i| - w_j log|P_j|``. In 2-D the matrix determinant lemma
    gives ``w^2 |P_ij| = det S + g d^T adj(S) d`` with ``S = w_i P_i + w_j P_j`` and
    ``g = w_i w_j / w``; both terms are matrix products of per-mixand features
    (:func:`_features_2d`), leaving a dozen elementwise operations per pair. Pairs whose
    determinant underflows (joint weight below ~1e-150 of the total) get cost ``-inf``: their
    true cost is below 1e-150, so merging them first changes nothing measurable. Callers
    silence the divide warning of that ``log(0)``.
    """
    w = np.add.outer(r.w, c.w)
    iw = np.reciprocal(w)
    if r.feat is not None and c.feat is not None:
        np.matmul(r.feat[0], c.feat[1], out=out)  # w^3 |P_ij|
        iw3 = iw * iw
        iw3 *= iw
        out *= iw3
        np.log(out, out=out)
    else:
        out[...] = _elimination_logdet(r, c, iw, (r.w[:, None] * iw) * (c.w[None, :] * iw))
    out *= w
    out -= r.wl[:, None]
    out -= c.wl[None, :]


def _elimination_logdet(r: _Mixands, c: _Mixands, iw: FloatArray, h: FloatArray) -> FloatArray:
    """``log|P_ij|`` for general d by Gaussian elimination vectorised over the (R, C) pairs.

    ``P_ij`` is SPD, so elimination without pivoting is stable (its pivots are the squared
    Cholesky diagonal) and ``log|P| = sum log pivot``. Each matrix entry is an (R, C) array, so
    the work is ~d^3/3 array operations instead of R*C small LAPACK calls (np.linalg.slogdet
    costs ~0.4 us per 4x4 matrix, several times more).
    """
    d = r.mu.shape[1]
    diff = [r.mu[:, k][:, None] - c.mu[:, k][None, :] for k in range(d)]
    m: dict[tuple[int, int], FloatArray] = {}
    for k in range(d):
        for col in range(k, d):
            e = (r.wcov[:, k, col][:, None] + c.wcov[:, k, col][None, :]) * iw
            e += h * (diff[k] * diff[col])
            m[k, col] = e
    logdet = np.zeros_like(iw)
    prod = np.ones_like(iw)
    for k in range(d):
        piv = m[k, k]
        # Pair up pivots before the log: half the logs, and a product of two pivots of a
        # covariance cannot under/overflow at any physical scale.
        prod *= piv
        if k % 2 == 1 or k == d - 1:
            logdet += np.log(prod)
            prod[...] = 1.0
        for row in range(k + 1, d):
            f = m[k, row] / piv
            for q in range(row, d):
                m[row, q] -= f * m[k, q]
    return logdet


def _cost_matrix(m: _Mixands) -> FloatArray:
    """Symmetric ``(n, n)`` matrix of ``2 B(i, j)``, ``inf`` on the diagonal.

    Only the upper triangle is evaluated (row blocks against the columns to their right, row
    ``i < j`` always the first argument) and mirrored.
    """
    n = m.w.shape[0]
    out = np.empty((n, n))
    r0 = 0
    with np.errstate(divide="ignore"):
        while r0 < n - 1:
            step = max(2, _BLOCK_PAIRS // (n - r0))
            r1 = min(n, r0 + step)
            block = out[r0:r1, r0:]
            _pair_costs_into(m.take(slice(r0, r1)), m.take(slice(r0, n)), block)
            # Mirror the strict upper triangle only: in the diagonal sub-block, copying the
            # whole block transposed would swap its two halves instead.
            out[r1:, r0:r1] = block[:, r1 - r0 :].T
            diag = out[r0:r1, r0:r1]
            low = np.tril_indices(r1 - r0, -1)
            diag[low] = diag.T[low]
            r0 = r1
    np.fill_diagonal(out, np.inf)
    return out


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


def _greedy_batched(m: _Mixands, target: int) -> _Mixands:
    """Exactly the greedy Runnalls sequence of :func:`reduce_greedy_runnalls`, in batches.

    State: the full cost matrix ``C`` and the per-row minima (:class:`_RowMinima`). Dead rows
    and columns are left stale (writing ``inf`` down a column is a strided write, ~3 us each);
    every row read adds ``dead``, a 0/inf penalty vector (a broadcast add is SIMD-fast; a
    broadcast ``np.where`` was measured 10x slower).

    A round (:func:`_round`) finds a run of merges that greedy would make next, in that order;
    the run is then committed: merged mixands go to the lower slot, their rows and columns are
    written, and the row minima are repaired. Each cost is computed with the same kernel call
    orientation as in the reference (new mixand as the row; the later of two new mixands as the
    row), so the result is bit-identical to :func:`reduce_greedy_runnalls`. The first pair of a
    round is always accepted, so this terminates; a round typically commits tens of merges.
    When half the slots are dead the state is compacted (order-preserving, so ties are still
    broken identically).
    """
    m = m.take(np.arange(m.w.shape[0]))  # own copy (fancy indexing copies): slots are rewritten
    cost = _cost_matrix(m)
    n = m.w.shape[0]
    alive = np.ones(n, dtype=bool)
    dead = np.zeros(n)
    minima = _RowMinima(cost, dead)
    k = n
    chunk = 8
    while k > target:
        if 2 * k <= n and n > 64:
            # Compact: drop dead slots, keeping the slot order (and so the tie-break).
            live = np.flatnonzero(alive)
            cost = cost[live][:, live]
            m = m.take(live)
            n = k
            alive = np.ones(n, dtype=bool)
            dead = np.zeros(n)
            minima.compact(live, cost, dead)
        live = np.flatnonzero(alive)
        # Rows near the front of the queue get exact minima in one vectorised pass.
        minima.prefetch(live, 4 * chunk + 16)
        a, b, vs_live, vs_new, merged = _round(m, cost, live, minima, k - target, chunk)
        n_acc = a.shape[0]
        # Start the next round's walk at about half this run (runs vary by ~2x round to round).
        chunk = max(8, n_acc // 2)

        # Commit the accepted run, in slot order (the repair's tie-break needs it).
        order = np.argsort(np.minimum(a, b))
        a, b, vs_live, vs_new = a[order], b[order], vs_live[order], vs_new[np.ix_(order, order)]
        merged = merged.take(order)
        keep_slot, dead_slot = np.minimum(a, b), np.maximum(a, b)
        m.put(keep_slot, merged)
        alive[dead_slot] = False
        dead[dead_slot] = np.inf
        new_rows = np.full((n_acc, n), np.inf)
        new_rows[:, live] = vs_live
        new_rows[:, keep_slot] = vs_new
        new_rows[:, dead_slot] = np.inf
        cost[keep_slot, :] = new_rows
        cost[:, keep_slot] = new_rows.T
        k -= n_acc
        if k > target:
            minima.repair(new_rows, keep_slot, dead_slot, alive)
    return m.take(np.flatnonzero(alive))


class _RowMinima:
    """Per-row minima of the cost matrix, repaired lazily.

    For a *fresh* row ``x``: ``key[x]`` is its exact minimum, at column ``nn[x]`` (lowest index
    on ties), and ``sb[x]`` is a lower bound of its other entries (the exact second-best right
    after a full scan). For a *stale* row, ``key[x]`` is only a lower bound of its minimum.

    After a commit, each row is repaired from the new columns alone when that is exact (a new
    column beats the bound of everything else); otherwise it turns stale with key
    ``min(sb, best new column)``. A row that pointed at a merged mixand usually has a second
    best far above the current merge costs, so most stale rows are not needed for many rounds
    and are rescanned only if the queue reaches them: full rescans after every round were a
    sixth of the run time.
    """

    def __init__(self, cost: FloatArray, dead: FloatArray) -> None:
        self.cost, self.dead = cost, dead
        n = cost.shape[0]
        self.nn = np.zeros(n, dtype=np.intp)
        self.key = np.zeros(n)
        self.sb = np.zeros(n)
        self.fresh = np.zeros(n, dtype=bool)
        self.scan(np.arange(n))

    def scan(self, rows: IntArray) -> None:
        """Exact minimum, its column and the second-best of ``rows`` (one vectorised pass)."""
        if rows.size == 0:
            return
        vals = self.cost[rows]
        vals += self.dead
        idx = np.arange(rows.size)
        col = np.argmin(vals, axis=1)
        self.nn[rows], self.key[rows] = col, vals[idx, col]
        vals[idx, col] = np.inf
        self.sb[rows] = vals.min(axis=1)
        self.fresh[rows] = True

    def scan_one(self, x: int) -> None:
        """:meth:`scan` for one row, without the array-of-rows overhead."""
        vals = self.cost[x] + self.dead
        col = int(vals.argmin())
        key = vals[col]
        vals[col] = np.inf
        self.nn[x], self.key[x], self.sb[x], self.fresh[x] = col, key, vals.min(), True

    def prefetch(self, live: IntArray, count: int) -> None:
        """Scan the stale rows among the ``count`` live rows with the smallest keys."""
        keys = self.key[live]
        if count < live.size:
            front = live[np.argpartition(keys, count)[:count]]
        else:
            front = live
        self.scan(front[~self.fresh[front]])

    def compact(self, live: IntArray, cost: FloatArray, dead: FloatArray) -> None:
        new_index = np.cumsum(np.isin(np.arange(self.nn.size), live)) - 1
        self.cost, self.dead = cost, dead
        self.nn = new_index[self.nn[live]]  # stale rows may point at dead slots: unused
        self.key, self.sb, self.fresh = self.key[live], self.sb[live], self.fresh[live]

    def repair(
        self,
        new_rows: FloatArray,
        keep_slot: IntArray,
        dead_slot: IntArray,
        alive: NDArray[np.bool_],
    ) -> None:
        """Update after the merged mixands ``keep_slot`` (rows ``new_rows``, slot-sorted)."""
        n_new = keep_slot.size
        # The new rows are exact.
        idx = np.arange(n_new)
        col = np.argmin(new_rows, axis=1)
        key = new_rows[idx, col]
        vals = new_rows.copy()
        vals[idx, col] = np.inf
        self.nn[keep_slot], self.key[keep_slot] = col, key
        self.sb[keep_slot] = vals.min(axis=1)
        self.fresh[keep_slot] = True
        # Best and second-best new column of every row (lowest slot on ties: rows are sorted).
        j1 = np.argmin(new_rows, axis=0)
        cols = np.arange(new_rows.shape[1])
        v1 = new_rows[j1, cols]
        c1 = keep_slot[j1]
        vals = new_rows.copy()
        vals[j1, cols] = np.inf
        v2 = vals.min(axis=0)
        changed = np.zeros(alive.size, dtype=bool)
        changed[keep_slot] = True
        changed[dead_slot] = True
        x = np.flatnonzero(alive & ~changed)
        v1, c1, v2 = v1[x], c1[x], v2[x]
        nn, key, sb, fresh = self.nn[x], self.key[x], self.sb[x], self.fresh[x]
        valid = fresh & ~changed[nn]
        # Fresh row whose minimum survives: a new column wins iff it is smaller (or equal at
        # a lower index); the loser joins the "other entries" bound.
        beat = valid & ((v1 < key) | ((v1 == key) & (c1 < nn)))
        keep = valid & ~beat
        # Stale rows, and fresh rows whose minimum was merged: everything old is >= the bound
        # (sb, resp. the stale key), so a new column strictly below it is the exact minimum.
        bound = np.where(fresh, sb, key)
        won = ~valid & (v1 < bound)
        lost = ~valid & ~won
        new_sb = np.where(beat, np.minimum(np.minimum(sb, key), v2),
                          np.where(keep, np.minimum(sb, v1), np.minimum(bound, v2)))
        self.nn[x] = np.where(beat | won, c1, nn)
        self.key[x] = np.where(beat | won, v1, np.where(lost, np.minimum(bound, v1), key))
        self.sb[x] = new_sb
        self.fresh[x] = fresh & ~lost | won


class _Walk:
    """The successive cheapest disjoint pairs among a round's original mixands.

    Rows are visited by increasing ``(key, index)``: used rows are skipped; a stale row is
    scanned and re-queued with its exact key; ``(x, nn[x])`` is taken if ``nn[x]`` is unused;
    otherwise the row's minimum over the unused columns is recomputed and the row re-queued
    with that key. Keys are lower bounds of each row's true minimum over unused columns (they
    can only grow as columns get used), so each taken pair is the cheapest pair disjoint from
    the earlier ones, and on ties it is the pair ``(i, j)``, ``i < j``, first in row-major
    order (the reference's tie-break). Two merged streams: live rows sorted by key (static
    keys) and a heap of re-keyed rows.
    """

    def __init__(self, cost: FloatArray, live: IntArray, minima: _RowMinima) -> None:
        self.cost, self.minima = cost, minima
        keys = minima.key
        self.order = live[np.argsort(keys[live], kind="stable")].tolist()
        self.keys = keys.tolist()
        self.used = bytearray(cost.shape[0])
        self.penalty = minima.dead.copy()  # 0 / inf per column: dead or used this round
        self.heap: list[tuple[float, int, int]] = []  # (key, row, column of the key)
        self.pos = 0

    def take(self, limit: int) -> tuple[list[int], list[int]]:
        """Up to ``limit`` more pairs (fewer only when no unused pair is left)."""
        order, keys, heap, used = self.order, self.keys, self.heap, self.used
        cost, penalty, minima = self.cost, self.penalty, self.minima
        fresh, nn = minima.fresh, minima.nn
        n_order = len(order)
        pos = self.pos
        first: list[int] = []
        second: list[int] = []
        while len(first) < limit:
            if pos < n_order and not (heap and heap[0][:2] < (keys[order[pos]], order[pos])):
                x = order[pos]
                pos += 1
                if used[x]:
                    continue
                if not fresh[x]:
                    minima.scan_one(x)
                    heapq.heappush(heap, (float(minima.key[x]), x, int(nn[x])))
                    continue
                y = int(nn[x])
            elif heap:
                _, x, y = heapq.heappop(heap)
            else:
                break
            if used[x]:
                continue
            if used[y]:
                row = cost[x] + penalty
                y = int(row.argmin())
                key = float(row[y])
                if key < np.inf:  # else every live partner of x is used: x is done
                    heapq.heappush(heap, (key, x, y))
                continue
            used[x] = used[y] = 1
            penalty[x] = penalty[y] = np.inf
            first.append(x)
            second.append(y)
        self.pos = pos
        return first, second


def _round(
    m: _Mixands,
    cost: FloatArray,
    live: IntArray,
    minima: _RowMinima,
    need: int,
    chunk: int,
) -> tuple[IntArray, IntArray, FloatArray, FloatArray, _Mixands]:
    """The next run of greedy merges: walked pairs ``p_0, p_1, ...`` (:class:`_Walk`), checked.

    After the merges ``m_0 .. m_{i-1}`` of the pairs before ``p_i``, the live pairs not among
    the round's originals are ``(m_j, x)`` for ``x`` an original still unmerged at step ``i``
    (its *death step* ``delta(x) >= i``; ``delta = inf`` if no walked pair uses it) and
    ``(m_j, m_l)`` with ``j, l < i``. Greedy takes ``p_i`` iff ``B(p_i)`` is below all of them:

        B(p_i) < min_{j<i} min( min_{x: delta(x) >= i} B(m_j, x), min_{l<i, l!=j} B(m_j, m_l) ).

    Strict ``<``: on an exact tie the round stops and the next one, with full information,
    breaks the tie as the reference does. Pairs are walked and their ``B(m_j, .)`` rows
    evaluated in growing chunks, and the round ends at the first rejection, so at most one
    chunk of work is thrown away. (Deciding ``p_i`` needs only the pairs before it: a column
    used by a pair walked later has ``delta >= i`` either way.)

    Returns the accepted pairs ``(a, b)``, the merged mixands' costs against the round's live
    slots and against each other (the later mixand as the kernel's row, as in the reference),
    and the merged mixands.
    """
    n_live = live.shape[0]
    cap = min(need, n_live // 2)
    walk = _Walk(cost, live, minima)
    live_m = m.take(live)
    a = np.empty(cap, dtype=np.intp)
    b = np.empty(cap, dtype=np.intp)
    vs_live = np.empty((cap, n_live))
    vs_new = np.empty((cap, cap))  # only the lower triangle [l, j] = B(m_l, m_j), l > j, is set
    merged = _Mixands.empty(cap, m.mu.shape[1])
    check = _Acceptance(live, cap)
    n_try = 0
    with np.errstate(divide="ignore"):
        while True:
            first, second = walk.take(min(chunk, cap - n_try))
            lo, hi = n_try, n_try + len(first)
            exhausted = hi == cap or len(first) < min(chunk, cap - n_try)
            if hi > lo:
                a[lo:hi], b[lo:hi] = first, second
                part = _merge_pairs(m, a[lo:hi], b[lo:hi])
                merged.put(slice(lo, hi), part)
                vs_live[lo:hi] = _pair_costs(part, live_m)
                vs_new[lo:hi, :hi] = _pair_costs(part, merged.take(slice(0, hi)))
                n_try = hi
            n_acc = check.update(a, b, vs_live, vs_new, cost[a[lo:hi], b[lo:hi]], lo, hi)
            if n_acc < n_try or exhausted:
                break
            chunk *= 2
    low = np.tril(vs_new[:n_acc, :n_acc], -1)
    sym = low + low.T  # x + 0 is exact: (j, l) holds the cost with the later mixand as row
    np.fill_diagonal(sym, np.inf)
    return a[:n_acc], b[:n_acc], vs_live[:n_acc], sym, merged.take(slice(0, n_acc))


class _Acceptance:
    """The acceptance test of :func:`_round`, evaluated as pairs are walked.

    For pair ``i`` the bound is the minimum of three terms over the merged mixands ``m_j``,
    ``j < i``: against columns no walked pair uses (``free_min``), against the columns of pairs
    ``l >= i`` (``by_death[j, l]``, the cheaper of the pair's two columns) and against the
    other ``m_l``, ``l < i`` (``new_min``). Each is a prefix/suffix minimum over small arrays.
    """

    def __init__(self, live: IntArray, cap: int) -> None:
        self.live = live
        self.pos_a = np.empty(cap, dtype=np.intp)
        self.pos_b = np.empty(cap, dtype=np.intp)
        self.consumed = np.zeros(live.shape[0])  # 0 / inf per live column
        self.pair_cost = np.empty(cap)
        self.new_min = np.empty(cap)  # [l] = min_{j<l} B(m_l, m_j)

    def update(
        self,
        a: IntArray,
        b: IntArray,
        vs_live: FloatArray,
        vs_new: FloatArray,
        pair_cost: FloatArray,
        lo: int,
        hi: int,
    ) -> int:
        """Record pairs ``lo:hi``; return the accepted count (``hi`` if all are so far)."""
        if hi == lo:
            return hi
        pos_a, pos_b = self.pos_a, self.pos_b
        pos_a[lo:hi] = np.searchsorted(self.live, a[lo:hi])
        pos_b[lo:hi] = np.searchsorted(self.live, b[lo:hi])
        self.consumed[pos_a[lo:hi]] = np.inf
        self.consumed[pos_b[lo:hi]] = np.inf
        self.pair_cost[lo:hi] = pair_cost
        block = vs_new[lo:hi, :hi]
        tri = np.tri(hi - lo, hi, k=lo - 1, dtype=bool)  # j < l
        self.new_min[lo:hi] = np.where(tri, block, np.inf).min(axis=1)
        if hi == 1:
            return 1
        rows = vs_live[: hi - 1]
        free_min = (rows + self.consumed).min(axis=1)
        by_death = np.minimum(rows[:, pos_a[:hi]], rows[:, pos_b[:hi]])  # [j, l]
        # rect[i-1] = min_{j<i, l>=i} by_death[j, l]
        acc = np.minimum.accumulate(by_death, axis=0)
        suf = np.minimum.accumulate(acc[:, ::-1], axis=1)[:, ::-1]
        rect = np.diagonal(suf, offset=1)
        bound = np.minimum(rect, np.minimum.accumulate(free_min))
        np.minimum(bound, np.minimum.accumulate(self.new_min[: hi - 1]), out=bound)
        start = max(lo, 1)
        ok = self.pair_cost[start:hi] < bound[start - 1 : hi - 1]
        return hi if ok.all() else start + int(np.argmin(ok))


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
    (policies.runnalls_jit): same merge sequence, faster than any of the above, no pruning.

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
