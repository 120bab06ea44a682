"""Start-up time of the command line: how long ``cnr ... --help`` takes, each in a fresh
interpreter (what a user waits for), for ``cnr bench startup``."""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

#: The help screens timed: the root's, and the subcommands with the most options.
COMMANDS: tuple[tuple[str, ...], ...] = (
    (), ("solve",), ("experiment",), ("serve",), ("demo",), ("bench",))


def cnr_command() -> list[str]:
    """The installed ``cnr`` script beside this interpreter (what users run), else
    ``python -m cnr``."""
    script = Path(sys.executable).with_name("cnr")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "cnr"]


def time_help(args: Sequence[str], runs: int) -> list[float]:
    """Wall seconds of ``cnr ARGS --help`` in ``runs`` fresh processes."""
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run([*cnr_command(), *args, "--help"], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        out.append(time.perf_counter() - t0)
    return out


def bench_startup(runs: int = 5,
                  progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Median and worst wall time [s] of each help screen over ``runs`` processes."""
    figures: dict[str, Any] = {"runs": runs}
    for i, args in enumerate(COMMANDS):
        t = time_help(args, runs)
        figures[" ".join(("cnr", *args, "--help"))] = {
            "median_s": statistics.median(t), "max_s": max(t)}
        if progress is not None:
            progress(i + 1, len(COMMANDS))
    return figures
