"""Background solves of a map's policies, with their progress, for the server.

A solve is ``cnr solve MAP --out POLICY --progress-json`` in its own process group (its own
worker processes; the server's policy loops keep their cores' share and the GIL), read line
by line into a :class:`server.solve_progress.SolveProgress` (the demo's solve uses the same).
Meanwhile ``on_start(world, progress)`` lets sessions on the map run a fallback planner that
carries that progress (so their ``solve`` field says how far); when the solve ends well,
``on_solved(world)`` loads the new policy into the live planner, and sessions switch at their
next step.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from maps.model import Map
from policies.planning.solve_map import UPPER_TASK
from server.local_run import CNR
from server.policy_file import default_policy_path
from server.solve_progress import SolveProgress, follow

log = logging.getLogger(__name__)
#: Starts the solver's command, its stderr piped (the progress lines are read from it).
Spawn = Callable[[list[str]], "subprocess.Popen[bytes]"]


def _own_session(cmd: list[str]) -> subprocess.Popen[bytes]:
    """In a process group of its own: ``stop_all`` stops the solver's workers with it."""
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)


@dataclass
class SolveJob:
    world: Map
    policy_path: Path
    progress: SolveProgress
    stopped: bool = False
    proc: subprocess.Popen[bytes] | None = None

    @property
    def state(self) -> str:
        """solving | done | failed | stopped."""
        return "stopped" if self.stopped else str(self.progress.snapshot()["state"])

    def as_dict(self) -> dict[str, Any]:
        return {**self.progress.snapshot(), "state": self.state}


class SolveJobs:
    """At most one solve per map; ``on_solved(world)`` runs when one succeeds."""

    def __init__(self, policy_dir: Path, on_solved: Callable[[Map], None],
                 solve_args: tuple[str, ...] = (),
                 on_start: Callable[[Map, SolveProgress], None] | None = None) -> None:
        self.policy_dir, self.on_solved, self.solve_args = policy_dir, on_solved, solve_args
        self.on_start = on_start
        self._jobs: dict[str, SolveJob] = {}
        self._lock = threading.Lock()

    def get(self, name: str) -> SolveJob | None:
        with self._lock:
            return self._jobs.get(name)

    def start(self, world: Map, map_ref: str | Path, spawn: Spawn | None = None,
              echo: Callable[[str], None] | None = None) -> SolveJob:
        """Solve ``world`` (``map_ref``: its file, or a bundled map's name) unless a solve of
        it is running. ``spawn(cmd)`` starts the process (default: in a session of its own,
        stderr piped); ``echo`` gets the progress summaries and the outcome (default: this
        module's log)."""
        with self._lock:
            job = self._jobs.get(world.name)
            if job is not None and job.state == "solving":
                return job
            path = default_policy_path(world, self.policy_dir)
            progress = SolveProgress(world.name, [*world.room_names(), UPPER_TASK])
            job = self._jobs[world.name] = SolveJob(world, path, progress)
            if self.on_start is not None:
                self.on_start(world, progress)
            cmd = [*CNR, "solve", str(map_ref), "--out", str(path), "--progress-json",
                   *self.solve_args]
            job.proc = (spawn or _own_session)(cmd)
        threading.Thread(target=self._follow, args=(job, echo or log.info),
                         name=f"cnr-solve-{world.name}", daemon=True).start()
        log.info("map %s: solving its policies into %s", world.name, path)
        return job

    def _follow(self, job: SolveJob, echo: Callable[[str], None]) -> None:
        assert job.proc is not None and job.proc.stderr is not None
        tail: list[str] = []

        def keep(line: str) -> None:  # not progress: the last lines say why it failed
            tail[:] = [*tail[-9:], line.strip()]

        lines = (raw.decode("utf-8", errors="replace") for raw in job.proc.stderr)
        follow(lines, job.progress, echo, other=keep)
        code = job.proc.wait()
        if job.stopped:
            return
        name = job.world.name
        if code != 0:
            error = f"cnr solve exited with {code}: " + " | ".join(tail)
            job.progress.finish(False, error)
            echo(f"map {name}: solve failed, the fallback planner keeps driving: {error}")
            return
        try:
            self.on_solved(job.world)
        except Exception as err:  # a policy that does not load: say so, keep the fallback
            job.progress.finish(False, f"solved, but not loaded: {err}")
            log.exception("map %s: solved policy not loaded", name)
            echo(f"map {name}: solve failed, the fallback planner keeps driving: solved, but "
                 f"not loaded: {err}")
            return
        job.progress.finish(True)
        echo(f"map {name}: hierarchical policy loaded")

    def stop_all(self) -> None:
        with self._lock:
            jobs = list(self._jobs.values())
        for job in jobs:
            if job.proc is not None and job.proc.poll() is None:
                job.stopped = True
                try:
                    os.killpg(job.proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
                try:
                    job.proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    os.killpg(job.proc.pid, signal.SIGKILL)
