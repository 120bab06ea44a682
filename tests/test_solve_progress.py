"""The background solve's progress (server/solve_progress.py) read from the very lines
``cnr solve --progress-json`` writes (``progress_line``)."""

from __future__ import annotations

import pytest

from maps.model import Map
from server.planner import FallbackPlanner
from server.solve_progress import (
    SolveProgress,
    SolvingFallback,
    follow,
    progress_line,
    solve_status,
)


def solver_lines(steps: list[tuple[str, int, int]]) -> list[str]:
    return [progress_line(task, done, total) for task, done, total in steps]


def test_progress_from_the_solvers_own_lines() -> None:
    lines = solver_lines([("upper", 30, 300), ("upper", 300, 300), ("study", 15, 30)])
    lines.insert(1, "Traceback: something the solver said\n")
    progress = SolveProgress("mapA", ["upper", "study", "hallway", "kitchen"])
    echoed: list[str] = []
    follow(lines, progress, echoed.append)
    s = progress.snapshot()
    assert s["state"] == "solving" and s["tasks"] == 4 and s["tasks_done"] == 1
    assert s["fraction"] == pytest.approx((1.0 + 0.5) / 4)  # unheard-of tasks count as 0
    assert "solve: Traceback: something the solver said" in echoed
    summaries = [e for e in echoed if e.startswith("background solve of mapA:")]
    assert summaries and summaries[-1].startswith("background solve of mapA: 38 % (1/4 tasks")
    progress.finish(False, "cnr solve exited with code 1")
    assert progress.snapshot()["state"] == "failed"


def test_planner_carries_its_solve(map_a: Map) -> None:
    progress = SolveProgress("mapA", ["upper"])
    planner = SolvingFallback(map_a, progress)
    assert planner.name == "fallback"
    assert solve_status(planner)["state"] == "solving"  # type: ignore[index]
    assert solve_status(FallbackPlanner(map_a)) is None
