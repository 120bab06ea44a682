"""The real runs against the simulation's runs drawn in the logs' design (log_contrast)."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from cnr.experiment.episode import EpisodeResult
from cnr.experiment.log_contrast import LogRun, contrast, log_runs, permutation_p
from cnr.replay_log import bundled_logs, load_log

ROOMS = ("library", "study", "kitchen")


def _sim(condition: str, room: str, steps: int, seed: int = 0) -> EpisodeResult:
    return EpisodeResult("hierarchy", condition, room, seed, steps, True, 0, 0, 0, ())


def test_log_runs_are_the_capture_steps_and_start_rooms(map_a):
    runs = {(r.condition, r.start_room): r.steps
            for r in log_runs([load_log(p) for p in bundled_logs()], map_a)}
    # Ground truth from the raw files: the last logged step's index is the capture step.
    for path in bundled_logs():
        raw = json.loads(path.read_text())
        room = ROOMS[int(raw["run"]) - 1]  # the testbed's run i started in the i-th room
        assert runs[(raw["condition"], room)] == raw["steps"][-1]["step"]
    assert len(runs) == 12


def test_permutation_p_is_the_exact_share_of_relabellings(map_a):
    runs = log_runs([load_log(p) for p in bundled_logs()], map_a)
    pull = [r.steps for r in runs if r.condition == "pull_only"]
    push = [r.steps for r in runs if r.condition == "push_only"]
    pooled = pull + push
    observed = np.mean(pull) - np.mean(push)
    hits = 0
    splits = list(itertools.combinations(range(6), 3))
    for idx in splits:
        a = [pooled[i] for i in idx]
        b = [pooled[i] for i in range(6) if i not in idx]
        hits += np.mean(a) - np.mean(b) <= observed + 1e-9
    assert permutation_p(pull, push) == pytest.approx(hits / len(splits))
    # The logs' pull-only runs are the three fastest but one: 2 of the 20 splits are as far.
    assert hits == 2
    # The other direction is tested when the first mean is larger.
    assert permutation_p(push, pull) == pytest.approx(hits / len(splits))


def test_sim_shares_match_enumeration():
    """Two simulated runs per (condition, room): every one of the 2^3 x 2^3 draws of the
    logs' design is equally likely, so the Monte Carlo shares have exact values."""
    pools = {"pull_only": {"library": (5, 30), "study": (8, 40), "kitchen": (12, 20)},
             "push_only": {"library": (10, 25), "study": (15, 60), "kitchen": (9, 50)}}
    sim = [_sim(c, room, s, i) for c, rooms in pools.items() for room, ss in rooms.items()
           for i, s in enumerate(ss)]
    logged = {"pull_only": (10, 12, 20), "push_only": (20, 45, 40)}
    logs = [LogRun("x", c, room, n) for c, ns in logged.items()
            for room, n in zip(ROOMS, ns, strict=True)]
    out = contrast(logs, sim)

    def means(c: str) -> list[float]:
        return [float(np.mean(p)) for p in itertools.product(*(pools[c][r] for r in ROOMS))]

    logs_pull, logs_push = 14.0, 35.0
    exact_q = np.mean([m <= logs_pull for m in means("pull_only")])
    diffs = [a - b for a in means("pull_only") for b in means("push_only")]
    exact_p = np.mean([d <= logs_pull - logs_push for d in diffs])
    se = 0.5 / math.sqrt(out["draws"])  # the largest binomial standard error
    cond = out["conditions"]["pull_only"]
    assert cond["logs_mean"] == pytest.approx(logs_pull)
    assert abs(cond["logs_mean_quantile"] - exact_q) < 4 * se
    pair = out["pairs"]["pull_only - push_only"]
    assert pair["logs_diff"] == pytest.approx(logs_pull - logs_push)
    assert abs(pair["sim_p_as_extreme"] - exact_p) < 4 * se
    assert pair["sim_design_diff_mean"] == pytest.approx(np.mean(diffs), abs=0.5)
    lo, hi = cond["sim_design_range95"]
    assert min(means("pull_only")) <= lo <= hi <= max(means("pull_only"))
    assert out["skipped"] == [] and set(out["pairs"]) == {"pull_only - push_only"}


def test_conditions_without_runs_from_each_logged_room_are_skipped():
    sim = [_sim("pull_only", r, 10) for r in ROOMS] + [_sim("push_only", "study", 20)]
    logs = [LogRun("x", c, r, 10) for c in ("pull_only", "push_only") for r in ROOMS]
    out = contrast(logs, sim, draws=100)
    assert out["skipped"] == ["push_only"]
    assert set(out["conditions"]) == {"pull_only"} and out["pairs"] == {}


def test_experiment_summary_carries_the_comparison(map_a, tmp_path):
    from cnr.experiment.episode import EpisodeParams
    from cnr.experiment.plots import plot_steps
    from cnr.experiment.runner import run_experiment

    result = run_experiment(map_a, 1, list(ROOMS), ("no_human", "push_only"), (), 1, tmp_path,
                            params=EpisodeParams(max_steps=30), condition_policy="greedy_ask")
    # The steps figure marks the logs: drawn without them, it is another picture.
    without = {k: v for k, v in result.summary.items() if k != "real_logs"}
    plot_steps(result.runs, without, tmp_path / "without.png")
    plot_steps(result.runs, result.summary, tmp_path / "again.png")
    drawn = (tmp_path / "steps_to_capture.png").read_bytes()
    assert (tmp_path / "again.png").read_bytes() == drawn  # the figure is reproducible
    assert (tmp_path / "without.png").read_bytes() != drawn
    real = result.summary["real_logs"]
    assert set(real["conditions"]) == {"no_human", "push_only"}
    assert set(real["skipped"]) == {"both", "pull_only"}
    pair = real["pairs"]["push_only - no_human"]
    assert pair["logs_diff"] == pytest.approx((22 + 48 + 44 - 163 - 94 - 68) / 3)
    assert pair["logs_permutation_p"] == pytest.approx(1 / 20)  # every push run beat no human
