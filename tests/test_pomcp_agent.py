"""The POMCP baseline (cnr.experiment.pomcp_agent): pomdp-py's POMCP against exact value
iteration, the generative model against the upper POMDP's rates, reproducibility, and an
episode on map A."""

from __future__ import annotations

import math
import os
import random
import statistics
import subprocess
import sys
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cnr.bench.hierarchy import sample_belief, sample_pose
from cnr.experiment.agents import make_agent
from cnr.experiment.episode import Episode, EpisodeParams, EpisodeSeeds
from cnr.experiment.names import BASELINES
from cnr.experiment.pomcp_agent import (
    PomcpAgent,
    RoomObservationModel,
    RoomSearchBlackbox,
    RoomTransitionModel,
    calibrate_num_sims,
)
from cnr.experiment.pomcp_model import (
    BUDGET_100X_SIMS,
    DEFAULT_NUM_SIMS,
    PomcpParams,
    RoomSearchModel,
)
from maps.loader import parse_map, to_yaml_dict
from maps.model import Map, Pose2D
from policies.planning.pbvi import exact_value_iteration, lookahead_q
from policies.planning.room_graph_pomdp import (
    UpperParams,
    action_index,
    build_upper_pomdp,
    room_transition,
)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def two_rooms(map_a: Map) -> Map:
    """Map A's study and library (one door between them), the cop in the study."""
    d = to_yaml_dict(map_a)
    keep = {"study", "library"}
    d["name"] = "two_rooms"
    d["bounds"] = [-3.5, -2.5, 5.0, -0.5]
    d["rooms"] = [r for r in d["rooms"] if r["name"] in keep]
    d["doors"] = [x for x in d["doors"] if set(x["rooms"]) <= keep]
    d["objects"] = [o for o in d["objects"] if o["room"] in keep]
    d["cameras"] = [c for c in d["cameras"] if c["room"] in keep]
    d["cop_start"] = {"x": -1.25, "y": -1.5, "heading_rad": 0.0}
    return parse_map(d, "two rooms")


# ---------------------------------------------------------------- (1) POMCP vs exact VI


def test_pomcp_root_value_matches_exact_value_iteration(two_rooms: Map) -> None:
    """pomdp-py's POMCP on the 2-room search against exact value iteration of the same model
    as arrays (``as_discrete_pomdp``), finite horizon H = 5 decisions.

    Moves take one step here (``metres_per_step`` 10 m), so decisions and steps coincide:
    POUCT acts at step depths 0..max_depth, so ``max_depth = H - 1`` is the horizon of
    ``exact_value_iteration(horizon=H)``, and the search rollout covers what is left of it.

    Tolerance: the chosen action's Q estimate is the mean of ~19 000 returns (spread over
    seeds 0.003-0.008); UCT's mean also carries a bias, from the exploration below the root
    (down) and the greedy choice among noisy estimates at inner nodes (up): over 7 seeds and
    exploration constants 1 and 3 the estimate was V - 0.026 ... V + 0.005 (V - 0.06 at 10).
    ``|Q - V| <= 0.1`` (5% of |V|) allows that with a margin. The chosen action must also be
    optimal to within 0.05, less than the 0.072 a question is worth here: POMCP must find
    that asking pays."""
    up = UpperParams(p_detect=0.5)
    params = PomcpParams(upper=up, discount=0.9, metres_per_step=10.0, num_sims=20_000,
                         max_depth=4, exploration_const=1.0, n_particles=1000)
    model = RoomSearchModel(two_rooms, params)
    assert model.steps == [[1, 1], [1, 1]]
    dp = model.as_discrete_pomdp()
    horizon = 5
    v_h = exact_value_iteration(dp, horizon=horizon)
    v_h1 = exact_value_iteration(dp, horizon=horizon - 1)
    states = model.all_states()
    b = np.zeros(len(states))
    b[states.index(model.state(0, 0))] = 0.2  # robber in the study (the cop's room)
    b[states.index(model.state(0, 1))] = 0.8  # ... or in the library
    value = v_h.value(b)
    q = lookahead_q(dp, v_h1, b)
    assert value == pytest.approx(q.max(), abs=1e-9)
    move_no_question = dp.action_names.index("to:library|ask:-1")
    assert value - q[move_no_question] > 0.07  # a question is worth something here

    plan = PomcpAgent(two_rooms, params=params, seed=1).plan(
        {"study": 0.2, "library": 0.8}, "study")
    chosen = plan.action
    visits, q_hat = next((n, v) for a, n, v in plan.root if a is chosen)
    q_exact = q[dp.action_names.index(f"to:{model.rooms[chosen.target]}|ask:{chosen.ask}")]
    print(f"\nV_exact={value:.4f} chosen={chosen.name} Q_exact={q_exact:.4f} "
          f"Q_pomcp={q_hat:.4f} ({visits} visits)")
    assert visits > 5_000
    assert abs(q_hat - value) <= 0.1
    assert value - q_exact <= 0.05
    assert chosen.ask >= 0


