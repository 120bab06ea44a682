"""The replay end to end on real logs, through the command line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cnr.cli import app
from cnr.replay_log import LogError, load_log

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
