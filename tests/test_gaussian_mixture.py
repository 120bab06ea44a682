"""Mixture algebra against numerical ground truth (fine grids, sampling, closed forms)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import multivariate_normal

from policies.mixtures.gaussian import (
    GaussianMixture,
    from_weights,
    gaussian,
    inner_product,
    integral_squared_difference,
    log_density,
    marginal,
    moments,
    predict,
    sample,
)


def _random_gm(rng: np.random.Generator, k: int, d: int) -> GaussianMixture:
    a = rng.normal(size=(k, d, d)) * 0.6
    covs = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(d)
    return from_weights(rng.dirichlet(np.ones(k)), rng.uniform(-2, 2, (k, d)), covs)


seeds = st.integers(0, 2**31 - 1)


@settings(max_examples=25, deadline=None)
@given(seed=seeds, k=st.integers(1, 6), d=st.integers(1, 4))
def test_log_density_matches_scipy(seed: int, k: int, d: int) -> None:
    rng = np.random.default_rng(seed)
    gm = _random_gm(rng, k, d)
    x = rng.normal(size=(7, d))
    ref = sum(
        w * multivariate_normal(m, c).pdf(x)
        for w, m, c in zip(gm.weights, gm.means, gm.covs, strict=True)
    )
    np.testing.assert_allclose(np.exp(log_density(gm, x)), ref, rtol=1e-10)


@settings(max_examples=25, deadline=None)
@given(seed=seeds, k=st.integers(1, 5))
def test_inner_product_matches_fine_grid(seed: int, k: int) -> None:
    rng = np.random.default_rng(seed)
    f, g = _random_gm(rng, k, 2), _random_gm(rng, k + 1, 2)
    xs = np.linspace(-9, 9, 361)  # 0.05 spacing; covariances >= 0.1: midpoint rule ~1e-6
    pts = np.stack(np.meshgrid(xs, xs), -1).reshape(-1, 2)
    cell = (xs[1] - xs[0]) ** 2
    grid = float(np.sum(np.exp(log_density(f, pts) + log_density(g, pts))) * cell)
    assert np.isclose(inner_product(f, g), grid, rtol=1e-4)
    isd_grid = float(np.sum((np.exp(log_density(f, pts)) - np.exp(log_density(g, pts))) ** 2)
                     * cell)
    assert np.isclose(integral_squared_difference(f, g), isd_grid, rtol=1e-4, atol=1e-9)
    assert integral_squared_difference(f, f) < 1e-12


@settings(max_examples=25, deadline=None)
@given(seed=seeds, k=st.integers(1, 5), d=st.integers(1, 4))
def test_moments_match_sampling(seed: int, k: int, d: int) -> None:
    rng = np.random.default_rng(seed)
    gm = _random_gm(rng, k, d)
    pts = sample(gm, 200_000, rng)
    mu, cov = moments(gm)
    # Monte Carlo standard error of the mean is sd/sqrt(n) < 3e-3 here; 8e-2 allows ~6 sigma
    # for the covariance entries too (their SE is ~ var*sqrt(2/n)).
    np.testing.assert_allclose(pts.mean(axis=0), mu, atol=3e-2)
    np.testing.assert_allclose(np.cov(pts.T).reshape(d, d), cov, atol=8e-2)


@settings(max_examples=25, deadline=None)
@given(seed=seeds, k=st.integers(1, 4))
def test_predict_is_linear_gaussian_propagation(seed: int, k: int) -> None:
    rng = np.random.default_rng(seed)
    gm = _random_gm(rng, k, 4)
    a = np.eye(4) + rng.normal(size=(4, 4)) * 0.2
    delta = rng.normal(size=4)
    q = np.diag(rng.uniform(0.01, 0.5, 4))
    out = predict(gm, a, delta, q)
    mu, cov = moments(gm)
    mu2, cov2 = moments(out)
    np.testing.assert_allclose(mu2, a @ mu + delta, atol=1e-12)
    np.testing.assert_allclose(cov2, a @ cov @ a.T + q, atol=1e-10)
    assert np.allclose(out.log_w, gm.log_w)


def test_marginal_selects_robber_components() -> None:
    g = gaussian([1, 2, 3, 4], np.diag([1.0, 2.0, 3.0, 4.0]))
    m = marginal(g, [2, 3])
    np.testing.assert_allclose(m.means[0], [3, 4])
    np.testing.assert_allclose(m.covs[0], np.diag([3.0, 4.0]))


def test_shapes_are_checked() -> None:
    import pytest

    with pytest.raises(ValueError, match="inconsistent"):
        GaussianMixture(np.zeros(2), np.zeros((3, 2)), np.zeros((3, 2, 2)))
    with pytest.raises(ValueError, match="non-negative"):
        from_weights([-1.0], [[0.0]], [[[1.0]]])
