"""The SQLite event store on real files: order, append-only, durability under SIGKILL, threads."""

from __future__ import annotations

import itertools
import math
import os
import re
import signal
import sqlite3
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cnr.bench.store import bench_store
from server.event_payloads import EventKind
from server.store import (
    EventStore,
    NewEvent,
    OdometryThrottle,
    SessionExists,
    SessionStatus,
    StoreError,
    UnknownSession,
)

REPO = Path(__file__).resolve().parents[1]
STATEMENT = {
    "positive": False,
    "relation": "inside",
    "reference": "kitchen",
    "kind": "room",
    "text": "I know Roy is not inside the kitchen",
}


def odom(i: int, robot: str = "cop1") -> dict[str, object]:
    return {"robot_id": robot, "x_m": 0.5 * i, "y_m": -1.25, "heading_rad": 0.1 * i}


@pytest.fixture()
def store(tmp_path: Path):
    with EventStore(tmp_path / "events.sqlite") as s:
        yield s


def test_append_and_read_back_in_order(store: EventStore) -> None:
    s = store.create_session("mapA", "d" * 64, "both", stamp_s=10.0, params={"seed": 3})
    assert s.status is SessionStatus.CREATED and s.params == {"seed": 3}
    seqs = [store.append(s.id, EventKind.STATEMENT, "human", STATEMENT, stamp_s=11.0)]
    seqs += store.append_many(s.id, [NewEvent("odometry", "robot/cop1", odom(i), 12.0 + i)
                                     for i in range(5)])
    seqs.append(store.append(s.id, "answer", "human", {"question_id": "q1", "answer": "no"}, 20))
    assert seqs == list(range(seqs[0], seqs[0] + 7))
    events = store.events(s.id)
    assert [e.kind for e in events] == [
        EventKind.SESSION_CREATED, EventKind.STATEMENT, *[EventKind.ODOMETRY] * 5, EventKind.ANSWER
    ]
    assert [e.seq for e in events][1:] == seqs
    assert events[0].payload == {
        "map_name": "mapA", "map_digest": "d" * 64, "condition": "both", "params": {"seed": 3}
    }
    # The stored payload is the model's canonical dump: the optional cop pose is filled in.
    assert events[1].payload == {**STATEMENT, "cop_x_m": None, "cop_y_m": None,
                                 "cop_heading_rad": None}
    assert [e.payload["x_m"] for e in events[2:7]] == [0.5 * i for i in range(5)]
    assert [e.seq for e in store.events(s.id, since_seq=seqs[3])] == seqs[4:]
    only = store.events(s.id, kinds=[EventKind.ANSWER, "statement"])
    assert [e.kind for e in only] == [EventKind.STATEMENT, EventKind.ANSWER]
    assert [e.seq for e in store.events(s.id, limit=2)] == [events[0].seq, seqs[0]]
    assert store.last_seq(s.id) == seqs[-1]
    # The newest of some kinds, read backwards; another session's rows are not its own.
    other = store.create_session("mapA", "d" * 64, "both", stamp_s=30.0)
    store.append(other.id, EventKind.ODOMETRY, "robot/cop1", odom(9), 31.0)
    last = store.last_event(s.id, [EventKind.ODOMETRY])
    assert last is not None and last.seq == seqs[5] and last.payload["x_m"] == 0.5 * 4
    assert store.last_event(s.id, [EventKind.ANSWER, "odometry"]).seq == seqs[-1]  # type: ignore[union-attr]
    assert store.last_event(s.id, [EventKind.CAPTURE]) is None


def test_numpy_values_are_stored_as_plain_json(store: EventStore) -> None:
    s = store.create_session("mapA", "d", "push_only", stamp_s=0.0)
    payload = {"mean_xy": np.array([1.5, -2.0]), "cov": np.eye(2) * 0.25,
               "room_probs": {"kitchen": np.float64(0.75), "hall": 0.25},
               "n_mixands": np.int64(4)}
    seq = store.append(s.id, EventKind.BELIEF_SUMMARY, "server", payload, stamp_s=1.0)
    (ev,) = store.events(s.id, since_seq=seq - 1)
    assert ev.payload == {"mean_xy": [1.5, -2.0], "cov": [[0.25, 0.0], [0.0, 0.25]],
                          "room_probs": {"kitchen": 0.75, "hall": 0.25}, "n_mixands": 4}


