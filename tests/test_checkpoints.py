"""Belief checkpoints: a restart resumes from the newest one and ends with exactly the belief
(and input-log state) a full replay of the event log gives; a stale, corrupt or missing
checkpoint file only means a full replay."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest

from maps.model import Map
from server.checkpoints import CheckpointStore, checkpoint_path, log_state
from server.event_payloads import Condition
from server.manager import SessionManager
from server.session_replay import replay_belief
from server.sessions import LiveSession
from server.store import EventStore

EVERY = 5


def _run_session(store: EventStore, cps: CheckpointStore, world: Map, ticks: int) -> LiveSession:
    """A pushed statement every few policy steps, ticked by hand (no loop thread)."""
    mgr = SessionManager(store, None, {world.name: world}, checkpoints=cps)
    s = mgr.create(world.name, Condition.BOTH)
    s.start()
    s.stop_loop()
    rooms = [r.name for r in world.rooms]
    for i in range(ticks):
        if i % 3 == 0:
            s.statement(i % 2 == 0, "inside", rooms[i % len(rooms)], "human:operator")
        s.tick()
    return s


def _same(a, b) -> None:
    np.testing.assert_array_equal(a.log_w, b.log_w)
    np.testing.assert_array_equal(a.means, b.means)
    np.testing.assert_array_equal(a.covs, b.covs)


@pytest.fixture
def files(tmp_path: Path) -> tuple[Path, Path]:
    db = tmp_path / "cnr.sqlite"
    return db, checkpoint_path(db)


def _restart(db: Path, cp_file: Path, world: Map, sid: str) -> LiveSession:
    with EventStore(db) as store:
        cps = CheckpointStore(cp_file, every_steps=EVERY)
        try:
            return SessionManager(store, None, {world.name: world}, checkpoints=cps).get(sid)
        finally:
            cps.close()


def test_restart_from_a_checkpoint_equals_the_full_replay(files, map_a: Map) -> None:
    db, cp_file = files
    with EventStore(db) as store:
        cps = CheckpointStore(cp_file, every_steps=EVERY)
        live = _run_session(store, cps, map_a, ticks=23)
        last = store.last_seq(live.id)
        cp = cps.latest(live.id, map_a, last)
        # 23 steps, one checkpoint every 5: the newest is after step 20, events remain after it.
        assert cp is not None and 0 < cp.seq < last
        full, full_log = replay_belief(
            map_a, ((e.kind, e.payload, e.seq, e.stamp_s) for e in store.events(live.id)))
        cps.close()
    _same(live.belief, full)
    restored = _restart(db, cp_file, map_a, live.id)
    _same(restored.belief, full)
    ours, theirs = log_state(restored.log), log_state(full_log)
    ours.pop("steps"), theirs.pop("steps")  # a step counter, not state the fusion reads
    assert ours == theirs


def test_a_checkpoint_of_other_code_or_unreadable_is_ignored(files, map_a: Map) -> None:
    db, cp_file = files
    with EventStore(db) as store:
        cps = CheckpointStore(cp_file, every_steps=EVERY)
        live = _run_session(store, cps, map_a, ticks=12)
        cps.close()
    with sqlite3.connect(cp_file) as conn:
        conn.execute("UPDATE checkpoints SET code = 'older-code'")
    _same(_restart(db, cp_file, map_a, live.id).belief, live.belief)
    with sqlite3.connect(cp_file) as conn:
        conn.execute("UPDATE checkpoints SET state_json = '{\"belief\": 1}'")
    _same(_restart(db, cp_file, map_a, live.id).belief, live.belief)
    cp_file.unlink()
    _same(_restart(db, cp_file, map_a, live.id).belief, live.belief)


def test_only_the_newest_checkpoints_are_kept(files, map_a: Map) -> None:
    db, cp_file = files
    with EventStore(db) as store:
        cps = CheckpointStore(cp_file, every_steps=2)
        live = _run_session(store, cps, map_a, ticks=11)
        cps.close()
    with sqlite3.connect(cp_file) as conn:
        rows = conn.execute("SELECT session_id, seq FROM checkpoints").fetchall()
    assert len(rows) == 2 and {r[0] for r in rows} == {live.id}


def test_bad_interval_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="every_steps"):
        CheckpointStore(tmp_path / "c.sqlite", every_steps=0)
