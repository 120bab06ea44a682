"""Scores of a belief against the true robber position.

- error: ``|E[x] - x_true|`` in metres (weak for multimodal beliefs, kept for comparison).
- 2-sigma coverage: ``(x_true - mu)^T P^-1 (x_true - mu) <= 5.991`` with ``mu, P`` the
  moment-matched mean and covariance; 5.991 is the chi-square 95 % quantile with 2 dof.
- log density: ``log p(x_true)`` [log 1/m^2], the logarithmic proper scoring rule.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from policies.mixtures.gaussian import GaussianMixture, log_density, moments

CHI2_2DOF_95 = 5.991464547107979  # scipy.stats.chi2.ppf(0.95, 2)


@dataclass(frozen=True, slots=True)
class Score:
    error_m: float
    covered_2sigma: bool
    log_density: float


def score(belief: GaussianMixture, truth_xy: ArrayLike) -> Score:
    """Score one 2-D belief against the true position."""
    x = np.asarray(truth_xy, dtype=float)[:2]
    mu, cov = moments(belief)
    diff = x - mu
    maha = float(diff @ np.linalg.solve(cov, diff))
    return Score(
        error_m=float(np.linalg.norm(diff)),
        covered_2sigma=maha <= CHI2_2DOF_95,
        log_density=float(log_density(belief.normalized(), x[None, :])[0]),
    )


@dataclass(frozen=True, slots=True)
class Summary:
    mean_error_m: float
    coverage_2sigma: float
    mean_log_density: float
    steps: int

    def as_dict(self) -> dict[str, float | int]:
        return {
            "mean_error_m": self.mean_error_m,
            "coverage_2sigma": self.coverage_2sigma,
            "mean_log_density": self.mean_log_density,
            "steps": self.steps,
        }


def summarize(scores: list[Score]) -> Summary:
    """Means over steps (NaN when there is nothing to score)."""
    if not scores:
        return Summary(float("nan"), float("nan"), float("nan"), 0)
    return Summary(
        mean_error_m=float(np.mean([s.error_m for s in scores])),
        coverage_2sigma=float(np.mean([s.covered_2sigma for s in scores])),
        mean_log_density=float(np.mean([s.log_density for s in scores])),
        steps=len(scores),
    )