def test_discrete_model_keeps_the_per_step_discount(two_rooms: Map) -> None:
    """A k-step move in ``as_discrete_pomdp``: cost -(1 + g) for k = 2, and the decision goes
    on with probability g (else it ends): one step of exact value iteration sees the cost,
    two see the discount g^2 on what follows."""
    params = PomcpParams(discount=0.9, metres_per_step=2.5)
    model = RoomSearchModel(two_rooms, params)
    assert model.steps == [[1, 2], [2, 1]]
    dp = model.as_discrete_pomdp()
    s = model.state(0, 1)
    si = model.all_states().index(s)
    move = dp.action_names.index("to:library|ask:-1")
    assert dp.R[si, move] == pytest.approx(-1.9)
    assert dp.T[move, si].sum() == pytest.approx(1.0)
    captured = [i for i, x in enumerate(model.all_states()) if x.captured]
    # Ends: the capture on arrival (0.93^2 + 0.07^2 of the robber still in the library, times
    # p_detect 0.1) plus the discount's 1 - g; both go to absorbing zero-reward states.
    p_home = float(np.linalg.matrix_power(model.robber_step, 2)[1, 1])
    assert dp.T[move, si, captured].sum() == pytest.approx(0.9 * p_home * 0.1 + 0.1)


# ---------------------------------------------------------------- (2) the generative model


def test_model_probabilities_sum_to_one_and_match_the_upper_pomdp(map_a: Map) -> None:
    up = UpperParams()
    model = RoomSearchModel(map_a, PomcpParams(upper=up))
    rooms = model.rooms
    n = len(rooms)
    upper = build_upper_pomdp(map_a, up)
    walk = upper.T[0]  # the upper POMDP's robber: the same for every action
    np.testing.assert_allclose(walk, room_transition(map_a, 0.93))  # the documented p_stay
    o_upper = upper.O.reshape(n * n, n, 2, 3)  # [action, s', det, answer]
    states = model.all_states()
    obs = list(model.observations.values())
    actions = {a for acts in model.actions for a in acts}
    for s in states:
        for a in model.actions[s.cop]:
            row = [model.transition_probability(nxt, s, a) for nxt in states]
            assert sum(row) == pytest.approx(1.0, abs=1e-12)
            if s.captured:
                continue
            # Robber: P^k of the upper POMDP's walk, k the move's steps (1 to stay).
            k = model.steps[s.cop][a.target]
            step_k = np.linalg.matrix_power(walk, k)
            for r2 in range(n):
                marginal = sum(model.transition_probability(model.state(a.target, r2, c), s, a)
                               for c in (False, True))
                assert marginal == pytest.approx(step_k[s.robber, r2], abs=1e-12)
                # Detection: the upper's p_detect in the cop's room; no false alarms.
                caught = model.transition_probability(model.state(a.target, r2, True), s, a)
                if r2 == a.target:
                    det = o_upper[action_index(rooms, rooms[r2], rooms[0]), r2, 0].sum()
                    assert caught == pytest.approx(marginal * det, abs=1e-12)
                    assert det == pytest.approx(up.p_detect)
                else:
                    assert caught == 0.0
    for nxt in states:
        for a in actions:
            probs = [model.observation_probability(o, nxt, a) for o in obs]
            assert sum(probs) == pytest.approx(1.0, abs=1e-12)
            if nxt.captured or a.ask < 0:
                continue
            # Answers: the upper's (1 - p_no_answer) * (1 - human_error | human_error).
            answer = o_upper[action_index(rooms, rooms[0], rooms[a.ask]), nxt.robber].sum(axis=0)
            for i, y in enumerate(("yes", "no", None)):
                p = model.observation_probability(model.observations[(False, y)], nxt, a)
                assert p == pytest.approx(answer[i], abs=1e-12)


