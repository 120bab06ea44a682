"""The simulated experiment: reproducibility, outputs, parameter checks, capture rule.

Fast runs use the baselines (no policy solve): the conditions are run by the ``greedy_ask``
agent, which asks questions, so the pull path is exercised too; one test solves a tiny
hierarchy and runs the experiment with it, in one worker and in two.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from PIL import Image

from cnr.experiment.agents import FixedSweep, GreedyRoom, make_agent
from cnr.experiment.episode import Episode, EpisodeParams, EpisodeSeeds, answer_statement
from cnr.experiment.names import CONDITIONS
from cnr.experiment.runner import bootstrap_ci, plan_runs, run_experiment
from maps.model import Map
from policies.belief.codebook import StatementSource, make_statement
from policies.planning.room_paths import trim_passed
from policies.planning.room_sweep import sweep_points
from robot_agent.sim_human import Answer
from robot_agent.sim_world import viewcone_sees

TINY = EpisodeParams(max_steps=40)


def _tiny(world: Map, out, workers: int = 1):
    return run_experiment(world, 2, ["study"], ("no_human", "both"), ("greedy_room",), workers,
                          out, params=TINY, condition_policy="greedy_ask")


@pytest.fixture(scope="module")
def tiny_run(map_a, tmp_path_factory):
    out = tmp_path_factory.mktemp("exp1")
    return _tiny(map_a, out), out


def test_seeded_experiment_is_reproducible_bit_for_bit(map_a, tiny_run, tmp_path):
    _, first = tiny_run
    _tiny(map_a, tmp_path / "again")
    assert (first / "runs.csv").read_bytes() == (tmp_path / "again" / "runs.csv").read_bytes()
    assert (first / "summary.json").read_bytes() == (
        tmp_path / "again" / "summary.json").read_bytes()
    # The runs differ from one another: the file is not trivially constant.
    rows = (first / "runs.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 * 2
    assert len({r.split(",", 5)[5] for r in rows[1:]}) > 1


def test_two_workers_equal_one(map_a, tiny_run, tmp_path):
    _, first = tiny_run
    _tiny(map_a, tmp_path / "pool", workers=2)
    assert (first / "runs.csv").read_bytes() == (tmp_path / "pool" / "runs.csv").read_bytes()


def test_summary_keys(tiny_run):
    result, out = tiny_run
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["conditions"]) == {"no_human", "both"}
    assert set(summary["baselines"]) == {"greedy_room"}
    for cell in [*summary["conditions"].values(), *summary["baselines"].values()]:
        assert {"mean_steps", "ci95", "capture_rate", "runs"} <= set(cell)
        lo, hi = cell["ci95"]
        assert lo <= cell["mean_steps"] <= hi
        assert cell["runs"] == 2
        assert 0.0 <= cell["capture_rate"] <= 1.0
    assert "bootstrap" in summary["ci_method"]
    header = (out / "runs.csv").read_text().splitlines()[0].split(",")
    assert header[:7] == ["map", "policy", "condition", "start_room", "seed", "steps", "captured"]
    assert {"questions_asked", "answers", "statements"} <= set(header)
    both = [r for r in result.runs if r.condition == "both"]
    assert sum(r.questions_asked for r in both) > 0  # the pull path ran


def test_plots_written_and_not_blank(tiny_run):
    _, out = tiny_run
    names = ["steps_to_capture.png", "belief_track.png", "statement_heatmap.png", "paths.png"]
    for name in names:
        img = np.asarray(Image.open(out / name).convert("L"), dtype=float)
        assert img.shape[0] > 100 and img.shape[1] > 100
        # A blank (one-colour) figure has variance 0; drawn axes, text and data give far more
        # than 50 grey levels^2 (measured: several hundred to thousands).
        assert img.var() > 50.0, name


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"start_rooms": ["attic"]}, "unknown start room 'attic'"),
        ({"seeds": 0}, "seeds must be a positive integer, got 0"),
        ({"seeds": -3}, "seeds must be a positive integer, got -3"),
        ({"conditions": ("both", "telepathy")}, "unknown condition 'telepathy'"),
        ({"baselines": ("random_walk",)}, "unknown baseline 'random_walk'"),
    ],
)
def test_bad_parameters_give_clear_errors(map_a, kwargs, match):
    args = {"seeds": 1, "start_rooms": ["study"], "conditions": ("both",), "baselines": ()}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        plan_runs(map_a, args["seeds"], args["start_rooms"], args["conditions"],
                  args["baselines"], condition_policy="greedy_ask")


def test_bad_run_parameters(map_a, tmp_path):
    with pytest.raises(ValueError, match="workers must be an integer >= 1, got 0"):
        run_experiment(map_a, 1, ["study"], ("both",), (), 0, tmp_path, params=TINY,
                       condition_policy="greedy_ask")
    with pytest.raises(ValueError, match="need a solved hierarchical policy"):
        run_experiment(map_a, 1, ["study"], ("both",), (), 1, tmp_path, params=TINY)
    with pytest.raises(ValueError, match="max_steps must be an integer >= 1"):
        EpisodeParams(max_steps=0)
    with pytest.raises(ValueError, match="confirm_prob must be in"):
        EpisodeParams(confirm_prob=1.5)
    with pytest.raises(ValueError, match="unknown agent 'oracle'"):
        make_agent("oracle", map_a)


def _in_front(world: Map, params: EpisodeParams, condition: str = "no_human",
              dist_m: float = 0.7) -> Episode:
    """An episode with the robber ``dist_m`` straight ahead of the cop's start pose, moving
    too slowly to leave the view in a few steps."""
    params = replace(params, robber_speed_mps=0.01)
    s = world.cop_start
    xy = (s.x_m + dist_m * math.cos(s.heading_rad), s.y_m + dist_m * math.sin(s.heading_rad))
    ep = Episode(world, FixedSweep(world), condition, "hallway", EpisodeSeeds.derive(0, 0, 0),
                 params, robber_start_xy=xy)
    assert viewcone_sees(world, ep.cop.pose, xy)
    return ep


def test_capture_needs_a_confirmed_detection(map_a):
    sure = EpisodeParams(detect_prob=1.0, confirm_prob=1.0)
    ep = _in_front(map_a, sure)
    assert ep.step() is True and ep.captured and ep.result().steps == 1
    # Detected every step but the human never confirms: no capture.
    ep = _in_front(map_a, EpisodeParams(detect_prob=1.0, confirm_prob=0.0, max_steps=5))
    assert ep.detect()[0] is True
    r = ep.run()
    assert not r.captured and r.steps == 5
    assert all(s.detected for s in r.trace[:1])


def test_false_alarms_are_rejected(map_a):
    # A detection every step while the robber is far away: the human never confirms it.
    p = EpisodeParams(false_alarm_prob=1.0, max_steps=8)
    s = map_a.cop_start
    ep = Episode(map_a, FixedSweep(map_a), "no_human", "dining room",
                 EpisodeSeeds.derive(0, 0, 0), p)
    assert not viewcone_sees(map_a, ep.cop.pose, (ep.robber.x_m, ep.robber.y_m))
    assert math.dist((s.x_m, s.y_m), (ep.robber.x_m, ep.robber.y_m)) > 3.0
    r = ep.run()
    assert not r.captured and all(t.detected for t in r.trace)


def test_answers_become_statements(map_a):
    q = make_statement(map_a, True, "in front of", "desk", StatementSource.PULL)
    assert answer_statement(Answer(q, "yes", 1.0)) == q
    no = answer_statement(Answer(q, "no", 1.0))
    assert no is not None and no.positive is False and no.reference == "desk"
    assert answer_statement(Answer(q, None, 1.0)) is None


def test_conditions_gate_the_human(map_a):
    seeds = EpisodeSeeds.derive(0, 1, 0)
    for condition in CONDITIONS:
        ep = Episode(map_a, GreedyRoom(map_a, ask_rooms=2), condition, "kitchen", seeds,
                     EpisodeParams(max_steps=60))
        r = ep.run()
        assert (r.questions_asked > 0) == (condition in ("pull_only", "both")), condition
        if condition in ("no_human", "pull_only"):
            assert r.pushes == 0
        assert all(s.source == "pull" for s in r.statements) or condition in (
            "push_only", "both")


def test_same_seed_same_robber_walk_across_conditions(map_a):
    seeds = EpisodeSeeds.derive(7, 3, 1)
    walks = []
    for condition in ("no_human", "both"):
        ep = Episode(map_a, FixedSweep(map_a), condition, "kitchen", seeds,
                     EpisodeParams(max_steps=10, detect_prob=0.0))
        walks.append([t.robber_xy for t in ep.run().trace])
    assert walks[0] == walks[1]


def test_sweep_points_inside_rooms(map_a):
    for room in map_a.room_names():
        pts = sweep_points(map_a, room)
        assert pts and all(map_a.room(room).contains(*p) for p in pts)


def test_trim_passed_drops_a_point_behind(map_a):
    path = ((0.0, -0.2), (0.0, -0.8), (-1.0, -1.5))
    assert trim_passed(path, (0.0, -0.45), 0.6) == path[1:]  # between approach point and door
    assert trim_passed(path, (0.0, 0.1), 0.6) == path  # not yet at the approach point
    assert trim_passed(path, (2.0, -0.3), 0.6) == path  # beyond it but far: keep it


def test_bootstrap_ci_covers_the_mean():
    rng = np.random.default_rng(0)
    x = rng.normal(10.0, 2.0, 400)
    lo, hi = bootstrap_ci(x, np.random.default_rng(1))
    # Standard error 2/sqrt(400) = 0.1: the 95% interval is about +-0.2 around the sample mean.
    assert lo < x.mean() < hi
    assert 0.3 < hi - lo < 0.5


def test_bootstrap_ci_is_the_hand_written_percentile_bootstrap():
    # scipy.stats.bootstrap replaced our own resampling: from the same generator it draws the
    # same resamples, so the intervals (and the generator's state after) are the old ones.
    steps = np.random.default_rng(3).integers(5, 300, 600)
    diffs = steps[:300] - steps[300:]
    for x in (steps, diffs, steps[:150]):
        new_rng, old_rng = np.random.default_rng(7), np.random.default_rng(7)
        means = x[old_rng.integers(0, len(x), size=(2000, len(x)))].mean(axis=1)
        old = np.quantile(means, [0.025, 0.975])
        assert bootstrap_ci(x, new_rng, 2000) == pytest.approx(old, rel=1e-12, abs=1e-12)
        assert new_rng.integers(1 << 30) == old_rng.integers(1 << 30)


def test_bootstrap_ci_small_and_constant_samples():
    rng = np.random.default_rng(0)
    assert all(math.isnan(v) for v in bootstrap_ci([], rng))
    assert bootstrap_ci([7.0], rng) == [7.0, 7.0]
    assert bootstrap_ci([4.0] * 20, rng) == [4.0, 4.0]


def test_cli_runs_and_rejects_bad_input(map_a, tmp_path):
    import typer
    from typer.testing import CliRunner

    from cnr.experiment.cli import far_rooms, register

    app = typer.Typer()
    register(app)

    @app.command("other")  # two commands: invoked by name, as under the real ``cnr`` app
    def _other() -> None: ...

    base = ["experiment", "--map", "mapA", "--out", str(tmp_path / "cli"), "--policy",
            "greedy_ask", "--baselines", "fixed_sweep", "--conditions", "both",
            "--max-steps", "10", "--workers", "1"]
    bad = CliRunner().invoke(app, [*base, "--start-rooms", "attic", "--seeds", "1"])
    assert bad.exit_code == 2 and "unknown start room 'attic'" in bad.output
    bad = CliRunner().invoke(app, [*base, "--seeds", "0"])
    assert bad.exit_code == 2 and "seeds must be a positive integer" in bad.output
    ok = CliRunner().invoke(app, [*base, "--seeds", "1", "--start-rooms", "kitchen"])
    assert ok.exit_code == 0, ok.output
    # Not a terminal: progress as plain lines, not a bar that draws nothing.
    assert "runs: 2/2 (100 %)" in ok.output, ok.output
    assert (tmp_path / "cli" / "summary.json").exists()
    rooms = far_rooms(map_a)
    cop_room = map_a.room_at(map_a.cop_start.x_m, map_a.cop_start.y_m)
    assert len(rooms) == 3 and cop_room not in rooms


def test_default_start_rooms_are_the_papers(map_a):
    """Section IV started the robber in the library, study and kitchen on map A (as the
    bundled logs do); a map the paper did not run falls back to the farthest rooms."""
    from dataclasses import replace

    from cnr.experiment.cli import default_start_rooms, far_rooms
    from cnr.replay_log import bundled_logs, load_log

    assert default_start_rooms(map_a) == ["library", "study", "kitchen"]
    logged = set()
    for path in bundled_logs():
        first = next(s for s in load_log(path).steps if s.robber_pose is not None)
        logged.add(map_a.room_at(first.robber_pose[0], first.robber_pose[1]))
    assert logged == {"library", "study", "kitchen"}
    other = replace(map_a, name="unnamed")
    assert default_start_rooms(other) == far_rooms(other)


class _RankedRooms:
    """A stand-in for the hierarchical policy: stays put, ranks the room questions in map
    order, and honours ``n_questions`` as HierarchicalPolicy.decide does."""

    def __init__(self, world: Map) -> None:
        self.world = world
        self.calls: list[int] = []

    def decide(self, belief, pose, n_questions: int, keep_search=None):
        from policies.planning.hierarchy import Decision
        from policies.planning.questions import RankedQuestion

        self.calls.append(n_questions)
        rooms = self.world.room_names()
        qs = tuple(
            RankedQuestion(make_statement(self.world, True, "inside", r, StatementSource.PULL),
                           f"Is the robber inside the {r}?", -i / len(rooms), "room", 0.0)
            for i, r in enumerate(rooms)
        )[:n_questions]
        here = (float(pose[0]), float(pose[1]))
        return Decision(rooms[0], rooms[0], rooms[0], here, (here,), None, qs, ())


def test_locked_out_questions_pass_their_slot_to_the_next_best(map_a):
    """With the top questions on cooldown, the next best are asked (not an empty slot)."""
    from cnr.experiment.agents import HierarchyAgent

    policy = _RankedRooms(map_a)
    agent = HierarchyAgent(policy)
    ep = Episode(map_a, agent, "pull_only", "kitchen", EpisodeSeeds.derive(0, 3, 0),
                 EpisodeParams(dt_s=0.5, max_steps=16, confirm_prob=0.0))
    ep.run()
    assert min(policy.calls) >= len(map_a.room_names())  # the whole ranked list is offered
    # 16 steps of 0.5 s = 8 s < the 10 s cooldown: each question is asked at most once, so more than
    # max_outstanding distinct ones means answered slots went to lower-ranked questions.
    assert ep.questions_asked == len(ep._asked_at) > ep.params.max_outstanding
    fixed = HierarchyAgent(_RankedRooms(map_a), n_questions=2)
    d = fixed.decide(ep.belief, map_a.cop_start)
    assert len(d.questions) == 2


def test_example_runs_are_the_typical_ones():
    """The plots' example is the (room, seed) whose no-human run took the median steps."""
    from cnr.experiment.episode import EpisodeResult, StepRecord
    from cnr.experiment.plots import _example

    rec = StepRecord(0.0, (0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0), (1.0, 0.0, 1.0), False)

    def run(condition: str, seed: int, steps: int) -> EpisodeResult:
        return EpisodeResult("hierarchy", condition, "study", seed, steps, True, 0, 0, 0, (),
                             (rec,))

    results = [run("no_human", 0, 10), run("no_human", 1, 90), run("no_human", 2, 50),
               run("both", 0, 5), run("both", 1, 30), run("both", 2, 20)]
    picked = _example(results, "hierarchy")
    assert {c: r.seed for c, r in picked.items()} == {"no_human": 2, "both": 2}
    assert _example(results, "never_ask") == {}


