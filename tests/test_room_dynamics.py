"""The robber's random walk with walls and doors (policies.belief.room_dynamics) against Monte
Carlo."""

from __future__ import annotations

import numpy as np
import pytest

from maps.model import Map
from policies.belief.room_dynamics import _reflect_2d, predict_in_rooms, room_of_points
from policies.mixtures.gaussian import GaussianMixture, gaussian, moments, sample

N_MC = 400_000


def _reflect_samples(pts: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Exact reflection of samples at the line ``n.x = offset``: the truth for _reflect_2d."""
    u = pts @ normal - offset
    return pts - 2.0 * np.maximum(u, 0.0)[:, None] * normal[None, :]


@pytest.mark.parametrize(
    ("mean", "cov", "normal", "offset"),
    [
        ((0.0, 0.0), ((1.0, 0.3), (0.3, 0.5)), (1.0, 0.0), 0.2),  # wall through the body
        ((0.5, -0.2), ((0.2, -0.1), (-0.1, 0.4)), (0.6, 0.8), 0.1),  # oblique wall
        ((2.0, 1.0), ((0.3, 0.0), (0.0, 0.3)), (0.0, 1.0), 1.1),  # mostly beyond the wall
    ],
)
def test_reflection_moments_match_reflected_samples(mean, cov, normal, offset) -> None:
    n = np.asarray(normal) / np.linalg.norm(normal)
    mu, s = np.asarray(mean, float), np.asarray(cov, float)
    x, y = np.array([mu[0]]), np.array([mu[1]])
    a, b, c = np.array([s[0, 0]]), np.array([s[0, 1]]), np.array([s[1, 1]])
    _reflect_2d(x, y, a, b, c, n[None, :], np.array([offset]))
    rng = np.random.default_rng(0)
    pts = _reflect_samples(rng.multivariate_normal(mu, s, N_MC), n, offset)
    # Monte Carlo standard error of a mean ~ sd / sqrt(N) ~ 1.6e-3 here; 5e-3 is ~3 s.e.
    np.testing.assert_allclose([x[0], y[0]], pts.mean(axis=0), atol=5e-3)
    emp = np.cov(pts.T)
    np.testing.assert_allclose([[a[0], b[0]], [b[0], c[0]]], emp, atol=6e-3)


def test_reflection_leaves_a_mixand_far_inside_alone() -> None:
    x, y = np.array([0.0]), np.array([0.0])
    a, b, c = np.array([0.01]), np.array([0.0]), np.array([0.01])
    _reflect_2d(x, y, a, b, c, np.array([[1.0, 0.0]]), np.array([5.0]))
    assert (x[0], y[0], a[0], b[0], c[0]) == (0.0, 0.0, 0.01, 0.0, 0.01)


def _room_masses(world: Map, gm: GaussianMixture, rng: np.random.Generator) -> np.ndarray:
    idx = room_of_points(world, sample(gm, 200_000, rng))
    return np.bincount(idx, minlength=len(world.rooms) + 1) / idx.size


def test_no_door_in_reach_means_no_flux_and_no_mass_change(map_a: Map) -> None:
    # West part of the study: the nearest door (to the hallway, x >= -1.075) is > 1.5 m away,
    # ~4 sigma of the predicted spread, so no door mixand appears and the weight is unchanged.
    prior = gaussian((-2.8, -1.5), 0.05 * np.eye(2))
    post = predict_in_rooms(prior, map_a, 0.1)
    assert post.size == prior.size
    assert np.isclose(post.log_total, prior.log_total, atol=1e-12)


@pytest.mark.parametrize("offset_m", [0.15, 0.3, 0.5])
def test_door_flux_matches_monte_carlo(map_a: Map, offset_m: float) -> None:
    # A mixand below the study-hallway door (y = -0.5, x in [-1.075, 0.925]): the weight of the
    # new door mixand must be the fraction of free-walk samples that cross the door line
    # within the door's span in one step.
    start = np.array([-0.1, -0.5 - offset_m])
    cov0 = np.array([[0.04, 0.01], [0.01, 0.03]])
    q = 0.1
    prior = gaussian(start, cov0)
    post = predict_in_rooms(prior, map_a, q).normalized()
    door_w = float(np.exp(post.log_w[prior.size :]).sum())
    rng = np.random.default_rng(5)
    pts = rng.multivariate_normal(start, cov0 + q * np.eye(2), N_MC)
    crossed = (pts[:, 1] > -0.5) & (pts[:, 0] > -1.075) & (pts[:, 0] < 0.925)
    truth = crossed.mean()
    # The flux uses the crossing point's conditional law on the wall line, not the sample's
    # final position: exact for a wide door, a few per cent off here; 8 % relative (and an
    # MC standard error below 0.1 %) bounds it.
    assert door_w == pytest.approx(truth, rel=0.08)
    # The door mixand sits in the hallway, the rest stays in the study with the remaining mass.
    assert map_a.room_at(*post.means[-1]) == "hallway"
    assert np.isclose(np.exp(post.log_w[: prior.size]).sum(), 1.0 - door_w, atol=1e-9)


def test_belief_stays_inside_the_map_over_many_steps(map_a: Map) -> None:
    gm = gaussian((4.5, 2.0), 0.05 * np.eye(2))  # billiard room corner
    for _ in range(200):
        gm = predict_in_rooms(gm, map_a, 0.1).normalized()
        if gm.size > 40:
            from policies.mixtures.reduction import reduce_mixture

            gm = reduce_mixture(gm, 20)
    masses = _room_masses(map_a, gm, np.random.default_rng(3))
    # Mass outside every room: only the Gaussian tails of mixands pressed against the walls.
    assert masses[-1] < 0.05
    mean, _ = moments(gm)
    assert map_a.room_at(*mean) is not None


def test_free_walk_ignores_interior_walls(map_a: Map) -> None:
    gm = gaussian((-2.5, -0.6), 0.05 * np.eye(2))  # study, against the solid wall to the hallway
    walls = predict_in_rooms(gm, map_a, 0.3, interior_walls=True)
    free = predict_in_rooms(gm, map_a, 0.3, interior_walls=False)
    rng = np.random.default_rng(4)
    hall = map_a.room_names().index("hallway")
    assert _room_masses(map_a, free, rng)[hall] > _room_masses(map_a, walls, rng)[hall] + 0.2


def test_rejects_non_2d_beliefs(map_a: Map) -> None:
    with pytest.raises(ValueError, match="2-D"):
        predict_in_rooms(gaussian(np.zeros(4), np.eye(4)), map_a, 0.1)
