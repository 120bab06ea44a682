"""Variational Bayes fusion of softmax likelihoods with Gaussian and Gaussian-mixture priors.

Sources: N. Ahmed, E. Sample, M. Campbell (2013), "Bayesian multicategorical soft data fusion
for human-robot collaboration", IEEE Trans. Robotics 29(1): the variational Bayes (VB) update
for a softmax likelihood and a Gaussian prior, and its importance-sampling correction (VBIS);
G. Bouchard (2007), "Efficient bounds for the softmax function", and T. Jaakkola, M. Jordan
(2000) for the two bounds it combines. Equations as in ALGORITHMS.md, "Variational Bayes
fusion of softmax x Gaussian"; the defects listed there (a KL term missing ``-n/2``,
uncorrected lower-bound weights) are not repeated here.

Public API:

* :func:`vb_gaussian_batch` -- the VB update for a batch of Gaussian priors (evidence lower
  bound with the full KL term, VB posterior), vectorised, SQUAREM-accelerated.
* :func:`corrected_update` -- corrected evidence ``log z`` and the moment-matched posterior
  (VBIS with deterministic Gauss-Hermite points, or Monte Carlo with an explicit ``rng``).
* :func:`fuse_label` -- a Gaussian-mixture prior times ``P(label|x)`` for a label made of one or
  more classes (unnormalised: its total is the evidence).
* :func:`fuse_mixture_likelihood` -- the same for ``floor + (1 - floor) P(label|x)``.
* :func:`vb_lambda` -- ``lambda(xi)``.

Notation: a prior ``N(x; mu, S)`` over ``x`` in R^n, an ``m``-class softmax with rows ``w_c``,
``b_c``, logits ``y_c = w_c.x + b_c``, observed class ``j``, and

    lambda(xi) = (sigma(xi) - 1/2) / (2 xi) = tanh(xi/2) / (4 xi),   lambda(0) = 1/8.

Bouchard's bound ``log sum_c e^{y_c} <= alpha + sum_c log(1 + e^{y_c - alpha})`` followed by the
Jaakkola-Jordan bound on each ``log(1 + e^t)`` gives a quadratic lower bound on ``log P(j|x)``,
hence a Gaussian approximate posterior ``N(mu_hat, S_hat)`` and a lower bound
``log C_hat <= log P(j) = log int P(j|x) N(x; mu, S) dx``.

The bound is loose: 0.6-2.4 nats below the true log evidence for a 5-class room model at
steepness 1-10 /m (even a flat likelihood leaves (m-1) log(m/(m-1)), 0.89 nats for m = 5). So
the evidence and the posterior moments are corrected by importance weighting with the VB
posterior as the proposal (VBIS), here with deterministic Gauss-Hermite points instead of
random samples, so that results are reproducible. The likelihood depends on ``x`` only
through the differences of the softmax weights, whose span has dimension ``r <= min(m-1, n)``
(2 for a room or object model, even inside the 4-D cop+robber state): the quadrature runs in
that ``r``-dimensional subspace and the result is lifted to the full state exactly by
Gaussian conditioning (the likelihood is constant along the complement, so ``p(x | z)`` is the
prior's conditional).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import log_ndtr

from policies.gaussian_mixture import FloatArray, GaussianMixture, log_sum_exp
from policies.softmax import Softmax

IntArray = NDArray[np.int64]

__all__ = [
    "VBResult",
    "corrected_update",
    "fuse_label",
    "fuse_mixture_likelihood",
    "vb_gaussian_batch",
    "vb_lambda",
]


@dataclass(frozen=True, slots=True)
class VBResult:
    """Result of :func:`vb_gaussian_batch` for a batch of ``B`` Gaussian priors.

    ``log_evidence_bound (B,)`` is ``log C_hat``, a lower bound on ``log P(j)``;
    ``post_means (B,d)`` and ``post_covs (B,d,d)`` are the VB posterior ``N(mu_hat, S_hat)``;
    ``iterations`` is the number of VB sweeps run and ``converged`` whether every row met the
    tolerance within ``max_iter``; ``xi (B,m)`` and ``alpha (B,)`` are the final variational
    parameters, for which the posterior is the exact E-step and the bound is tight, i.e.
    ``log_evidence_bound = log int N(x; mu, S) exp(L(x; xi, alpha)) dx`` with ``L`` the
    quadratic lower bound on ``log P(j|x)``.
    """

    log_evidence_bound: FloatArray
    post_means: FloatArray
    post_covs: FloatArray
    iterations: int
    converged: bool
    xi: FloatArray
    alpha: FloatArray


# --------------------------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------------------------


def vb_lambda(xi: ArrayLike) -> FloatArray:
    """``lambda(xi) = (sigma(xi) - 1/2) / (2 xi) = tanh(xi/2) / (4 xi)``, even in ``xi``.

    The quotient is 0/0 at ``xi = 0``; below ``|xi| < 1e-4`` the Taylor series
    ``1/8 - xi^2/96`` is used (its next term, ``xi^4/960``, is below 1e-19 there).
    """
    x = np.abs(np.asarray(xi, dtype=float))
    small = x < 1e-4
    safe = np.where(small, 1.0, x)
    return np.asarray(np.where(small, 0.125 - x * x / 96.0, np.tanh(0.5 * safe) / (4.0 * safe)))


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


def _check_batch(
    means: ArrayLike, covs: ArrayLike, model: Softmax
) -> tuple[FloatArray, FloatArray]:
    mu = np.asarray(means, dtype=float)
    sig = np.asarray(covs, dtype=float)
    if mu.ndim != 2 or sig.shape != (mu.shape[0], mu.shape[1], mu.shape[1]):
        raise ValueError(f"need means (B,d) and covs (B,d,d); got {mu.shape} and {sig.shape}")
    if mu.shape[1] != model.dim:
        raise ValueError(f"model is over {model.dim} components, prior over {mu.shape[1]}")
    return mu, sig


def _check_classes(cls: ArrayLike, batch: int, n_classes: int) -> IntArray:
    c = np.asarray(cls)
    if c.ndim == 0:
        c = np.full(batch, int(c))
    if c.shape != (batch,) or not np.issubdtype(c.dtype, np.integer):
        raise ValueError(f"cls must be an integer array of shape ({batch},), got {c.shape}")
    if batch and (c.min() < 0 or c.max() >= n_classes):
        raise ValueError(f"class index out of range for a {n_classes}-class model")
    return c.astype(np.int64)


# --------------------------------------------------------------------------------------------
# VB update (Ahmed, Sample & Campbell 2013)
# --------------------------------------------------------------------------------------------


def _lam_nonneg(xi: FloatArray) -> FloatArray:
    """``lambda(xi)`` for ``xi >= 0`` on the hot path, branch-free.

    Clamping at ``1e-6`` keeps the quotient away from 0/0; there ``lambda = 1/8 - xi^2/96``
    differs from the limit 1/8 by 1e-14, so the clamp costs no accuracy (and any ``xi`` gives a
    valid bound anyway; only its optimality is at stake).
    """
    x = np.maximum(xi, 1e-6)
    return np.asarray(np.tanh(0.5 * x) / (4.0 * x))


class _VBCore:
    """One VB sweep ``theta -> (bound, q, theta')`` for a batch, ``theta = (xi (B,m), alpha)``.

    A sweep is an E-step at ``theta``, so the bound it reports is tight for that ``theta``
    (``log int N(x; mu, S) exp(L_theta(x)) dx``), then two M-steps: ``alpha`` given
    ``(q, xi)``, then ``xi`` given ``(q, alpha)``. Each maximises the same bound, so a sweep
    never lowers it. The cost at these sizes is the number of NumPy calls, not arithmetic, so
    ``d = 2`` packs each symmetric 2x2 matrix as ``[s00, s01, s11]`` (closed-form inverse,
    quadratic forms as matrix products) and sums over classes are matrix products too; other
    ``d`` use batched matrices. ``q`` is returned packed; :meth:`unpack` restores ``(B,d,d)``.
    """

    _FLIP = np.array([1.0, -1.0, 1.0])  # adj([a, b, c]) = [c, -b, a] after reversing
    _TR = np.array([1.0, 2.0, 1.0])  # tr(A B) = A00 B00 + 2 A01 B01 + A11 B11 (packed)

    def __init__(
        self, mu: FloatArray, sig: FloatArray, w: FloatArray, bias: FloatArray, j: IntArray
    ) -> None:
        bsz, d = mu.shape
        m = w.shape[0]
        self.bsz, self.d, self.m = bsz, d, m
        self.mu, self.w, self.bias = mu, w, bias
        self.rows, self.j = np.arange(bsz), j
        self.quarter = 0.25 * (m - 2)
        self.ones = np.ones(m)
        self.w2 = 2.0 * w
        self.wt = np.ascontiguousarray(w.T)
        w_j_h = w[j] - 0.5 * w.sum(axis=0)  # lambda-independent part of h
        if d == 2:
            s3 = np.stack([sig[:, 0, 0], sig[:, 0, 1], sig[:, 1, 1]], axis=1)
            det = s3[:, 0] * s3[:, 2] - s3[:, 1] * s3[:, 1]
            if not np.all(det > 0) or not np.all(s3[:, 0] > 0):
                raise ValueError("prior covariance is not positive definite")
            self.prec3 = s3[:, ::-1] * (self._FLIP / det[:, None])
            self.prec_tr = self.prec3 * self._TR
            self.logdet_prior = np.log(det)
            self.eta_fixed = self.prec3[:, :2] * mu[:, :1] + self.prec3[:, 1:] * mu[:, 1:]
            self.eta_fixed += w_j_h
            w0, w1 = w[:, 0], w[:, 1]
            self.kw = 2.0 * np.stack([w0 * w0, w0 * w1, w1 * w1], axis=1)  # K = lam @ kw
            self.vw = np.stack([w0 * w0, 2.0 * w0 * w1, w1 * w1], axis=0)  # var = S3 @ vw
            self.prior_var = s3 @ self.vw
        else:
            prec, self.logdet_prior = _inv_logdet(sig)
            self.prec = prec
            self.prec_f = prec.reshape(bsz, d * d)
            self.eta_fixed = np.einsum("bij,bj->bi", prec, mu) + w_j_h
            ww = np.einsum("ci,cj->cij", w, w).reshape(m, d * d)
            self.kw = 2.0 * ww
            self.vw = ww.T
            self.prior_var = sig.reshape(bsz, d * d) @ self.vw
        self.kl_const = self.logdet_prior - d

    def init_theta(self) -> tuple[FloatArray, FloatArray]:
        """Parameters from the prior's logit moments: M-steps with ``q = prior``."""
        ybar = self.mu @ self.wt + self.bias
        var = self.prior_var
        alpha = ybar @ self.ones / self.m
        lam = _lam_nonneg(np.sqrt(var + (ybar - alpha[:, None]) ** 2))
        alpha = (self.quarter + (lam * ybar) @ self.ones) / (lam @ self.ones)
        return np.sqrt(var + (ybar - alpha[:, None]) ** 2), alpha

    def sweep(
        self, xi: FloatArray, alpha: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """Returns ``(log C_hat, mu_hat, S_hat packed, xi', alpha')`` (``xi >= 0``)."""
        lam = _lam_nonneg(xi)
        k = lam @ self.kw  # K = 2 sum_c lambda_c w_c w_c^T
        eta = self.eta_fixed + (lam * (alpha[:, None] - self.bias)) @ self.w2  # S^-1 mu + h
        if self.d == 2:
            p = self.prec3 + k
            det = p[:, 0] * p[:, 2] - p[:, 1] * p[:, 1]
            s_hat = p[:, ::-1] * (self._FLIP / det[:, None])
            mu_hat = s_hat[:, :2] * eta[:, :1] + s_hat[:, 1:] * eta[:, 1:]
            diff = self.mu - mu_hat
            # tr(S^-1 S_hat) + diff^T S^-1 diff = tr(S^-1 (S_hat + diff diff^T)), packed.
            outer = diff[:, [0, 0, 1]] * diff[:, [0, 1, 1]]
            trace_maha = ((s_hat + outer) * self.prec_tr) @ self._TR_ONES
            logdet_p = np.log(det)
        else:
            s_hat, logdet_p = _inv_logdet((self.prec_f + k).reshape(self.bsz, self.d, self.d))
            mu_hat = np.einsum("bij,bj->bi", s_hat, eta)
            s_hat = s_hat.reshape(self.bsz, -1)
            diff = self.mu - mu_hat
            trace_maha = (self.prec_f * s_hat).sum(axis=1) + np.einsum(
                "bi,bij,bj->b", diff, self.prec, diff
            )
        var = s_hat @ self.vw  # w_c^T S_hat w_c
        ybar = mu_hat @ self.wt + self.bias
        dev = ybar - alpha[:, None]
        # E_q of the bound: ybar_j - alpha + sum_c [(alpha + xi_c - ybar_c)/2
        #   - lambda_c (E[(y_c - alpha)^2] - xi_c^2) - log(1 + e^{xi_c})], using
        # (alpha + xi - ybar)/2 - log(1 + e^xi) = -(xi + dev)/2 - log(1 + e^-xi) for xi >= 0.
        terms = -0.5 * (xi + dev) - lam * (var + dev * dev - xi * xi) - np.log1p(np.exp(-xi))
        expect = ybar[self.rows, self.j] - alpha + terms @ self.ones
        # Full KL(q || prior); log(|S| / |S_hat|) = log|S| + log|S_hat^-1|.
        kl = 0.5 * (self.kl_const + logdet_p + trace_maha)
        alpha_new = (self.quarter + (lam * ybar) @ self.ones) / (lam @ self.ones)
        dev = ybar - alpha_new[:, None]
        return expect - kl, mu_hat, s_hat, np.sqrt(var + dev * dev), alpha_new

    _TR_ONES = np.ones(3)

    def unpack(self, s_hat: FloatArray) -> FloatArray:
        """Packed posterior covariances back to ``(B, d, d)``."""
        if self.d == 2:
            return np.asarray(s_hat[:, [0, 1, 1, 2]].reshape(-1, 2, 2))
        return s_hat.reshape(self.bsz, self.d, self.d)


def vb_gaussian_batch(
    means: ArrayLike,
    covs: ArrayLike,
    model: Softmax,
    cls: ArrayLike,
    *,
    tol: float = 1e-3,
    max_iter: int = 200,
) -> VBResult:
    """VB posterior and evidence lower bound of ``N(x; mu_b, S_b) P(cls_b | x)`` for each row.

    Variational Bayes of Ahmed, Sample & Campbell (2013), vectorised over the batch. With
    ``lambda_c = lambda(xi_c)``, ``K = 2 sum_c lambda_c w_c w_c^T`` and
    ``h = w_j - 1/2 sum_c w_c + 2 sum_c lambda_c (alpha - b_c) w_c``:

    * E-step: ``S_hat = (S^-1 + K)^-1``, ``mu_hat = S_hat (S^-1 mu + h)``.
    * M-step: ``ybar_c = w_c.mu_hat + b_c``, ``E[y_c^2] = w_c^T S_hat w_c + ybar_c^2``;
      ``alpha = ((m - 2)/4 + sum_c lambda_c ybar_c) / sum_c lambda_c`` for the current ``xi``,
      then ``xi_c = sqrt(E[y_c^2] - 2 alpha ybar_c + alpha^2)`` for the new ``alpha`` (each is
      the exact maximiser of the bound in its block, so the order does not matter for
      monotonicity).
    * Bound: ``log C_hat = ybar_j - alpha + sum_c [(alpha + xi_c - ybar_c)/2
      - lambda_c (E[y_c^2] - 2 alpha ybar_c + alpha^2 - xi_c^2) - log(1 + e^{xi_c})]
      - KL(N(mu_hat, S_hat) || N(mu, S))`` with the FULL Gaussian KL
      ``1/2 [log(|S|/|S_hat|) + tr(S^-1 S_hat) + (mu - mu_hat)^T S^-1 (mu - mu_hat) - n]``.

    The parameters start from the prior's logit moments (an M-step with ``q = prior``). The
    E/M fixed point converges linearly and slowly for steep models (up to ~60 sweeps at
    10 /m for priors far in a class's tail), so the sweeps are accelerated with SQUAREM
    (Varadhan & Roland 2008, squared extrapolation of the fixed-point map; about halves the
    sweeps at 10 /m) with a monotone safeguard: an extrapolated point is used only if its bound
    is at least that of the plain sweep, so ``log C_hat`` never decreases and stays a valid
    lower bound (any ``xi, alpha`` give one).

    Stops when every row's change of ``log C_hat`` between sweeps is below ``tol`` (the batch
    stops together), after at most ``max_iter`` sweeps (E-steps; ``iterations`` counts them).
    A model that depends on fewer state components than ``d`` (e.g. a room model embedded in
    the 4-D cop+robber state) is solved in the span of its weight vectors and lifted back by
    Gaussian conditioning, which is exact because the bound depends on ``x`` only through the
    logits.
    """
    mu, sig = _check_batch(means, covs, model)
    bsz, d = mu.shape
    m = model.n_classes
    j = _check_classes(cls, bsz, m)
    if m == 1 or bsz == 0:
        # A one-class model is certain: P(j|x) = 1, nothing to fuse.
        return VBResult(
            np.zeros(bsz), mu.copy(), sig.copy(), 0, True, np.zeros((bsz, m)), np.zeros(bsz)
        )
    basis = _subspace(model).rowspace
    if basis.shape[0] < d:
        mu_z, sig_z = mu @ basis.T, np.einsum("ri,bij,sj->brs", basis, sig, basis)
        res = _vb_solve(mu_z, sig_z, model.weights @ basis.T, model.biases, j, tol, max_iter)
        if basis.shape[0] == 0:
            post_mu, post_sig = mu.copy(), sig.copy()
        else:
            post_mu, post_sig = _lift(basis, mu, sig, mu_z, sig_z, res.post_means, res.post_covs)
        return VBResult(
            res.log_evidence_bound, post_mu, post_sig, res.iterations, res.converged, res.xi,
            res.alpha,
        )
    return _vb_solve(mu, sig, model.weights, model.biases, j, tol, max_iter)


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


_SQUAREM_MAX_STEP = 16.0  # bound on the extrapolation length (|step| in Varadhan & Roland)


def _vb_solve(
    mu: FloatArray,
    sig: FloatArray,
    w: FloatArray,
    bias: FloatArray,
    j: IntArray,
    tol: float,
    max_iter: int,
) -> VBResult:
    core = _VBCore(mu, sig, w, bias, j)
    m = w.shape[0]
    xi, alpha = core.init_theta()
    theta = np.concatenate([xi, alpha[:, None]], axis=1)
    g_prev = np.full(mu.shape[0], -np.inf)
    n_sweeps = 0

    def run(th: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        nonlocal n_sweeps
        n_sweeps += 1
        g, qm, qs, x2, a2 = core.sweep(th[:, :m], th[:, m])
        return g, qm, qs, np.concatenate([x2, a2[:, None]], axis=1)

    def done(g: FloatArray, qm: FloatArray, qs: FloatArray, th: FloatArray, ok: bool) -> VBResult:
        return VBResult(g, qm, core.unpack(qs), n_sweeps, ok, th[:, :m].copy(), th[:, m].copy())

    while True:
        g0, q0m, q0s, th1 = run(theta)
        if np.max(np.abs(g0 - g_prev)) < tol or n_sweeps >= max_iter:
            return done(g0, q0m, q0s, theta, bool(np.max(np.abs(g0 - g_prev)) < tol))
        g1, q1m, q1s, th2 = run(th1)
        if np.max(np.abs(g1 - g0)) < tol or n_sweeps >= max_iter:
            return done(g1, q1m, q1s, th1, bool(np.max(np.abs(g1 - g0)) < tol))
        # SQUAREM: theta' = theta - 2 s r + s^2 v, r = F(theta) - theta, v = F(F(theta)) - 2
        # F(theta) + theta, s = -|r|/|v| in [-max, -1] (s = -1 is the plain double sweep).
        r = th1 - theta
        v = th2 - th1 - r
        rn = np.sqrt((r * r).sum(axis=1))
        vn = np.sqrt((v * v).sum(axis=1))
        step = -np.clip(rn / np.maximum(vn, 1e-300), 1.0, _SQUAREM_MAX_STEP)
        th_x = theta - 2.0 * step[:, None] * r + (step * step)[:, None] * v
        th_x[:, :m] = np.abs(th_x[:, :m])  # the bound is even in xi
        gx, qxm, qxs, th3 = run(th_x)
        # Keep the extrapolation's successor only where the extrapolated bound beats the plain
        # sweep's (g1): then g(th3) >= gx >= g1, and the bound never decreases.
        good = np.isfinite(gx) & (gx >= g1)
        if n_sweeps >= max_iter:
            # Out of sweeps: return the better evaluated point of each row.
            return done(
                np.where(good, gx, g1),
                np.where(good[:, None], qxm, q1m),
                np.where(good[:, None], qxs, q1s),
                np.where(good[:, None], th_x, th1),
                False,
            )
        theta = np.where(good[:, None], th3, th2)
        g_prev = np.where(good, gx, g1)


# --------------------------------------------------------------------------------------------
# Corrected update (VBIS with deterministic quadrature)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Rule:
    """Points ``u_i`` for ``N(0, I_r)`` with log weights, and the products ``u_a u_b``, a<=b."""

    nodes: FloatArray  # (n, r)
    log_w: FloatArray  # (n,)
    prods: FloatArray  # (n, r(r+1)/2)


@lru_cache(maxsize=16)
def _triu(r: int) -> tuple[IntArray, IntArray]:
    """Upper-triangle index pairs ``a <= b`` of an ``r x r`` matrix (cached: hot path)."""
    ia, ib = np.triu_indices(r)
    ia.setflags(write=False)
    ib.setflags(write=False)
    return ia, ib


def _make_rule(nodes: FloatArray, log_w: FloatArray) -> _Rule:
    r = nodes.shape[1]
    ia, ib = _triu(r)
    prods = nodes[:, ia] * nodes[:, ib]
    for arr in (nodes, log_w, prods):
        arr.setflags(write=False)
    return _Rule(nodes, log_w, prods)


@lru_cache(maxsize=64)
def _gh_rule(order: int, r: int) -> _Rule:
    """Tensor Gauss-Hermite rule (probabilists' nodes) for ``N(0, I_r)``: ``order^r`` points."""
    if r == 0:
        return _make_rule(np.zeros((1, 0)), np.zeros(1))
    x, wt = np.polynomial.hermite_e.hermegauss(order)
    logw1 = np.log(wt / wt.sum())
    grids = np.meshgrid(*([x] * r), indexing="ij")
    lgrids = np.meshgrid(*([logw1] * r), indexing="ij")
    nodes = np.stack([g.ravel() for g in grids], axis=-1)
    logw = np.sum(np.stack([g.ravel() for g in lgrids], axis=-1), axis=-1)
    return _make_rule(nodes, logw)


# The proposal is the VB posterior with its covariance (in the likelihood's subspace) scaled by
# _PROPOSAL_SCALE. VB minimises KL(q || p), so q is narrower than the exact posterior, whose
# edges across a steep boundary are sharp and whose tails follow the prior; an importance
# proposal should have heavier tails than its target. Against a fine grid (2-D box room,
# steepness 1-10 /m, prior std 0.1-2 m) scale 2 cut the worst log-evidence error of a 20x20
# rule from 2.7e-2 to 5.8e-3 nats while the median stayed below 2e-6 nats.
_PROPOSAL_SCALE = 2.0

# Adaptive rule size. The integrand's sharpest feature is a class boundary, about one logit
# unit wide; t = the largest standard deviation, under the proposal, of a logit difference
# y_c - y_c' counts how many such widths the proposal spans. Points per dimension are the
# smallest listed value >= _POINTS_PER_LOGIT[r] * t + _POINTS_MIN[r]. The 2-D constants come
# from convergence runs against a fine grid (box room, 9 priors of 0.1-2 m std, all 5 classes,
# steepness 1, 3, 10 /m: 135 cases): worst errors 4.9e-4 nats in log z, 6.5e-4 m in the mean
# and 1e-3 of the trace in the covariance (medians ~3e-5), the worst being 2 m-std mixands
# against a 10 /m room (t ~ 12, 40x40 points); t < 3 needs only 10x10 points.
_ORDERS: dict[int, tuple[int, ...]] = {
    1: (16, 24, 32, 48, 64, 96, 128),
    2: (10, 12, 14, 16, 20, 24, 28, 32, 40, 48),
    3: (6, 8, 10, 12, 16),
}
_POINTS_PER_LOGIT = {1: 6.0, 2: 2.5, 3: 1.0}
_POINTS_MIN = {1: 8.0, 2: 4.0, 3: 3.0}
_HIGH_DIM_ORDER = 5  # r >= 4: 5^r points, a fixed rule (no model of this project needs it)
_SCREEN_ORDER = {0: 1, 1: 16, 2: 10, 3: 6}  # rule on the prior for the "inside" screen
_FUSE_VB_TOL = 1e-2  # VB tolerance inside fuse_label (see _fuse_label_parts)
_MAX_REL_LOGIT = 700.0  # clip for exp() of logit differences (stays finite)


def _rule_orders(sub: _Subspace, prop_cov_z: FloatArray) -> IntArray:
    """Points per dimension for each row ``(B,)`` from the proposal's logit spread ``t``."""
    bsz = prop_cov_z.shape[0]
    r = sub.u.shape[0]
    if r == 0:
        return np.ones(bsz, dtype=np.int64)
    if r not in _ORDERS:
        return np.full(bsz, _HIGH_DIM_ORDER, dtype=np.int64)
    t = np.sqrt(np.max(np.einsum("pr,brs,ps->bp", sub.pairs, prop_cov_z, sub.pairs), axis=1))
    choices = np.asarray(_ORDERS[r], dtype=np.int64)
    idx = np.searchsorted(choices, _POINTS_PER_LOGIT[r] * t + _POINTS_MIN[r])
    return np.asarray(choices[np.minimum(idx, choices.size - 1)])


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


def _is_subspace(
    sub: _Subspace,
    m0: FloatArray,
    s0: FloatArray,
    mq: FloatArray,
    sq: FloatArray,
    cls: IntArray,
    rule: _Rule,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Importance-weighted evidence and moments in the likelihood's subspace ``z = u x``.

    Points are ``z_i = m_q + L u_i`` for the proposal ``q = N(m_q, L L^T)`` and the rule's
    standard-normal points ``u_i`` (weights ``w_i``):

        Z ~= sum_i w_i f(z_i),   f = P(j|z) N(z; m_0, S_0) / q(z),

    and ``E[z], Cov[z]`` use the normalised weights ``w_i f(z_i) / Z``. Everything is written in
    ``u``: ``log N(z; m_0, S_0) - log q(z)`` is a quadratic in ``u`` and the logits are affine
    in ``u``, so per-row coefficients times the fixed features of the rule (matrix products)
    replace per-point linear algebra. Returns ``(log Z, E[z], Cov[z])``.
    """
    bsz, r = m0.shape
    ia, ib = _triu(r)
    chol = np.linalg.cholesky(sq)  # (B,r,r)
    prec0, logdet0 = _inv_logdet(s0)
    delta = mq - m0
    pl = np.matmul(prec0, chol)  # S_0^-1 L
    a_mat = np.matmul(np.swapaxes(chol, 1, 2), pl)  # L^T S_0^-1 L
    a_vec = np.einsum("bji,bj->bi", pl, delta)  # L^T S_0^-1 delta
    c0 = np.einsum("bi,bij,bj->b", delta, prec0, delta)
    logdet_l = np.log(np.diagonal(chol, axis1=1, axis2=2)) @ np.ones(r)
    # log N(z(u); m_0, S_0) - log q(z(u)) = const - a.u - 1/2 u^T (A - I) u, evaluated for all
    # points at once as features-times-coefficients; the layout is points-first, (n, B).
    const = -0.5 * (c0 + logdet0) + logdet_l
    quad = (a_mat - np.eye(r))[:, ia, ib] * np.where(ia == ib, -0.5, -1.0)
    log_ratio = const - rule.nodes @ a_vec.T + rule.prods @ quad.T  # (n,B)
    # Logits relative to the class that is most likely at the proposal's mean, c*, affine in
    # u: y_c - y_c* = off_c + u . g_c. Then log P(j|z) = (y_j - y_c*) - log sum_c e^{y_c - y_c*}
    # where the sum is >= 1 (the c* term), so nothing underflows, and exp() only overflows (is
    # clipped at e^700) where some class beats c* by 700 logits -- far out of the proposal.
    rows = np.arange(bsz)
    m = sub.wz.shape[0]
    yq = mq @ sub.wz.T + sub.bias  # (B,m)
    ref = np.argmax(yq, axis=1)
    g_full = np.einsum("bts,ct->bsc", chol, sub.wz)  # (B,r,m): L^T wz_c
    g_rel = g_full - g_full[rows, :, ref][:, :, None]
    g2 = np.ascontiguousarray(np.swapaxes(g_rel, 0, 1)).reshape(r, bsz * m)
    off = (yq - yq[rows, ref][:, None]).reshape(bsz * m)
    rel = rule.nodes @ g2 + off  # (n, B*m)
    rel_j = rel[:, rows * m + cls]  # (n,B): y_j - y_c*
    np.minimum(rel, _MAX_REL_LOGIT, out=rel)
    np.exp(rel, out=rel)
    log_lik = rel_j - np.log(rel.reshape(-1, bsz, m) @ np.ones(m))  # (n,B)
    log_terms = log_lik + log_ratio + rule.log_w[:, None]
    top = np.max(log_terms, axis=0)
    terms = np.exp(log_terms - top)  # (n,B), largest term per row is 1
    total = np.ones(terms.shape[0]) @ terms
    log_z = np.log(total) + top
    pi = terms.T / total[:, None]  # (B,n) normalised importance weights
    eu = pi @ rule.nodes  # (B,r)
    euu = pi @ rule.prods  # (B, r(r+1)/2)
    cov_u = np.empty((bsz, r, r))
    cov_u[:, ia, ib] = euu - eu[:, ia] * eu[:, ib]
    cov_u[:, ib, ia] = cov_u[:, ia, ib]
    mz = mq + np.einsum("bij,bj->bi", chol, eu)
    cz = np.matmul(np.matmul(chol, cov_u), np.swapaxes(chol, 1, 2))
    return log_z, mz, cz


# Cost model of one _is_subspace pass, measured for d = 2, m = 5: ~100 us fixed (NumPy call
# overhead) plus ~0.03 us per (point, row). Used only to decide which rows share a rule.
_PASS_FIXED_US = 100.0
_PASS_POINT_US = 0.03


def _group_orders(orders: IntArray, r: int) -> list[tuple[int, IntArray]]:
    """Partition rows into passes: each pass uses the largest order of its rows.

    Raising a row's order only makes it more accurate, so rows with nearby orders are merged
    when the extra points cost less than another pass (a small dynamic programme over the
    sorted distinct orders, at most ``len(_ORDERS[r])`` of them).
    """
    levels, counts = np.unique(orders, return_counts=True)
    n = levels.size
    best = [0.0] * (n + 1)
    cut = [0] * (n + 1)
    for hi in range(1, n + 1):
        best[hi] = np.inf
        rows_in = 0
        for lo in range(hi, 0, -1):
            rows_in += int(counts[lo - 1])
            cost = best[lo - 1] + _PASS_FIXED_US + _PASS_POINT_US * rows_in * levels[hi - 1] ** r
            if cost < best[hi]:
                best[hi], cut[hi] = cost, lo - 1
    groups = []
    hi = n
    while hi > 0:
        lo = cut[hi]
        members = np.flatnonzero((orders >= levels[lo]) & (orders <= levels[hi - 1]))
        groups.append((int(levels[hi - 1]), members))
        hi = lo
    return groups


def corrected_update(
    means: ArrayLike,
    covs: ArrayLike,
    model: Softmax,
    cls: ArrayLike,
    *,
    method: Literal["quadrature", "sampling"] = "quadrature",
    order: int | None = None,
    n_samples: int = 2000,
    rng: np.random.Generator | None = None,
    vb: VBResult | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Corrected evidence and posterior of ``N(x; mu_b, S_b) P(cls_b | x)`` for each row (VBIS).

    Returns ``(log_z (B,), post_means (B,d), post_covs (B,d,d))`` with
    ``log_z ~= log int P(cls|x) N(x; mu, S) dx`` and the moment-matched Gaussian of the exact
    posterior ``N(x; mu, S) P(cls|x) / z``.

    Importance weighting with the VB posterior as the proposal (VBIS; Ahmed, Sample & Campbell
    2013): ``z = E_q[P(cls|x) N(x; mu, S) / q(x)]``, posterior moments as ``E_q``-weighted
    averages of ``x`` and ``x x^T`` divided by ``z``. The proposal is ``N(mu_hat, 2 S_hat)``
    (the VB mean, its covariance doubled for heavier tails; see ``_PROPOSAL_SCALE``), taken in
    the ``r``-dimensional subspace ``z = u x`` spanned by the weight differences, on which the
    likelihood depends. Moments of ``z`` are lifted to ``x`` exactly, because the likelihood is
    flat along the complement so ``p(x | z)`` is the prior's conditional: with
    ``G = S u^T (u S u^T)^-1``, ``E[x] = mu + G (m_z - u mu)``,
    ``Cov[x] = S + G (C_z - u S u^T) G^T``.

    ``method="quadrature"`` (default) uses a tensor Gauss-Hermite rule on the proposal,
    deterministic and reproducible; its size adapts to how sharp the model is across the
    proposal (``_rule_orders``) unless ``order`` (points per dimension) is given.
    ``method="sampling"`` uses ``n_samples`` standard-normal draws from the explicit ``rng``,
    mapped through each row's proposal (Monte-Carlo VBIS as in the paper).

    Moment matching rather than keeping the VB mean and covariance: the matched Gaussian is the
    one closest to the exact posterior in ``KL(p || q)``, it gives each fused mixand the exact
    posterior mean and covariance (so the mixture's moments are right), whereas the VB
    posterior (which minimises ``KL(q || p)``) is over-confident across a steep boundary.
    ``vb`` may pass a :func:`vb_gaussian_batch` result computed for the same rows.
    """
    mu, sig = _check_batch(means, covs, model)
    bsz = mu.shape[0]
    j = _check_classes(cls, bsz, model.n_classes)
    if vb is None:
        vb = vb_gaussian_batch(mu, sig, model, j)
    return _corrected(_subspace(model), mu, sig, vb, j, method, order, n_samples, rng)


def _corrected(
    sub: _Subspace,
    mu: FloatArray,
    sig: FloatArray,
    vb: VBResult,
    cls: IntArray,
    method: str,
    order: int | None,
    n_samples: int,
    rng: np.random.Generator | None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    bsz = mu.shape[0]
    r = sub.u.shape[0]
    if method not in ("quadrature", "sampling"):
        raise ValueError(f"unknown method {method!r}; use 'quadrature' or 'sampling'")
    if method == "sampling" and rng is None:
        raise ValueError('method="sampling" needs an explicit rng')
    if r == 0 or bsz == 0:
        # The likelihood is constant: the evidence is P(j), the posterior the prior.
        log_p = sub.bias - log_sum_exp(sub.bias[None, :], axis=1)
        return np.asarray(log_p[cls]), mu.copy(), sig.copy()
    m0, s0 = _project(sub, mu, sig)
    mq, sq = _project(sub, vb.post_means, vb.post_covs)
    sq = _PROPOSAL_SCALE * sq
    if method == "sampling":
        assert rng is not None
        draws = rng.standard_normal((n_samples, r))
        log_z, mz, cz = _is_subspace(
            sub, m0, s0, mq, sq, cls, _make_rule(draws, np.full(n_samples, -np.log(n_samples)))
        )
    else:
        orders = (
            np.full(bsz, int(order), dtype=np.int64) if order is not None else _rule_orders(sub, sq)
        )
        log_z = np.empty(bsz)
        mz = np.empty((bsz, r))
        cz = np.empty((bsz, r, r))
        # One vectorised pass per group of rows sharing a rule size.
        for n_pts, rows in _group_orders(orders, r):
            rule = _gh_rule(n_pts, r)
            log_z[rows], mz[rows], cz[rows] = _is_subspace(
                sub, m0[rows], s0[rows], mq[rows], sq[rows], cls[rows], rule
            )
    post_mu, post_sig = _lift(sub.u, mu, sig, m0, s0, mz, cz)
    # Safeguard: if the weighted points collapse (all weight on ~one point: a proposal far off
    # the posterior), the moment estimate is degenerate; keep the VB posterior for such rows,
    # and the VB bound if the evidence itself failed. Not triggered in any test case.
    scale = np.trace(sq, axis1=1, axis2=2)
    bad = ~(np.linalg.eigvalsh(cz)[:, 0] > 1e-9 * scale) | ~np.isfinite(log_z)
    if np.any(bad):
        post_mu[bad] = vb.post_means[bad]
        post_sig[bad] = vb.post_covs[bad]
        log_z = np.where(np.isfinite(log_z), log_z, vb.log_evidence_bound)
    return log_z, post_mu, post_sig


# --------------------------------------------------------------------------------------------
# Gaussian-mixture fusion
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class LabelParts:
    kept: NDArray[np.bool_]  # (K,) mixand kept unchanged (mass inside the label)
    kept_log_p: FloatArray  # (K,) log mean label probability of kept mixands (else -inf)
    log_w: FloatArray  # (P,) log weights of fused (mixand, class) pairs
    means: FloatArray  # (P,d)
    covs: FloatArray  # (P,d,d)
    parent: IntArray  # (P,) index of the prior mixand each fused pair came from


def _check_label(model: Softmax, classes: tuple[int, ...]) -> tuple[int, ...]:
    cl = tuple(int(c) for c in classes)
    if not cl:
        raise ValueError("a label needs at least one class")
    if len(set(cl)) != len(cl):
        raise ValueError(f"repeated class in label {classes}")
    if min(cl) < 0 or max(cl) >= model.n_classes:
        raise ValueError(f"label {classes} out of range for a {model.n_classes}-class model")
    return cl


def _log_evidence_upper(
    sub: _Subspace, mu: FloatArray, sig: FloatArray, cls: IntArray
) -> FloatArray:
    """Upper bound on ``log int P(c|x) N(x; mu, S) dx`` per row, closed form.

    ``P(c|x) <= sigma(t) <= min(1, e^t)`` with ``t = y_c - y_c'`` for any ``c' != c``; for
    ``t ~ N(a, s^2)``, ``E[min(1, e^t)] = Phi(a/s) + e^{a + s^2/2} Phi(-(a + s^2)/s)``. The
    tightest ``c'`` is taken. Rows of a one-class or constant model get ``P(c)`` itself.
    """
    m = sub.wz.shape[0]
    r = sub.u.shape[0]
    if m == 1 or r == 0:
        log_p = sub.bias - log_sum_exp(sub.bias[None, :], axis=1)
        return np.asarray(log_p[cls])
    m0, s0 = _project(sub, mu, sig)
    rows = np.arange(mu.shape[0])
    dw = sub.wz[cls][:, None, :] - sub.wz[None, :, :]  # (B,m,r): wz_c - wz_c'
    a = (m0[:, None, :] * dw).sum(axis=-1) + (sub.bias[cls][:, None] - sub.bias[None, :])
    s2 = np.einsum("bcr,brs,bcs->bc", dw, s0, dw)
    s = np.sqrt(np.maximum(s2, 1e-300))
    with np.errstate(divide="ignore"):
        bound = np.logaddexp(
            log_ndtr(a / s), a + 0.5 * s2 + log_ndtr(-(a + s2) / s)
        )
        exact_const = np.minimum(a, 0.0)  # s = 0: t is the constant a, min(1, e^a)
    bound = np.where(s2 > 1e-24, bound, exact_const)
    bound[rows, cls] = np.inf  # c' = c is not a competitor
    return np.asarray(np.minimum(np.min(bound, axis=1), 0.0))


def fuse_label_parts(
    gm: GaussianMixture, model: Softmax, classes: tuple[int, ...], skip_tol: float
) -> LabelParts:
    if gm.dim != model.dim:
        raise ValueError(f"model is over {model.dim} components, mixture over {gm.dim}")
    if not 0.0 < skip_tol < 1.0:
        raise ValueError(f"skip_tol must be in (0, 1), got {skip_tol}")
    cl = _check_label(model, classes)
    m = model.n_classes
    k_all = gm.size
    sub = _subspace(model)
    r = sub.u.shape[0]

    # Screen 1: the mass of each mixand outside the label, E_k[1 - P(label|x)], by a
    # Gauss-Hermite rule on the prior itself (in 2-D 10x10 points, reaching 4.9 std). Below
    # skip_tol the mixand lies effectively inside the label: its posterior is the prior times
    # E_k[P(label|x)] (the exact posterior is within total variation eps / (1 - eps) of the
    # prior, eps the mass outside), and fusing it would only add approximation error and work.
    # 1 - P is summed over the classes outside the label, so it is accurate however small, and
    # exactly 0 for a label of all classes.
    rule = _gh_rule(_SCREEN_ORDER.get(r, 4), r)
    weights = np.exp(rule.log_w)
    in_label = np.zeros(m)
    in_label[list(cl)] = 1.0
    if r == 0:
        log_p_all = sub.bias - log_sum_exp(sub.bias[None, :], axis=1)
        outside = np.full(k_all, float(np.exp(log_p_all) @ (1.0 - in_label)))
        mean_log_p = np.broadcast_to(log_p_all[list(cl)], (k_all, len(cl)))
    else:
        m0, s0 = _project(sub, gm.means, gm.covs)
        g0 = np.einsum("kts,ct->ksc", np.linalg.cholesky(s0), sub.wz)  # logits affine in u
        # Logits relative to the first class of the label (the label's sum is then >= 1).
        g0 -= g0[:, :, cl[0] : cl[0] + 1]
        y0 = m0 @ sub.wz.T + sub.bias
        rel = (y0 - y0[:, cl[0] : cl[0] + 1])[:, None, :] + np.matmul(rule.nodes, g0)
        e = np.exp(np.minimum(rel, _MAX_REL_LOGIT))
        norm = e @ np.ones(m)
        p_out = (e @ (1.0 - in_label)) / norm  # (K,n): 1 - P(label) at the points
        outside = p_out @ weights
        # E_k[log P(c|x)] for the label's classes (for screen 2), by the same rule.
        mean_log_p = np.einsum("kns,n->ks", rel[:, :, list(cl)], weights) - (
            np.log(norm) @ weights
        )[:, None]
    kept = outside <= skip_tol
    kept_log_p = np.where(kept, np.log1p(-np.where(kept, outside, 0.0)), -np.inf)

    # Every (mixand, class) pair of the other mixands, as one batch.
    idx = np.flatnonzero(~kept)
    rows_k = np.repeat(idx, len(cl))
    rows_c = np.tile(np.asarray(cl, dtype=np.int64), idx.size)
    n_pairs = rows_k.size + int(kept.sum())
    log_cut = np.log(skip_tol / max(n_pairs, 1))
    log_kept_total = log_sum_exp(np.append((gm.log_w + kept_log_p)[kept], -np.inf), axis=0)
    if rows_k.size == 0:
        empty = np.zeros(0, dtype=np.int64)
        return LabelParts(kept, kept_log_p, np.zeros(0), gm.means[:0], gm.covs[:0], empty)
    mu = gm.means[rows_k]
    sig = gm.covs[rows_k]

    # Screen 2, before any fusion work: drop a pair whose evidence is below skip_tol / n_pairs
    # of the total. Upper bound per pair: P(c|x) <= sigma(y_c - y_c') <= min(1, e^{y_c - y_c'})
    # for every c' != c, whose Gaussian expectation is closed-form; lower bound on the total:
    # Jensen, z_kc >= exp E_k[log P(c|x)] (the expectation by the screen's rule), plus the kept
    # mixands. At most n_pairs pairs fall below the cut, so the dropped mass is at most
    # skip_tol of the total (log evidence error <= skip_tol). The cut is relative to the total,
    # not to the mixand: a prior lying wholly outside the label must keep its small evidence
    # rather than lose every component. Dropping these first also spares VB its slowest rows
    # (priors deep in another class's region).
    log_w_lower = gm.log_w[rows_k] + mean_log_p[~kept].reshape(-1)
    log_total_lower = np.logaddexp(log_sum_exp(log_w_lower, axis=0), log_kept_total)
    log_upper = gm.log_w[rows_k] + _log_evidence_upper(sub, mu, sig, rows_c)
    live = log_upper >= log_total_lower + log_cut
    rows_k, rows_c, mu, sig = rows_k[live], rows_c[live], mu[live], sig[live]
    # VB only supplies the proposal here, so a looser tolerance suffices: on the 135
    # calibration cases tol = 1e-2 left the corrected results' worst errors unchanged and
    # saved ~15% of the sweeps.
    vb = vb_gaussian_batch(mu, sig, model, rows_c, tol=_FUSE_VB_TOL)
    log_z, pm, pc = _corrected(sub, mu, sig, vb, rows_c, "quadrature", None, 0, None)
    log_w = gm.log_w[rows_k] + log_z

    # Final cut with the corrected weights (same budget: each dropped pair < total / n_pairs).
    log_total = np.logaddexp(log_sum_exp(np.append(log_w, -np.inf), axis=0), log_kept_total)
    keep_pair = log_w >= log_total + log_cut
    log_w, pm, pc = log_w[keep_pair], pm[keep_pair], pc[keep_pair]
    return LabelParts(kept, kept_log_p, log_w, pm, pc, rows_k[keep_pair])


def fuse_label(
    gm: GaussianMixture,
    model: Softmax,
    classes: tuple[int, ...],
    *,
    skip_tol: float = 1e-4,
) -> GaussianMixture:
    """Unnormalised posterior of ``gm`` after observing that the class is one of ``classes``.

    ``P(label|x) = sum_{c in classes} P(c|x)`` (a multimodal softmax label, e.g. "not inside" =
    all face classes of a room model), so

        p(x) P(label|x) = sum_k sum_c w_k z_kc N_kc(x),   z_kc = int P(c|x) N(x; mu_k, S_k) dx,

    with ``z_kc`` and the moment-matched ``N_kc`` from :func:`corrected_update` (VBIS). The
    result's ``log_total`` is ``log P(label)`` under the prior (times the prior's total), which
    callers need as the evidence; normalise with ``.normalized()``.

    Work is skipped where it does not matter (``skip_tol``, default 1e-4):

    * a mixand whose mass outside the label, ``E_k[1 - P(label|x)]`` by Gauss-Hermite
      quadrature on the mixand, is at most ``skip_tol`` is kept unchanged, its weight times
      ``E_k[P(label|x)]`` (so observing all classes returns the prior exactly);
    * a fused pair whose weight is below ``skip_tol / n_pairs`` of the total is dropped, which
      bounds the relative error of the evidence by ``skip_tol``.

    The result has at most ``K * len(classes)`` mixands; reduction is left to the caller.
    """
    parts = fuse_label_parts(gm, model, classes, skip_tol)
    keep = parts.kept
    return GaussianMixture(
        np.concatenate([(gm.log_w + parts.kept_log_p)[keep], parts.log_w]),
        np.concatenate([gm.means[keep], parts.means]),
        np.concatenate([gm.covs[keep], parts.covs]),
    )


def fuse_mixture_likelihood(
    gm: GaussianMixture,
    model: Softmax,
    classes: tuple[int, ...],
    floor: float,
    *,
    skip_tol: float = 1e-4,
) -> GaussianMixture:
    """Unnormalised posterior for ``P(o|x) = floor + (1 - floor) P(label|x)``, ``0 <= floor < 1``.

    For an unreliable source (a viewcone that misses, a statement that may be wrong): each
    mixand splits into itself with weight ``w_k floor`` plus its :func:`fuse_label` components
    times ``1 - floor``. A mixand that ``fuse_label`` keeps unchanged is merged with its floor
    copy (same mean and covariance, weight ``w_k (floor + (1 - floor) pbar_k)``), so a label of
    all classes returns the prior itself. ``floor = 0`` gives :func:`fuse_label`.
    """
    if not 0.0 <= floor < 1.0:
        raise ValueError(f"floor must be in [0, 1), got {floor}")
    parts = fuse_label_parts(gm, model, classes, skip_tol)
    log_floor = np.log(floor) if floor > 0.0 else -np.inf
    log_keep = np.log1p(-floor)
    # Untouched copy of every mixand, merged with the kept-unchanged label part where present.
    untouched = np.logaddexp(gm.log_w + log_floor, gm.log_w + log_keep + parts.kept_log_p)
    present = np.isfinite(untouched)
    return GaussianMixture(
        np.concatenate([untouched[present], parts.log_w + log_keep]),
        np.concatenate([gm.means[present], parts.means]),
        np.concatenate([gm.covs[present], parts.covs]),
    )