def test_hierarchy_experiment_is_reproducible_across_workers(map_a, tmp_path):
    """The solved hierarchy itself (loaded from a policy file in each worker, as `cnr
    experiment` does) under the human conditions and the never-ask baseline: one worker and
    two give the same bytes, PNGs included."""
    from cnr.experiment.agents import PolicyFileLoader
    from policies.planning.solve_map import solve_policies
    from server.policy_file import write_policy_set

    # Tiny settings: reproducibility, not policy quality, is under test.
    ps, _ = solve_policies(map_a, seed=5, n_beliefs=8, max_iterations=2, upper_n_beliefs=20,
                           upper_max_iterations=30)
    path = tmp_path / "mapA.policy.json.gz"
    write_policy_set(path, ps)
    loader = PolicyFileLoader(str(path))

    def run(out, workers):
        return run_experiment(map_a, 2, ["kitchen"], ("pull_only", "both"), ("never_ask",),
                              workers, out, params=TINY, policy_loader=loader)

    first = run(tmp_path / "one", 1)
    run(tmp_path / "two", 2)
    names = ["runs.csv", "summary.json", "steps_to_capture.png", "belief_track.png",
             "statement_heatmap.png", "paths.png"]
    for name in names:
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes(), \
            name
    assert {r.policy for r in first.runs} == {"hierarchy", "never_ask"}
    asked = [r.questions_asked for r in first.runs if r.policy == "hierarchy"]
    assert sum(asked) > 0  # the hierarchy's own questions went out
    assert all(r.questions_asked == 0 for r in first.runs if r.policy == "never_ask")
