"""``cnr bench pull-accuracy``: the accuracy sweep, its statistics and its picture. Fast: the
greedy questioner stands in for the solved hierarchy."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.stats import beta
from typer.testing import CliRunner

from cnr.cli import app
from cnr.experiment.accuracy_sweep import (
    PAIR,
    check_accuracies,
    crossover,
    exact_ci,
    logs_accuracy,
    plot_accuracy_sweep,
    run_accuracy_sweep,
)
from cnr.experiment.episode import EpisodeParams
from cnr.experiment.pull_ceiling import Variant


@pytest.mark.parametrize(("values", "message"), [
    ([0.4], "accuracy 0.4 must lie in"),
    ([1.01], "accuracy 1.01 must lie in"),
    ([math.nan], "accuracy nan must lie in"),
    ([0.9, 0.9], "repeat a value"),
    ([], "at least one"),
])
def test_bad_accuracies_are_named(values, message):
    with pytest.raises(ValueError, match=message):
        check_accuracies(values)


def test_accuracies_come_sorted_and_reach_the_operator():
    assert check_accuracies([1, 0.75, 0.9]) == (0.75, 0.9, 1.0)
    human = Variant("x", "pull_only", accuracy=0.9).params(EpisodeParams()).human
    assert human.p_correct == 0.9 and human.p_push_wrong == pytest.approx(0.1)
    # perfect_operator is accuracy 1, whatever else is set.
    assert Variant("y", "push_only", perfect_operator=True, accuracy=0.6).params(
        EpisodeParams()).human.p_correct == 1.0


def test_exact_interval_is_clopper_pearson():
    # Ground truth: the interval's ends are beta quantiles (Clopper & Pearson 1934).
    for k, n in ((36, 44), (31, 36), (0, 10), (10, 10)):
        lo = beta.ppf(0.025, k, n - k + 1) if k > 0 else 0.0
        hi = beta.ppf(0.975, k + 1, n - k) if k < n else 1.0
        assert exact_ci(k, n) == pytest.approx([lo, hi], abs=1e-9)
    out = logs_accuracy({"answers": 44, "answers_true": 36 / 44, "pushes": 36,
                         "pushes_true": 31 / 36})
    assert out["answers"]["true"] == 36 and out["pushes"]["total"] == 36
    assert out["answers"]["ci95"] == exact_ci(36, 44)


def test_crossover_interpolates_the_first_sign_change():
    assert crossover([0.8, 0.9, 1.0], [2.0, -2.0, -3.0]) == pytest.approx(0.85)
    assert crossover([0.8, 0.9, 1.0], [3.0, 0.0, -1.0]) == pytest.approx(0.9)  # level at 0.9
    assert crossover([0.8, 1.0], [2.0, 1.0]) is None  # never below zero
    assert crossover([0.8, 1.0], [-1.0, -2.0]) is None  # below zero throughout: no crossing
    assert crossover([0.9], [1.0]) is None


def test_sweep_is_paired_per_accuracy_and_drawn(map_a, tmp_path):
    sweep = run_accuracy_sweep(map_a, ["kitchen"], 2, None, workers=1, accuracies=[1.0, 0.6],
                               base=EpisodeParams(max_steps=15), policy="greedy_ask")
    assert sweep["accuracies"] == [0.6, 1.0] and list(sweep["points"]) == ["0.6", "1"]
    for key, p in sweep["points"].items():
        assert p["push_only"]["runs"] == p["pull_only"]["runs"] == 2, key
        assert p[PAIR]["pairs"] == 2, key
        d = p[PAIR]["mean_diff_steps"]
        assert d == pytest.approx(p["pull_only"]["mean_steps"] - p["push_only"]["mean_steps"])
    diffs = [p[PAIR]["mean_diff_steps"] for p in sweep["points"].values()]
    assert sweep["crossover_accuracy"] == crossover(sweep["accuracies"], diffs)
    assert all(sweep["points"][f"{a:g}"][PAIR]["ci95"][1] < 0 for a in sweep["pull_ahead_at"])
    json.dumps(sweep)  # the --json form
    logs = logs_accuracy({"answers": 44, "answers_true": 36 / 44, "pushes": 36,
                          "pushes_true": 31 / 36})
    png = plot_accuracy_sweep(sweep, logs, tmp_path / "a.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The same sweep draws the same picture; without the logs' band it is another one.
    again = plot_accuracy_sweep(sweep, logs, tmp_path / "b.png")
    bare = plot_accuracy_sweep(sweep, None, tmp_path / "c.png")
    assert again.read_bytes() == png.read_bytes() != bare.read_bytes()


def test_a_reliable_operator_gets_the_robber_caught_sooner(map_a):
    # The accuracy reaches the answers the runs fuse: with an operator right half the time
    # the cop needs more steps than with one who is always right, over the same seeds.
    sweep = run_accuracy_sweep(map_a, ["study", "kitchen"], 4, None, workers=1,
                               accuracies=[0.5, 1.0], base=EpisodeParams(max_steps=60),
                               policy="greedy_ask")
    pull = [sweep["points"][k]["pull_only"]["mean_steps"] for k in ("0.5", "1")]
    assert pull[0] > pull[1] and np.isfinite(pull).all()


def test_cli_names_a_bad_accuracy():
    r = CliRunner().invoke(app, ["bench", "pull-accuracy", "--accuracy", "1.5"])
    assert r.exit_code == 2 and "--accuracy" in r.output and "1.5 must lie in" in r.output