def test_rewards_steps_and_stay_values(map_a: Map) -> None:
    params = PomcpParams()
    g = params.discount
    model = RoomSearchModel(map_a, params)
    bb = RoomSearchBlackbox(model)
    idx = {r: i for i, r in enumerate(model.rooms)}
    # Travel in steps at 0.25 m per step along the door route between centroids.
    assert model.steps[idx["hallway"]][idx["kitchen"]] == 16
    assert model.steps[idx["hallway"]][idx["billiard room"]] == 26
    s = model.state(idx["hallway"], idx["study"])
    for a in model.actions[s.cop]:
        k = model.decision_steps(s, a)
        assert model.reward(s, a) == pytest.approx(-sum(g**i for i in range(k)))
        nxt, _, r, steps = bb.sample(s, a)
        assert (r, steps) == (model.reward(s, a), k) and nxt.cop == a.target
    caught = model.state(idx["hallway"], idx["hallway"], True)
    assert bb.sample(caught, model.stay[caught.cop])[2:] == (0.0, params.max_depth + 1)
    # The search rollout's exact return against sampled searches (4.5 standard errors).
    saved = random.getstate()
    random.seed(1)
    try:
        for cop, robber, m in (("hallway", "kitchen", 60), ("kitchen", "kitchen", 40)):
            start = model.state(idx[cop], idx[robber])
            returns = []
            for _ in range(4000):
                x, total = start, 0.0
                for i in range(m):
                    if x.captured:
                        break
                    total -= g**i
                    x = model.sample_next(x, model.stay[x.cop])
                returns.append(total)
            exact = model.stay_values[m][start.cop][start.robber]
            _, _, value, steps = bb.sample(start, model.rollouts[m])
            assert (value, steps) == (exact, m)
            se = statistics.stdev(returns) / math.sqrt(len(returns))
            assert abs(statistics.mean(returns) - exact) <= 4.5 * se, (cop, robber)
    finally:
        random.setstate(saved)


def _binomial_check(counts: Counter[Any], exact: dict[Any, float], n: int) -> None:
    """Every outcome's frequency within 4.5 binomial standard deviations of its probability
    (a false alarm has probability < 1e-5 per outcome; the draws are seeded anyway), and no
    outcome of probability 0 drawn."""
    assert set(counts) <= {k for k, p in exact.items() if p > 0}
    for k, p in exact.items():
        if p > 0:
            sd = math.sqrt(p * (1 - p) / n)
            assert abs(counts[k] / n - p) <= 4.5 * sd + 1e-12, (k, counts[k] / n, p)


def test_sampling_matches_the_probabilities(map_a: Map) -> None:
    up = UpperParams()
    model = RoomSearchModel(map_a, PomcpParams(upper=up))
    t_model, o_model = RoomTransitionModel(model), RoomObservationModel(model)
    idx = {r: i for i, r in enumerate(model.rooms)}
    states = model.all_states()
    n = 20_000
    saved = random.getstate()
    random.seed(0)
    try:
        cases = [("hallway", "hallway", "hallway"), ("hallway", "study", "kitchen"),
                 ("study", "library", "hallway"), ("kitchen", "hallway", "hallway")]
        for cop, robber, target in cases:
            s = model.state(idx[cop], idx[robber])
            a = next(x for x in model.actions[s.cop] if x.target == idx[target] and x.ask < 0)
            counts = Counter(t_model.sample(s, a) for _ in range(n))
            _binomial_check(counts, {x: t_model.probability(x, s, a) for x in states}, n)
        # Stay-and-search from the robber's room: p_detect of the draws end in capture.
        s = model.state(idx["hallway"], idx["hallway"])
        stay = model.stay[s.cop]
        caught = sum(t_model.sample(s, stay).captured for _ in range(n))
        exact = up.p_stay * up.p_detect
        assert abs(caught / n - exact) <= 4.5 * math.sqrt(exact * (1 - exact) / n)
        obs = list(model.observations.values())
        for robber, ask in (("kitchen", "kitchen"), ("kitchen", "study"), ("study", None)):
            nxt = model.state(idx["hallway"], idx[robber])
            a = next(x for x in model.actions[nxt.cop]
                     if x.target == nxt.cop and x.ask == (idx[ask] if ask else -1))
            counts = Counter(o_model.sample(nxt, a) for _ in range(n))
            _binomial_check(counts, {o: o_model.probability(o, nxt, a) for o in obs}, n)
    finally:
        random.setstate(saved)


