"""Belief checkpoints: restart in bounded time, whatever the session's length.

A restart rebuilds each unfinished session by replaying its event log through the fusion
(:mod:`server.session_replay`), about 3 ms a policy step: a one-hour session at 5 Hz took a
minute, with HTTP down meanwhile. Every ``every_steps`` steps the live session saves its
state here (the belief mixture and the input log's state, right after a step's events were
committed), so a restart replays only the events after the newest checkpoint.

The checkpoints are a cache of what the event log already says, never a source of truth:
they live in their own SQLite file beside the database (losing or corrupting it costs a
full replay, nothing else), and a checkpoint is used only when it is for the same session,
its seq is in the log, and the code that made it (the fusion and replay modules, by digest)
is the code running now; otherwise the session is replayed from its first event. JSON
keeps floats exactly (``repr`` round-trips), so the restored belief equals the replayed one
bit for bit.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import sqlite3
import threading
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from maps.model import Map
from policies.belief.params import FusionParams
from policies.mixtures.gaussian import GaussianMixture
from server.event_payloads import EventKind
from server.session_replay import InputLog, replay_belief

log = logging.getLogger(__name__)

#: Steps between checkpoints (``CNR_CHECKPOINT_STEPS``): at most this many are replayed on a
#: restart, about 3 ms each.
EVERY_STEPS = 200
#: Checkpoints kept per session (the newest is used; the one before is a spare).
KEEP = 2
_SCHEMA = """
CREATE TABLE IF NOT EXISTS checkpoints (
    session_id TEXT NOT NULL,
    seq INTEGER NOT NULL,
    code TEXT NOT NULL,
    state_json TEXT NOT NULL,
    PRIMARY KEY (session_id, seq)
)"""


@functools.cache
def code_key() -> str:
    """One digest of the modules whose code decides a replayed belief."""
    from server.policy_file import module_digests

    digests = module_digests(("server.session_replay", "server.checkpoints"),
                             packages=("server", "policies", "maps"))
    return hashlib.sha256(json.dumps(digests, sort_keys=True).encode()).hexdigest()[:16]


def checkpoint_path(database: Path) -> Path:
    """The checkpoint file beside ``database`` (``cnr.sqlite`` -> ``cnr.checkpoints.sqlite``)."""
    return database.with_name(f"{database.stem}.checkpoints.sqlite")


def log_state(inputs: InputLog) -> dict[str, Any]:
    """The input log's state at a step boundary, as JSON-able values."""
    if inputs.pending_statements or inputs._detected:
        raise ValueError("a checkpoint is taken between steps, with no pending inputs")
    return {
        "cop_pose": inputs.cop_pose, "questions": inputs.questions, "asked_s": inputs.asked_s,
        "open_questions": inputs.open_questions, "answered": sorted(inputs.answered),
        "pending_detections": {str(k): v for k, v in inputs.pending_detections.items()},
        "captured": inputs.captured, "steps": inputs.steps,
    }


def input_log_from(world: Map, state: Mapping[str, Any]) -> InputLog:
    pose = state["cop_pose"]
    return InputLog(
        world, cop_pose=None if pose is None else (pose[0], pose[1], pose[2]),
        questions={k: dict(v) for k, v in state["questions"].items()},
        asked_s=dict(state["asked_s"]), open_questions=list(state["open_questions"]),
        answered=set(state["answered"]),
        pending_detections={int(k): dict(v) for k, v in state["pending_detections"].items()},
        captured=state["captured"], steps=int(state["steps"]))


def mixture_state(belief: GaussianMixture) -> dict[str, Any]:
    return {"log_w": belief.log_w.tolist(), "means": belief.means.tolist(),
            "covs": belief.covs.tolist()}


def mixture_from(state: Mapping[str, Any]) -> GaussianMixture:
    return GaussianMixture(np.array(state["log_w"], dtype=float),
                           np.array(state["means"], dtype=float),
                           np.array(state["covs"], dtype=float))


@dataclass(frozen=True, slots=True)
class Checkpoint:
    seq: int
    belief: GaussianMixture
    log: InputLog


class CheckpointStore:
    """Checkpoints in their own SQLite file; every failure is logged and ignored (a missing
    checkpoint only means a longer replay)."""

    def __init__(self, path: Path | str, every_steps: int = EVERY_STEPS) -> None:
        if every_steps < 1:
            raise ValueError(f"every_steps: expected >= 1, got {every_steps!r}")
        self.path, self.every_steps = Path(path), every_steps
        self._lock = threading.Lock()
        self._since: dict[str, int] = {}  # steps since the last checkpoint, per session
        self._conn = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._conn.execute("PRAGMA journal_mode=WAL")
        self._conn.execute("PRAGMA synchronous=NORMAL")
        self._conn.execute(_SCHEMA)

    def step_done(self, session_id: str) -> bool:
        """Count one policy step of ``session_id``; True when a checkpoint is due."""
        n = self._since.get(session_id, 0) + 1
        self._since[session_id] = n
        return n >= self.every_steps

    def save(self, session_id: str, seq: int, belief: GaussianMixture, inputs: InputLog) -> None:
        state = json.dumps({"belief": mixture_state(belief), "log": log_state(inputs)})
        try:
            with self._lock:
                self._conn.execute("BEGIN")
                self._conn.execute("INSERT OR REPLACE INTO checkpoints VALUES (?, ?, ?, ?)",
                                   (session_id, seq, code_key(), state))
                self._conn.execute(
                    "DELETE FROM checkpoints WHERE session_id = ? AND seq NOT IN (SELECT seq "
                    "FROM checkpoints WHERE session_id = ? ORDER BY seq DESC LIMIT ?)",
                    (session_id, session_id, KEEP))
                self._conn.execute("COMMIT")
            self._since[session_id] = 0
        except sqlite3.Error:
            log.exception("session %s: checkpoint at seq %d not saved", session_id, seq)
            with self._lock:
                if self._conn.in_transaction:
                    self._conn.execute("ROLLBACK")

    def latest(self, session_id: str, world: Map, last_seq: int) -> Checkpoint | None:
        """The newest usable checkpoint of ``session_id`` at or before ``last_seq``."""
        try:
            with self._lock:
                rows = self._conn.execute(
                    "SELECT seq, state_json FROM checkpoints WHERE session_id = ? AND code = ? "
                    "AND seq <= ? ORDER BY seq DESC", (session_id, code_key(), last_seq)
                ).fetchall()
        except sqlite3.Error:
            log.exception("session %s: checkpoints unreadable; replaying in full", session_id)
            return None
        for seq, text in rows:
            try:
                state = json.loads(text)
                cp = Checkpoint(int(seq), mixture_from(state["belief"]),
                                input_log_from(world, state["log"]))
            except (ValueError, KeyError, TypeError) as e:
                log.warning("session %s: checkpoint at seq %s unusable (%s)", session_id, seq, e)
                continue
            return cp
        return None

    def close(self) -> None:
        with self._lock:
            self._conn.close()


def resume(world: Map, checkpoint: Checkpoint | None,
           events: Iterable[tuple[EventKind | str, Mapping[str, Any], int, float]],
           params: FusionParams | None = None) -> tuple[GaussianMixture, InputLog]:
    """:func:`server.session_replay.replay_belief` started from ``checkpoint`` (or from the
    prior when ``None``) over the ``events`` after it."""
    start = None if checkpoint is None else (checkpoint.belief, checkpoint.log)
    return replay_belief(world, events, params, start)
