"""The subspace a softmax likelihood depends on, and the exact lift back to the full state.

A softmax ``P(c|x) = softmax_c(w_c.x + b_c)`` depends on ``x`` only through the differences of
its weights, whose span has dimension ``r <= min(m-1, n)`` (2 for a room or object model, even
inside the 4-D cop+robber state). The VB update (policies.belief.vb_gaussian) and its correction
(policies.belief.vb_importance) therefore work on ``z = u x`` for an orthonormal basis ``u (r,d)``
of
that span (``_subspace``, ``_project``) and lift the posterior of ``z`` to ``x`` exactly by
Gaussian conditioning (``_lift``): the likelihood is constant along the complement, so
``p(x | z)`` is the prior's conditional and, with ``G = S u^T (u S u^T)^-1``,

    E[x] = mu + G (E[z] - u mu),   Cov[x] = S + G (Cov[z] - u S u^T) G^T.

Also the batched inverse and log-determinant of SPD matrices both use (``_inv_logdet``).
Internal helpers only (no public API).

Sources: docs/equations.md, "Variational Bayes fusion of softmax x Gaussian" (N. Ahmed,
E. Sample, M. Campbell (2013), IEEE Trans. Robotics 29(1)); the conditioning formulas are the
standard Gaussian ones (C. M. Bishop (2006), "Pattern Recognition and Machine Learning",
sec. 2.3).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from policies.belief.softmax import Softmax
from policies.mixtures.gaussian import FloatArray

IntArray = NDArray[np.int64]


def _inv_logdet(mats: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Inverse and log-determinant of a stack of SPD matrices ``(B,d,d)``.

    ``d = 2`` uses the closed form (several times faster than LAPACK on small stacks, which
    matters inside the VB loop); larger ``d`` uses a batched Cholesky factorisation.
    """
    d = mats.shape[-1]
    if d == 2:
        a = mats[:, 0, 0]
        b = mats[:, 0, 1]
        c = mats[:, 1, 0]
        e = mats[:, 1, 1]
        det = a * e - b * c
        if not np.all(det > 0):
            raise ValueError("covariance / precision matrix is not positive definite")
        inv = np.stack([e, -b, -c, a], axis=-1).reshape(-1, 2, 2) / det[:, None, None]
        return inv, np.asarray(np.log(det))
    if d == 0:
        return np.zeros_like(mats), np.zeros(mats.shape[0])
    chol = np.linalg.cholesky(mats)
    logdet = 2.0 * np.log(np.diagonal(chol, axis1=-2, axis2=-1)).sum(axis=-1)
    return np.asarray(np.linalg.inv(mats), dtype=float), logdet


def _row_space(w: FloatArray) -> FloatArray:
    """Orthonormal basis ``(r, d)`` of the span of the rows of ``w``."""
    if not np.any(w):
        return np.zeros((0, w.shape[1]))
    _, s, vt = np.linalg.svd(w, full_matrices=False)
    return np.asarray(vt[: int(np.sum(s > s[0] * 1e-10))])


def _lift(
    basis: FloatArray,
    mu: FloatArray,
    sig: FloatArray,
    mu_z: FloatArray,
    sig_z: FloatArray,
    post_mu_z: FloatArray,
    post_sig_z: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Full-state posterior when the likelihood depends only on ``z = u x``.

    ``p(x | z)`` is the prior's Gaussian conditional, so with ``G = S u^T (u S u^T)^-1``:
    ``E[x] = mu + G (E[z] - u mu)``, ``Cov[x] = S + G (Cov[z] - u S u^T) G^T``.
    """
    prec_z, _ = _inv_logdet(sig_z)
    gain = np.einsum("bij,sj,bsr->bir", sig, basis, prec_z)
    post_mu = mu + np.einsum("bir,br->bi", gain, post_mu_z - mu_z)
    post_sig = sig + np.einsum("bir,brs,bjs->bij", gain, post_sig_z - sig_z, gain)
    return post_mu, 0.5 * (post_sig + np.swapaxes(post_sig, 1, 2))


@dataclass(frozen=True, slots=True)
class _Subspace:
    """Orthonormal basis ``u (r,d)`` of the span of ``w_c - w_0``, and the model in it."""

    u: FloatArray
    wz: FloatArray  # (m, r): logits are z @ wz.T + b for z = u x (plus a class-common term)
    bias: FloatArray
    pairs: FloatArray  # (m(m-1)/2, r): wz_c - wz_c' for c < c'
    rowspace: FloatArray  # (r_w, d): orthonormal basis of the span of all w_c (for VB)


@lru_cache(maxsize=256)
def _subspace_cached(w_bytes: bytes, b_bytes: bytes, m: int, d: int) -> _Subspace:
    w = np.frombuffer(w_bytes).reshape(m, d)
    diffs = w[1:] - w[0]
    if diffs.size == 0 or not np.any(diffs):
        u = np.zeros((0, d))
    else:
        _, s, vt = np.linalg.svd(diffs, full_matrices=False)
        u = vt[: int(np.sum(s > s[0] * 1e-10))]
    # w_c = (w_c u^T) u + v with v common to all c (v is orthogonal to the differences); the
    # common part cancels in the softmax, so P(c|x) = softmax_c(wz z + b) with z = u x.
    wz = w @ u.T
    ia, ib = np.triu_indices(m, k=1)
    return _Subspace(u, wz, np.frombuffer(b_bytes).copy(), wz[ia] - wz[ib], _row_space(w))


def _subspace(model: Softmax) -> _Subspace:
    # Cached by value: models are immutable and reused for every fusion.
    w = np.ascontiguousarray(model.weights, dtype=float)
    b = np.ascontiguousarray(model.biases, dtype=float)
    return _subspace_cached(w.tobytes(), b.tobytes(), model.n_classes, model.dim)


def _project(
    sub: _Subspace, mu: FloatArray, sig: FloatArray
) -> tuple[FloatArray, FloatArray]:
    u = sub.u
    return mu @ u.T, np.einsum("ri,bij,sj->brs", u, sig, u)
