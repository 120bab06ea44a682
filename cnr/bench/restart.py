"""Restart time of a long session: from ``cnr serve`` spawned to healthy, with and without
belief checkpoints.

The session is made by the live engine itself (``LiveSession.tick`` by hand, no robot, the
fallback planner, a pushed statement every 10 steps), so its events and checkpoints are what
a real server writes. Then ``cnr serve`` is started on that data directory and timed until
``/api/health`` answers (uvicorn answers only once the lifespan, which restores every
unfinished session, is done), first with the checkpoint file, then without it (a full
replay, as before checkpoints).
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cnr.bench.serve_process import ServeProcess

Progress = Callable[[int, int], None]


def build_long_session(data_dir: Path, steps: int, every_steps: int,
                       progress: Progress | None = None) -> str:
    """A running mapA session of ``steps`` policy steps in ``data_dir``; its id."""
    from maps import bundled_map_path
    from maps.loader import load_map
    from server.checkpoints import CheckpointStore, checkpoint_path
    from server.event_payloads import Condition
    from server.manager import SessionManager
    from server.store import EventStore

    world = load_map(bundled_map_path("mapA"))
    db = data_dir / "cnr.sqlite"
    rooms = [r.name for r in world.rooms]
    with EventStore(db) as store:
        cps = CheckpointStore(checkpoint_path(db), every_steps=every_steps)
        mgr = SessionManager(store, None, {world.name: world}, checkpoints=cps)
        s = mgr.create(world.name, Condition.PUSH_ONLY)
        s.start()
        s.stop_loop()  # ticked by hand below, as fast as it goes
        for i in range(steps):
            if i % 10 == 0:
                s.statement(i % 20 == 0, "inside", rooms[(i // 10) % len(rooms)],
                            "human:operator")
            s.tick()
            if progress is not None and (i + 1) % 100 == 0:
                progress(i + 1, steps)
        cps.close()
    return s.id


def time_restart(data_dir: Path) -> float:
    """Seconds from spawning ``cnr serve`` on ``data_dir`` to its first healthy answer."""
    server = ServeProcess(data_dir)
    try:
        return server.start()
    finally:
        server.stop()


def bench_restart(work: Path, steps: int = 20_000, every_steps: int = 200,
                  progress: Progress | None = None) -> dict[str, Any]:
    """The figures: restart with checkpoints (``restart_s``), without (``full_replay_s``),
    and how long the session took to make."""
    from server.checkpoints import checkpoint_path

    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    t0 = time.perf_counter()
    sid = build_long_session(work, steps, every_steps, progress)
    build_s = time.perf_counter() - t0
    restart_s = time_restart(work)
    # The restart above ran the session on; stop the clock on a copy without checkpoints.
    bare = work.with_name(work.name + "-no-checkpoints")
    if bare.exists():
        shutil.rmtree(bare)
    bare.mkdir()
    for f in work.iterdir():
        if f.is_file() and not f.name.startswith(checkpoint_path(work / "cnr.sqlite").stem):
            shutil.copy2(f, bare / f.name)
    full_s = time_restart(bare)
    return {"steps": steps, "checkpoint_steps": every_steps, "session": sid,
            "build_s": build_s, "restart_s": restart_s, "full_replay_s": full_s}