def test_sessions_and_status_transitions(store: EventStore) -> None:
    a = store.create_session("mapA", "d", "no_human", stamp_s=1.0, session_id="a")
    b = store.create_session("mapC", "e", "pull_only", stamp_s=2.0)
    assert [x.id for x in store.list_sessions()] == ["a", b.id]
    with pytest.raises(SessionExists, match="'a' already exists"):
        store.create_session("mapA", "d", "both", stamp_s=3.0, session_id="a")
    with pytest.raises(ValueError, match="condition: unknown 'some'"):
        store.create_session("mapA", "d", "some", stamp_s=3.0)
    assert store.set_status("a", "running", 5.0).started_s == 5.0
    assert store.set_status("a", "paused", 6.0).status is SessionStatus.PAUSED
    again = store.set_status("a", "running", 7.0)
    assert again.started_s == 5.0 and again.stopped_s is None  # first start is kept
    assert store.set_status("a", "running", 8.0) == again  # a retried request changes nothing
    done = store.set_status("a", "captured", 9.0)
    assert (done.status, done.stopped_s) == (SessionStatus.CAPTURED, 9.0)
    with pytest.raises(ValueError, match="cannot go from 'captured' to 'running'"):
        store.set_status("a", "running", 10.0)
    with pytest.raises(ValueError, match="status: unknown 'done'"):
        store.set_status(b.id, "done", 10.0)
    assert store.get_session("a") == done
    assert store.get_session(a.id).map_name == "mapA"


def test_unknown_session_is_a_key_error_naming_the_id(store: EventStore) -> None:
    calls = [
        lambda: store.get_session("ghost"),
        lambda: store.set_status("ghost", "running", 1.0),
        lambda: store.append("ghost", "robot_lost", "server", {"robot_id": "cop1"}, 1.0),
        lambda: store.events("ghost"),
        lambda: store.snapshot("ghost"),
    ]
    for call in calls:
        with pytest.raises(UnknownSession, match="unknown session 'ghost'") as info:
            call()
        assert isinstance(info.value, KeyError) and info.value.session_id == "ghost"


def test_append_only_triggers_refuse_update_and_delete(tmp_path: Path) -> None:
    path = tmp_path / "events.sqlite"
    with EventStore(path) as store:
        sid = store.create_session("mapA", "d", "both", stamp_s=0.0).id
        store.append(sid, EventKind.STATEMENT, "human", STATEMENT, stamp_s=1.0)
    raw = sqlite3.connect(path)
    raw.execute("PRAGMA foreign_keys=ON")
    with pytest.raises(sqlite3.DatabaseError, match="append-only: UPDATE refused"):
        raw.execute("UPDATE events SET kind = 'answer' WHERE seq = 2")
    with pytest.raises(sqlite3.DatabaseError, match="append-only: DELETE refused"):
        raw.execute("DELETE FROM events")
    with pytest.raises(sqlite3.IntegrityError, match="FOREIGN KEY"):
        raw.execute("DELETE FROM sessions")  # its events still point at it
    raw.close()
    with EventStore(path) as store:
        assert [e.kind for e in store.events(sid)] == [EventKind.SESSION_CREATED,
                                                      EventKind.STATEMENT]


SYNCHRONOUS_FULL = 2  # PRAGMA synchronous: 0 OFF, 1 NORMAL, 2 FULL, 3 EXTRA


def test_every_store_connection_fsyncs_each_commit(tmp_path: Path) -> None:
    """``synchronous=FULL`` on each connection the store holds: in WAL mode only FULL fsyncs
    the log at every commit, so an acknowledged input also survives a power cut or an OS
    crash (the SIGKILL test below cannot tell FULL from NORMAL or OFF: the OS page cache
    survives a killed process). The pragma is per connection and not stored in the file, so
    it is read on the store's own connections, on a new file and on reopening it.

    SQLite's compiled-in default is FULL too, so this catches a weaker setting (OFF, NORMAL),
    not a deleted pragma line."""
    path = tmp_path / "events.sqlite"
    for opening in ("new file", "reopened"):
        with EventStore(path) as store:
            sid = store.create_session("mapA", "d", "both", stamp_s=0.0).id
            store.append(sid, EventKind.STATEMENT, "human", STATEMENT, stamp_s=1.0)
            conns = [v for v in vars(store).values() if isinstance(v, sqlite3.Connection)]
            assert conns, "EventStore holds no sqlite3.Connection attribute: update this test"
            for conn in conns:
                got = conn.execute("PRAGMA synchronous").fetchone()[0]
                assert got == SYNCHRONOUS_FULL, f"{opening}: PRAGMA synchronous = {got}"
            # ... and the connection its transactions actually run on.
            with store._tx(write=False) as conn:
                assert conn.execute("PRAGMA synchronous").fetchone()[0] == SYNCHRONOUS_FULL
                assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


