"""The belief scores (policies.belief.scoring) against direct scipy / numpy computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from policies.belief.scoring import CHI2_2DOF_95, Score, score, summarize
from policies.mixtures.gaussian import GaussianMixture

Q95 = float(stats.chi2.ppf(0.95, 2))  # the 2-dof chi-square 95 % quantile, from scipy


def mixture(weights: list[float], means: list[list[float]], covs: list[np.ndarray]
            ) -> GaussianMixture:
    # Raw (unnormalised) weights on purpose: score() must normalise them itself.
    return GaussianMixture(np.log(weights), np.array(means, dtype=float), np.array(covs))


def direct_moments(weights: list[float], means: list[list[float]], covs: list[np.ndarray]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance of the mixture, term by term (law of total covariance)."""
    w = np.array(weights) / sum(weights)
    mu = sum(wk * np.array(mk) for wk, mk in zip(w, means, strict=True))
    cov = sum(wk * (ck + np.outer(np.array(mk) - mu, np.array(mk) - mu))
              for wk, mk, ck in zip(w, means, covs, strict=True))
    return np.asarray(mu), np.asarray(cov)


def test_threshold_is_the_chi_square_95_quantile() -> None:
    # The module states 5.991 (three decimals) and copies scipy's value: both must hold.
    assert round(CHI2_2DOF_95, 3) == 5.991 == round(Q95, 3)
    assert CHI2_2DOF_95 == pytest.approx(Q95, rel=1e-12)  # copied digits: float rounding only
    # With 2 dof the quantile has a closed form: -2 ln(1 - 0.95).
    assert Q95 == pytest.approx(-2.0 * math.log(0.05), rel=1e-12)


def test_coverage_boundary_is_the_quantile_in_mahalanobis_distance() -> None:
    cov = np.array([[2.0, 0.6], [0.6, 0.5]])
    belief = mixture([1.0], [[1.0, -2.0]], [cov])
    chol = np.linalg.cholesky(cov)
    for angle in np.linspace(0.0, 2 * math.pi, 7, endpoint=False):
        e = np.array([math.cos(angle), math.sin(angle)])
        # x - mu = sqrt(q) L e has squared Mahalanobis distance exactly q; 1e-6 relative
        # either side of the quantile is far above the solve's rounding (~1e-15).
        inside = np.array([1.0, -2.0]) + math.sqrt(Q95 * (1 - 1e-6)) * chol @ e
        outside = np.array([1.0, -2.0]) + math.sqrt(Q95 * (1 + 1e-6)) * chol @ e
        assert score(belief, inside).covered_2sigma, angle
        assert not score(belief, outside).covered_2sigma, angle


def test_coverage_of_a_gaussians_own_samples_is_95_percent() -> None:
    mean, cov = np.array([0.5, 1.5]), np.array([[1.2, -0.7], [-0.7, 0.9]])
    belief = mixture([3.0], [list(mean)], [cov])
    rng = np.random.default_rng(20180710)
    n = 20_000
    xs = rng.multivariate_normal(mean, cov, size=n)
    frac = np.mean([score(belief, x).covered_2sigma for x in xs])
    # The covered count is Binomial(n, 0.95): standard deviation sqrt(0.95 * 0.05 / n) =
    # 0.0015 in the fraction; 4 of them (0.006) is exceeded with probability 6e-5 for a correct
    # threshold (the seed is fixed, so the test is deterministic anyway). A threshold of 0.5
    # instead would give 1 - exp(-0.25) = 0.22.
    sd = math.sqrt(0.95 * 0.05 / n)
    assert abs(frac - 0.95) <= 4 * sd, frac
    # Exactly the same fraction from scipy's chi-square CDF of the samples' Mahalanobis
    # distances (a sample within rounding, ~1e-15, of the boundary has probability ~1e-11).
    d = xs - mean
    maha = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)
    assert frac == np.mean(stats.chi2.cdf(maha, 2) <= 0.95)


