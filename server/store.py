"""The append-only SQLite event log of live sessions (issue 4).

One file holds every session: a mutable ``sessions`` row per session (its status) and an
append-only ``events`` log (triggers refuse UPDATE and DELETE). Every ``append`` commits before
it returns, so a caller that acknowledges a human input after ``append`` never acknowledges
something a crash can lose. Tables and value types: :mod:`server.store_schema`; payloads:
:mod:`server.event_payloads`; the documented schema: ``server/EXPORT_SCHEMA.md``.

Usage::

    store = EventStore(Path("cnr.sqlite"))
    s = store.create_session("mapA", world.digest, "both", stamp_s=t)
    seq = store.append(s.id, EventKind.STATEMENT, "human", {...}, stamp_s=t)  # durable now
    for ev in store.events(s.id, since_seq=0): ...
"""

from __future__ import annotations

import json
import sqlite3
import threading
import uuid
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NamedTuple

from server.event_payloads import Condition, EventKind, event_kind, validate_payload
from server.store_schema import (
    EVENT_COLUMNS,
    SESSION_COLUMNS,
    TRANSITIONS,
    EventRecord,
    SessionExists,
    SessionRecord,
    SessionStatus,
    StoreError,
    UnknownSession,
    check_or_create,
    event_from_row,
    finite_stamp,
    plain_json,
    session_from_row,
)
from server.store_throttle import OdometryThrottle


class NewEvent(NamedTuple):
    """One event for :meth:`EventStore.append_many`; ``idem_key`` only on human inputs."""

    kind: EventKind | str
    source: str
    payload: Mapping[str, Any]
    stamp_s: float
    idem_key: str | None = None


def _prepare(
    kind: EventKind | str, source: str, payload: Mapping[str, Any], stamp_s: float,
    idem_key: str | None = None,
) -> tuple[float, str, str, str, str | None]:
    """Validated ``(stamp_s, kind, source, payload_json, idem_key)``; ValueError names the
    bad field."""
    k = event_kind(kind)
    if idem_key is not None and (not isinstance(idem_key, str) or not idem_key):
        raise ValueError(f"idem_key: expected a non-empty string or None, got {idem_key!r}")
    if not isinstance(source, str) or not source.strip():
        raise ValueError(f"source: expected a non-empty string, got {source!r}")
    stamp = finite_stamp(stamp_s)
    if not isinstance(payload, Mapping):
        raise ValueError(f"payload: expected a mapping, got {type(payload).__name__}")
    plain = plain_json(dict(payload), "payload")
    return (stamp, k.value, source, validate_payload(k, json.dumps(plain, allow_nan=False)),
            idem_key)


