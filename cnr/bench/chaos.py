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
    "kill_detect_ms": ("< 1500 ms", lambda v: v < 1500.0),
    "freeze_detect_ms": ("< 1500 ms", lambda v: v < 1500.0),
    "slow_clients_health_s": ("answered", lambda v: v is not None),
    "slow_clients_closed": ("all held, within 30 s", lambda v: v > 0),
    "spoof_accepted": ("0", lambda v: v == 0),
    "restart_s_20k_steps": ("< 3 s", lambda v: v < 3.0),
}


def run_chaos(kills: int = 100, steps: int = 20_000, work: Path | None = None,
              progress: Progress | None = None, slow: int = 5000,
              detections: int = 5) -> dict[str, Any]:
    """Every probe; the figures under the issue's keys, plus ``details``."""
    import statistics

    from cnr.bench.chaos_kills import kill_rounds
    from cnr.bench.chaos_spoof import spoof_figures
    from cnr.bench.restart import bench_restart
    from cnr.bench.serve_process import EX_TOKEN, ServeProcess
    from server.chaos_http import slow_clients
    from server.chaos_probes import freeze_detect_ms, kill_detect_ms

    root = Path(tempfile.mkdtemp(prefix="cnr-chaos-")) if work is None else work
    figures: dict[str, Any] = {}
    details: dict[str, Any] = {}

    def report(label: str) -> Callable[[int, int], None] | None:
        return None if progress is None else (lambda d, t: progress(label, d, t))

    k = kill_rounds(root / "kills", kills, progress=report("SIGKILLs"))
    figures.update({key: k[key] for key in ("kills", "acked_inputs", "lost_inputs",
                                            "integrity_ok", "replay_equal")})
    details["kills"] = k
    tick = report("robot kills, freezes")
    kill_ms, freeze_ms = [], []
    for i in range(detections):
        kill_ms.append(kill_detect_ms())
        freeze_ms.append(freeze_detect_ms())
        if tick is not None:
            tick(i + 1, detections)
    figures["kill_detect_ms"] = statistics.median(kill_ms)
    figures["freeze_detect_ms"] = statistics.median(freeze_ms)
    details["detect_ms"] = {"kill": kill_ms, "freeze": freeze_ms}
    server = ServeProcess(root / "slow")
    server.start()
    try:
        sc = slow_clients(server.base.removesuffix("/api"), slow, token=EX_TOKEN)
    finally:
        server.stop()
    figures["slow_clients_health_s"] = (sc["slow_clients_health_s"]
                                        if sc["health_status"] == 200 else None)
    figures["slow_clients_closed"] = sc["slow_clients_closed"]
    figures["slow_clients_held"] = sc["connected"]
    details["slow_clients"] = sc
    sp = spoof_figures()
    figures["spoof_accepted"] = sp["spoof_accepted"]
    details["spoof"] = sp
    r = bench_restart(root / "restart", steps=steps, progress=report(f"{steps}-step session"))
    figures["restart_s_20k_steps"] = r["restart_s"]
    details["restart"] = r
    figures["details"] = details
    return figures


def verdicts(figures: dict[str, Any]) -> dict[str, bool]:
    out = {k: check(figures[k]) for k, (_, check) in GOALS.items() if k in figures}
    if "slow_clients_closed" in out:  # every stalled connection, not just some
        out["slow_clients_closed"] = figures["slow_clients_closed"] == figures.get(
            "slow_clients_held")
    return out
