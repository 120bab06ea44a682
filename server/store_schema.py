"""The event store's tables, value types, errors and JSON checks (used by ``server.store``)."""

from __future__ import annotations

import json
import math
import numbers
import sqlite3
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

from server.event_payloads import Condition, EventKind

#: Stored in ``PRAGMA user_version``. Bump it with a migration when a table changes.
SCHEMA_VERSION = 2

DDL = (
    """
    CREATE TABLE sessions (
        id TEXT PRIMARY KEY NOT NULL CHECK (length(id) > 0),
        map_name TEXT NOT NULL,
        map_digest TEXT NOT NULL,
        condition TEXT NOT NULL
            CHECK (condition IN ('no_human', 'push_only', 'pull_only', 'both')),
        status TEXT NOT NULL
            CHECK (status IN ('created', 'running', 'paused', 'stopped', 'captured')),
        created_s REAL NOT NULL,
        started_s REAL,
        stopped_s REAL,
        params_json TEXT NOT NULL
    )
    """,
    """
    CREATE TABLE events (
        seq INTEGER PRIMARY KEY AUTOINCREMENT,
        session_id TEXT NOT NULL REFERENCES sessions(id),
        stamp_s REAL NOT NULL,
        kind TEXT NOT NULL,
        source TEXT NOT NULL,
        payload_json TEXT NOT NULL
    )
    """,
    "CREATE INDEX events_by_session ON events (session_id, seq)",
    # Append-only in the database itself, so no code path (nor a hand-typed sqlite3 shell
    # command) can rewrite what the experiment recorded.
    """
    CREATE TRIGGER events_no_update BEFORE UPDATE ON events
    BEGIN SELECT RAISE(ABORT, 'events are append-only: UPDATE refused'); END
    """,
    """
    CREATE TRIGGER events_no_delete BEFORE DELETE ON events
    BEGIN SELECT RAISE(ABORT, 'events are append-only: DELETE refused'); END
    """,
    # A session that has events cannot vanish: the foreign key refuses it (foreign_keys=ON).
)

#: Statements taking a file from version ``v`` to ``v + 1``; a new file runs DDL and then all.
MIGRATIONS: dict[int, tuple[str, ...]] = {
    1: (
        # The client's Idempotency-Key of a human input: a retry finds the event it already
        # made instead of appending a second one. NULL for every other event (and every event
        # of a version-1 file); UNIQUE per session.
        "ALTER TABLE events ADD COLUMN idem_key TEXT",
        "CREATE UNIQUE INDEX events_by_idem_key ON events (session_id, idem_key) "
        "WHERE idem_key IS NOT NULL",
        # Which operator tokens (by their public id) may act on which session.
        """
        CREATE TABLE operator_grants (
            session_id TEXT NOT NULL REFERENCES sessions(id),
            operator_id TEXT NOT NULL CHECK (length(operator_id) > 0),
            granted_s REAL NOT NULL,
            PRIMARY KEY (session_id, operator_id)
        )
        """,
    ),
}


class SessionStatus(StrEnum):
    CREATED = "created"
    RUNNING = "running"
    PAUSED = "paused"
    STOPPED = "stopped"
    CAPTURED = "captured"


#: Allowed status changes; stopped and captured are final.
TRANSITIONS: dict[SessionStatus, frozenset[SessionStatus]] = {
    SessionStatus.CREATED: frozenset({SessionStatus.RUNNING, SessionStatus.STOPPED}),
    SessionStatus.RUNNING: frozenset(
        {SessionStatus.PAUSED, SessionStatus.STOPPED, SessionStatus.CAPTURED}
    ),
    SessionStatus.PAUSED: frozenset(
        {SessionStatus.RUNNING, SessionStatus.STOPPED, SessionStatus.CAPTURED}
    ),
    SessionStatus.STOPPED: frozenset(),
    SessionStatus.CAPTURED: frozenset(),
}


class StoreError(RuntimeError):
    """The database file cannot be used (not SQLite, or written by a newer cnr)."""


class UnknownSession(KeyError):
    """No session with this id."""

    def __init__(self, session_id: str) -> None:
        super().__init__(session_id)
        self.session_id = session_id

    def __str__(self) -> str:
        return f"unknown session {self.session_id!r}"


class SessionExists(ValueError):
    """A session with this id already exists."""