class EventStore:
    """The event log over one SQLite file; safe to share between threads.

    One connection behind a lock: sqlite3 connections must not be used by two threads at
    once, and a single writer makes ``seq`` a gapless total order of appends.
    """

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        try:
            conn = sqlite3.connect(
                self.path, isolation_level=None, check_same_thread=False, timeout=30.0
            )
        except sqlite3.Error as err:
            raise StoreError(f"{self.path}: cannot open the event store ({err})") from None
        try:
            self._configure(conn)
        except sqlite3.DatabaseError as err:
            conn.close()
            raise StoreError(f"{self.path}: not a usable SQLite event store ({err})") from None
        except BaseException:
            conn.close()
            raise
        self._conn: sqlite3.Connection | None = conn

    def _configure(self, conn: sqlite3.Connection) -> None:
        mode = conn.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if str(mode).lower() != "wal":
            raise StoreError(f"{self.path}: SQLite refused WAL mode (journal_mode={mode})")
        # FULL, not NORMAL: in WAL mode NORMAL already survives a killed process, but only FULL
        # fsyncs the log at every commit, so an acknowledged human input also survives a power
        # cut or an OS crash. Measured cost: ~7k durable commits/s, far above human rates, and
        # batched odometry amortises the fsync (append_many).
        conn.execute("PRAGMA synchronous=FULL")
        conn.execute("PRAGMA foreign_keys=ON")
        conn.execute("BEGIN IMMEDIATE")  # two processes opening a new file: one creates it
        try:
            check_or_create(conn, self.path)
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")

    # ----------------------------------------------------------------- transactions
    @contextmanager
    def _tx(self, write: bool) -> Iterator[sqlite3.Connection]:
        # isolation_level=None: sqlite3 opens no transaction by itself, so BEGIN is explicit.
        # IMMEDIATE takes the write lock up front (no upgrade deadlock with another process);
        # DEFERRED reads see one consistent snapshot.
        with self._lock:
            conn = self._conn
            if conn is None:
                raise StoreError(f"{self.path}: the event store is closed")
            conn.execute("BEGIN IMMEDIATE" if write else "BEGIN DEFERRED")
            try:
                yield conn
                conn.execute("COMMIT")
            except BaseException:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                raise

    @staticmethod
    def _session_row(conn: sqlite3.Connection, session_id: str) -> SessionRecord:
        row = conn.execute(
            f"SELECT {SESSION_COLUMNS} FROM sessions WHERE id = ?", (session_id,)
        ).fetchone()
        if row is None:
            raise UnknownSession(session_id)
        return session_from_row(row)

    # ----------------------------------------------------------------- sessions
    def create_session(
        self,
        map_name: str,
        map_digest: str,
        condition: Condition | str,
        *,
        stamp_s: float,
        params: Mapping[str, Any] | None = None,
        session_id: str | None = None,
        source: str = "server",
    ) -> SessionRecord:
        """Insert a session (status ``created``) and its ``session_created`` event, atomically."""
        sid = uuid.uuid4().hex if session_id is None else session_id
        if not isinstance(sid, str) or not sid:
            raise ValueError(f"session_id: expected a non-empty string, got {session_id!r}")
        try:
            cond = Condition(condition)
        except ValueError:
            known = ", ".join(c.value for c in Condition)
            raise ValueError(f"condition: unknown {condition!r}; known: {known}") from None
        plain_params = plain_json(dict(params or {}), "params")
        payload = {
            "map_name": map_name,
            "map_digest": map_digest,
            "condition": cond.value,
            "params": plain_params,
        }
        stamp, kind, src, payload_json, _ = _prepare(
            EventKind.SESSION_CREATED, source, payload, stamp_s
        )
        with self._tx(write=True) as conn:
            if conn.execute("SELECT 1 FROM sessions WHERE id = ?", (sid,)).fetchone():
                raise SessionExists(f"session_id: a session {sid!r} already exists")
            conn.execute(
                f"INSERT INTO sessions ({SESSION_COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (sid, map_name, map_digest, cond.value, SessionStatus.CREATED.value, stamp,
                 None, None, json.dumps(plain_params, sort_keys=True, allow_nan=False)),
            )
            conn.execute(
                "INSERT INTO events (session_id, stamp_s, kind, source, payload_json) "
                "VALUES (?, ?, ?, ?, ?)",
                (sid, stamp, kind, src, payload_json),
            )
            return self._session_row(conn, sid)

    def get_session(self, session_id: str) -> SessionRecord:
        with self._tx(write=False) as conn:
            return self._session_row(conn, session_id)

    def resolve_session_id(self, prefix: str) -> str:
        """The session whose id is ``prefix`` or, failing that, the only one starting with it
        (the panel shows 8-character ids); ``UnknownSession`` when none does, ``StoreError``
        naming the candidates when several do."""
        with self._tx(write=False) as conn:
            if conn.execute("SELECT 1 FROM sessions WHERE id = ?", (prefix,)).fetchone():
                return prefix
            rows = conn.execute("SELECT id FROM sessions WHERE substr(id, 1, ?) = ? ORDER BY id",
                                (len(prefix), prefix)).fetchall() if prefix else []
        if not rows:
            raise UnknownSession(prefix)
        if len(rows) > 1:
            raise StoreError(f"session id prefix {prefix!r} is ambiguous: "
                             + ", ".join(r[0] for r in rows))
        return str(rows[0][0])

    def list_sessions(self) -> list[SessionRecord]:
        """All sessions, oldest first."""
        with self._tx(write=False) as conn:
            rows = conn.execute(
                f"SELECT {SESSION_COLUMNS} FROM sessions ORDER BY created_s, id"
            ).fetchall()
        return [session_from_row(r) for r in rows]

    def set_status(
        self, session_id: str, status: SessionStatus | str, stamp_s: float
    ) -> SessionRecord:
        """Change the session's status (the row only: append the matching event yourself).

        Sets ``started_s`` on the first ``running`` and ``stopped_s`` on ``stopped`` or
        ``captured``. Setting the current status again changes nothing (safe to retry); any
        other move not in :data:`TRANSITIONS` is a ValueError.
        """
        try:
            new = SessionStatus(status)
        except ValueError:
            known = ", ".join(s.value for s in SessionStatus)
            raise ValueError(f"status: unknown {status!r}; known: {known}") from None
        stamp = finite_stamp(stamp_s)
        with self._tx(write=True) as conn:
            old = self._session_row(conn, session_id)
            if new is old.status:
                return old
            if new not in TRANSITIONS[old.status]:
                raise ValueError(
                    f"status: session {session_id!r} cannot go from {old.status.value!r} to "
                    f"{new.value!r}"
                )
            started = stamp if new is SessionStatus.RUNNING and old.started_s is None else None
            stopped = stamp if new in (SessionStatus.STOPPED, SessionStatus.CAPTURED) else None
            conn.execute(
                "UPDATE sessions SET status = ?, started_s = COALESCE(started_s, ?), "
                "stopped_s = COALESCE(stopped_s, ?) WHERE id = ?",
                (new.value, started, stopped, session_id),
            )
            return self._session_row(conn, session_id)

    # ----------------------------------------------------------------- events
    def append(
        self,
        session_id: str,
        kind: EventKind | str,
        source: str,
        payload: Mapping[str, Any],
        stamp_s: float,
    ) -> int:
        """Append one event and commit it (fsynced) before returning its ``seq``."""
        return self.append_many(session_id, [NewEvent(kind, source, payload, stamp_s)])[0]

    def append_many(
        self, session_id: str, events: Iterable[NewEvent | tuple[Any, ...]]
    ) -> list[int]:
        """Append several events in one transaction (all or none); return their seqs."""
        rows = [_prepare(*NewEvent(*e)) for e in events]
        if not rows:
            return []
        seqs: list[int] = []
        with self._tx(write=True) as conn:
            self._session_row(conn, session_id)
            for stamp, kind, source, payload_json, idem_key in rows:
                cur = conn.execute(
                    "INSERT INTO events (session_id, stamp_s, kind, source, payload_json, "
                    "idem_key) VALUES (?, ?, ?, ?, ?, ?)",
                    (session_id, stamp, kind, source, payload_json, idem_key),
                )
                assert cur.lastrowid is not None  # an INSERT into a rowid table sets it
                seqs.append(cur.lastrowid)
        return seqs

    def events(
        self,
        session_id: str,
        since_seq: int = 0,
        kinds: Iterable[EventKind | str] | None = None,
        limit: int | None = None,
    ) -> list[EventRecord]:
        """The session's events with ``seq > since_seq`` in append order, of ``kinds`` if given."""
        if isinstance(since_seq, bool) or not isinstance(since_seq, int) or since_seq < 0:
            raise ValueError(f"since_seq: expected an integer >= 0, got {since_seq!r}")
        if limit is not None and (not isinstance(limit, int) or limit < 1):
            raise ValueError(f"limit: expected a positive integer or None, got {limit!r}")
        sql = f"SELECT {EVENT_COLUMNS} FROM events WHERE session_id = ? AND seq > ?"
        args: list[Any] = [session_id, since_seq]
        if kinds is not None:
            wanted = sorted({event_kind(k).value for k in kinds})
            sql += f" AND kind IN ({', '.join('?' * len(wanted)) or 'NULL'})"
            args += wanted
        sql += " ORDER BY seq"
        if limit is not None:
            sql += f" LIMIT {limit}"
        with self._tx(write=False) as conn:
            self._session_row(conn, session_id)
            rows = conn.execute(sql, args).fetchall()
        return [event_from_row(r) for r in rows]

    def last_event(self, session_id: str,
                   kinds: Iterable[EventKind | str]) -> EventRecord | None:
        """The session's newest event of ``kinds``, or None (read backwards: one row)."""
        wanted = sorted({event_kind(k).value for k in kinds})
        sql = (f"SELECT {EVENT_COLUMNS} FROM events WHERE session_id = ? AND kind IN "
               f"({', '.join('?' * len(wanted)) or 'NULL'}) ORDER BY seq DESC LIMIT 1")
        with self._tx(write=False) as conn:
            self._session_row(conn, session_id)
            row = conn.execute(sql, [session_id, *wanted]).fetchone()
        return None if row is None else event_from_row(row)

    def snapshot(self, session_id: str) -> tuple[SessionRecord, list[EventRecord]]:
        """The session row and all its events, read in one transaction (for exports)."""
        with self._tx(write=False) as conn:
            session = self._session_row(conn, session_id)
            rows = conn.execute(
                f"SELECT {EVENT_COLUMNS} FROM events WHERE session_id = ? ORDER BY seq",
                (session_id,),
            ).fetchall()
        return session, [event_from_row(r) for r in rows]

    def by_idem_key(self, session_id: str, idem_key: str) -> EventRecord | None:
        """The session's event appended with this Idempotency-Key, if any."""
        with self._tx(write=False) as conn:
            row = conn.execute(f"SELECT {EVENT_COLUMNS} FROM events WHERE session_id = ? "
                               "AND idem_key = ?", (session_id, idem_key)).fetchone()
        return None if row is None else event_from_row(row)

    def grant(self, session_id: str, operator_id: str, stamp_s: float) -> None:
        """Let the operator ``operator_id`` act on the session (idempotent)."""
        with self._tx(write=True) as conn:
            self._session_row(conn, session_id)
            conn.execute("INSERT OR IGNORE INTO operator_grants VALUES (?, ?, ?)",
                         (session_id, operator_id, finite_stamp(stamp_s)))

    def grants(self) -> dict[str, set[str]]:
        """session id -> the operator ids granted it."""
        out: dict[str, set[str]] = {}
        with self._tx(write=False) as conn:
            for sid, oid in conn.execute("SELECT session_id, operator_id FROM operator_grants"):
                out.setdefault(sid, set()).add(oid)
        return out

    def last_seq(self, session_id: str) -> int:
        """The session's highest seq (0 if it has no event)."""
        with self._tx(write=False) as conn:
            self._session_row(conn, session_id)
            row = conn.execute(
                "SELECT MAX(seq) FROM events WHERE session_id = ?", (session_id,)
            ).fetchone()
        return int(row[0] or 0)

    def close(self) -> None:
        """Close the connection (idempotent); later calls raise StoreError."""
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None

    def __enter__(self) -> EventStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = [
    "EventKind",
    "EventRecord",
    "EventStore",
    "NewEvent",
    "OdometryThrottle",
    "SessionExists",
    "SessionRecord",
    "SessionStatus",
    "StoreError",
    "UnknownSession",
]

