"""The upper (room-level) POMDP built from the bundled maps, and its PBVI policy."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from maps.model import Map
from policies.planning.discrete_pomdp import belief_update
from policies.planning.pbvi import AlphaPolicy, lookahead_q, solve_pbvi
from policies.planning.room_graph_pomdp import (
    UpperParams,
    action_index,
    build_upper_pomdp,
    decode_action,
    observation_index,
    room_transition,
)

SOLVE = {"n_beliefs": 120, "max_iterations": 400, "tol": 1e-3}


@pytest.fixture(scope="module")
def solved_a(map_a: Map) -> tuple[AlphaPolicy, float]:
    model = build_upper_pomdp(map_a, UpperParams())
    t0 = time.perf_counter()
    policy = solve_pbvi(model, rng=np.random.default_rng(0), **SOLVE)  # type: ignore[arg-type]
    return policy, time.perf_counter() - t0


def test_both_maps_build_valid_models(map_a: Map, map_c: Map) -> None:
    for world in (map_a, map_c):
        m = build_upper_pomdp(world)  # DiscretePOMDP's checker runs in the constructor
        n = len(world.rooms)
        assert m.T.shape == (n * n, n, n) and m.O.shape == (n * n, n, 6) and m.R.shape == (n, n * n)
        assert m.state_names == world.room_names()
        assert m.observation_names == ("det|yes", "det|no", "det|none",
                                       "none|yes", "none|no", "none|none")
        assert "search:kitchen|ask:study" in m.action_names


def test_transitions_follow_the_room_graph(map_a: Map) -> None:
    p = UpperParams(p_stay=0.7)
    m = build_upper_pomdp(map_a, p)
    rooms = map_a.room_names()
    adj = map_a.adjacency()
    assert np.all(m.T == m.T[0])  # the robber ignores the cop's action
    for i, r in enumerate(rooms):
        row = m.T[0, i]
        assert row[i] == pytest.approx(0.7)
        for j, other in enumerate(rooms):
            if other in adj[r]:
                assert row[j] == pytest.approx(0.3 / len(adj[r]))
            elif j != i:
                assert row[j] == 0.0
    hallway = rooms.index("hallway")
    assert m.T[0, rooms.index("kitchen"), hallway] == pytest.approx(0.3)  # its only door
    assert m.T[0, hallway, rooms.index("kitchen")] == pytest.approx(0.3 / 5)


def test_observations_factor_into_detection_times_answer(map_a: Map) -> None:
    p = UpperParams(p_detect=0.4, p_false_detect=0.02, human_error=0.1, p_no_answer=0.25)
    m = build_upper_pomdp(map_a, p)
    rooms = map_a.room_names()
    a = action_index(rooms, "kitchen", "study")
    k, s = rooms.index("kitchen"), rooms.index("study")
    lib = rooms.index("library")
    det_yes = observation_index(True, "yes")
    none_no = observation_index(False, "no")
    none_none = observation_index(False, None)
    # Robber in the kitchen: seen with 0.4; "in the study?" -> "no" unless wrong (0.1).
    assert m.O[a, k, det_yes] == pytest.approx(0.4 * 0.75 * 0.1)
    assert m.O[a, k, none_no] == pytest.approx(0.6 * 0.75 * 0.9)
    # Robber in the study: false positive only; truthful "yes" with 0.9 of answers.
    assert m.O[a, s, det_yes] == pytest.approx(0.02 * 0.75 * 0.9)
    assert m.O[a, lib, none_none] == pytest.approx(0.98 * 0.25)
    # Full factorisation for every action and state.
    o = m.O.reshape(m.n_actions, m.n_states, 2, 3)
    det = o.sum(axis=3)
    ans = o.sum(axis=2)
    assert np.allclose(o, det[..., :, None] * ans[..., None, :], atol=1e-15)


def test_rewards_pay_for_searching_the_robbers_room(map_c: Map) -> None:
    m = build_upper_pomdp(map_c, UpperParams(reward_found=7.0, search_cost=0.5))
    rooms = map_c.room_names()
    for s, room in enumerate(rooms):
        for ask in rooms:
            assert m.R[s, action_index(rooms, room, ask)] == 7.0
            other = rooms[(s + 1) % len(rooms)]
            assert m.R[s, action_index(rooms, other, ask)] == -0.5


def test_detect_override_by_room_and_isolated_rooms(map_a: Map) -> None:
    m = build_upper_pomdp(map_a, UpperParams(p_detect_by_room={"hallway": 0.05}))
    rooms = map_a.room_names()
    h = rooms.index("hallway")
    a = action_index(rooms, "hallway", "hallway")
    assert m.O[a, h, :3].sum() == pytest.approx(0.05)
    assert UpperParams(p_detect_by_room={"b": 0.1, "a": 0.2}).p_detect_by_room == (
        ("a", 0.2), ("b", 0.1))
    with pytest.raises(ValueError, match="unknown p_detect_by_room room 'attic'"):
        build_upper_pomdp(map_a, UpperParams(p_detect_by_room={"attic": 0.5}))
    # A map with no doors: the robber never moves.
    closed = replace(map_a, doors=())
    assert np.array_equal(room_transition(closed, 0.5), np.eye(len(rooms)))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"p_stay": -0.1}, "p_stay"),
        ({"p_detect": 1.5}, "p_detect"),
        ({"human_error": float("nan")}, "human_error"),
        ({"p_no_answer": -1e-3}, "p_no_answer"),
        ({"p_false_detect": 2.0}, "p_false_detect"),
        ({"reward_found": -1.0}, "reward_found"),
        ({"search_cost": float("inf")}, "search_cost"),
        ({"discount": 1.0}, "discount"),
        ({"p_detect_by_room": {"kitchen": 1.2}}, "p_detect_by_room"),
    ],
)
def test_bad_params_name_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ValueError, match=f"UpperParams.{field}"):
        UpperParams(**kwargs)  # type: ignore[arg-type]


def test_action_and_observation_indices_round_trip(map_a: Map) -> None:
    rooms = map_a.room_names()
    m = build_upper_pomdp(map_a)
    for i, name in enumerate(m.action_names):
        search, ask = decode_action(rooms, i)
        assert name == f"search:{search}|ask:{ask}"
        assert action_index(rooms, search, ask) == i
    for det in (True, False):
        for ans in ("yes", "no", None):
            name = m.observation_names[observation_index(det, ans)]
            assert name == f"{'det' if det else 'none'}|{ans or 'none'}"
    with pytest.raises(ValueError, match="unknown search room 'attic'"):
        action_index(rooms, "attic", "study")
    with pytest.raises(ValueError, match="answer = 'maybe'"):
        observation_index(False, "maybe")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="out of range"):
        decode_action(rooms, len(rooms) ** 2)


def test_a_yes_answer_and_a_detection_move_the_belief(map_a: Map) -> None:
    m = build_upper_pomdp(map_a)
    rooms = map_a.room_names()
    b = np.full(len(rooms), 1 / len(rooms))
    k = rooms.index("kitchen")
    a = action_index(rooms, "study", "kitchen")
    after, _ = belief_update(m, b, a, observation_index(False, "yes"))
    # By hand: predict through the room graph, then weigh the kitchen by (1 - e) : e, the
    # search of the study (no detection) by (1 - p_detect) there, 1 - p_false elsewhere.
    e, params = UpperParams().human_error, UpperParams()
    pred = b @ room_transition(map_a, params.p_stay)
    lik = np.where(np.arange(len(rooms)) == k, 1 - e, e) * np.where(
        np.arange(len(rooms)) == rooms.index("study"), 1 - params.p_detect,
        1 - params.p_false_detect)
    np.testing.assert_allclose(after, pred * lik / (pred * lik).sum(), rtol=1e-12)
    assert after.argmax() == k and after[k] > 2.5 * b[k]
    after, _ = belief_update(m, b, action_index(rooms, "kitchen", "study"),
                             observation_index(True, None))
    assert after.argmax() == k


def test_policy_searches_the_room_holding_most_belief(
    map_a: Map, solved_a: tuple[AlphaPolicy, float]
) -> None:
    policy, seconds = solved_a
    rooms = map_a.room_names()
    for i, room in enumerate(rooms):
        b = np.full(len(rooms), 0.1 / (len(rooms) - 1))
        b[i] = 0.9
        search, _ = decode_action(rooms, policy.action(b))
        assert search == room, (room, search)
    kitchen = np.zeros(len(rooms))
    kitchen[rooms.index("kitchen")] = 1.0
    assert decode_action(rooms, policy.action(kitchen))[0] == "kitchen"
    ranked = policy.action_values(kitchen)
    assert decode_action(rooms, int(np.argmax(ranked)))[0] == "kitchen"
    # Lookahead Q ranks all 36 actions: every "search:kitchen" beats every other search.
    q = lookahead_q(build_upper_pomdp(map_a), policy, kitchen)
    k = rooms.index("kitchen")
    n = len(rooms)
    assert q[k * n:(k + 1) * n].min() > np.delete(q, np.s_[k * n:(k + 1) * n]).max()
    print(f"\nmapA upper PBVI solve: {seconds:.2f} s, {len(policy.alphas)} alphas, "
          f"{len(policy.beliefs)} beliefs")
    # "Seconds" was the goal; 60 s is a loaded-machine ceiling, 20x the measured time.
    assert seconds < 60.0


def test_map_c_policy_searches_the_likely_room(map_c: Map) -> None:
    model = build_upper_pomdp(map_c)
    policy = solve_pbvi(model, n_beliefs=60, max_iterations=300, tol=1e-3,
                        rng=np.random.default_rng(1))
    rooms = map_c.room_names()
    for i, room in enumerate(rooms):
        b = np.full(len(rooms), 0.05 / (len(rooms) - 1))
        b[i] = 0.95
        assert decode_action(rooms, policy.action(b))[0] == room
    # Values are bounded by the reward rates: +10 forever at best, -1 forever at worst.
    v = policy.value(np.full(len(rooms), 1 / len(rooms)))
    assert -1.0 / (1 - model.discount) < v < 10.0 / (1 - model.discount)
