"""Room probabilities: exact mass per room against Monte Carlo, and the paper's hard rule."""

from __future__ import annotations

import numpy as np

from maps.model import Map
from policies.belief.room_probability import exact_mass, hard_assignment, polygon_mass
from policies.mixtures.gaussian import from_weights, sample


def test_polygon_mass_matches_monte_carlo_for_correlated_gaussians() -> None:
    rng = np.random.default_rng(3)
    tri = np.array([[0.0, 0.0], [2.0, 0.5], [0.5, 1.5]])
    for _ in range(5):
        mean = rng.uniform(-0.5, 2.0, 2)
        a = rng.normal(size=(2, 2))
        cov = a @ a.T * 0.3 + 0.02 * np.eye(2)
        pts = rng.multivariate_normal(mean, cov, size=400_000)
        from maps.geometry import points_in_convex

        mc = points_in_convex(tri, pts).mean()
        exact = polygon_mass(mean[None], cov[None], tri)[0]
        # Monte Carlo standard error sqrt(p(1-p)/n) <= 8e-4; 5 sigma.
        assert abs(exact - mc) < 4e-3, (exact, mc)


def test_narrow_mixand_is_integrated_accurately() -> None:
    box = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [0.0, 2.0]])
    mass = polygon_mass(np.array([[1.0, 1.0]]), np.array([np.eye(2) * 1e-4]), box)[0]
    assert abs(mass - 1.0) < 1e-9


def test_exact_and_hard_room_probabilities(map_a: Map) -> None:
    rng = np.random.default_rng(0)
    study = map_a.room("study")
    gm = from_weights([0.7, 0.3], [study.centroid_xy, map_a.room("kitchen").centroid_xy],
                      [np.eye(2) * 0.3, np.eye(2) * 0.1])
    hard = hard_assignment(gm, map_a)
    assert np.isclose(hard["study"], 0.7) and np.isclose(hard["kitchen"], 0.3)
    exact = exact_mass(gm, map_a)
    pts = sample(gm, 20_000, rng)
    mc_study = np.mean([study.contains(x, y) for x, y in pts])
    assert abs(exact["study"] - mc_study) < 0.02  # 20k samples: SE ~3.4e-3, ~6 sigma
    assert exact["study"] < 0.7  # some of the study mixand spills into the hallway
    assert sum(exact.values()) <= 1.0 + 1e-9
