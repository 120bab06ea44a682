"""DiscretePOMDP: the model checker, the Bayes belief update and the Tiger problem."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from policies.planning.discrete_pomdp import DiscretePOMDP, belief_update, check_belief, tiger


def random_pomdp(rng: np.random.Generator, s: int = 3, a: int = 2, o: int = 2,
                 discount: float = 0.9) -> DiscretePOMDP:
    t = rng.dirichlet(np.ones(s), size=(a, s))
    obs = rng.dirichlet(np.ones(o), size=(a, s))
    return DiscretePOMDP(t, obs, rng.uniform(-1.0, 1.0, (s, a)), discount)


def test_tiger_is_the_classic_problem() -> None:
    m = tiger()
    assert (m.n_states, m.n_actions, m.n_observations) == (2, 3, 2)
    assert m.discount == 0.95
    listen, left, right = (m.action_index(n) for n in ("listen", "open-left", "open-right"))
    assert m.R[:, listen].tolist() == [-1.0, -1.0]
    assert m.R[m.state_index("tiger-left"), left] == -100.0
    assert m.R[m.state_index("tiger-right"), left] == 10.0
    assert m.R[m.state_index("tiger-left"), right] == 10.0
    assert m.O[listen, 0].tolist() == [0.85, 0.15]
    assert np.array_equal(m.T[listen], np.eye(2))
    assert np.all(m.T[left] == 0.5) and np.all(m.O[right] == 0.5)


def test_listening_updates_the_tiger_belief() -> None:
    m = tiger()
    b, p = belief_update(m, [0.5, 0.5], "listen", "hear-left")
    assert p == pytest.approx(0.5, abs=1e-15)  # symmetric problem: exact up to rounding
    assert b.tolist() == pytest.approx([0.85, 0.15], abs=1e-15)
    b2, p2 = belief_update(m, b, 0, 0)
    # Two concordant hearings: 0.85^2 / (0.85^2 + 0.15^2); one rounding per operation.
    assert b2[0] == pytest.approx(0.85**2 / (0.85**2 + 0.15**2), abs=1e-14)
    assert p2 == pytest.approx(0.85 * 0.85 + 0.15 * 0.15, abs=1e-14)
    reset, _ = belief_update(m, b2, "open-left", "hear-right")
    assert reset.tolist() == pytest.approx([0.5, 0.5], abs=1e-15)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), s=st.integers(1, 5), o=st.integers(1, 4))
def test_belief_update_matches_the_enumerated_joint(seed: int, s: int, o: int) -> None:
    rng = np.random.default_rng(seed)
    m = random_pomdp(rng, s=s, a=2, o=o)
    b = rng.dirichlet(np.ones(s))
    a = int(rng.integers(2))
    total = 0.0
    for obs in range(o):
        # Brute force: p(s, s', o) = b(s) T[a,s,s'] O[a,s',o], marginalised over s.
        joint = np.zeros(s)
        for i in range(s):
            for j in range(s):
                joint[j] += b[i] * m.T[a, i, j] * m.O[a, j, obs]
        if joint.sum() < 1e-300:
            continue
        post, p = belief_update(m, b, a, obs)
        total += p
        # Sums of <= 25 products of numbers in [0, 1]: rounding stays below 1e-12.
        assert p == pytest.approx(joint.sum(), rel=1e-12, abs=1e-300)
        assert post == pytest.approx(joint / joint.sum(), abs=1e-12)
        assert post.sum() == pytest.approx(1.0, abs=1e-12)
    assert total == pytest.approx(1.0, abs=1e-12)  # observation probabilities sum to one


def test_impossible_observation_is_refused() -> None:
    t = np.ones((1, 2, 2)) * 0.5
    o = np.array([[[1.0, 0.0], [1.0, 0.0]]])
    m = DiscretePOMDP(t, o, np.zeros((2, 1)), 0.9)
    with pytest.raises(ValueError, match="probability 0"):
        belief_update(m, [0.5, 0.5], 0, 1)


def test_belief_and_index_checks() -> None:
    m = tiger()
    with pytest.raises(ValueError, match="shape"):
        check_belief(m, [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="not a probability vector"):
        check_belief(m, [0.7, 0.7])
    with pytest.raises(ValueError, match="not a probability vector"):
        check_belief(m, [1.5, -0.5])
    with pytest.raises(ValueError, match="unknown action 'jump'"):
        belief_update(m, [0.5, 0.5], "jump", 0)
    with pytest.raises(ValueError, match="observation index 2 out of range"):
        belief_update(m, [0.5, 0.5], 0, 2)


Edit = Callable[[np.ndarray, np.ndarray, np.ndarray], None]


def _valid() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.full((2, 3, 3), 1 / 3), np.full((2, 3, 2), 0.5), np.zeros((3, 2))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t, o, r: t.__setitem__((1, 2, 0), -0.1), r"T\[1, 2, 0\] = -0.1 is negative"),
        (lambda t, o, r: t.__setitem__((0, 1, 2), 0.5), r"T\[0, 1, :\] sums to 1.16"),
        (lambda t, o, r: o.__setitem__((1, 0, 1), 0.6), r"O\[1, 0, :\] sums to 1.1"),
        (lambda t, o, r: o.__setitem__((0, 2, 0), math.nan), r"O\[0, 2, 0\] = nan is not finite"),
        (lambda t, o, r: r.__setitem__((2, 1), math.inf), r"R\[2, 1\] = inf is not finite"),
    ],
)
def test_model_checker_names_array_index_and_value(edit: Edit, message: str) -> None:
    t, o, r = _valid()
    edit(t, o, r)
    with pytest.raises(ValueError, match=message):
        DiscretePOMDP(t, o, r, 0.9)


def test_model_checker_shapes_discount_and_names() -> None:
    t, o, r = _valid()
    DiscretePOMDP(t, o, r, 0.9)  # the unedited model is valid
    with pytest.raises(ValueError, match=r"T must be \(A, S, S\)"):
        DiscretePOMDP(np.full((2, 3, 2), 0.5), o, r, 0.9)
    with pytest.raises(ValueError, match=r"O must be \(A=2, S=3"):
        DiscretePOMDP(t, np.full((2, 2, 2), 0.5), r, 0.9)
    with pytest.raises(ValueError, match=r"R must be \(S=3, A=2\)"):
        DiscretePOMDP(t, o, r.T, 0.9)
    with pytest.raises(ValueError, match="T must have 3 dimensions"):
        DiscretePOMDP(t[0], o, r, 0.9)
    for g in (0.0, 1.0, -0.5, math.nan):
        with pytest.raises(ValueError, match="discount"):
            DiscretePOMDP(t, o, r, g)
    with pytest.raises(ValueError, match="state_names has 2 names for 3"):
        DiscretePOMDP(t, o, r, 0.9, state_names=("x", "y"))
    with pytest.raises(ValueError, match=r"action_names repeats names \['go'\]"):
        DiscretePOMDP(t, o, r, 0.9, action_names=("go", "go"))


def test_rows_within_tolerance_pass_and_arrays_are_frozen_copies() -> None:
    t, o, r = _valid()
    t[0, 0] = [1 / 3 + 5e-10, 1 / 3, 1 / 3]  # off by 5e-10 < 1e-9: accepted
    m = DiscretePOMDP(t, o, r, 0.9)
    t[0, 0, 0] = 7.0  # the caller's array changes; the model's copy does not
    assert m.T[0, 0, 0] < 1.0
    with pytest.raises(ValueError, match="read-only"):
        m.T[0, 0, 0] = 0.0
    assert m.state_names == ("s0", "s1", "s2") and m.observation_names == ("o0", "o1")
    t[0, 0] = [1 / 3 + 5e-9, 1 / 3, 1 / 3]  # off by 5e-9 > 1e-9: refused
    with pytest.raises(ValueError, match="sums to"):
        DiscretePOMDP(t, o, r, 0.9)