@pytest.mark.timeout(120)
def test_sigkill_loses_no_acknowledged_append(tmp_path: Path) -> None:
    """A child appends human inputs and prints each seq once ``append`` returned (= the
    server's acknowledgement); it is SIGKILLed at a random point; every printed seq is found."""
    path = tmp_path / "events.sqlite"
    with EventStore(path) as store:
        sid = store.create_session("mapA", "d", "both", stamp_s=0.0).id
    child = (
        "import sys\n"
        "from server.store import EventStore\n"
        "store = EventStore(sys.argv[1])\n"
        "for i in range(10**6):\n"
        "    p = {'question_id': f'q{i}', 'answer': 'yes' if i % 2 else 'no'}\n"
        "    seq = store.append(sys.argv[2], 'answer', 'human', p, float(i))\n"
        "    print(seq, i, flush=True)\n"
    )
    rng = np.random.default_rng(20261214)
    acknowledged: dict[int, int] = {}
    for _ in range(3):
        kill_after = int(rng.integers(1, 150))
        proc = subprocess.Popen(
            [sys.executable, "-c", child, str(path), sid], cwd=REPO, stdout=subprocess.PIPE,
            text=True, env={**os.environ, "PYTHONPATH": str(REPO)},
        )
        assert proc.stdout is not None
        for _ in range(kill_after):
            line = proc.stdout.readline()
            assert line, f"child ended early with {proc.wait()}"
            seq, i = map(int, line.split())
            acknowledged[seq] = i
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
        for line in proc.stdout.read().splitlines():  # printed before the kill landed
            seq, i = map(int, line.split())
            acknowledged[seq] = i
        proc.stdout.close()
    with EventStore(path) as store:
        found = {e.seq: e for e in store.events(sid, kinds=["answer"])}
    assert len(acknowledged) >= 3
    missing = sorted(set(acknowledged) - set(found))
    assert not missing, f"acknowledged but lost: {missing}"
    for seq, i in acknowledged.items():
        assert found[seq].payload["question_id"] == f"q{i}"
    seqs = sorted(found)
    assert seqs == list(range(seqs[0], seqs[-1] + 1))  # no torn or skipped rows
    raw = sqlite3.connect(path)
    assert raw.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    raw.close()


