"""``cnr trace`` (cnr/experiment/trace.py): one run step by step, the same run as the
experiment's for the same seed."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from cnr.experiment.agents import make_agent
from cnr.experiment.episode import EpisodeParams, run_episode
from cnr.experiment.trace import switches, trace_run
from maps.model import Map

FAST = EpisodeParams(max_steps=60)


def test_tracing_does_not_change_the_run(map_a: Map) -> None:
    plain = run_episode(map_a, make_agent("greedy_ask", map_a), "both", "kitchen", 3, FAST)
    traced, rows = trace_run(map_a, make_agent("greedy_ask", map_a), "both", "kitchen", 3,
                             FAST)
    assert (traced.steps, traced.captured, traced.statements) == \
        (plain.steps, plain.captured, plain.statements)
    assert [r["step"] for r in rows] == list(range(traced.steps + 1))
    # Every step after the first decision but the capturing one was followed by a decision.
    decided = [r for r in rows if r["decision"] is not None]
    assert len(decided) == traced.steps + (0 if traced.captured else 1)
    fused = [f for r in rows for f in r.get("fused", [])]
    assert len(fused) == len(traced.statements)
    for r in rows[1:]:
        assert r["robber_room"] in (*map_a.room_names(), None)


def test_switches_are_counted() -> None:
    rows = [{"step": 0, "decision": {"search_room": "a"}},
            {"step": 1, "decision": {"search_room": "b"}, "fused": ["pull: inside b"]},
            {"step": 2, "decision": {"search_room": "b"}, "fused": []},
            {"step": 3, "decision": {"search_room": "a"}, "fused": ["push: not inside b"]}]
    assert switches(rows) == {"search_room_switches": 2, "switches_on_an_answer": 1}


def test_the_command_prints_and_writes_the_rows(tmp_path: Path) -> None:
    from cnr.cli import app

    out = tmp_path / "trace.json"
    r = CliRunner().invoke(app, ["trace", "--map", "mapA", "--start-room", "study", "--seed",
                                 "2", "--policy", "greedy_ask", "--max-steps", "40", "--out",
                                 str(out)])
    assert r.exit_code == 0, r.output
    data = json.loads(out.read_text())
    assert data["policy"] == "greedy_ask" and data["rows"][0]["step"] == 0
    bad = CliRunner().invoke(app, ["trace", "--map", "mapA", "--start-room", "attic"])
    assert bad.exit_code == 2 and "attic" in bad.output
