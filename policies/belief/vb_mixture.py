"""Fusion of softmax labels with Gaussian-mixture priors: corrected VB for each mixand.

Sources: N. Ahmed, E. Sample, M. Campbell (2013), "Bayesian multicategorical soft data fusion
for human-robot collaboration", IEEE Trans. Robotics 29(1); docs/equations.md, "Mixture priors"
(a GM prior is fused per mixand, with corrected weights, skipping
mixands already almost entirely inside the observed class). Each (mixand, class) pair goes
through the VB update of policies.belief.vb_gaussian and its correction (VBIS with Gauss-Hermite
points)
of policies.belief.vb_importance.

Public API:

* :func:`fuse_label` -- a Gaussian-mixture prior times ``P(label|x)`` for a label made of one or
  more classes (unnormalised: its total is the evidence).
* :func:`fuse_mixture_likelihood` -- the same for ``floor + (1 - floor) P(label|x)``.
* :func:`fuse_label_parts` and :class:`LabelParts` -- the kept and fused parts both use.

Re-exported, for callers that import them from here: :func:`vb_gaussian_batch`,
:class:`VBResult` and :func:`vb_lambda` (policies.belief.vb_gaussian), :func:`corrected_update`
(policies.belief.vb_importance).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.special import log_ndtr

from policies.belief.softmax import Softmax
from policies.belief.vb_gaussian import VBResult, vb_gaussian_batch, vb_lambda
from policies.belief.vb_importance import _MAX_REL_LOGIT, _corrected, _gh_rule, corrected_update
from policies.belief.vb_subspace import IntArray, _project, _Subspace, _subspace
from policies.mixtures.gaussian import FloatArray, GaussianMixture, log_sum_exp

__all__ = [
    "LabelParts",
    "VBResult",
    "corrected_update",
    "fuse_label",
    "fuse_label_parts",
    "fuse_mixture_likelihood",
    "vb_gaussian_batch",
    "vb_lambda",
]


# --------------------------------------------------------------------------------------------
# Gaussian-mixture fusion
# --------------------------------------------------------------------------------------------

_SCREEN_ORDER = {0: 1, 1: 16, 2: 10, 3: 6}  # rule on the prior for the "inside" screen
_FUSE_VB_TOL = 1e-2  # VB tolerance inside fuse_label (see fuse_label_parts)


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
    """The pieces of ``p(x) P(label|x)`` per prior mixand (see :func:`fuse_label`): mixands
    kept unchanged with their mean label probability, and the fused (mixand, class) pairs,
    ``w_k z_kc N_kc``, with the index of the mixand each came from."""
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