def test_mixture_coverage_and_error_use_the_moment_matched_gaussian() -> None:
    # Two tight blobs 6 m apart: moment-matched mean (0, 0) between them, covariance
    # diag(0.1 + 9, 0.1): far from either blob, the midpoint is covered; 1 m north of it is not.
    w, m = [1.0, 1.0], [[-3.0, 0.0], [3.0, 0.0]]
    c = [0.1 * np.eye(2), 0.1 * np.eye(2)]
    belief = mixture(w, m, c)
    mu, cov = direct_moments(w, m, c)
    np.testing.assert_allclose(mu, [0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(cov, np.diag([9.1, 0.1]), rtol=1e-12)
    assert score(belief, [0.0, 0.0]).covered_2sigma  # density there ~e^-45: no blob covers it
    assert score(belief, [3.0, 0.0]).covered_2sigma  # Mahalanobis^2 9 / 9.1
    assert not score(belief, [0.0, 1.0]).covered_2sigma  # Mahalanobis^2 1 / 0.1 = 10

    # An asymmetric, correlated three-component mixture on a grid of truths: coverage and
    # error against the direct numpy moments and scipy's quantile.
    w = [0.5, 2.0, 1.5]
    m = [[-2.0, 1.0], [1.0, 0.5], [2.5, -1.5]]
    c = [np.array([[0.3, 0.1], [0.1, 0.2]]), np.array([[0.8, -0.3], [-0.3, 0.4]]),
         np.array([[0.2, 0.0], [0.0, 0.6]])]
    belief = mixture(w, m, c)
    mu, cov = direct_moments(w, m, c)
    inv = np.linalg.inv(cov)
    n_in = 0
    for x in np.linspace(-5.0, 5.0, 21):
        for y in np.linspace(-3.0, 3.0, 13):
            truth = np.array([x, y])
            d = truth - mu
            maha = float(d @ inv @ d)
            if abs(maha - Q95) < 1e-9:  # on the boundary, rounding may go either way
                continue
            s = score(belief, [x, y, 0.7])  # a pose (x, y, heading): only x, y are scored
            assert s.covered_2sigma == (maha <= Q95), (x, y, maha)
            # Same formula, different summation order: rounding only.
            assert s.error_m == pytest.approx(float(np.hypot(*d)), rel=1e-12, abs=1e-12)
            n_in += s.covered_2sigma
    assert 0 < n_in < 21 * 13  # the grid has truths on both sides of the ellipse


def test_log_density_is_the_mixtures_log_pdf() -> None:
    w = [0.5, 2.0, 1.5]  # sums to 4: the score must use the normalised weights
    m = [[-2.0, 1.0], [1.0, 0.5], [2.5, -1.5]]
    c = [np.array([[0.3, 0.1], [0.1, 0.2]]), np.array([[0.8, -0.3], [-0.3, 0.4]]),
         np.array([[0.2, 0.0], [0.0, 0.6]])]
    belief = mixture(w, m, c)
    for truth in ([0.0, 0.0], [-2.0, 1.0], [2.5, -1.5], [4.0, 2.0], [-4.5, -2.5]):
        pdf = sum(wk / sum(w) * stats.multivariate_normal(mk, ck).pdf(truth)
                  for wk, mk, ck in zip(w, m, c, strict=True))
        # log-sum-exp against scipy's pdf summed directly: rounding only (the far truths have
        # pdf ~1e-10, still far from underflow).
        assert score(belief, truth).log_density == pytest.approx(math.log(pdf), rel=1e-10)
    # A single Gaussian at its mean: log(1 / (2 pi sqrt(det P))) by hand.
    cov = np.array([[1.2, -0.7], [-0.7, 0.9]])
    s = score(mixture([1.0], [[0.5, 1.5]], [cov]), [0.5, 1.5])
    assert s.log_density == pytest.approx(-math.log(2 * math.pi * math.sqrt(0.59)), rel=1e-12)
    assert s.error_m == 0.0 and s.covered_2sigma


def test_summarize_means_each_score() -> None:
    scores = [Score(1.0, True, -2.0), Score(3.0, False, -5.0), Score(2.0, True, -2.0)]
    summary = summarize(scores)
    # Means of three exact binary fractions: 1e-15 is float rounding.
    assert summary.mean_error_m == pytest.approx(2.0, abs=1e-15)
    assert summary.coverage_2sigma == pytest.approx(2 / 3, abs=1e-15)
    assert summary.mean_log_density == pytest.approx(-3.0, abs=1e-15)
    assert summary.steps == 3
    empty = summarize([])
    assert empty.steps == 0 and math.isnan(empty.mean_error_m)
    assert math.isnan(empty.coverage_2sigma) and math.isnan(empty.mean_log_density)
