"""How far a background ``cnr solve`` is, for the API, the panel and the demo's console.

``cnr solve --progress-json`` writes one JSON line per report on stderr,
:func:`progress_line` (``{"task": .., "done": .., "total": ..}``, one task per room plus
``upper``). :func:`follow` reads them from the solver's stderr, keeps the latest count per
task in a
:class:`SolveProgress` and echoes one short line per tenth of the whole (and at least every
``every_s`` seconds), so the demo's console says how far the solve is instead of nothing.
:class:`SolvingFallback` is the fallback planner carrying that progress, so a session's
``planner`` and ``solve`` fields come from the planner that actually drives it.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from maps.model import Map
from server.planner import FallbackPlanner


def progress_line(task: str, done: int, total: int) -> str:
    """One progress report of ``cnr solve --progress-json`` (the line, with its newline)."""
    return json.dumps({"task": task, "done": done, "total": total}) + "\n"


class SolveProgress:
    """Thread-safe state of one background solve: ``solving``, then ``done`` or ``failed``."""

    def __init__(self, map_name: str, tasks: Iterable[str] = ()) -> None:
        self.map_name = map_name
        self._lock = threading.Lock()
        self._started = time.monotonic()
        self._tasks: dict[str, tuple[float, float]] = {t: (0.0, 0.0) for t in tasks}
        self.state, self.message = "solving", ""

    def feed_line(self, line: str) -> bool:
        """Take one line of the solver's output; True if it was a progress line."""
        try:
            msg = json.loads(line)
            task, done, total = str(msg["task"]), float(msg["done"]), float(msg["total"])
        except (ValueError, TypeError, KeyError):
            return False
        with self._lock:
            self._tasks[task] = (done, total)
        return True

    def finish(self, ok: bool, message: str = "") -> None:
        with self._lock:
            self.state, self.message = ("done" if ok else "failed"), message

    def snapshot(self) -> dict[str, Any]:
        """``{map, state, fraction, tasks, tasks_done, elapsed_s, message}``; ``fraction`` is
        the mean of the tasks' fractions (a task not heard of yet counts as 0: the solver
        reports a task only once it has started, and its total only then)."""
        with self._lock:
            parts = [min(1.0, d / t) if t else 0.0 for d, t in self._tasks.values()]
            finished = sum(1 for p in parts if p >= 1.0)
            mean = sum(parts) / len(parts) if parts else 0.0
            return {"map": self.map_name, "state": self.state,
                    "fraction": 1.0 if self.state == "done" else mean,
                    "tasks": len(self._tasks), "tasks_done": finished,
                    "elapsed_s": time.monotonic() - self._started, "message": self.message}

    def summary(self) -> str:
        s = self.snapshot()
        return (f"background solve of {s['map']}: {100 * s['fraction']:.0f} % "
                f"({s['tasks_done']}/{s['tasks']} tasks done), {s['elapsed_s']:.0f} s")


def follow(lines: Iterable[str], progress: SolveProgress, echo: Callable[[str], None],
           every_s: float = 30.0, other: Callable[[str], None] | None = None) -> None:
    """Feed ``lines`` (the solver's stderr) to ``progress``; echo a summary at each tenth of
    the whole and at least every ``every_s`` s. Every other line (errors) goes to ``other``
    as it is, or by default is echoed as ``solve: <line>``."""
    tenth, last = -1, time.monotonic()
    for line in lines:
        if not progress.feed_line(line):
            if line.strip():
                if other is not None:
                    other(line.rstrip())
                else:
                    echo(f"solve: {line.rstrip()}")
            continue
        now = time.monotonic()
        t = int(10 * progress.snapshot()["fraction"])
        if t > tenth or now - last >= every_s:
            tenth, last = max(t, tenth), now
            echo(progress.summary())


class SolvingFallback(FallbackPlanner):
    """The fallback planner while a policy is solved in the background; says how far."""

    def __init__(self, world: Map, progress: SolveProgress) -> None:
        super().__init__(world)
        self.solve = progress


def solve_status(planner: Any) -> dict[str, Any] | None:
    """The background solve behind ``planner`` (a :class:`SolvingFallback`), or None."""
    progress = getattr(planner, "solve", None)
    return progress.snapshot() if isinstance(progress, SolveProgress) else None
