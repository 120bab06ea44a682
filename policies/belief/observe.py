"""Bayes' rule for one observation on a Gaussian-mixture belief, without needless mixands.

A negative observation ("no detection", "not in the kitchen") has a likelihood
``P(o|x) = floor + (1 - floor) P(L|x)`` whose label ``L`` holds all classes but a few (the
complement ``C``, usually the single class "inside"). Fusing it class by class splits every
mixand into ``1 + |L|`` pieces (the floor copy and one per face class), which the reduction
then has to merge back: most of the cost of a step and none of its information. Written
through the complement instead,

    P(o|x) = 1 - q P(C|x),      q = 1 - floor,

each mixand's posterior is its prior with a dent,

    w N(x; mu, S) (1 - q P(C|x)) = w [N(x; mu, S) - q z_C N_C(x)],

where ``z_C = E[P(C|x)]`` and ``N_C`` (the moment-matched ``p(x|C)``) come, for 2-D beliefs,
from a 12 x 12 Gauss-Hermite rule on each prior mixand (``_dent_moments_2d``), and otherwise
from the VB fusion with corrected weights (policies.belief.vb_mixture). Its exact first two
moments are

    W = w (1 - d),  m = (mu - d mu_C) / (1 - d),
    P = (S + mu mu^T - d (S_C + mu_C mu_C^T)) / (1 - d) - m m^T,    d = q z_C,

so a shallow dent (``d <= collapse_tol``) is one Gaussian with those moments: the same answer
as splitting and then merging the pieces of that mixand (Runnalls' merge keeps exactly these
moments), at the cost of fusing one class instead of ``|L|``. A deep dent (the mixand largely
inside the region) keeps the split, whose pieces carry the shape the moments cannot.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from policies.belief.observation_models import Likelihood
from policies.belief.softmax import Softmax
from policies.belief.vb_mixture import fuse_label_parts, fuse_mixture_likelihood
from policies.mixtures.gaussian import FloatArray, GaussianMixture

DEFAULT_COLLAPSE_TOL = 0.3
DEFAULT_SKIP_TOL = 1e-4


# Gauss-Hermite points per axis for the dent moments of a 2-D mixand (below). They only enter
# through d = q z_C <= collapse_tol, so their relative error is scaled down by d.
_DENT_ORDER = 12


@lru_cache(maxsize=4)
def _gh2(order: int) -> tuple[FloatArray, FloatArray]:
    """Tensor Gauss-Hermite rule for ``N(0, I_2)``: points ``(n, 2)``, weights ``(n,)``."""
    x, w = np.polynomial.hermite_e.hermegauss(order)
    w = w / w.sum()
    u = np.stack(np.meshgrid(x, x, indexing="ij"), axis=-1).reshape(-1, 2)
    ww = np.outer(w, w).ravel()
    u.setflags(write=False)
    ww.setflags(write=False)
    return u, ww


def _dent_moments_2d(
    gm: GaussianMixture, model: Softmax, comp: tuple[int, ...]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``z_C = E_k[P(C|x)]``, ``E_k[x P(C|x)]``, ``E_k[x x^T P(C|x)]`` per mixand, by a
    Gauss-Hermite rule on each prior ``N(mu_k, S_k)`` (points ``mu_k + L_k u_i``)."""
    u, ww = _gh2(_DENT_ORDER)
    chol = np.linalg.cholesky(gm.covs)  # (K,2,2)
    pts = gm.means[:, None, :] + np.matmul(u, np.swapaxes(chol, 1, 2))  # (K,n,2)
    logits = pts @ model.weights.T + model.biases  # (K,n,m)
    logits -= logits.max(axis=-1, keepdims=True)
    e = np.exp(logits)
    p_c = e[..., list(comp)].sum(axis=-1) / e.sum(axis=-1)  # (K,n)
    wp = p_c * ww
    z = wp.sum(axis=1)
    first = np.matmul(wp[:, None, :], pts)[:, 0]
    second = np.matmul(np.swapaxes(pts * wp[:, :, None], 1, 2), pts)
    return z, first, second


def _complement_bound(gm: GaussianMixture, model: Softmax, comp: tuple[int, ...]) -> FloatArray:
    """Upper bound on ``z_C = E_k[P(C|x)]`` per mixand, closed form.

    ``P(c|x) <= e^{-(y_c' - y_c)}`` for any other class ``c'``; with ``t = y_c' - y_c ~
    N(a, s^2)`` under the mixand, ``E[e^{-t}] = e^{-a + s^2/2}`` (the Gaussian's moment
    generating function). The tightest ``c'`` per ``c``, summed over ``c`` in ``C``.
    """
    w, b = model.weights, model.biases
    cc = list(comp)
    dw = w[None, :, :] - w[cc][:, None, :]  # (|C|, m, d): w_c' - w_c
    db = b[None, :] - b[cc][:, None]  # (|C|, m)
    a = np.einsum("cmd,kd->kcm", dw, gm.means) + db  # (K, |C|, m)
    s2 = np.einsum("cmd,kde,cme->kcm", dw, gm.covs, dw)
    log_bound = -a + 0.5 * s2
    log_bound[:, np.arange(len(cc)), cc] = np.inf  # c' = c is no competitor
    return np.asarray(np.exp(np.minimum(log_bound.min(axis=2), 0.0)).sum(axis=1))


