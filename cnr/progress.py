"""Progress for long commands: rich's live bars on a terminal, plain lines otherwise.

Rich draws nothing when its console is not a terminal, so a 13-minute solve piped to a log
or run under CI printed nothing at all. :func:`progress_bar` keeps the bars on a terminal
and, elsewhere, writes one line per task at every tenth of its total (and at least every
``every_s`` seconds while it moves), so a log shows that work goes on and how far it is.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from types import TracebackType
from typing import Any, Protocol

from rich.console import Console
from rich.progress import Progress, ProgressColumn, TaskID


class Bar(Protocol):
    """What the commands use of a rich ``Progress``."""

    def __enter__(self) -> Bar: ...
    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> Any: ...
    def add_task(self, description: str, *, total: float | None = ...) -> TaskID: ...
    def update(self, task_id: TaskID, *, completed: float | None = ...,
               total: float | None = ...) -> None: ...


class LineProgress:
    """A log-friendly stand-in for rich's ``Progress``: ``label: done/total (pct) elapsed``."""

    def __init__(self, console: Console, every_s: float = 30.0) -> None:
        self._console = console
        self._every_s = every_s
        self._t0 = time.monotonic()
        self._tasks: dict[int, dict[str, Any]] = {}

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        return None

    def add_task(self, description: str, *, total: float | None = None) -> TaskID:
        tid = len(self._tasks)
        self._tasks[tid] = {"label": description, "total": total, "done": 0.0, "tenth": -1,
                            "last": self._t0}
        return TaskID(tid)

    def update(self, task_id: TaskID, *, completed: float | None = None,
               total: float | None = None) -> None:
        t = self._tasks[int(task_id)]
        if total is not None:
            t["total"] = total
        if completed is None or completed == t["done"]:
            return
        t["done"] = completed
        now = time.monotonic()
        tenth = int(10 * completed / t["total"]) if t["total"] else -1
        if tenth > t["tenth"] or now - t["last"] >= self._every_s:
            t["tenth"], t["last"] = max(tenth, t["tenth"]), now
            of = f"/{t['total']:g} ({100 * completed / t['total']:.0f} %)" if t["total"] else ""
            self._console.print(f"{t['label']}: {completed:g}{of}, {now - self._t0:.0f} s",
                                highlight=False, soft_wrap=True)


def progress_bar(*columns: str | ProgressColumn, console: Console,
                 transient: bool = False) -> Bar:
    """Rich bars with ``columns`` when ``console`` is a terminal, else :class:`LineProgress`;
    ``transient`` (a ``--json`` run) keeps stdout to the JSON: lines only on stderr."""
    if console.is_terminal:
        return Progress(*columns, console=console, transient=transient)
    if transient and not console.stderr:
        return LineProgress(Console(quiet=True))
    return LineProgress(console)


def by_label(bar: Bar) -> Callable[[str, int, int], None]:
    """A ``progress(label, done, total)`` callback that gives each new label its own task."""
    tasks: dict[str, TaskID] = {}

    def progress(label: str, done: int, total: int) -> None:
        if label not in tasks:
            tasks[label] = bar.add_task(label, total=total)
        bar.update(tasks[label], completed=done, total=total)

    return progress
