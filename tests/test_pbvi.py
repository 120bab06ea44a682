"""PBVI and exact value iteration: Tiger, brute-force belief trees, bounds, monotonicity."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from policies.planning.discrete_pomdp import DiscretePOMDP, belief_update, tiger
from policies.planning.pbvi import (
    AlphaPolicy,
    blind_lower_bound,
    default_beliefs,
    exact_value_iteration,
    expand_beliefs,
    lookahead_q,
    point_backup,
    prune,
    solve_pbvi,
    sup_distance,
)


def random_pomdp(seed: int, s: int = 3, a: int = 2, o: int = 2,
                 discount: float = 0.8) -> DiscretePOMDP:
    # Dirichlet(0.5) rows: fairly peaked, so observations are informative and policies vary.
    rng = np.random.default_rng(seed)
    t = rng.dirichlet(np.full(s, 0.5), size=(a, s))
    obs = rng.dirichlet(np.full(o, 0.5), size=(a, s))
    return DiscretePOMDP(t, obs, rng.uniform(-1.0, 1.0, (s, a)), discount)


def tree_value(m: DiscretePOMDP, b: np.ndarray, horizon: int) -> float:
    """Optimal ``horizon``-step value by full expectimax over the belief tree (ground truth)."""
    if horizon == 0:
        return 0.0
    best = -np.inf
    for a in range(m.n_actions):
        q = float(b @ m.R[:, a])
        for o in range(m.n_observations):
            p = float(((b @ m.T[a]) * m.O[a, :, o]).sum())
            if p > 1e-15:
                q += m.discount * p * tree_value(m, belief_update(m, b, a, o)[0], horizon - 1)
        best = max(best, q)
    return best


@pytest.fixture(scope="module")
def tiger_policy() -> AlphaPolicy:
    changes: list[tuple[int, float]] = []
    p = solve_pbvi(tiger(), n_beliefs=64, max_iterations=3000, tol=1e-6,
                   rng=np.random.default_rng(0), progress=lambda i, c: changes.append((i, c)))
    assert changes[-1][1] < 1e-6 and changes[-1][0] < 3000  # stopped by the rule, not the cap
    assert [i for i, _ in changes] == list(range(1, len(changes) + 1))
    return p


def test_tiger_value_at_uniform_belief_is_the_published_19_37(tiger_policy: AlphaPolicy) -> None:
    v = tiger_policy.value([0.5, 0.5])
    # SARSOP's published 19.37 is rounded to 0.01 (+-0.005). PBVI stopped at a max change of
    # 1e-6, so it is within gamma*1e-6/(1-gamma) = 1.9e-5 of its fixed point: 0.006 covers
    # both and still fails for the known defect of adding the reward once per observation.
    assert v == pytest.approx(19.37, abs=0.006)
    assert tiger_policy.action([0.5, 0.5]) == 0  # listen
    assert tiger_policy.action([0.99, 0.01]) == 2  # tiger surely left: open the right door


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exact_finite_horizon_matches_the_belief_tree(seed: int) -> None:
    m = random_pomdp(seed, s=3, a=2, o=2, discount=0.9)
    beliefs = np.random.default_rng(seed + 100).dirichlet(np.ones(3), 8)
    for horizon in (1, 2, 3):
        pol = exact_value_iteration(m, horizon=horizon)
        for b in beliefs:
            # LP pruning drops vectors useful by < 1e-7; values are O(1): 1e-6 covers it.
            assert pol.value(b) == pytest.approx(tree_value(m, b, horizon), abs=1e-6)


def test_exact_tiger_short_horizons() -> None:
    m = tiger()
    assert exact_value_iteration(m, horizon=1).value([0.5, 0.5]) == pytest.approx(-1.0)
    # Listen twice: -1 - 0.95 (opening after one hearing: 0.85*10 - 0.15*100 < -1).
    assert exact_value_iteration(m, horizon=2).value([0.5, 0.5]) == pytest.approx(-1.95)
    assert tree_value(m, np.array([0.5, 0.5]), 4) == pytest.approx(
        exact_value_iteration(m, horizon=4).value([0.5, 0.5]), abs=1e-9)


# Seeds whose exact value functions stay small (3-8 vectors) so LP pruning takes seconds.
@pytest.mark.parametrize("seed", [0, 4, 7])
def test_pbvi_is_bounded_by_exact_and_close_on_its_belief_set(seed: int) -> None:
    m = random_pomdp(seed)
    exact_tol = 1e-5
    exact = exact_value_iteration(m, tol=exact_tol)
    pbvi = solve_pbvi(m, n_beliefs=50, max_iterations=1000, tol=1e-7,
                      rng=np.random.default_rng(seed))
    # Exact VI from a lower bound stops within gamma*tol/(1-gamma) = 4e-5 below V*; PBVI is a
    # lower bound of V*. So PBVI <= exact + 4e-5 (+1e-9 for LP/rounding noise).
    eps = m.discount * exact_tol / (1 - m.discount) + 1e-9
    tests = np.random.default_rng(99).dirichlet(np.ones(3), 2000)
    assert np.all(pbvi.values(tests) <= exact.values(tests) + eps)
    assert np.all(pbvi.values(pbvi.beliefs) <= exact.values(pbvi.beliefs) + eps)
    # On its own points PBVI's backups are exact Bellman backups, so it should be close to V*:
    # measured within 5e-5 on these problems; 1e-3 (0.1% of the O(1) values) leaves margin
    # yet catches a wrong backup (errors of 1e-2 and more).
    gap = np.abs(pbvi.values(pbvi.beliefs) - exact.values(pbvi.beliefs))
    assert gap.max() < 1e-3
    # The blind lower bound is below V* everywhere.
    assert np.all(blind_lower_bound(m).values(tests) <= exact.values(tests) + eps)


def _backup_trace(model: DiscretePOMDP, keep_improving: bool) -> np.ndarray:
    """Values on a fixed expanded belief set over 80 backups from the blind lower bound."""
    rng = np.random.default_rng(5)
    beliefs = default_beliefs(model)
    for _ in range(3):
        beliefs = expand_beliefs(model, beliefs, 40, rng)
    policy = blind_lower_bound(model)
    trace = [policy.values(beliefs)]
    for _ in range(80):
        policy = point_backup(model, beliefs, policy, keep_improving=keep_improving)
        trace.append(policy.values(beliefs))
    return np.asarray(trace)


@pytest.mark.parametrize("model", [tiger(), random_pomdp(3), random_pomdp(11, s=4, a=3, o=3)])
def test_values_on_the_belief_set_never_decrease_from_the_blind_lower_bound(
    model: DiscretePOMDP,
) -> None:
    trace = _backup_trace(model, keep_improving=True)
    # Values are sums of products of O(100) numbers: 1e-9 is far above rounding.
    assert np.all(np.diff(trace, axis=0) >= -1e-9)
    assert np.all(trace[-1] > trace[0])  # and they do improve from the bound


def test_plain_pbvi_backups_can_decrease_which_is_why_the_solver_keeps_improving() -> None:
    # Plain PBVI (Pineau 2003) keeps only the new vectors; the new vector of a point is optimal
    # there against the old set, but the old set was better at some successor beliefs, so a
    # value can drop (found on Tiger). Keeping the old vector where it is better (Perseus)
    # restores monotonicity on the set.
    plain = _backup_trace(tiger(), keep_improving=False)
    assert np.diff(plain, axis=0).min() < -0.01  # a real drop, not rounding
    assert np.all(np.diff(_backup_trace(tiger(), keep_improving=True), axis=0) >= -1e-9)


def test_one_backup_from_zero_counts_the_reward_once() -> None:
    m = tiger()
    zero = AlphaPolicy(np.zeros((1, 2)), np.zeros(1, np.int64), 3)
    beliefs = np.array([[0.5, 0.5], [0.9, 0.1], [0.02, 0.98]])
    once = point_backup(m, beliefs, zero, keep_improving=False)
    expected = (beliefs @ m.R).max(axis=1)  # max_a R(b, a): listen, listen, open-left
    # A handful of products of exact binary fractions: rounding only.
    assert once.values(beliefs) == pytest.approx(expected, abs=1e-12)


def test_alphas_are_stored_once() -> None:
    m = random_pomdp(4)
    p = solve_pbvi(m, n_beliefs=60, max_iterations=200, tol=1e-6,
                   rng=np.random.default_rng(1))
    rows = np.column_stack([p.alphas, p.actions])
    assert len(np.unique(rows, axis=0)) == len(rows)
    assert len(p.alphas) <= len(p.beliefs)


def test_solver_is_reproducible_and_respects_its_caps() -> None:
    m = random_pomdp(7, s=4, a=3, o=3)
    runs = [solve_pbvi(m, n_beliefs=30, max_iterations=40, tol=1e-9,
                       rng=np.random.default_rng(42)) for _ in range(2)]
    assert np.array_equal(runs[0].alphas, runs[1].alphas)
    assert np.array_equal(runs[0].beliefs, runs[1].beliefs)
    calls: list[int] = []
    solve_pbvi(m, n_beliefs=30, max_iterations=7, tol=0.0, rng=np.random.default_rng(0),
               progress=lambda i, c: calls.append(i))
    assert calls == list(range(1, 8))
    assert len(runs[0].beliefs) <= 30


def test_expansion_adds_reachable_beliefs_and_at_most_doubles() -> None:
    m = tiger()
    b0 = np.array([[0.5, 0.5]])
    b1 = expand_beliefs(m, b0, 10, np.random.default_rng(0))
    assert len(b1) == 2
    # From uniform the only new beliefs one step away are (0.85, 0.15) and (0.15, 0.85).
    assert sorted(b1[1].round(12).tolist()) == [0.15, 0.85]
    b = b0
    for _ in range(6):
        nxt = expand_beliefs(m, b, 10, np.random.default_rng(1))
        assert len(b) <= len(nxt) <= min(2 * len(b), 10)
        assert np.allclose(nxt.sum(axis=1), 1.0) and np.all(nxt >= 0)
        b = nxt


def test_action_values_rank_actions_by_their_best_alpha() -> None:
    alphas = np.array([[1.0, 0.0], [0.0, 1.0], [0.6, 0.6], [0.2, 0.1]])
    p = AlphaPolicy(alphas, np.array([0, 1, 2, 0]), n_actions=4)
    b = np.array([0.3, 0.7])
    assert p.value(b) == pytest.approx(0.7)
    assert p.action(b) == 1
    assert p.action_values(b).tolist() == pytest.approx([0.3, 0.7, 0.6, -np.inf])
    assert p.values(np.array([[1.0, 0.0], [0.5, 0.5]])).tolist() == pytest.approx([1.0, 0.6])
    with pytest.raises(ValueError, match="actions must lie in"):
        AlphaPolicy(alphas, np.array([0, 1, 2, 4]), n_actions=4)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_prune_keeps_exactly_the_useful_vectors(seed: int) -> None:
    rng = np.random.default_rng(seed)
    vecs = rng.normal(size=(12, 3))
    kept, _ = prune(vecs, np.arange(12))
    grid = rng.dirichlet(np.ones(3), 4000)
    # The upper surface is unchanged (LP margin 1e-7: far below the O(1) values).
    assert np.allclose((grid @ kept.T).max(1), (grid @ vecs.T).max(1), atol=1e-7)
    # Every kept vector wins somewhere: its LP witness margin against the others is > 0.
    for i in range(len(kept)):
        others = np.delete(kept, i, axis=0)
        if len(others):
            assert sup_distance(AlphaPolicy(kept, np.zeros(len(kept), np.int64), 1),
                                AlphaPolicy(others, np.zeros(len(others), np.int64), 1)) > 0


def test_sup_distance_matches_a_fine_grid_in_two_states() -> None:
    p = AlphaPolicy(np.array([[0.0, 1.0], [1.0, 0.0]]), np.zeros(2, np.int64), 1)
    q = AlphaPolicy(np.array([[0.5, 0.5]]), np.zeros(1, np.int64), 1)
    x = np.linspace(0.0, 1.0, 10_001)
    grid = np.column_stack([x, 1 - x])
    brute = np.abs(p.values(grid) - q.values(grid)).max()
    # Exact optimum is 0.5 at a corner, on the grid: LP tolerance only.
    assert sup_distance(p, q) == pytest.approx(brute, abs=1e-9) == pytest.approx(0.5)


def test_bad_solver_arguments_are_refused() -> None:
    m = tiger()
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="n_beliefs=0"):
        solve_pbvi(m, n_beliefs=0, max_iterations=5, tol=1e-3, rng=rng)
    with pytest.raises(ValueError, match="tol = -1"):
        solve_pbvi(m, n_beliefs=5, max_iterations=5, tol=-1.0, rng=rng)
    with pytest.raises(ValueError, match=r"initial_beliefs must be \(M, 2\)"):
        solve_pbvi(m, n_beliefs=5, max_iterations=5, tol=1e-3, rng=rng,
                   initial_beliefs=[0.5, 0.5])
    with pytest.raises(ValueError, match="exactly one of horizon or tol"):
        exact_value_iteration(m)
    with pytest.raises(ValueError, match="horizon = 0"):
        exact_value_iteration(m, horizon=0)


def test_lookahead_q_is_the_bellman_backup_of_the_policy(tiger_policy: AlphaPolicy) -> None:
    m = tiger()
    b = np.array([0.5, 0.5])
    q = lookahead_q(m, tiger_policy, b)
    listen = -1.0 + 0.95 * (0.5 * tiger_policy.value([0.85, 0.15])
                            + 0.5 * tiger_policy.value([0.15, 0.85]))
    opened = -45.0 + 0.95 * tiger_policy.value([0.5, 0.5])  # 0.5*(-100) + 0.5*10, then reset
    # Same sums in another order: rounding only.
    assert q == pytest.approx([listen, opened, opened], abs=1e-9)
    # At convergence the policy is (nearly) its own backup on its points. The solver stopped
    # at a max change of 1e-6 on the set; measured disagreement is ~1e-7, and a wrong
    # lookahead (reward twice, unnormalised future) is off by >= 1.
    for point in tiger_policy.beliefs:
        assert lookahead_q(m, tiger_policy, point).max() == pytest.approx(
            tiger_policy.value(point), abs=1e-6)
