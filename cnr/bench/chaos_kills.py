"""SIGKILLs of ``cnr serve`` at random moments while an operator sends statements.

Each round starts the server on the same data directory (restoring the running session),
sends statements from a client thread, and kills the server with SIGKILL at a random moment
of that stream, usually with a request in flight. A statement counts as acknowledged when
its response (with the event's ``seq``) came back. After the last round the database must
pass ``PRAGMA integrity_check``, hold every acknowledged statement, and a last start must
serve the belief a full replay of the event log gives (``replay_equal``).
"""

from __future__ import annotations

import random
import sqlite3
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from cnr.bench.serve_process import EX_H, OP_H, OP_ID, ServeProcess

Progress = Callable[[int, int], None]
STATEMENTS = [("inside", "kitchen"), ("inside", "study"), ("in front of", "desk"),
              ("inside", "library"), ("inside", "hallway"), ("behind", "fern")]


def _send_until(stop: threading.Event, base: str, sid: str, acked: list[int],
                rng: random.Random) -> None:
    with httpx.Client(base_url=base, timeout=5.0) as c:
        while not stop.is_set():
            rel, ref = rng.choice(STATEMENTS)
            try:
                r = c.post(f"/sessions/{sid}/statements", headers=OP_H,
                           json={"positive": rng.random() < 0.3, "relation": rel,
                                 "reference": ref})
            except httpx.HTTPError:
                return  # the server died under this request: not acknowledged
            if r.status_code == 200:
                acked.append(int(r.json()["seq"]))


def kill_rounds(work: Path, kills: int, seed: int = 0,
                progress: Progress | None = None) -> dict[str, Any]:
    """``kills`` rounds of start, statements, SIGKILL; the figures of the issue's chaos bench:
    ``kills``, ``acked_inputs``, ``lost_inputs``, ``integrity_ok``, ``replay_equal``."""
    from maps import bundled_map_path
    from maps.loader import load_map
    from server.session_replay import replay_belief
    from server.store import EventStore

    rng = random.Random(seed)
    work.mkdir(parents=True, exist_ok=True)
    acked: list[int] = []
    sid = ""
    for k in range(kills):
        server = ServeProcess(work)
        server.start()
        if not sid:
            with httpx.Client(base_url=server.base, timeout=10.0) as c:
                sid = c.post("/sessions", json={"map": "mapA", "condition": "push_only",
                                                "operators": [OP_ID]},
                             headers=EX_H).json()["id"]
                c.post(f"/sessions/{sid}/start", headers=EX_H).raise_for_status()
        stop = threading.Event()
        sender = threading.Thread(target=_send_until,
                                  args=(stop, server.base, sid, acked, rng), daemon=True)
        sender.start()
        time.sleep(rng.uniform(0.05, 0.6))  # the kill lands at a random point of the stream
        server.kill()
        stop.set()
        sender.join(timeout=10)
        if progress is not None:
            progress(k + 1, kills)
    db = work / "cnr.sqlite"
    with sqlite3.connect(db) as conn:
        integrity_ok = conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        stored = {int(r[0]) for r in conn.execute(
            "SELECT seq FROM events WHERE session_id = ? AND kind = 'statement'", (sid,))}
    lost = sorted(set(acked) - stored)
    # One more start: the belief it serves must be the full replay's.
    world = load_map(bundled_map_path("mapA"))
    server = ServeProcess(work, CNR_POLICY_RATE_HZ="0.5")
    server.start()
    try:
        with httpx.Client(base_url=server.base, timeout=10.0) as c:
            c.post(f"/sessions/{sid}/stop", headers=EX_H).raise_for_status()
            served = c.get(f"/sessions/{sid}/belief", headers=OP_H).json()
    finally:
        server.stop()
    with EventStore(db) as store:
        full, _ = replay_belief(world, ((e.kind, e.payload, e.seq, e.stamp_s)
                                        for e in store.events(sid)))
    from policies.mixtures.gaussian import moments

    mean, cov = moments(full)
    replay_equal = bool(np.array_equal(np.asarray(served["mean"]), mean)
                        and np.array_equal(np.asarray(served["cov"]), cov))
    return {"kills": kills, "acked_inputs": len(acked), "lost_inputs": len(lost),
            "lost_seqs": lost[:20], "integrity_ok": integrity_ok, "replay_equal": replay_equal,
            "session": sid}
