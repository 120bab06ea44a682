"""Mixture reduction: moment preservation, agreement with plain greedy Runnalls, ISD."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cnr.bench.reduction import bench_reduction, random_mixture_2d
from policies.mixtures.gaussian import GaussianMixture, integral_squared_difference, moments
from policies.mixtures.reduction import merge_moments, reduce_greedy_runnalls, reduce_mixture
from policies.mixtures.runnalls_jit import greedy_runnalls_jit


def _random_mixture(rng: np.random.Generator, k: int, d: int) -> GaussianMixture:
    a = rng.normal(size=(k, d, d))
    covs = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(d)
    return GaussianMixture(np.log(rng.dirichlet(np.ones(k))), rng.normal(size=(k, d)) * 2, covs)


def _sorted(gm: GaussianMixture) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    order = np.lexsort(gm.means.T[::-1])
    return gm.log_w[order], gm.means[order], gm.covs[order]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), k=st.integers(2, 8), d=st.integers(1, 4))
def test_merge_keeps_the_first_two_moments(seed: int, k: int, d: int) -> None:
    gm = _random_mixture(np.random.default_rng(seed), k, d)
    log_w, mu, cov = merge_moments(gm.log_w, gm.means, gm.covs)
    m, p = moments(gm)
    # Both sides are the same sums in a different order: round-off only.
    assert log_w == pytest.approx(gm.log_total, abs=1e-12)
    np.testing.assert_allclose(mu, m, atol=1e-10)
    np.testing.assert_allclose(cov, p, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(3, 60), target=st.integers(1, 20))
def test_reduction_keeps_mass_and_moments(seed: int, n: int, target: int) -> None:
    gm = _random_mixture(np.random.default_rng(seed), n, 2)
    out = reduce_mixture(gm, target)
    assert out.size == min(n, target)
    m0, p0 = moments(gm)
    m1, p1 = moments(out)
    # Every merge preserves mass, mean and covariance exactly: round-off only.
    assert out.log_total == pytest.approx(gm.log_total, abs=1e-10)
    np.testing.assert_allclose(m1, m0, atol=1e-9)
    np.testing.assert_allclose(p1, p0, atol=1e-8)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("n", [25, 120])
def test_compiled_greedy_is_the_plain_greedy(seed: int, n: int) -> None:
    gm = random_mixture_2d(n, np.random.default_rng(seed))
    ours = _sorted(greedy_runnalls_jit(gm, 20))
    ref = _sorted(reduce_greedy_runnalls(gm, 20))
    for a, b in zip(ours, ref, strict=True):
        # Same merge sequence; sums accumulate in a different order: round-off only.
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


def test_batched_reduction_of_4d_mixtures_is_the_plain_greedy() -> None:
    gm = _random_mixture(np.random.default_rng(7), 60, 4)
    ours = _sorted(reduce_mixture(gm, 12, prune_rel=0.0))
    ref = _sorted(reduce_greedy_runnalls(gm, 12))
    for a, b in zip(ours, ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


def test_isd_no_worse_than_greedy_on_the_benchmark_input() -> None:
    out = bench_reduction(n_in=300, n_out=20, seed=3, repeats=1)
    # The production reducer is the greedy algorithm: equal up to round-off.
    assert out["reduce_isd_ratio_vs_greedy"] <= 1.0 + 1e-9


def test_reduction_beats_keeping_the_heaviest() -> None:
    # A check that the ISD comparison can fail: dropping all but the 20 heaviest mixands is
    # far worse than merging them.
    gm = random_mixture_2d(200, np.random.default_rng(4)).normalized()
    top = np.argsort(gm.log_w)[-20:]
    crude = GaussianMixture(gm.log_w[top], gm.means[top], gm.covs[top]).normalized()
    merged = reduce_mixture(gm, 20).normalized()
    assert integral_squared_difference(gm, merged) < 0.5 * integral_squared_difference(gm, crude)


def test_bad_targets_are_refused() -> None:
    gm = random_mixture_2d(5, np.random.default_rng(0))
    with pytest.raises(ValueError, match="max_components"):
        reduce_mixture(gm, 0)
    with pytest.raises(ValueError, match="max_components"):
        greedy_runnalls_jit(gm, 0)
