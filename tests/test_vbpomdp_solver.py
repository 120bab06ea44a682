"""The VB-POMDP backup (against Monte Carlo), Perseus monotonicity, policies and their files."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from maps.model import Map
from policies.mixtures.gaussian import GaussianMixture, predict, sample
from policies.mixtures.signed import SignedMixture
from policies.planning.room_policy import RoomPolicy, StalePolicyError
from policies.planning.room_pomdp import Move, RoomPOMDP, RoomPOMDPParams, params_record
from policies.planning.room_solver import (
    OBSERVATIONS,
    SOLVER,
    SolveProgress,
    _BeliefSet,
    _Pieces,
    backup_alpha,
    backup_beliefs,
    observation_alpha,
    solve_room,
)

SMALL = RoomPOMDPParams(max_mixands_per_alpha=15)


@pytest.fixture(scope="module")
def dining(map_a: Map) -> RoomPOMDP:
    return RoomPOMDP.build(map_a, "dining room", SMALL)


@pytest.fixture(scope="module")
def solved(dining: RoomPOMDP) -> tuple[RoomPolicy, list[SolveProgress]]:
    reports: list[SolveProgress] = []
    policy = solve_room(dining, n_beliefs=40, max_iterations=10, tol=1e-3,
                        rng=np.random.default_rng(7), progress=reports.append)
    return policy, reports


def _belief(cop: tuple[float, float], robber: tuple[float, float], var: float) -> GaussianMixture:
    cov = np.diag([0.01, 0.01, var, var])[None]
    return GaussianMixture(np.zeros(1), np.array([[*cop, *robber]]), cov)


def test_observation_backup_matches_monte_carlo(dining: RoomPOMDP) -> None:
    alpha = dining.rewards[0]
    pieces = _Pieces(dining, alpha).list
    rng = np.random.default_rng(11)
    belief = _belief((-4.6, -1.2), (-4.2, -1.6), 0.25)
    n = 200_000
    move, question = 1, 0
    s = sample(belief, n, rng)
    noise = rng.multivariate_normal(np.zeros(4), dining.params.process_cov, n)
    s_next = s @ dining.params.transition_matrix.T + dining.move_offset(dining.moves[move]) + noise
    p_det, p_yes = dining.p_detect(s_next), dining.p_yes(question, s_next)
    a_next = alpha.evaluate(s_next)
    for o, (view, answer) in enumerate(OBSERVATIONS):
        lik = (p_det if view == "det" else 1 - p_det) * (p_yes if answer == "yes" else 1 - p_yes)
        f = lik * a_next
        mc, se = f.mean(), f.std() / np.sqrt(n)
        got = observation_alpha(dining, pieces, move, question, o).inner(belief)
        # 5 MC standard errors plus 3%: each fused mixand is replaced by its moment-matched
        # Gaussian (VBIS), which measured within 2.5% of Monte Carlo on this room.
        assert abs(got - mc) < 5 * se + 0.03 * abs(mc), (OBSERVATIONS[o], got, mc)


def test_observation_backups_sum_to_the_prediction(dining: RoomPOMDP) -> None:
    """sum_o P(o|s') = 1, so sum_o <alpha_{a,o}, b> = <alpha, predict_a(b)> exactly."""
    alpha = dining.rewards[2]
    pieces = _Pieces(dining, alpha).list
    belief = _belief((-4.5, -1.0), (-4.0, -2.0), 0.4)
    total = sum(observation_alpha(dining, pieces, 3, 1, o).inner(belief) for o in range(4))
    pred = predict(belief, dining.params.transition_matrix, dining.move_offset(dining.moves[3]),
                   dining.params.process_cov)
    assert total == pytest.approx(alpha.inner(pred), rel=1e-12)  # exact algebra, round-off


def test_vectorised_backup_value_is_the_built_alphas_value(dining: RoomPOMDP) -> None:
    rng = np.random.default_rng(3)
    alphas = [dining.rewards[0], dining.rewards[1].scaled(2.0)]
    beliefs = [_belief(tuple(rng.uniform([-5, -2.5], [-3.5, -0.5])),
                       tuple(rng.uniform([-5, -2.5], [-3.5, -0.5])), 0.2) for _ in range(6)]
    bset = _BeliefSet(dining, beliefs)
    pieces = [_Pieces(dining, a).list for a in alphas]
    inner = np.stack([bset.predicted_inner(p) for p in pieces])
    reward = np.stack([bset.values(r) for r in dining.rewards])
    bk = backup_beliefs(dining, inner, reward)
    for b in range(len(beliefs)):
        built = backup_alpha(dining, pieces, int(bk.move[b]), int(bk.question[b]), bk.chosen[b])
        # Same sums in another order (before reduction): round-off only.
        assert built.inner(beliefs[b]) == pytest.approx(bk.value[b], rel=1e-9)


def test_perseus_values_never_decrease(solved: tuple[RoomPolicy, list[SolveProgress]]) -> None:
    _, reports = solved
    assert len(reports) >= 3
    for before, after in itertools.pairwise(reports):
        assert np.all(after.values >= before.values - 1e-12)  # by construction, exactly
    assert reports[-1].values.mean() > reports[0].values.mean()


def test_solve_is_seeded(dining: RoomPOMDP) -> None:
    runs = [solve_room(dining, n_beliefs=12, max_iterations=3, tol=1e-3,
                       rng=np.random.default_rng(5)) for _ in range(2)]
    for a, b in zip(runs[0].alphas, runs[1].alphas, strict=True):
        np.testing.assert_array_equal(a.mixture.weights, b.mixture.weights)
        assert a.action == b.action


@pytest.mark.parametrize(("robber_dx", "move"), [(1.2, Move.EAST), (-1.2, Move.WEST)])
def test_the_cop_moves_toward_a_well_located_robber(
    solved: tuple[RoomPolicy, list[SolveProgress]], robber_dx: float, move: Move
) -> None:
    policy, _ = solved
    cop = (-4.25 - robber_dx / 2, -1.5)
    belief = _belief(cop, (cop[0] + robber_dx, -1.5), 0.05)
    assert policy.best_action(belief).move is move


def test_top_questions_are_distinct_and_ranked(
    solved: tuple[RoomPolicy, list[SolveProgress]],
) -> None:
    policy, _ = solved
    belief = _belief((-4.5, -1.5), (-4.0, -1.0), 0.3)
    top = policy.top_questions(belief, 3)
    assert 1 <= len(top) <= 3
    assert len({q for q, _ in top}) == len(top)
    values = [v for _, v in top]
    assert values == sorted(values, reverse=True)
    all_values = policy.alpha_values(belief)
    best_q = max(v for a, v in zip(policy.alphas, all_values, strict=True)
                 if a.action.question == top[0][0])
    assert values[0] == best_q  # ranked by the best alpha that asks it (Algorithm 1)
    asked = {a.action.question for a in policy.alphas if a.action.question is not None}
    assert len(top) == min(3, len(asked))


def test_policy_round_trip_and_stale_refusal(
    map_a: Map, dining: RoomPOMDP, solved: tuple[RoomPolicy, list[SolveProgress]]
) -> None:
    policy, _ = solved
    d = policy.to_dict()
    record = params_record(dining.params, dining.fusion)
    loaded = RoomPolicy.from_dict(d, map_a.digest, record)
    belief = _belief((-4.5, -1.5), (-4.0, -1.0), 0.3)
    np.testing.assert_allclose(loaded.alpha_values(belief), policy.alpha_values(belief),
                               rtol=1e-12)  # floats survive tolist() exactly
    with pytest.raises(StalePolicyError, match="map digest differs"):
        RoomPolicy.from_dict(d, "0" * 64, record)
    other = params_record(dataclasses.replace(dining.params, step_m=0.4), dining.fusion)
    with pytest.raises(StalePolicyError, match=r"room\.step_m differs \(policy 0\.5, now 0\.4\)"):
        RoomPolicy.from_dict(d, map_a.digest, other)


def test_bad_solver_arguments_are_refused(dining: RoomPOMDP) -> None:
    with pytest.raises(ValueError, match="n_beliefs"):
        solve_room(dining, n_beliefs=0, max_iterations=3, tol=0.1, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="at least one alpha"):
        RoomPolicy("m", "d", "r", {}, SOLVER, ())
    zero = SignedMixture.zero(4)
    assert zero.inner(_belief((0.0, 0.0), (0.0, 0.0), 1.0)) == 0.0
