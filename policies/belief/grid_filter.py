"""Fine-grid Bayes filter over the robber's 2-D position: ground truth for the mixture fusion.

Filter steps on a :class:`policies.belief.grid.GridBelief` (a point-mass / cell-centre
discretisation of the continuous Bayes filter):

* prediction, random walk ``s' = s + w``, ``w ~ N(0, diag(q_x, q_y))``:
  ``p'[j] = sum_i T(j - i) p[i]`` with the kernel ``T`` of variance ``q / h^2`` cells^2 per
  axis, reflected at the arena's edges (the target cannot leave the map);
* update with a likelihood ``L(x)``: ``p'[i] = p[i] L(x_i) / Z``, ``Z = sum_i p[i] L(x_i)``,
  where ``x_i`` is the centre of cell ``i`` and ``Z`` approximates ``integral p(x) L(x) dx``.

and the Hellinger distances that compare a grid with a mixture or with another grid.
Everything is vectorised numpy/scipy; nothing here does I/O or touches global random state.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike
from scipy.ndimage import correlate1d
from scipy.optimize import brentq
from scipy.special import logsumexp

from policies.belief.grid import Grid, GridBelief, check_mask, normalise_log_mass
from policies.mixtures.gaussian import FloatArray, GaussianMixture

# Half-width of the random-walk kernel in standard deviations (plus a few cells for tiny
# sigma). A Gaussian's tail beyond 8 sigma is ~1e-15 of the mass: below roundoff.
_KERNEL_SIGMAS = 8.0
_KERNEL_EXTRA_CELLS = 4


def _process_sigmas_cells(grid: Grid, process_var_m2: float | tuple[float, float]) -> FloatArray:
    """Per-axis kernel standard deviations in cells, ordered like the array axes ``(y, x)``."""
    q = np.asarray(process_var_m2, dtype=float)
    if q.ndim == 0:
        q = np.full(2, float(q))
    if q.shape != (2,):
        raise ValueError(f"process variance must be a float or (q_x, q_y), got {process_var_m2}")
    if not np.all(np.isfinite(q)) or np.any(q < 0):
        raise ValueError(f"process variance must be finite and >= 0, got {process_var_m2}")
    return np.sqrt(q[::-1]) / grid.cell_m


def _sampled_gaussian(width_cells: float, radius: int) -> FloatArray:
    """``k_n ∝ exp(-n^2 / (2 u^2))`` for ``|n| <= radius``, normalised to sum to one."""
    n = np.arange(-radius, radius + 1, dtype=float)
    k = np.exp(-0.5 * (n / width_cells) ** 2)
    return np.asarray(k / k.sum())


def _kernel_variance(k: FloatArray) -> float:
    """``sum_n n^2 k_n`` (cells^2) of a centred, normalised kernel."""
    n = np.arange(k.size, dtype=float) - k.size // 2
    return float(k @ n**2)


def _random_walk_kernel(sigma_cells: float) -> FloatArray:
    """Sampled Gaussian whose variance is exactly ``sigma^2`` cells^2.

    The kernel is ``k_n ∝ exp(-n^2 / (2 u^2))`` (what ``scipy.ndimage.gaussian_filter`` uses,
    but truncated at 8 sigma rather than 4, whose cut-off tail costs 6e-5 of the variance).
    Sampling at cell centres is the midpoint rule for the Chapman-Kolmogorov integral, which
    is spectrally accurate once sigma is about a cell or more; there ``u = sigma`` to 1e-9.
    Below a cell the sampled Gaussian loses most of its variance (sigma = 0.3 cell gives
    0.0077 instead of 0.09 cells^2), so many small prediction steps would freeze the belief;
    choosing ``u`` so the variance is exactly ``sigma^2`` keeps the spread right, because
    variances add under convolution. (The discrete Gaussian ``exp(-t) I_n(t)``, ``t = sigma^2``,
    also has exact variance, but its excess kurtosis ``1/t`` visibly distorts the shape at a
    few cells per sigma, where the sampled Gaussian is accurate to ~1e-8.)
    """
    radius = int(np.ceil(_KERNEL_SIGMAS * sigma_cells)) + _KERNEL_EXTRA_CELLS
    target = sigma_cells * sigma_cells

    def excess(u: float) -> float:
        return _kernel_variance(_sampled_gaussian(u, radius)) - target

    # The variance grows monotonically with u from 0 (u -> 0: a point mass) to above target at
    # u = sigma + 1, so the root is bracketed.
    width = float(brentq(excess, 1e-3, sigma_cells + 1.0, xtol=1e-13, rtol=1e-13))
    return _sampled_gaussian(width, radius)


def _random_walk_mass(mass: FloatArray, sigmas_cells: FloatArray) -> FloatArray:
    """Convolve cell masses with the per-axis random-walk kernel, reflected at the edges.

    ``mode="reflect"`` (scipy's half-sample symmetric extension ``d c b a | a b c d``) places
    the mirror on the outer cell EDGES, i.e. on the arena's walls: by the method of images this
    is the random walk with reflecting walls, mass that would step out is folded back in, and
    the total is conserved exactly (the reflected operator is symmetric with unit row sums, so
    its column sums are one too). ``"mirror"`` would put the mirror on the edge cells' centres
    (half a cell inside the walls), ``"constant"`` would leak mass out of the map, and
    renormalising a leaky result would inflate the interior instead of the cells by the walls.
    """
    out = mass
    for axis, sigma in enumerate(sigmas_cells):
        if sigma > 0:
            kernel = _random_walk_kernel(float(sigma))
            out = correlate1d(out, kernel, axis=axis, mode="reflect")
    # Roundoff can leave -1e-20 where the true mass is 0; a negative mass has no logarithm.
    return np.maximum(out, 0.0)


def predict(
    belief: GridBelief,
    process_var_m2: float | tuple[float, float],
    mask: ArrayLike | None = None,
) -> GridBelief:
    """Random-walk prediction ``s' = s + w``, ``w ~ N(0, diag(q_x, q_y))`` [m^2].

    ``p'[iy, ix] = sum_{jy, jx} T_y(iy - jy) T_x(ix - jx) p[jy, jx]`` with sampled Gaussian
    kernels ``T`` of variance exactly ``q_y / h^2`` and ``q_x / h^2`` cells^2 (also for
    sub-cell noise; see :func:`_random_walk_kernel`), reflected at the arena's walls so no
    mass leaves the map. ``process_var_m2`` is one variance for both axes or ``(q_x, q_y)``.

    If ``mask`` is given, ``p'`` is then zeroed outside it and renormalised: the target is
    conditioned on being in an allowed cell. Interior walls are NOT reflecting: mass that
    diffuses into a wall is dropped (and can hop over a wall thinner than the kernel).
    """
    m = check_mask(belief.grid, mask)
    sig = _process_sigmas_cells(belief.grid, process_var_m2)
    mass = _random_walk_mass(belief.mass, sig)
    if m is not None:
        mass = np.where(m, mass, 0.0)
    with np.errstate(divide="ignore"):  # log 0 = -inf is the intended "impossible cell"
        log_m = np.log(mass)
    return GridBelief(belief.grid, normalise_log_mass(log_m, "predict")[0])


def update(
    belief: GridBelief, likelihood: Callable[[FloatArray], ArrayLike]
) -> tuple[GridBelief, float]:
    """Bayes update with ``L(x)`` evaluated at the cell centres; returns the log evidence.

    ``p'_i = p_i L(x_i) / Z`` with ``Z = sum_i p_i L(x_i)`` ~ ``integral p(x) L(x) dx``
    (midpoint rule), returned as ``log Z``. ``likelihood`` maps centres ``(N, 2)`` in the order
    of :meth:`Grid.points` to ``(N,)`` non-negative values. Raises if ``Z = 0`` (an observation
    the belief rules out). Use :func:`update_log` for likelihoods that underflow.
    """
    lik = np.asarray(likelihood(belief.grid.points()), dtype=float)
    if lik.shape != (belief.grid.size,):
        raise ValueError(f"likelihood must return ({belief.grid.size},) values, got {lik.shape}")
    if np.any(~np.isfinite(lik)) or np.any(lik < 0):
        raise ValueError("likelihood values must be finite and non-negative")
    with np.errstate(divide="ignore"):  # L = 0 is a legitimate "impossible here"
        log_lik = np.log(lik)
    return _update_log_values(belief, log_lik)


def update_log(
    belief: GridBelief, log_likelihood: Callable[[FloatArray], ArrayLike]
) -> tuple[GridBelief, float]:
    """:func:`update` with ``log L(x)`` (e.g. ``Softmax.log_probs``), stable for steep models.

    ``log p'_i = log p_i + log L(x_i) - log Z``, ``log Z = logsumexp_i(log p_i + log L(x_i))``.
    """
    log_lik = np.asarray(log_likelihood(belief.grid.points()), dtype=float)
    if log_lik.shape != (belief.grid.size,):
        raise ValueError(
            f"log_likelihood must return ({belief.grid.size},) values, got {log_lik.shape}"
        )
    if np.any(np.isnan(log_lik)) or np.any(log_lik == np.inf):
        raise ValueError("log-likelihood values must not be NaN or +inf")
    return _update_log_values(belief, log_lik)


def _update_log_values(belief: GridBelief, log_lik: FloatArray) -> tuple[GridBelief, float]:
    log_post = belief.log_p + log_lik.reshape(belief.grid.shape)
    normed, log_z = normalise_log_mass(log_post, "update (zero evidence)")
    return GridBelief(belief.grid, normed), log_z


def _hellinger_from_log_masses(log_p: FloatArray, log_q: FloatArray) -> float:
    """``H = sqrt(1 - BC)``, ``BC = sum_i sqrt(p_i q_i) = sum_i exp((log p_i + log q_i) / 2)``."""
    log_bc = float(logsumexp(0.5 * (log_p + log_q)))
    # BC <= 1 by Cauchy-Schwarz; roundoff can push it a hair above.
    return float(np.sqrt(max(0.0, -np.expm1(min(log_bc, 0.0)))))


def hellinger(belief: GridBelief, gm: GaussianMixture) -> float:
    """Hellinger distance between a grid belief and a 2-D mixture over ``[x, y]``.

    The mixture is discretised on the belief's grid as in :meth:`GridBelief.from_mixture`
    (``q_i ∝ f(x_i) h^2``, renormalised on the grid), then
    ``H^2 = 1 - sum_i sqrt(p_i q_i)``, in ``[0, 1]``: 0 for equal beliefs, 1 for disjoint ones.
    ``q`` is not masked: mixture mass in cells the belief excludes (walls) counts as a
    difference, which is the mixture's error there.
    """
    q = GridBelief.from_mixture(belief.grid, gm)
    return _hellinger_from_log_masses(belief.log_p, q.log_p)


def _resample_by_density(coarse: GridBelief, fine: Grid) -> FloatArray:
    """Log masses on ``fine`` of ``coarse``'s piecewise-constant density, renormalised.

    Each fine cell takes the coarse density of the coarse cell containing its centre, times
    the fine cell area: ``log q_j = log p_{c(j)} - log h_c^2 + log h_f^2``, then normalised.
    When the coarse cell is a whole multiple of the fine one this splits each coarse mass
    evenly over its sub-cells (exact); otherwise the fine cells straddling a coarse edge take
    the value at their centre, an O(h_f / h_c) error confined to those cells.
    """
    cg = coarse.grid
    ix = np.clip(np.floor((fine.xs - cg.min_x) / cg.cell_m).astype(int), 0, cg.nx - 1)
    iy = np.clip(np.floor((fine.ys - cg.min_y) / cg.cell_m).astype(int), 0, cg.ny - 1)
    log_q = coarse.log_p[np.ix_(iy, ix)] + np.log(fine.cell_area_m2 / cg.cell_area_m2)
    return normalise_log_mass(log_q, "resample")[0]


def hellinger_grids(a: GridBelief, b: GridBelief) -> float:
    """Hellinger distance between two grid beliefs over the same bounds.

    If the cell sizes differ, the coarser belief is resampled onto the finer grid by its
    piecewise-constant density (:func:`_resample_by_density`) and ``H^2 = 1 - sum_j
    sqrt(p_j q_j)`` is taken on the fine grid. Even for the same smooth density ``f`` the two
    staircases differ, to first order by ``H^2 ~ J (h_c^2 - h_f^2) / 96`` with the Fisher
    information ``J = E_f |grad log f|^2`` [1/m^2]: compare results against that floor.
    """
    if not a.grid.same_bounds(b.grid):
        raise ValueError(f"hellinger_grids needs grids over the same bounds: {a.grid}, {b.grid}")
    if a.grid.shape == b.grid.shape:
        return _hellinger_from_log_masses(a.log_p, b.log_p)
    fine, coarse = (a, b) if a.grid.cell_m < b.grid.cell_m else (b, a)
    return _hellinger_from_log_masses(fine.log_p, _resample_by_density(coarse, fine.grid))
