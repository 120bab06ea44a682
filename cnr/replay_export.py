"""``cnr replay`` on a session exported by ``cnr export``: re-run the fusion over its inputs.

An exported live session has no ground truth, so instead of scoring against the robber's track
the replay checks the fusion reproduces the belief the server logged at every step (its
``belief_summary`` events), and reports the final belief.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from policies.belief.codebook import Codebook
from policies.belief.filter_step import fusion_step, initial_belief
from policies.belief.params import FusionParams
from policies.belief.room_probability import exact_mass
from policies.mixtures.gaussian import moments


def is_export(path: Path) -> bool:
    """A folder written by ``cnr export`` (it holds ``session.json``)."""
    return path.is_dir() and (path / "session.json").is_file()


def replay_export(path: Path, plot_dir: Path | None = None) -> dict[str, Any]:
    """Fuse every step of the export at ``path``; compare with its logged belief summaries.
    With ``plot_dir``, also draw the replay there (``<session>.png``, its path in ``plot``)."""
    from maps import bundled_map_path
    from maps.loader import load_map
    from server.export import read_exported_events
    from server.session_replay import step_inputs_from_events

    session, events = read_exported_events(path)  # read once: inputs and logged beliefs
    world = load_map(bundled_map_path(str(session["map_name"])))
    inputs = step_inputs_from_events(world, events)
    logged = [e["payload"] for e in events if e["kind"] == "belief_summary"]
    params = FusionParams()
    book = Codebook(world, params)
    belief = initial_belief(world, params.initial_mixands)
    step_ms: list[float] = []
    mean_gap: list[float] = []
    series = ExportSeries()
    for i, step in enumerate(inputs):
        t0 = time.perf_counter()
        belief = fusion_step(belief, step, book).belief
        step_ms.append((time.perf_counter() - t0) * 1e3)
        mean, cov = moments(belief)
        series.mean.append((float(mean[0]), float(mean[1])))
        series.sd.append((float(np.sqrt(cov[0, 0])), float(np.sqrt(cov[1, 1]))))
        series.cop.append(None if step.cop_pose is None else step.cop_pose[:2])
        series.statements.append(tuple(bool(st.positive) for st in step.statements))
        if i < len(logged):
            xy = logged[i]["mean_xy"]
            series.logged.append((float(xy[0]), float(xy[1])))
            mean_gap.append(float(np.hypot(*(mean - np.asarray(xy)))))
    mean, cov = moments(belief)
    out: dict[str, Any] = {
        "session": session.get("id"),
        "map": world.name,
        "condition": session.get("condition"),
        "steps": len(inputs),
        "statements": sum(len(s.statements) for s in inputs),
        "max_mean_gap_to_logged_m": max(mean_gap) if mean_gap else None,
        "final_mean_xy": [float(mean[0]), float(mean[1])],
        "final_cov": cov.tolist(),
        "final_room_probs": exact_mass(belief, world),
        "step_ms_median": float(np.median(step_ms)) if step_ms else None,
    }
    if plot_dir is not None:
        from cnr.replay_plot import plot_export_replay

        name = f"{str(session.get('id', path.name))[:8]}.png"
        title = f"session {str(out['session'])[:8]} on {world.name}, {out['condition']}"
        out["plot"] = str(plot_export_replay(series, title, plot_dir / name))
    return out


@dataclass
class ExportSeries:
    """Per step of a replayed export: the replay's belief mean and standard deviations, the
    server's logged mean, the cop's position, and the signs of the statements fused."""

    mean: list[tuple[float, float]] = field(default_factory=list)
    sd: list[tuple[float, float]] = field(default_factory=list)
    logged: list[tuple[float, float]] = field(default_factory=list)
    cop: list[tuple[float, float] | None] = field(default_factory=list)
    statements: list[tuple[bool, ...]] = field(default_factory=list)
