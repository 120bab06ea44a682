"""Progress off a terminal: plain lines at every tenth of a task and on a slow tick."""

from __future__ import annotations

import io

from rich.console import Console
from rich.progress import Progress

from cnr.progress import LineProgress, progress_bar


def _console(terminal: bool, stderr: bool = True) -> tuple[Console, io.StringIO]:
    buf = io.StringIO()
    return Console(file=buf, force_terminal=terminal, stderr=stderr, width=100), buf


def test_a_terminal_gets_rich_bars_and_a_log_gets_lines() -> None:
    term, _ = _console(True)
    log, _ = _console(False)
    assert isinstance(progress_bar(console=term), Progress)
    assert isinstance(progress_bar(console=log), LineProgress)


def test_lines_at_each_tenth_and_none_in_between() -> None:
    console, buf = _console(False)
    with progress_bar(console=console) as bar:
        task = bar.add_task("solving kitchen", total=200)
        for done in range(1, 201):
            bar.update(task, completed=done)
    lines = buf.getvalue().splitlines()
    assert len(lines) == 11, lines  # 0 % (the first step), 10 %, ..., 100 %
    assert lines[-1].startswith("solving kitchen: 200/200 (100 %)")


def test_slow_tasks_still_report_on_the_clock() -> None:
    console, buf = _console(False)
    bar = LineProgress(console, every_s=0.0)  # every update is "late": one line each
    task = bar.add_task("runs", total=1000)
    for done in (1, 2, 3):
        bar.update(task, completed=done)
    assert [ln.split(",")[0] for ln in buf.getvalue().splitlines()] == [
        "runs: 1/1000 (0 %)", "runs: 2/1000 (0 %)", "runs: 3/1000 (0 %)"]


def test_json_runs_keep_stdout_clean() -> None:
    console, buf = _console(False, stderr=False)
    with progress_bar(console=console, transient=True) as bar:
        bar.update(bar.add_task("runs", total=2), completed=2)
    assert buf.getvalue() == ""