def _pd(covs: FloatArray) -> np.ndarray:
    """Rows whose symmetric matrix is positive definite (eigenvalues above a relative floor)."""
    eig = np.linalg.eigvalsh(covs)
    return np.asarray(eig[:, 0] > 1e-12 * np.maximum(eig[:, -1], 1e-300))


def _dent_moments_vb(
    gm: GaussianMixture, model: Softmax, comp: tuple[int, ...], skip_tol: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The same three moments from the VB fusion with corrected weights (any dimension)."""
    parts = fuse_label_parts(gm, model, comp, skip_tol)
    # A kept parent lies inside C (outside mass <= skip_tol): its C-part is the prior itself.
    z = np.where(parts.kept, np.exp(parts.kept_log_p), 0.0)
    first = z[:, None] * gm.means
    second = z[:, None, None] * (gm.covs + gm.means[:, :, None] * gm.means[:, None, :])
    if parts.parent.size:
        zi = np.exp(parts.log_w - gm.log_w[parts.parent])
        np.add.at(z, parts.parent, zi)
        np.add.at(first, parts.parent, zi[:, None] * parts.means)
        raw2 = parts.covs + parts.means[:, :, None] * parts.means[:, None, :]
        np.add.at(second, parts.parent, zi[:, None, None] * raw2)
    return z, first, second


def update(
    gm: GaussianMixture,
    likelihood: Likelihood,
    *,
    collapse_tol: float = DEFAULT_COLLAPSE_TOL,
    skip_tol: float = DEFAULT_SKIP_TOL,
) -> GaussianMixture:
    """Unnormalised posterior ``p(x) P(o|x)``; its total is the evidence times the prior's total.

    Labels with at least as many classes outside as inside go class by class
    (``fuse_mixture_likelihood``); the others through the complement, as in the module's
    docstring. ``collapse_tol = 0`` never collapses (the exact class-by-class split).
    """
    if not 0.0 <= collapse_tol < 1.0:
        raise ValueError(f"collapse_tol must be in [0, 1), got {collapse_tol}")
    model, label, floor = likelihood.model, likelihood.classes, likelihood.floor
    comp = tuple(c for c in range(model.n_classes) if c not in set(label))
    if not comp:
        return gm  # the label holds every class: P(o|x) = 1
    if len(comp) >= len(label) or collapse_tol == 0.0:
        return fuse_mixture_likelihood(gm, model, label, floor, skip_tol=skip_tol)

    q = 1.0 - floor
    # Mixands the region cannot reach (dent below skip_tol for certain) stay as they are.
    near = q * _complement_bound(gm, model, comp) > skip_tol
    if not near.any():
        return gm
    far = None
    if (~near).any():
        far = GaussianMixture(gm.log_w[~near], gm.means[~near], gm.covs[~near])
    gm = GaussianMixture(gm.log_w[near], gm.means[near], gm.covs[near])
    if gm.dim == 2:
        z, first, second = _dent_moments_2d(gm, model, comp)
    else:
        z, first, second = _dent_moments_vb(gm, model, comp, skip_tol)
    z = np.minimum(z, 1.0)
    dent = q * z
    rest = 1.0 - dent
    shallow = dent <= collapse_tol
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = (gm.means - q * first) / rest[:, None]
        raw = gm.covs + gm.means[:, :, None] * gm.means[:, None, :]
        cov = (raw - q * second) / rest[:, None, None] - mean[:, :, None] * mean[:, None, :]
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    idx = np.flatnonzero(shallow)
    if idx.size:
        # A dent so small it leaves the prior as it was needs no moment arithmetic (and must
        # not pick up its rounding); otherwise the moments must give a proper covariance.
        ok = _pd(cov[idx])
        shallow[idx[~ok]] = False
    deep = ~shallow
    with np.errstate(divide="ignore"):
        log_rest = np.log(np.maximum(rest, 0.0))
    out_log_w = [gm.log_w[shallow] + log_rest[shallow]]
    out_means = [np.where((dent[shallow] > 0)[:, None], mean[shallow], gm.means[shallow])]
    out_covs = [np.where((dent[shallow] > 0)[:, None, None], cov[shallow], gm.covs[shallow])]
    if deep.any():
        sub = GaussianMixture(gm.log_w[deep], gm.means[deep], gm.covs[deep])
        split = fuse_mixture_likelihood(sub, model, label, floor, skip_tol=skip_tol)
        out_log_w.append(split.log_w)
        out_means.append(split.means)
        out_covs.append(split.covs)
    if far is not None:
        out_log_w.append(far.log_w)
        out_means.append(far.means)
        out_covs.append(far.covs)
    log_w = np.concatenate(out_log_w)
    live = np.isfinite(log_w)
    if not live.any():
        raise ValueError(f"{likelihood.description}: impossible under the belief (zero evidence)")
    return GaussianMixture(
        log_w[live], np.concatenate(out_means)[live], np.concatenate(out_covs)[live]
    )


__all__ = ["DEFAULT_COLLAPSE_TOL", "update"]
