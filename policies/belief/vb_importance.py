"""Corrected VB fusion (VBIS): importance weighting with deterministic Gauss-Hermite points.

Sources: N. Ahmed, E. Sample, M. Campbell (2013), "Bayesian multicategorical soft data fusion
for human-robot collaboration", IEEE Trans. Robotics 29(1): the importance-sampling correction
of the variational Bayes update (VBIS). Equations as in docs/equations.md, "Variational Bayes
fusion of softmax x Gaussian"; the defect listed there (uncorrected lower-bound weights) is not
repeated here. Tensor Gauss-Hermite rules use the probabilists' nodes of
``numpy.polynomial.hermite_e``.

Public API (also re-exported by policies.belief.vb_mixture):

* :func:`corrected_update` -- corrected evidence ``log z`` and the moment-matched posterior
  (VBIS with deterministic Gauss-Hermite points, or Monte Carlo with an explicit ``rng``).

The VB bound (policies.belief.vb_gaussian) is loose: 0.6-2.4 nats below the true log evidence for a
5-class room model at steepness 1-10 /m (even a flat likelihood leaves (m-1) log(m/(m-1)), 0.89
nats for m = 5). So the evidence and the posterior moments are corrected by importance
weighting with the VB posterior as the proposal (VBIS), here with deterministic Gauss-Hermite
points instead of random samples, so that results are reproducible. The quadrature runs in the
``r``-dimensional subspace the likelihood depends on and the result is lifted to the full state
exactly (policies.belief.vb_subspace). The rules (``_gh_rule``) and the batch correction
(``_corrected``) are also used by the mixture fusion of policies.belief.vb_mixture.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from policies.belief.softmax import Softmax
from policies.belief.vb_gaussian import VBResult, _check_batch, _check_classes, vb_gaussian_batch
from policies.belief.vb_subspace import IntArray, _inv_logdet, _lift, _project, _Subspace, _subspace
from policies.mixtures.gaussian import FloatArray, log_sum_exp

__all__ = ["corrected_update"]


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