def test_concurrent_appends_keep_a_gapless_order(store: EventStore) -> None:
    sid = store.create_session("mapA", "d", "both", stamp_s=0.0).id
    n_threads, n_each = 4, 40
    start = threading.Barrier(n_threads)
    got: dict[str, list[int]] = {}
    errors: list[BaseException] = []

    def work(robot: str) -> None:
        try:
            start.wait(timeout=10)
            got[robot] = [store.append(sid, "odometry", robot, odom(i, robot), float(i))
                          for i in range(n_each)]
        except BaseException as err:  # surfaced in the main thread below
            errors.append(err)

    threads = [threading.Thread(target=work, args=(f"cop{k}",)) for k in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors and all(not t.is_alive() for t in threads)
    everything = sorted(s for seqs in got.values() for s in seqs)
    assert everything == list(range(2, 2 + n_threads * n_each))  # seq 1 = session_created
    events = store.events(sid, kinds=["odometry"])
    for robot, seqs in got.items():
        mine = [e for e in events if e.source == robot]
        assert [e.seq for e in mine] == seqs  # each thread's appends in its own order
        assert [e.payload["x_m"] for e in mine] == [0.5 * i for i in range(n_each)]


_PATHS = ["mean_xy[0]", "mean_xy[1]", "cov[0][1]", "cov[1][1]", "room_probs.kitchen",
          "room_probs.hall"]


@settings(max_examples=30, deadline=None)
@given(where=st.sampled_from(_PATHS), bad=st.sampled_from([math.nan, math.inf, -math.inf]))
def test_non_finite_numbers_are_refused_naming_the_field(
    tmp_path_factory: pytest.TempPathFactory, where: str, bad: float
) -> None:
    payload: dict = {"mean_xy": [1.0, 2.0], "cov": [[1.0, 0.0], [0.0, 1.0]],
                     "room_probs": {"kitchen": 0.5, "hall": 0.5}, "n_mixands": 2}
    if where.startswith("room_probs."):
        payload["room_probs"][where.split(".")[1]] = bad
    else:
        name, *idx = where.replace("]", "").split("[")
        target = payload[name]
        for i in idx[:-1]:
            target = target[int(i)]
        target[int(idx[-1])] = bad
    with EventStore(tmp_path_factory.mktemp("nan") / "e.sqlite") as store:
        sid = store.create_session("mapA", "d", "both", stamp_s=0.0).id
        with pytest.raises(ValueError, match=re.escape(f"payload.{where}: numbers must be finite")):
            store.append(sid, "belief_summary", "server", payload, stamp_s=1.0)
        assert store.last_seq(sid) == 1  # nothing stored


def test_bad_input_is_refused_with_the_field_named(store: EventStore) -> None:
    sid = store.create_session("mapA", "d", "both", stamp_s=0.0).id
    with pytest.raises(ValueError, match=r"params\.noise\[1\]: numbers must be finite"):
        store.create_session("mapA", "d", "both", stamp_s=0.0, params={"noise": [1, math.nan]})
    with pytest.raises(ValueError, match="stamp_s: must be finite"):
        store.append(sid, "robot_lost", "server", {"robot_id": "c"}, stamp_s=math.inf)
    with pytest.raises(ValueError, match="kind: unknown event kind 'gossip'"):
        store.append(sid, "gossip", "human", {}, stamp_s=1.0)
    with pytest.raises(ValueError, match=r"payload\.extra: Extra inputs"):
        store.append(sid, "robot_lost", "server", {"robot_id": "c", "extra": 1}, stamp_s=1.0)
    with pytest.raises(ValueError, match=r"payload\.answer: Input should be 'yes', 'no' or"):
        store.append(sid, "answer", "human", {"question_id": "q", "answer": "maybe"}, 1.0)
    with pytest.raises(ValueError, match=r"payload\.positive: Input should be a valid bool"):
        store.append(sid, "statement", "human", {**STATEMENT, "positive": "true"}, 1.0)
    with pytest.raises(ValueError, match="'behind' does not fit reference kind 'room'"):
        store.append(sid, "statement", "human", {**STATEMENT, "relation": "behind"}, 1.0)
    with pytest.raises(ValueError, match=r"payload\.when: set is not JSON-serialisable"):
        store.append(sid, "robot_lost", "server", {"robot_id": "c", "when": {1}}, 1.0)
    with pytest.raises(ValueError, match="source: expected a non-empty string"):
        store.append(sid, "robot_lost", " ", {"robot_id": "c"}, 1.0)
    # A batch with one bad row stores nothing: it is one transaction.
    rows = [NewEvent("odometry", "r", odom(0), 1.0), NewEvent("odometry", "r", {"x_m": 1}, 2.0)]
    with pytest.raises(ValueError, match=r"payload\.robot_id: Field required"):
        store.append_many(sid, rows)
    assert store.last_seq(sid) == 1


def test_schema_version_and_foreign_files(tmp_path: Path) -> None:
    newer = tmp_path / "newer.sqlite"
    EventStore(newer).close()
    raw = sqlite3.connect(newer)
    raw.execute("PRAGMA user_version = 99")
    raw.close()
    with pytest.raises(StoreError, match="schema version 99 is newer than this cnr supports"):
        EventStore(newer)
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"this is not a database at all" * 100)
    with pytest.raises(StoreError, match=r"junk\.sqlite: not a usable SQLite event store"):
        EventStore(junk)
    other = tmp_path / "other.sqlite"
    raw = sqlite3.connect(other)
    raw.execute("CREATE TABLE cats (name TEXT)")
    raw.close()
    with pytest.raises(StoreError, match=r"has tables \(cats\) but is not a cnr event store"):
        EventStore(other)
    store = EventStore(tmp_path / "ok.sqlite")
    store.close()
    store.close()  # idempotent
    with pytest.raises(StoreError, match="closed"):
        store.list_sessions()


def test_odometry_throttle() -> None:
    throttle = OdometryThrottle(min_interval_s=0.2)
    stamps = [0.1 * i for i in range(11)]  # 10 Hz, accumulated rounding included
    kept = [t for t in stamps if throttle.should_store(t, "cop1")]
    assert kept == stamps[::2]  # exactly 5 Hz: rounding of 0.1 steps loses none
    assert throttle.should_store(0.0, "cop2")  # robots are throttled separately
    assert not throttle.should_store(0.5, "cop1")  # back in time
    with pytest.raises(ValueError, match="min_interval_s: must be >= 0"):
        OdometryThrottle(-1.0)


@settings(max_examples=50, deadline=None)
@given(
    interval=st.floats(0.0, 2.0),
    steps=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=60),
)
def test_throttle_keeps_the_rate_bound_and_never_starves(interval: float, steps: list[float]):
    throttle = OdometryThrottle(interval)
    stamps = np.cumsum(steps).tolist()
    kept: list[float] = []
    for t in stamps:
        if throttle.should_store(t):
            kept.append(t)
        else:  # dropped only because a kept stamp is too recent
            assert t - kept[-1] < interval - OdometryThrottle.SLACK_S
    assert kept[0] == stamps[0]
    assert all(b - a >= interval - OdometryThrottle.SLACK_S for a, b in itertools.pairwise(kept))


def test_bench_store_reports_rates(tmp_path: Path) -> None:
    out = bench_store(tmp_path, n_inputs=20, n_odometry=400, batch=100)
    for key in ("durable_appends_per_s", "odometry_rows_per_s", "read_rows_per_s"):
        assert out[key] > 0.0, key
    # Batching amortises the fsync: it must beat one commit per row by a wide margin.
    assert out["odometry_rows_per_s"] > 2 * out["durable_appends_per_s"]