@dataclass(frozen=True, slots=True)
class SessionRecord:
    id: str
    map_name: str
    map_digest: str
    condition: Condition
    status: SessionStatus
    created_s: float
    started_s: float | None
    stopped_s: float | None
    params: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        """The row as plain JSON values (enums as their strings)."""
        return {
            "id": self.id,
            "map_name": self.map_name,
            "map_digest": self.map_digest,
            "condition": self.condition.value,
            "status": self.status.value,
            "created_s": self.created_s,
            "started_s": self.started_s,
            "stopped_s": self.stopped_s,
            "params": self.params,
        }


@dataclass(frozen=True, slots=True)
class EventRecord:
    seq: int
    session_id: str
    stamp_s: float
    kind: EventKind
    source: str
    payload: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return {
            "seq": self.seq,
            "session_id": self.session_id,
            "stamp_s": self.stamp_s,
            "kind": self.kind.value,
            "source": self.source,
            "payload": self.payload,
        }


SESSION_COLUMNS = (
    "id, map_name, map_digest, condition, status, created_s, started_s, stopped_s, params_json"
)
EVENT_COLUMNS = "seq, session_id, stamp_s, kind, source, payload_json"


def session_from_row(row: tuple[Any, ...]) -> SessionRecord:
    return SessionRecord(
        id=row[0],
        map_name=row[1],
        map_digest=row[2],
        condition=Condition(row[3]),
        status=SessionStatus(row[4]),
        created_s=row[5],
        started_s=row[6],
        stopped_s=row[7],
        params=json.loads(row[8]),
    )


def event_from_row(row: tuple[Any, ...]) -> EventRecord:
    return EventRecord(
        seq=row[0],
        session_id=row[1],
        stamp_s=row[2],
        kind=EventKind(row[3]),
        source=row[4],
        payload=json.loads(row[5]),
    )


def plain_json(value: Any, path: str) -> Any:
    """``value`` as plain JSON types (numpy scalars and arrays become numbers and lists).

    Raises ValueError naming the path (``payload.cov[1][0]``) of the first non-finite number
    or non-JSON value: SQLite and the exports must hold only data every reader can parse, and
    JSON has no NaN.
    """
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{path}: numbers must be finite, got {value!r}")
        return value
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise ValueError(f"{path}: keys must be strings, got {key!r}")
            out[key] = plain_json(item, f"{path}.{key}")
        return out
    if isinstance(value, list | tuple):
        return [plain_json(item, f"{path}[{i}]") for i, item in enumerate(value)]
    tolist = getattr(value, "tolist", None)  # numpy scalars and arrays, without importing numpy
    if callable(tolist) and getattr(value, "dtype", None) is not None:
        return plain_json(tolist(), path)
    raise ValueError(f"{path}: {type(value).__name__} is not JSON-serialisable ({value!r})")


def finite_stamp(stamp_s: Any, name: str = "stamp_s") -> float:
    """A finite float time stamp [s]; a ValueError names the field otherwise."""
    if isinstance(stamp_s, bool) or not isinstance(stamp_s, numbers.Real):
        raise ValueError(f"{name}: expected a number of seconds, got {stamp_s!r}")
    stamp = float(stamp_s)
    if not math.isfinite(stamp):
        raise ValueError(f"{name}: must be finite, got {stamp_s!r}")
    return stamp


def check_or_create(conn: sqlite3.Connection, path: Path) -> None:
    """Create the tables in a new file, or migrate an older one (in the caller's transaction)."""
    version = conn.execute("PRAGMA user_version").fetchone()[0]
    if version > SCHEMA_VERSION:
        raise StoreError(
            f"{path}: event store schema version {version} is newer than this cnr "
            f"supports ({SCHEMA_VERSION}); upgrade cnr to open it"
        )
    if version == SCHEMA_VERSION:
        return
    if version == 0:
        tables = conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'").fetchall()
        if tables:
            names = ", ".join(sorted(t[0] for t in tables))
            raise StoreError(
                f"{path}: SQLite file has tables ({names}) but is not a cnr event store"
            )
        for statement in DDL:
            conn.execute(statement)
        version = 1
    for v in range(version, SCHEMA_VERSION):  # older files are upgraded in place, kept
        for statement in MIGRATIONS[v]:
            conn.execute(statement)
    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
