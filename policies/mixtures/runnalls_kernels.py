"""Vectorised kernels of Runnalls' mixture reduction: working mixands, merges and pair costs.

Shared by both reducers of policies.mixtures.reduction (and the batched greedy of
policies.mixtures.runnalls_batched), so that their costs are bit-identical. Equations of A. R.
Runnalls, "Kullback-Leibler approach to Gaussian mixture reduction", IEEE Trans. Aerospace and
Electronic Systems 43(3), 2007 (docs/equations.md, "Mixture reduction"):

* moment-preserving merge of a pair (eqs. 2-4), :func:`_merge_pairs`::

      w = w_i + w_j,   mu = (w_i mu_i + w_j mu_j) / w,
      P = (w_i P_i + w_j P_j) / w + (w_i w_j / w^2) (mu_i - mu_j)(mu_i - mu_j)^T;

* merge cost (Theorem 3), ``2 B(i,j) = w log|P_ij| - w_i log|P_i| - w_j log|P_j|``, for blocks
  of pairs (:func:`_pair_costs`) and as the full matrix (:func:`_cost_matrix`): in 2-D one BLAS
  product of per-mixand features by the matrix determinant lemma (:func:`_features_2d`), in
  other dimensions vectorised Gaussian elimination (:func:`_elimination_logdet`).

:class:`_Mixands` is the working copy of a mixture (normalised linear weights, centred means).
Internal helpers only (no public API).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from policies.mixtures.gaussian import FloatArray

IntArray = NDArray[np.intp]

# Pair-cost evaluations are done in blocks of about this many pairs so that the dozen temporaries
# of the vectorised kernel stay in the L2 cache (64 Ki doubles = 512 KiB each).
_BLOCK_PAIRS = 1 << 14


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