# ---------------------------------------------------------------- (3) reproducibility


def _decisions(world: Map, seed: int, n: int = 8) -> list[tuple[object, ...]]:
    rng = np.random.default_rng(0)
    agent = PomcpAgent(world, seed=seed)
    rooms = world.room_names()
    out: list[tuple[object, ...]] = []
    for i in range(n):
        b = sample_belief(world, 20, rng)
        pose = Pose2D(*sample_pose(world, rooms[i % len(rooms)], rng))
        d = agent.decide(b, pose)
        assert agent.last_plan is not None
        root = tuple((a.name, visits, value) for a, visits, value in agent.last_plan.root)
        out.append((d.path_xy, d.questions, d.search_room, agent.last_plan.action.name, root))
    return out


_SUBPROCESS = """
import sys
from maps import bundled_map_path
from maps.loader import load_map
sys.path.insert(0, {tests!r})
from test_pomcp_agent import _decisions
print(repr(_decisions(load_map(bundled_map_path("mapA")), 3)))
"""


def test_same_seed_gives_identical_decisions(map_a: Map) -> None:
    before = random.getstate()
    first = _decisions(map_a, seed=3)
    assert random.getstate() == before  # the global stream is left as it was
    assert first == _decisions(map_a, seed=3)
    assert first != _decisions(map_a, seed=4)  # the seed is what makes them equal
    # Another process with another string-hash seed decides the same, to the last bit.
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    out = subprocess.run([sys.executable, "-c", _SUBPROCESS.format(tests=str(ROOT / "tests"))],
                         capture_output=True, text=True, check=True, cwd=ROOT, env=env)
    assert out.stdout.strip() == repr(first)


# ---------------------------------------------------------------- (4) an episode on map A


def test_episode_on_map_a_runs_to_capture_or_max_steps(
    map_a: Map, record_property: Callable[[str, object], None]
) -> None:
    assert "pomcp" in BASELINES
    agent = make_agent("pomcp", map_a, seed=0)
    assert isinstance(agent, PomcpAgent) and agent.params.num_sims == DEFAULT_NUM_SIMS
    params = EpisodeParams(max_steps=40)
    ep = Episode(map_a, agent, "both", "study", EpisodeSeeds.derive(0, 0, 0), params)
    result = ep.run()
    assert result.policy == "pomcp"
    assert result.captured or result.steps == params.max_steps
    # One decision at the start and one after every step that did not end the episode.
    assert len(agent.decide_seconds) == ep.step_index + (0 if result.captured else 1)
    assert result.questions_asked > 0  # the pull path ran with POMCP's questions
    ms = sorted(1e3 * t for t in agent.decide_seconds)
    figures = {"steps": result.steps, "captured": result.captured,
               "decide_median_ms": round(statistics.median(ms), 3),
               "decide_p90_ms": round(ms[int(0.9 * (len(ms) - 1))], 3),
               "decide_max_ms": round(ms[-1], 3), "num_sims": agent.params.num_sims}
    for k, v in figures.items():
        record_property(k, v)
    print(f"\npomcp on mapA: {figures}")


def test_budget_options_and_calibration(map_a: Map) -> None:
    big = make_agent("pomcp_100x", map_a)
    assert isinstance(big, PomcpAgent) and big.params.num_sims == BUDGET_100X_SIMS
    assert BUDGET_100X_SIMS == 100 * DEFAULT_NUM_SIMS
    assert PomcpAgent(map_a, num_sims=5).params.num_sims == 5
    # With the hierarchy's time given, the answer is interpolated inside the grid.
    huge = calibrate_num_sims(map_a, target_ms=1e6, grid=(1, 8), n_samples=4)
    tiny = calibrate_num_sims(map_a, target_ms=1e-6, grid=(1, 8), n_samples=4)
    assert (huge["num_sims"], tiny["num_sims"]) == (8, 1)
    assert len(huge["pomcp_median_ms"]) == 2
