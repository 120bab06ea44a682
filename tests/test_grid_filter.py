"""Tests of the fine-grid Bayes filter (policies.belief.grid_filter), the mixture fusion's ground
truth.

Tolerances come from the discretisation and are stated per test. Two facts recur:

* Cell-centre sums of a smooth density are the midpoint rule, whose error for a Gaussian of
  standard deviation ``s`` on cells of side ``h`` is of order ``exp(-2 pi^2 s^2 / h^2)``
  (Poisson summation): negligible (< 1e-30) once ``s >= 2 h``. What is left is the mass
  beyond the arena's walls, kept below ~1e-12 by putting beliefs >= 7 sigma from every wall.
* The random-walk kernel's variance is exactly ``q / h^2`` cells^2 by construction, up to the
  8-sigma truncation (~1e-15) and roundoff.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.special import expit

import policies.mixtures.gaussian as gmm
from policies.belief.grid import Grid, GridBelief, log_density_at, moments, region_mass
from policies.belief.grid_filter import (
    _random_walk_mass,
    hellinger,
    hellinger_grids,
    predict,
    update,
    update_log,
)
from policies.belief.softmax import from_halfplanes, halfplanes

ARENA = (0.0, 0.0, 10.0, 5.0)  # the 10 m x 5 m benchmark arena


def arena(cell_m: float) -> Grid:
    return Grid(*ARENA, cell_m=cell_m)


def point_mass(grid: Grid, iy: int, ix: int) -> GridBelief:
    lp = np.full(grid.shape, -np.inf)
    lp[iy, ix] = 0.0
    return GridBelief(grid, lp)


# --- geometry -------------------------------------------------------------------------------


def test_grid_geometry_and_point_order() -> None:
    g = Grid(-1.0, 2.0, 1.0, 3.0, 0.25)
    assert g.shape == (4, 8) and g.size == 32
    np.testing.assert_allclose(g.xs, -1.0 + 0.125 + 0.25 * np.arange(8))
    np.testing.assert_allclose(g.ys, 2.0 + 0.125 + 0.25 * np.arange(4))
    assert g.cell_area_m2 == pytest.approx(0.0625)
    pts = g.points()
    assert pts.shape == (32, 2)
    # Row-major, y rows and x columns: point iy * nx + ix is (xs[ix], ys[iy]).
    iy, ix = 3, 5
    np.testing.assert_allclose(pts[iy * g.nx + ix], [g.xs[ix], g.ys[iy]])
    mask = g.mask_where(lambda p: p[:, 0] > 0.0)
    assert mask.shape == g.shape and mask[:, 4:].all() and not mask[:, :4].any()
    assert g.cell_index([g.xs[ix], g.ys[iy]]) == (iy, ix)
    assert g.cell_index([1.0, 3.0]) == (3, 7)  # the upper walls belong to the last cell
    assert g.cell_index([1.01, 2.5]) is None


def test_grid_rejects_fractional_cells() -> None:
    with pytest.raises(ValueError, match="whole number"):
        Grid(0.0, 0.0, 10.0, 5.0, 0.3)
    Grid(0.0, 0.0, 0.3, 0.7, 0.1)  # 0.3 / 0.1 is 2.9999999999999996 in binary: still fine


def test_belief_must_be_normalised_and_mixture_2d() -> None:
    g = arena(0.5)
    with pytest.raises(ValueError, match="normalised"):
        GridBelief(g, np.zeros(g.shape))
    b = GridBelief.from_log_mass(g, np.zeros(g.shape))
    assert np.allclose(b.mass, 1.0 / g.size)
    four_d = gmm.gaussian(np.zeros(4), np.eye(4))
    with pytest.raises(ValueError, match="2-D"):
        GridBelief.from_mixture(g, four_d)
    # The documented route: take the robber's [x, y] marginal first.
    GridBelief.from_mixture(g, gmm.marginal(gmm.gaussian([0, 0, 5, 2.5], np.eye(4)), [2, 3]))


# --- constructors ---------------------------------------------------------------------------


def test_uniform_is_uniform() -> None:
    g = arena(0.1)
    b = GridBelief.uniform(g)
    np.testing.assert_allclose(b.mass, 1.0 / g.size, rtol=1e-12)
    np.testing.assert_allclose(b.density, 1.0 / 50.0, rtol=1e-12)  # 1 / (10 m * 5 m)
    mask = g.mask_where(lambda p: (p[:, 0] < 4.0) & (p[:, 1] > 1.0))
    bm = GridBelief.uniform(g, mask)
    assert np.all(bm.mass[~mask] == 0.0)
    np.testing.assert_allclose(bm.mass[mask], 1.0 / mask.sum(), rtol=1e-12)
    assert region_mass(bm, mask) == pytest.approx(1.0, abs=1e-12)
    with pytest.raises(ValueError, match="no cell"):
        GridBelief.uniform(g, np.zeros(g.shape, dtype=bool))


MIX = gmm.from_weights(
    [0.5, 0.3, 0.2],
    [[4.0, 2.5], [5.5, 2.2], [6.0, 2.8]],
    [
        [[0.09, 0.03], [0.03, 0.06]],
        [[0.06, -0.02], [-0.02, 0.05]],
        [[0.04, 0.0], [0.0, 0.08]],
    ],
)


@pytest.mark.parametrize("cell_m", [0.1, 0.05])
def test_from_mixture_moments_match_mixture(cell_m: float) -> None:
    # Smallest mixand std ~0.19 m >= 1.8 h, so the midpoint-rule alias error is
    # ~exp(-2 pi^2 1.8^2) ~ 1e-28; every mixand is >= 7 std from the walls (tails < 1e-12).
    # Left: roundoff. Tolerance 1e-9 m (mean) and 1e-9 m^2 (covariance).
    b = GridBelief.from_mixture(arena(cell_m), MIX)
    mu, cov = moments(b)
    mu_ref, cov_ref = gmm.moments(MIX)
    np.testing.assert_allclose(mu, mu_ref, atol=1e-9)
    np.testing.assert_allclose(cov, cov_ref, atol=1e-9)


def test_from_mixture_density_and_log_density_at() -> None:
    g = arena(0.05)
    b = GridBelief.from_mixture(g, MIX)
    ix, iy = 90, 50
    xy = np.array([g.xs[ix], g.ys[iy]])
    # Renormalising on the grid changes the density by the mass off the grid (< 1e-12).
    assert log_density_at(b, xy) == pytest.approx(float(gmm.log_density(MIX, xy)[0]), abs=1e-9)
    assert log_density_at(b, xy + 0.02) == log_density_at(b, xy)  # same cell
    assert log_density_at(b, [-0.1, 2.0]) == -np.inf
    assert log_density_at(b, [10.0, 5.0]) == pytest.approx(b.log_p[-1, -1] - np.log(0.0025))


# --- prediction -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("cell_m", "q"),
    [
        (0.1, (0.09, 0.01)),  # sigma 3 and 1 cells, different per axis (checks x/y order)
        (0.1, 0.0009),  # sigma 0.3 cell: a plain sampled Gaussian keeps only 9% of q
        (0.05, (0.04, 0.16)),
    ],
)
def test_predict_point_mass_matches_kernel_variance(
    cell_m: float, q: float | tuple[float, float]
) -> None:
    # The kernel variance is q / h^2 exactly by construction; the walls are >= 6 sigma away
    # from the middle cell, where reflection moves < 1e-9 of the mass. Tolerance 1e-8 relative.
    g = arena(cell_m)
    iy, ix = g.ny // 2, g.nx // 2
    out = predict(point_mass(g, iy, ix), q)
    mu, cov = moments(out)
    qx, qy = (q, q) if isinstance(q, float) else q
    np.testing.assert_allclose(mu, [g.xs[ix], g.ys[iy]], atol=1e-10)
    np.testing.assert_allclose(np.diag(cov), [qx, qy], rtol=1e-8)
    assert abs(cov[0, 1]) < 1e-12


def test_predict_variances_add_over_small_steps() -> None:
    # 50 steps of sigma = 0.2 cell must spread like one step of 50 q: the point of matching
    # the kernel variance (a plain sampled Gaussian would give ~1e-11 of it here).
    g = arena(0.1)
    b = point_mass(g, g.ny // 2, g.nx // 2)
    for _ in range(50):
        b = predict(b, 0.0004)
    _, cov = moments(b)
    np.testing.assert_allclose(np.diag(cov), [0.02, 0.02], rtol=1e-8)


def test_predict_matches_mixture_prediction() -> None:
    # Chapman-Kolmogorov on the grid vs the exact mixture prediction (covariances + Q), far
    # from the walls: the kernel (sigma_y 1.4 cells) and the prior (smallest std 1.6 cells)
    # keep the midpoint-rule error below ~exp(-2 pi^2 1.4^2) ~ 1e-17, so the Hellinger
    # distance is set by the > 7 sigma tails at the walls and by roundoff; tolerance 1e-6.
    g = arena(0.1)
    q = np.diag([0.05, 0.02])
    prior = gmm.from_weights(
        [0.6, 0.4],
        [[4.5, 2.5], [5.5, 2.4]],
        [[[0.06, 0.0], [0.0, 0.06]], [[0.05, 0.02], [0.02, 0.04]]],
    )
    grid_pred = predict(GridBelief.from_mixture(g, prior), (0.05, 0.02))
    exact = gmm.predict(prior, np.eye(2), np.zeros(2), q)
    assert hellinger(grid_pred, exact) < 1e-6


@settings(max_examples=40, deadline=None)
@given(
    iy=st.integers(0, 11),
    ix=st.integers(0, 19),
    qx=st.floats(0.0, 2.0),
    qy=st.floats(1e-6, 2.0),
)
def test_random_walk_conserves_mass(iy: int, ix: int, qx: float, qy: float) -> None:
    # Before any renormalisation: a point mass anywhere (corners included) keeps total mass
    # one, to roundoff, even when the kernel is wider than the arena (sigma up to 14 cells).
    g = Grid(0.0, 0.0, 2.0, 1.2, 0.1)
    mass = np.zeros(g.shape)
    mass[iy, ix] = 1.0
    out = _random_walk_mass(mass, np.sqrt([qy, qx]) / g.cell_m)
    assert out.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.all(out >= 0.0)


def test_predict_reflects_at_the_walls() -> None:
    # Method of images: inside the arena [0, 4] x [0, 2], a walk started next to the wall
    # x = 0 equals the free walk on the wider [-4, 4] x [0, 2] folded at x = 0. The far walls
    # x = +-4 are > 12 sigma away. Tolerance: roundoff (1e-14 on masses <= 1).
    h = 0.1
    small = Grid(0.0, 0.0, 4.0, 2.0, h)
    wide = Grid(-4.0, 0.0, 4.0, 2.0, h)
    q = (0.09, 0.04)
    iy, ix = 3, 1  # near the corner (0, 0): both the x and the y walls matter
    got = predict(point_mass(small, iy, ix), q).mass
    free = predict(point_mass(wide, iy, 40 + ix), q).mass  # wide column 40 starts at x = 0
    folded = free[:, 40:] + free[:, 39::-1]  # x and its mirror image -x
    np.testing.assert_allclose(got, folded, atol=1e-14)
    assert got.sum() == pytest.approx(1.0, abs=1e-12)


def test_predict_keeps_uniform_and_respects_mask() -> None:
    g = arena(0.1)
    # Reflecting walls leave the uniform belief where it is (no mass leaks out at the edges).
    np.testing.assert_allclose(predict(GridBelief.uniform(g), 0.5).mass, 1.0 / g.size, rtol=1e-9)
    rooms = g.mask_where(lambda p: (p[:, 0] < 4.0) | (p[:, 0] > 4.5))  # a 0.5 m thick wall
    b = GridBelief.from_mixture(g, gmm.gaussian([3.5, 2.5], np.eye(2) * 0.04), rooms)
    out = predict(b, 0.1, mask=rooms)
    assert np.all(out.mass[~rooms] == 0.0)
    assert out.mass.sum() == pytest.approx(1.0, abs=1e-12)
    assert region_mass(out, rooms) == pytest.approx(1.0, abs=1e-12)


# --- update ---------------------------------------------------------------------------------


def test_update_with_constant_likelihood_changes_nothing() -> None:
    b = GridBelief.from_mixture(arena(0.1), MIX)
    post, log_z = update(b, lambda pts: np.full(pts.shape[0], 0.37))
    np.testing.assert_allclose(post.log_p, b.log_p, atol=1e-12)
    assert log_z == pytest.approx(np.log(0.37), abs=1e-12)
    with pytest.raises(ValueError, match="zero evidence"):
        update(b, lambda pts: np.zeros(pts.shape[0]))


def _tilted_moments_1d(m: float, v: float, f: object) -> tuple[float, float, float]:
    """``Z = E[f(s)]``, ``E[s | f]``, ``Var[s | f]`` for ``s ~ N(m, v)`` by adaptive quadrature."""
    assert callable(f)
    sd = np.sqrt(v)

    def phi(s: float) -> float:
        return float(np.exp(-0.5 * (s - m) ** 2 / v) / np.sqrt(2 * np.pi * v))

    lo, hi = m - 12 * sd, m + 12 * sd
    z = quad(lambda s: phi(s) * f(s), lo, hi, epsabs=1e-14, epsrel=1e-12, limit=200)[0]
    e1 = quad(lambda s: s * phi(s) * f(s), lo, hi, epsabs=1e-14, epsrel=1e-12, limit=200)[0] / z
    e2 = quad(lambda s: s * s * phi(s) * f(s), lo, hi, epsabs=1e-14, epsrel=1e-12, limit=200)[0]
    return z, e1, e2 / z - e1 * e1


def test_update_halfplane_softmax_against_quadrature() -> None:
    # Prior N(mu, P); 2-class softmax of the half-plane n.x + o <= 0 with steepness k, label
    # "inside": L(x) = 1 / (1 + exp(k s)), s = n.x + o ~ N(n.mu + o, n^T P n). Conditioning on
    # s is exact for a Gaussian: E[x|D] = mu + P n (E[s|D] - m) / v and
    # Cov[x|D] = P - P n n^T P / v + P n n^T P Var[s|D] / v^2; the 1-D moments of s come from
    # quadrature. Grid error: the integrand's length scales (prior std >= 0.2 m, logistic
    # 1/k = 0.33 m) are >= 4 cells, so the midpoint rule is exact to < 1e-12; prior >= 8 std from
    # the walls. Tolerances 1e-8.
    mu = np.array([5.0, 2.5])
    p = np.array([[0.09, 0.03], [0.03, 0.06]])
    normal = np.array([1.0, 1.0]) / np.sqrt(2.0)
    offset = -float(normal @ [5.2, 2.4])  # the face passes near the prior mean
    k = 3.0
    sm = from_halfplanes(normal[None, :], [offset], k, ("outside",))
    b = GridBelief.from_mixture(arena(0.05), gmm.gaussian(mu, p))

    post, log_z = update(b, lambda pts: sm.probs(pts)[:, 0])
    post_log, log_z_log = update_log(b, lambda pts: sm.log_probs(pts)[:, 0])
    np.testing.assert_allclose(post.log_p, post_log.log_p, atol=1e-10)
    assert log_z == pytest.approx(log_z_log, abs=1e-12)

    m, v = float(normal @ mu + offset), float(normal @ p @ normal)
    z, es, vs = _tilted_moments_1d(m, v, lambda s: float(expit(-k * s)))
    pn = p @ normal
    mean_ref = mu + pn * (es - m) / v
    cov_ref = p - np.outer(pn, pn) / v + np.outer(pn, pn) * vs / v**2
    mean, cov = moments(post)
    assert log_z == pytest.approx(np.log(z), abs=1e-8)
    np.testing.assert_allclose(mean, mean_ref, atol=1e-8)
    np.testing.assert_allclose(cov, cov_ref, atol=1e-8)


def test_update_polygon_softmax_against_monte_carlo() -> None:
    # A triangle softmax (4 classes, label "inside") on a 2-mixand prior vs importance-weighted
    # Monte Carlo with 200k prior draws. The grid (0.05 m, all length scales >= 5 cells) is
    # far more accurate than MC, so the tolerance is 5 MC standard errors (delta method).
    rng = np.random.default_rng(20240611)
    prior = gmm.from_weights(
        [0.7, 0.3],
        [[4.0, 2.5], [5.2, 2.0]],
        [[[0.25, 0.05], [0.05, 0.16]], [[0.09, 0.0], [0.0, 0.09]]],
    )
    normals, offsets = halfplanes([[3.5, 1.5], [5.5, 2.0], [4.2, 3.5]])
    sm = from_halfplanes(normals, offsets, 4.0, ("e0", "e1", "e2"))
    post, log_z = update(GridBelief.from_mixture(arena(0.05), prior), lambda x: sm.probs(x)[:, 0])

    x = gmm.sample(prior, 200_000, rng)
    w = sm.probs(x)[:, 0]
    z_mc, z_se = w.mean(), w.std() / np.sqrt(w.size)
    mean_mc = (w @ x) / w.sum()
    mean_se = np.sqrt((w[:, None] ** 2 * (x - mean_mc) ** 2).sum(axis=0)) / w.sum()
    assert abs(np.exp(log_z) - z_mc) < 5 * z_se
    mean, _ = moments(post)
    assert np.all(np.abs(mean - mean_mc) < 5 * mean_se)


# --- distances ------------------------------------------------------------------------------


def test_hellinger_self_zero_far_one_and_closed_form() -> None:
    g = arena(0.05)
    assert hellinger(GridBelief.from_mixture(g, MIX), MIX) < 1e-7
    a = gmm.gaussian([2.0, 2.5], np.eye(2) * 0.09)
    far = gmm.gaussian([8.0, 2.5], np.eye(2) * 0.09)
    # Closed form for equal covariances: BC = exp(-d^2 / (8 s^2)) = exp(-50) here.
    assert hellinger(GridBelief.from_mixture(g, a), far) == pytest.approx(1.0, abs=1e-12)
    near = gmm.gaussian([2.6, 2.5], np.eye(2) * 0.09)  # BC = exp(-0.36 / 0.72)
    h_ref = np.sqrt(1.0 - np.exp(-0.5))
    # sqrt(p q) is a Gaussian of std 0.3 m = 6 cells: midpoint rule exact; tolerance 1e-9.
    assert hellinger(GridBelief.from_mixture(g, a), near) == pytest.approx(h_ref, abs=1e-9)


def test_hellinger_grids_resampling() -> None:
    coarse_grid, fine_grid = arena(0.2), arena(0.05)
    coarse = GridBelief.from_mixture(coarse_grid, MIX)
    assert hellinger_grids(coarse, coarse) < 1e-7
    # A fine belief that spreads each coarse mass evenly over its 4 x 4 sub-cells IS the
    # coarse piecewise-constant density, so the distance is zero (to roundoff).
    blocks = np.repeat(np.repeat(coarse.log_p, 4, axis=0), 4, axis=1)
    split = GridBelief.from_log_mass(fine_grid, blocks)
    assert hellinger_grids(coarse, split) < 1e-7
    assert hellinger_grids(split, coarse) < 1e-7
    with pytest.raises(ValueError, match="same bounds"):
        hellinger_grids(coarse, GridBelief.uniform(Grid(0.0, 0.0, 10.0, 6.0, 0.2)))


def _smooth_belief(cell_m: float) -> GridBelief:
    """Mixture prior -> random-walk prediction -> half-plane softmax update, on one grid."""
    prior = gmm.from_weights(
        [0.6, 0.4], [[3.5, 2.5], [6.0, 2.0]], [[[0.25, 0.0], [0.0, 0.25]], [[0.3, 0.1], [0.1, 0.2]]]
    )
    sm = from_halfplanes([[1.0, 0.0]], [-5.0], 2.0, ("east",))  # "inside" = west of x = 5
    b = predict(GridBelief.from_mixture(arena(cell_m), prior), 0.1)
    return update_log(b, lambda pts: sm.log_probs(pts)[:, 0])[0]


def test_resolution_convergence() -> None:
    # Both grids hold the same smooth density f as staircases. Inside a coarse cell the fine
    # cell centres sit at offsets c from the coarse centre, with per-axis variance
    # (h_c^2 - h_f^2) / 12, and f_c - f_f ~ f grad(log f).c, so
    # H^2 ~ (1/8) integral (f_c - f_f)^2 / f = J (h_c^2 - h_f^2) / 96 with the Fisher
    # information J = E|grad log f|^2. That predicts H to within a few 1e-3 relative here
    # (curvature terms are O(h^2) smaller); tolerance 5%.
    ref = _smooth_belief(0.025)
    gy, gx = np.gradient(ref.log_p, ref.grid.cell_m)
    fisher = float((ref.mass * (gx**2 + gy**2)).sum())  # ~5.5 / m^2 for this belief

    def predicted(h_coarse: float, h_fine: float) -> float:
        return float(np.sqrt(fisher * (h_coarse**2 - h_fine**2) / 96.0))

    dist = {h: hellinger_grids(_smooth_belief(h), ref) for h in (0.2, 0.1, 0.05)}
    for h, d in dist.items():
        assert d == pytest.approx(predicted(h, 0.025), rel=0.05)
    assert dist[0.2] > dist[0.1] > dist[0.05]  # first order: halves with each halving of h
    # The pair in question, 0.2 m vs 0.05 m: H ~ 0.046, small and as predicted.
    h_pair = hellinger_grids(_smooth_belief(0.2), _smooth_belief(0.05))
    assert h_pair == pytest.approx(predicted(0.2, 0.05), rel=0.05)
    assert h_pair < 0.06


def test_region_mass() -> None:
    g = arena(0.1)
    west = g.mask_where(lambda p: p[:, 0] < 2.5)
    assert region_mass(GridBelief.uniform(g), west) == pytest.approx(0.25, abs=1e-12)
    # A Gaussian centred on a cell edge puts exactly half its mass on each side.
    b = GridBelief.from_mixture(g, gmm.gaussian([5.0, 2.5], np.eye(2) * 0.1))
    assert region_mass(b, g.mask_where(lambda p: p[:, 0] < 5.0)) == pytest.approx(0.5, abs=1e-12)
    assert region_mass(b, np.zeros(g.shape, dtype=bool)) == 0.0
