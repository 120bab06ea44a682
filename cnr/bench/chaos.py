"""``cnr bench chaos``: the service attacked and broken on purpose, in figures.

Each figure comes from a probe that drives real processes (``cnr serve``, robots, Zenoh
peers, sockets) and measures what happened; the probes live beside the code they attack.
The goals are the reliability issue's: nothing acknowledged lost, an intact database, the
restored belief equal to the replayed one, a killed or frozen robot noticed fast, stalled
clients closed while health still answers, no spoofed publication accepted, and a restart
of a 20,000-step session in under 3 s.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

Progress = Callable[[str, int, int], None]

#: Each figure's goal, as a predicate (shown beside the figure).
GOALS: dict[str, tuple[str, Callable[[Any], bool]]] = {
    "lost_inputs": ("0", lambda v: v == 0),
    "integrity_ok": ("true", lambda v: v is True),
    "replay_equal": ("true", lambda v: v is True),
    "restart_s_20k_steps": ("< 3 s", lambda v: v < 3.0),
}


def run_chaos(kills: int = 100, steps: int = 20_000, work: Path | None = None,
              progress: Progress | None = None) -> dict[str, Any]:
    """Every probe; the figures under the issue's keys, plus ``details``."""
    from cnr.bench.chaos_kills import kill_rounds
    from cnr.bench.restart import bench_restart

    root = Path(tempfile.mkdtemp(prefix="cnr-chaos-")) if work is None else work
    figures: dict[str, Any] = {}
    details: dict[str, Any] = {}

    def report(label: str) -> Callable[[int, int], None] | None:
        return None if progress is None else (lambda d, t: progress(label, d, t))

    k = kill_rounds(root / "kills", kills, progress=report("SIGKILLs"))
    figures.update({key: k[key] for key in ("kills", "acked_inputs", "lost_inputs",
                                            "integrity_ok", "replay_equal")})
    details["kills"] = k
    r = bench_restart(root / "restart", steps=steps, progress=report(f"{steps}-step session"))
    figures["restart_s_20k_steps"] = r["restart_s"]
    details["restart"] = r
    figures["details"] = details
    return figures


def verdicts(figures: dict[str, Any]) -> dict[str, bool]:
    return {k: check(figures[k]) for k, (_, check) in GOALS.items()
            if figures.get(k) is not None}
