"""Variational Bayes (VB) update of a softmax likelihood times a Gaussian prior, batched.

Sources: N. Ahmed, E. Sample, M. Campbell (2013), "Bayesian multicategorical soft data fusion
for human-robot collaboration", IEEE Trans. Robotics 29(1): the variational Bayes (VB) update
for a softmax likelihood and a Gaussian prior; G. Bouchard (2007), "Efficient bounds for the
softmax function", and T. Jaakkola, M. Jordan (2000) for the two bounds it combines;
R. Varadhan, C. Roland (2008), Scand. J. Statistics 35(2), for the SQUAREM acceleration.
Equations as in docs/equations.md, "Variational Bayes fusion of softmax x Gaussian"; the defect
listed in its "Known defects of the original implementation" (a KL term missing ``-n/2``) is
not repeated here.

Public API (also re-exported by policies.belief.vb_mixture):

* :func:`vb_gaussian_batch` -- the VB update for a batch of Gaussian priors (evidence lower
  bound with the full KL term, VB posterior), vectorised, SQUAREM-accelerated.
* :class:`VBResult` -- its result.
* :func:`vb_lambda` -- ``lambda(xi)``.

Notation: a prior ``N(x; mu, S)`` over ``x`` in R^n, an ``m``-class softmax with rows ``w_c``,
``b_c``, logits ``y_c = w_c.x + b_c``, observed class ``j``, and

    lambda(xi) = (sigma(xi) - 1/2) / (2 xi) = tanh(xi/2) / (4 xi),   lambda(0) = 1/8.

Bouchard's bound ``log sum_c e^{y_c} <= alpha + sum_c log(1 + e^{y_c - alpha})`` followed by the
Jaakkola-Jordan bound on each ``log(1 + e^t)`` gives a quadratic lower bound on ``log P(j|x)``,
hence a Gaussian approximate posterior ``N(mu_hat, S_hat)`` and a lower bound
``log C_hat <= log P(j) = log int P(j|x) N(x; mu, S) dx``. The bound is loose;
policies.belief.vb_importance corrects it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from policies.belief.softmax import Softmax
from policies.belief.vb_subspace import IntArray, _inv_logdet, _lift, _subspace
from policies.mixtures.gaussian import FloatArray

__all__ = ["VBResult", "vb_gaussian_batch", "vb_lambda"]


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
