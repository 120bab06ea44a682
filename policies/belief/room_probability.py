"""Room probabilities of a 2-D robber belief: the paper's hard assignment and the exact mass.

Hard assignment (paper, "Belief Updates"): each mixand goes to the room holding its mean and
the room's probability is the sum of those weights. Exact mass: ``P(room) = sum_k w_k
integral_room N(x; mu_k, Sigma_k) dx``, computed by one-dimensional quadrature of the
conditional Gaussian over the room's vertical extent (below).
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.special import ndtr, ndtri

from maps.model import Map
from policies.mixtures.gaussian import FloatArray, GaussianMixture

# Gauss-Legendre nodes on [0, 1]: 24 nodes integrate the smooth integrand below to ~1e-10.
_GL_T, _GL_W = np.polynomial.legendre.leggauss(24)
_GL_T = 0.5 * (_GL_T + 1.0)
_GL_W = 0.5 * _GL_W


def hard_assignment(belief: GaussianMixture, world: Map) -> dict[str, float]:
    """Sum of normalised weights of the mixands whose mean lies in each room."""
    w = np.exp(belief.log_w - belief.log_total)
    out = {r.name: 0.0 for r in world.rooms}
    for weight, mean in zip(w, belief.means, strict=True):
        room = world.room_at(float(mean[0]), float(mean[1]))
        if room is not None:
            out[room] += float(weight)
    return out


def _vertical_extent(poly: FloatArray, xs: FloatArray) -> tuple[FloatArray, FloatArray]:
    """For a convex polygon, the interval ``[lo(x), hi(x)]`` of y on the vertical line at x."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    lo = np.full(xs.shape, np.inf)
    hi = np.full(xs.shape, -np.inf)
    for (x0, y0), (x1, y1) in zip(a, b, strict=True):
        if abs(x1 - x0) < 1e-12:
            inside = np.abs(xs - x0) < 1e-12
            lo = np.where(inside, np.minimum(lo, min(y0, y1)), lo)
            hi = np.where(inside, np.maximum(hi, max(y0, y1)), hi)
            continue
        t = (xs - x0) / (x1 - x0)
        on = (t >= -1e-12) & (t <= 1 + 1e-12)
        y = y0 + t * (y1 - y0)
        lo = np.where(on, np.minimum(lo, y), lo)
        hi = np.where(on, np.maximum(hi, y), hi)
    return lo, np.maximum(hi, lo)


def polygon_mass(means: FloatArray, covs: FloatArray, poly: FloatArray) -> FloatArray:
    """``integral_poly N(x; mu_k, Sigma_k) dx`` for each mixand ``k`` of a 2-D mixture.

    Write ``x = mu_x + s_x z``; then ``P = integral N(x) [Phi((hi(x) - m(x))/s) -
    Phi((lo(x) - m(x))/s)] dx`` with the conditional ``y | x ~ N(m(x), s^2)``,
    ``m(x) = mu_y + (S_xy / S_xx)(x - mu_x)``, ``s^2 = S_yy - S_xy^2 / S_xx``. Substituting
    ``u = Phi((x - mu_x)/s_x)`` turns it into an integral over ``u`` of a bounded function,
    integrated piecewise between the polygon's vertex abscissae by Gauss-Legendre.
    """
    mx, my = means[:, 0], means[:, 1]
    sxx, sxy, syy = covs[:, 0, 0], covs[:, 0, 1], covs[:, 1, 1]
    sx = np.sqrt(sxx)
    s_cond = np.sqrt(np.maximum(syy - sxy * sxy / sxx, 1e-300))
    breaks = np.unique(poly[:, 0])
    total = np.zeros(len(means))
    for x0, x1 in itertools.pairwise(breaks):
        u0 = ndtr((x0 - mx) / sx)
        u1 = ndtr((x1 - mx) / sx)
        u = u0[:, None] + (u1 - u0)[:, None] * _GL_T[None, :]
        u = np.clip(u, 1e-300, 1 - 1e-16)
        x = mx[:, None] + sx[:, None] * ndtri(u)
        x = np.clip(x, x0, x1)
        lo, hi = _vertical_extent(poly, x)
        m = my[:, None] + (sxy / sxx)[:, None] * (x - mx[:, None])
        inner = ndtr((hi - m) / s_cond[:, None]) - ndtr((lo - m) / s_cond[:, None])
        total += (u1 - u0) * (inner @ _GL_W)
    return total


def exact_mass(belief: GaussianMixture, world: Map) -> dict[str, float]:
    """Probability mass of the normalised belief inside each room (mass outside every room,
    e.g. in the thickness of walls or beyond the bounds, is not assigned)."""
    w = np.exp(belief.log_w - belief.log_total)
    return {
        r.name: float(w @ polygon_mass(belief.means, belief.covs, np.asarray(r.polygon_xy, float)))
        for r in world.rooms
    }


def total_variation(p: dict[str, float], q: dict[str, float]) -> float:
    """``TV(p, q) = 1/2 sum_r |p_r - q_r|`` over the union of rooms."""
    keys = set(p) | set(q)
    return 0.5 * sum(abs(p.get(k, 0.0) - q.get(k, 0.0)) for k in keys)
