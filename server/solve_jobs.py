"""Background solves of a map's policies, with their progress, for the server.

A solve is ``cnr solve MAP --out POLICY --progress-json`` in its own process group (its own
worker processes; the server's policy loops keep their cores' share and the GIL), read line
by line for progress. When it ends well, ``on_solved(world)`` loads the new policy into the
live planner; sessions switch at their next step.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from maps.model import Map
from server.policy_file import default_policy_path

log = logging.getLogger(__name__)
CNR = [sys.executable, "-c", "from cnr.cli import main; main()"]


@dataclass
class SolveJob:
    world: Map
    policy_path: Path
    state: str = "solving"  # solving | done | failed | stopped
    started_s: float = field(default_factory=time.time)
    ended_s: float | None = None
    error: str | None = None
    tasks: dict[str, tuple[int, int]] = field(default_factory=dict)
    proc: subprocess.Popen[bytes] | None = None

    def fraction(self) -> float:
        """Iterations done over iterations allowed, rooms and upper level together (a solve
        that converges early jumps to 1 when it ends)."""
        if self.state == "done":
            return 1.0
        total = sum(t for _, t in self.tasks.values())
        return 0.0 if total == 0 else sum(d for d, _ in self.tasks.values()) / total

    def as_dict(self) -> dict[str, Any]:
        return {"map": self.world.name, "state": self.state, "fraction": self.fraction(),
                "started_s": self.started_s, "ended_s": self.ended_s, "error": self.error,
                "tasks": {k: list(v) for k, v in self.tasks.items()}}


class SolveJobs:
    """At most one solve per map; ``on_solved(world)`` runs when one succeeds."""

    def __init__(self, policy_dir: Path, on_solved: Callable[[Map], None],
                 solve_args: tuple[str, ...] = ()) -> None:
        self.policy_dir, self.on_solved, self.solve_args = policy_dir, on_solved, solve_args
        self._jobs: dict[str, SolveJob] = {}
        self._lock = threading.Lock()

    def get(self, name: str) -> SolveJob | None:
        with self._lock:
            return self._jobs.get(name)

    def start(self, world: Map, map_file: Path) -> SolveJob:
        with self._lock:
            job = self._jobs.get(world.name)
            if job is not None and job.state == "solving":
                return job
            path = default_policy_path(world, self.policy_dir)
            job = self._jobs[world.name] = SolveJob(world, path)
            job.proc = subprocess.Popen(
                [*CNR, "solve", str(map_file), "--out", str(path), "--progress-json",
                 *self.solve_args],
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
        threading.Thread(target=self._follow, args=(job,), name=f"cnr-solve-{world.name}",
                         daemon=True).start()
        log.info("map %s: solving its policies into %s", world.name, path)
        return job

    def _follow(self, job: SolveJob) -> None:
        assert job.proc is not None and job.proc.stderr is not None
        tail: list[str] = []
        for raw in job.proc.stderr:
            line = raw.decode("utf-8", errors="replace").strip()
            try:
                msg = json.loads(line)
                job.tasks[str(msg["task"])] = (int(msg["done"]), int(msg["total"]))
            except (ValueError, KeyError, TypeError):
                tail = [*tail[-9:], line]  # not progress: keep the last lines for the error
        code = job.proc.wait()
        job.ended_s = time.time()
        if job.state == "stopped":
            return
        if code != 0:
            job.state, job.error = "failed", f"cnr solve exited with {code}: " + " | ".join(tail)
            log.warning("map %s: solve failed: %s", job.world.name, job.error)
            return
        try:
            self.on_solved(job.world)
        except Exception as err:  # a policy that does not load: say so, keep the fallback
            job.state, job.error = "failed", f"solved, but not loaded: {err}"
            log.exception("map %s: solved policy not loaded", job.world.name)
            return
        job.state = "done"

    def stop_all(self) -> None:
        with self._lock:
            jobs = list(self._jobs.values())
        for job in jobs:
            if job.proc is not None and job.proc.poll() is None:
                job.state = "stopped"
                try:
                    os.killpg(job.proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
                try:
                    job.proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    os.killpg(job.proc.pid, signal.SIGKILL)
