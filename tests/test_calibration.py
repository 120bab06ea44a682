"""The simulation's calibration figures: counted the same way for the logs and for the sim.

The log figures are checked against counts made here straight from the JSON files; the sim
figures against the world's own parameters (a robber at ``v`` m/s moves about ``v * dt`` per
step). Simulated runs use the ``greedy_ask`` baseline (no solved policy in CI).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from cnr.cli import app
from cnr.experiment.calibration import log_figures, room_gain_nats, sim_figures
from cnr.experiment.episode import EpisodeParams
from cnr.replay_log import load_log
from policies.belief.codebook import Codebook, StatementSource, make_statement
from policies.belief.filter_step import StepInput, initial_belief
from policies.belief.params import FusionParams
from policies.belief.room_probability import exact_mass
from robot_agent.sim_world import RobberSim


def test_log_figures_count_what_the_logs_hold(map_a, log_paths):
    figs = log_figures([load_log(p) for p in log_paths], map_a)
    raw = [json.loads(p.read_text()) for p in log_paths]

    def per_step(condition: str, is_answer: bool) -> float:
        runs = [r for r in raw if r["condition"] == condition]
        n = sum(o.startswith("Is ") == is_answer for r in runs for s in r["steps"]
                for o in s["observations"])
        return n / sum(len(r["steps"]) for r in runs)

    assert figs["pushes_per_step"] == pytest.approx(per_step("push_only", False))
    assert figs["answers_per_step"] == pytest.approx(per_step("pull_only", True))
    # Judged against the truth: the statements of steps with both poses logged.
    judged = [o for r in raw for s in r["steps"] for o in s["observations"]
              if s.get("robber_pose") and s.get("cop_pose")]
    assert figs["pushes"] + figs["answers"] == len(judged)
    steps = []
    for r in raw:
        xy = np.array([s["cop_pose"][:2] for s in r["steps"] if s.get("cop_pose")])
        steps.extend(np.hypot(*np.diff(xy, axis=0).T))
    assert figs["cop_step_m_median"] == pytest.approx(float(np.median(steps)))
    firsts = [next(k for k, s in enumerate(r["steps"], start=1)
                   if any(o.startswith("Is ") for o in s["observations"]))
              for r in raw if r["condition"] == "pull_only"]
    assert figs["first_answer_step_mean"] == pytest.approx(np.mean(firsts))
    for key in ("pushes_true", "answers_true", "answers_true_near_edge",
                "answers_true_far_from_edge", "yes_answers_true"):
        assert 0.0 <= figs[key] <= 1.0
    # The near and far shares split the answers: their weighted mean is the whole share.
    assert min(figs["answers_true_near_edge"], figs["answers_true_far_from_edge"]) <= (
        figs["answers_true"]) <= max(figs["answers_true_near_edge"],
                                     figs["answers_true_far_from_edge"])
    # "Is ...?True" is a yes: the real yes answers were right less often than the answers
    # overall (most questions name an empty room, so a yes is most often a mistake).
    yes = sum(o.startswith("Is ") and o.endswith("True") for o in judged)
    assert yes > 0 and figs["yes_answers_true"] < figs["answers_true"]
    assert figs["robber_room_changes_per_100_steps"] > 0
    # The upper POMDP's per-step rates are these figures, rounded.
    from policies.planning.room_graph_pomdp import UpperParams

    assert figs["robber_room_stay_per_step"] == pytest.approx(UpperParams().p_stay, abs=0.005)
    assert figs["capture_per_same_room_step"] == pytest.approx(UpperParams().p_detect, abs=0.005)


def test_room_gain_is_the_change_in_the_true_rooms_log_probability(map_a):
    params = FusionParams()
    codebook = Codebook(map_a, params)
    belief = initial_belief(map_a, params.initial_mixands)
    step = StepInput((4.33, 0.29, math.pi), [], False)
    kitchen = make_statement(map_a, True, "inside", "kitchen", StatementSource.PUSH)
    in_kitchen = map_a.room("kitchen").centroid_xy
    in_study = map_a.room("study").centroid_xy
    gain_true = room_gain_nats(belief, step, kitchen, in_kitchen, map_a, codebook)
    gain_false = room_gain_nats(belief, step, kitchen, in_study, map_a, codebook)
    assert gain_true is not None and gain_false is not None
    assert gain_true > 0.5 and gain_false < -0.5
    # A probability cannot pass 1: the gain is bounded by -log of the room's prior share.
    from policies.belief.filter_step import fusion_step

    prior = exact_mass(fusion_step(belief, step, codebook).belief, map_a)["kitchen"]
    assert gain_true < -math.log(prior)
    # The truth in no room (outside the map) has no true room to score.
    assert room_gain_nats(belief, step, kitchen, (50.0, 50.0), map_a, codebook) is None


def test_sim_figures_follow_the_worlds_parameters(map_a):
    params = EpisodeParams(max_steps=30)
    figs = sim_figures(map_a, None, ["kitchen"], 2, params, policy="greedy_ask")
    v = params.robber_speed_mps * params.dt_s
    # Sub-steps follow a slightly turning heading: the chord is a little under v*dt.
    assert 0.8 * v <= figs["robber_step_m_median"] <= v + 1e-9
    assert figs["cop_step_m_median"] <= params.cop_v_max_mps * params.dt_s + 1e-9
    assert figs["pushes_per_step"] > 0 and figs["answers_per_step"] > 0
    assert figs["pushes"] > 0 and figs["answers"] > 0
    assert figs["first_answer_step_mean"] >= 1 and figs["first_positive_push_step_mean"] >= 1
    with pytest.raises(ValueError, match="seeds"):
        sim_figures(map_a, None, ["kitchen"], 0, params, policy="greedy_ask")


def test_episode_checks_its_physics_step():
    with pytest.raises(ValueError, match="physics_dt_s"):
        EpisodeParams(physics_dt_s=0.0)


def test_robber_dwell_is_measured_in_seconds(map_a):
    """The same dwell lasts the same time whatever the caller's step."""
    for dt in (0.1, 0.5):
        robber = RobberSim(map_a, np.random.default_rng(0), map_a.room("kitchen").centroid_xy,
                           mode="random", speed_mps=0.2)
        robber._dwell_s = 1.0
        start = (robber.x_m, robber.y_m)
        for _ in range(round(1.0 / dt)):
            robber.step(dt)
            assert (robber.x_m, robber.y_m) == start
        for _ in range(5):
            robber.step(dt)
        assert (robber.x_m, robber.y_m) != start


def test_bench_sim_calibration_needs_a_policy_file(tmp_path):
    result = CliRunner().invoke(
        app, ["bench", "sim-calibration", "--policies", str(tmp_path / "none.json.gz")])
    assert result.exit_code == 2
    assert "no policy file" in result.output
    bad = tmp_path / "bad.policy.json.gz"
    bad.write_bytes(b"not a policy")
    result = CliRunner().invoke(app, ["bench", "hierarchy", "--policies", str(bad)])
    assert result.exit_code == 2
    assert str(bad) in result.output
