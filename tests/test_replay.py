"""The replay end to end on real logs, through the command line."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cnr.cli import app
from cnr.replay import aggregate, replay
from cnr.replay_log import LogError, load_log
from maps import bundled_map_path
from maps.loader import load_map

KEYS = ("mean_error_m", "coverage_2sigma", "mean_log_density", "step_ms_median")


def test_replay_json_on_one_real_log(log_paths: list[Path]) -> None:
    path = next(p for p in log_paths if p.name == "mapA_both_1.json")
    result = CliRunner().invoke(app, ["replay", str(path), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    for key in KEYS:
        assert isinstance(out[key], float), key
    for key in KEYS[:3]:
        assert isinstance(out["authors"][key], float), key
    # The logged authors' belief on this run scores -4.16 (see README); ours must beat it,
    # and be a proper density (finite).
    assert out["mean_log_density"] > out["authors"]["mean_log_density"]
    assert 0.0 <= out["coverage_2sigma"] <= 1.0
    assert out["steps_scored"] == 21  # 22 steps, the last has no robber pose
    assert out["statements_fused"] == 9 and out["statements_skipped"] == 0


def test_readme_replay_table_on_the_twelve_map_a_runs(log_paths: list[Path]) -> None:
    # What `cnr replay --json` (no arguments) computes: each bundled map-A log replayed on its
    # own bundled map, then averaged with every log weighing the same.
    logs = [load_log(p) for p in log_paths]
    assert {log.map_name for log in logs} == {"mapA"}
    world = load_map(bundled_map_path("mapA"))
    out = aggregate([replay(log, world) for log in logs])
    assert out["logs"] == 12
    ours, theirs = out, out["authors"]
    # README.md, "The belief filter, and how good it is". Ours: the README's 2-decimal
    # rounding (+-0.005) plus 0.005 for numerical differences between machines (the fusion is
    # deterministic, Gauss-Hermite quadrature, but libm/BLAS rounding can flip a near-tie of
    # the greedy mixture reduction). Real changes are larger: the human error rate at 0.25
    # instead of 0.15 already gives -3.664.
    assert ours["mean_log_density"] == pytest.approx(-3.63, abs=0.01)
    assert ours["mean_error_m"] == pytest.approx(2.32, abs=0.01)
    # Coverage is a mean of per-run fractions of steps: the rounding (+-0.005) plus one step
    # of the shortest run (11 scored steps, 1 / (12 * 11) of the mean) flipping at the ellipse.
    assert ours["coverage_2sigma"] == pytest.approx(0.98, abs=0.005 + 1 / 132)
    # The original system's figures are scores of its logged beliefs: no fusion, so they are
    # the same on every machine up to float rounding, and must round to the README's digits.
    assert round(theirs["mean_log_density"], 2) == -4.50
    assert round(theirs["coverage_2sigma"], 2) == 0.83
    assert round(theirs["mean_error_m"], 2) == 2.31
    # The README's third row: uniform over the 10 m x 5 m map, log(1 / 50 m^2).
    x0, y0, x1, y1 = world.bounds
    assert round(-math.log((x1 - x0) * (y1 - y0)), 2) == -3.91


def test_replay_table_and_plot(tmp_path: Path, log_paths: list[Path]) -> None:
    path = next(p for p in log_paths if p.name == "mapA_pull_only_2.json")
    result = CliRunner().invoke(
        app, ["replay", str(path), "--plot-dir", str(tmp_path), "--map", "maps/mapA.yaml"]
    )
    assert result.exit_code == 0, result.output
    assert "mapA_pull_only_2" in result.stdout
    png = tmp_path / "mapA_pull_only_2.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_log_is_reported_with_file_and_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"map": "mapA", "steps": [{"cop_pose": [1, "x", 0]}]}))
    with pytest.raises(LogError, match=r"bad.json: steps\[0\].cop_pose: pose entries"):
        load_log(bad)
    result = CliRunner().invoke(app, ["replay", str(bad)])
    assert result.exit_code == 2
    assert "steps[0].cop_pose" in result.output


def test_unknown_map_in_log_is_a_clear_error(tmp_path: Path) -> None:
    log = tmp_path / "other.json"
    log.write_text(json.dumps({"map": "mapZ", "steps": []}))
    result = CliRunner().invoke(app, ["replay", str(log)])
    assert result.exit_code == 2
    assert "mapZ" in result.output
