"""`cnr replay` on a session exported by `cnr export` reproduces the logged beliefs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from cnr.cli import app
from maps.model import Map
from policies.belief.codebook import Codebook, StatementSource, make_statement
from policies.belief.filter_step import StepInput, fusion_step, initial_belief
from policies.belief.params import FusionParams
from policies.belief.room_probability import exact_mass
from policies.mixtures.gaussian import moments
from server.export import export_session
from server.store import EventStore


def _summary(belief, world: Map) -> dict:
    mean, cov = moments(belief)
    return {"mean_xy": mean.tolist(), "cov": cov.tolist(), "n_mixands": belief.size,
            "room_probs": {k: min(1.0, max(0.0, v)) for k, v in exact_mass(belief, world).items()}}


def test_replay_of_an_exported_session(tmp_path: Path, map_a: Map) -> None:
    params = FusionParams()
    book = Codebook(map_a, params)
    belief = initial_belief(map_a, params.initial_mixands)
    pose = (0.5, 0.2, np.pi)
    with EventStore(tmp_path / "cnr.sqlite") as store:
        sid = store.create_session(map_a.name, map_a.digest, "push_only", stamp_s=0.0).id
        t = 1.0
        for positive, ref in ((False, "kitchen"), (True, "study")):
            store.append(sid, "odometry", "cop1", {"robot_id": "cop1", "x_m": pose[0],
                                                   "y_m": pose[1], "heading_rad": pose[2]}, t)
            s = make_statement(map_a, positive, "inside", ref, StatementSource.PUSH)
            store.append(sid, "statement", "operator",
                         {"positive": positive, "relation": "inside", "reference": ref,
                          "kind": "room", "text": s.text()}, t)
            belief = fusion_step(belief, StepInput(pose, (s,), False), book).belief
            store.append(sid, "belief_summary", "server", _summary(belief, map_a), t)
            t += 0.5
        out = tmp_path / "export"
        export_session(store, sid, "jsonl", out)
    plots = tmp_path / "plots"
    result = CliRunner().invoke(app, ["replay", str(out), "--json", "--plot-dir", str(plots)])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert report["steps"] == 2 and report["statements"] == 2
    # A picture, not only JSON: the PNG is drawn (not blank) and named in the report.
    png = Path(report["plot"])
    assert png.parent == plots and png.is_file()
    from PIL import Image
    pixels = np.asarray(Image.open(png).convert("L"))
    assert pixels.std() > 10
    # Without --json: a table naming the session and the picture.
    table = CliRunner().invoke(app, ["replay", str(out), "--plot-dir", str(plots)])
    assert table.exit_code == 0 and sid[:8] in table.output and "study" in table.output
    # The same inputs through the same deterministic fusion: the logged beliefs exactly.
    assert report["max_mean_gap_to_logged_m"] < 1e-9
    assert report["final_room_probs"]["study"] > 0.5


def test_replay_refuses_mixing_exports_and_logs(tmp_path: Path, log_paths: list[Path]) -> None:
    (tmp_path / "session.json").write_text("{}")
    result = CliRunner().invoke(app, ["replay", str(tmp_path), str(log_paths[0])])
    assert result.exit_code != 0
    assert "not both" in result.output
