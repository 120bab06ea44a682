"""Signed Gaussian mixtures (alpha functions): overlaps, inner products, reduction."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import multivariate_normal

from policies.mixtures.gaussian import GaussianMixture, sample
from policies.mixtures.signed import SignedMixture, log_overlaps, stacked_inner_products


def _random_covs(rng: np.random.Generator, k: int, d: int, scale: float = 0.5) -> np.ndarray:
    a = rng.normal(size=(k, d, d)) * scale
    return a @ a.transpose(0, 2, 1) + 0.1 * np.eye(d)


def _signed(rng: np.random.Generator, k: int, d: int = 4) -> SignedMixture:
    return SignedMixture(rng.normal(size=k), rng.normal(size=(k, d)), _random_covs(rng, k, d))


def test_log_overlaps_match_scipy_with_shifts() -> None:
    rng = np.random.default_rng(1)
    ma, sa = rng.normal(size=(5, 4)), _random_covs(rng, 5, 4)
    mb, sb = rng.normal(size=(3, 4)), _random_covs(rng, 3, 4)
    shifts = rng.normal(size=(2, 4))
    got = log_overlaps(ma, sa, mb, sb, shifts)
    for m in range(2):
        for i in range(5):
            for j in range(3):
                want = multivariate_normal(mb[j] + shifts[m], sa[i] + sb[j]).logpdf(ma[i])
                # Both are exact closed forms in float64: only round-off separates them.
                assert got[m, i, j] == pytest.approx(want, abs=1e-10)


def test_evaluate_is_the_weighted_sum_of_densities() -> None:
    rng = np.random.default_rng(2)
    alpha = _signed(rng, 4)
    x = rng.normal(size=(6, 4))
    want = sum(
        alpha.weights[k] * multivariate_normal(alpha.means[k], alpha.covs[k]).pdf(x)
        for k in range(4)
    )
    np.testing.assert_allclose(alpha.evaluate(x), want, rtol=1e-12)  # round-off only


def test_inner_product_matches_monte_carlo() -> None:
    rng = np.random.default_rng(3)
    alpha = _signed(rng, 6)
    belief = GaussianMixture(
        np.log([0.3, 0.7]), rng.normal(size=(2, 4)), _random_covs(rng, 2, 4)
    )
    pts = sample(belief, 200_000, rng)
    vals = alpha.evaluate(pts)
    mc, se = vals.mean(), vals.std() / np.sqrt(vals.size)
    # 5 standard errors: a false failure has probability < 1e-6.
    assert abs(alpha.inner(belief) - mc) < 5 * se


def test_stacked_inner_products_equal_single_ones() -> None:
    rng = np.random.default_rng(4)
    alphas = [_signed(rng, k) for k in (1, 3, 5)]
    belief = GaussianMixture(np.zeros(1), rng.normal(size=(1, 4)), _random_covs(rng, 1, 4))
    stacked = stacked_inner_products(alphas, belief)
    singles = [a.inner(belief) for a in alphas]
    np.testing.assert_allclose(stacked, singles, rtol=1e-12)  # same sums, other order


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), k=st.integers(2, 40), cap=st.integers(2, 10))
def test_reduction_keeps_each_signs_mass_and_the_cap(seed: int, k: int, cap: int) -> None:
    rng = np.random.default_rng(seed)
    alpha = _signed(rng, k)
    red = alpha.reduced(cap, prune_rel=0.0)
    assert red.size <= max(cap, 2)
    for sign in (1.0, -1.0):
        before = alpha.weights[np.sign(alpha.weights) == sign].sum()
        after = red.weights[np.sign(red.weights) == sign].sum()
        # Moment-preserving merges keep each part's mass up to round-off.
        assert after == pytest.approx(before, rel=1e-9, abs=1e-12)


def test_pruning_drops_only_small_weights() -> None:
    alpha = SignedMixture(
        np.array([1.0, -1e-9, 0.5]), np.zeros((3, 2)), np.broadcast_to(np.eye(2), (3, 2, 2))
    )
    pruned = alpha.pruned(1e-6)
    np.testing.assert_array_equal(pruned.weights, [1.0, 0.5])


def test_bad_shapes_and_values_are_refused() -> None:
    with pytest.raises(ValueError, match="shapes"):
        SignedMixture(np.zeros(2), np.zeros((2, 4)), np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match="finite"):
        SignedMixture(np.array([np.nan]), np.zeros((1, 2)), np.eye(2)[None])
