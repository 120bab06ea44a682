"""Exporting a session for experimenters, and reading an export back (``cnr replay``).

An export is a directory with ``session.json`` (the session row plus ``schema_version``,
``n_events`` and ``events_file``) and one events file: ``events.jsonl``, ``events.csv`` or
``events.parquet``. The columns are documented in ``server/EXPORT_SCHEMA.md``.
"""

from __future__ import annotations

import csv
import itertools
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal, get_args

import pyarrow as pa
import pyarrow.parquet as pq

from server.event_payloads import event_kind, validate_payload
from server.store import EventStore
from server.store_schema import EventRecord, finite_stamp

ExportFormat = Literal["jsonl", "csv", "parquet"]
FORMATS: tuple[str, ...] = get_args(ExportFormat)
#: Version of the exported layout; readers refuse a newer one.
EXPORT_SCHEMA_VERSION = 1
COLUMNS = ("seq", "session_id", "stamp_s", "kind", "source", "payload_json")
PARQUET_SCHEMA = pa.schema(
    [
        pa.field("seq", pa.int64(), nullable=False),
        pa.field("session_id", pa.string(), nullable=False),
        pa.field("stamp_s", pa.float64(), nullable=False),
        pa.field("kind", pa.string(), nullable=False),
        pa.field("source", pa.string(), nullable=False),
        pa.field("payload_json", pa.string(), nullable=False),
    ],
    metadata={"cnr_export_schema_version": str(EXPORT_SCHEMA_VERSION)},
)


class ExportError(ValueError):
    """An export that cannot be read; the message names the file, the row and the field."""


def _payload_text(ev: EventRecord) -> str:
    return json.dumps(ev.payload, sort_keys=True, allow_nan=False)


def _write_atomic(path: Path, write: Callable[[Path], object]) -> None:
    # A reader (or a crash) never sees half a file under the final name.
    tmp = path.with_name(f".{path.name}.tmp")
    write(tmp)
    os.replace(tmp, path)


def _write_jsonl(events: list[EventRecord], path: Path) -> None:
    with path.open("w", encoding="utf-8") as f:
        for ev in events:
            f.write(json.dumps(ev.to_dict(), sort_keys=True, allow_nan=False) + "\n")


def _write_csv(events: list[EventRecord], path: Path) -> None:
    with path.open("w", encoding="utf-8", newline="") as f:
        out = csv.writer(f)
        out.writerow(COLUMNS)
        for ev in events:
            # repr(float) is the shortest exact form: the stamp reads back bit for bit.
            out.writerow(
                [ev.seq, ev.session_id, repr(ev.stamp_s), ev.kind.value, ev.source,
                 _payload_text(ev)]
            )


def _write_parquet(events: list[EventRecord], path: Path) -> None:
    columns = {
        "seq": [ev.seq for ev in events],
        "session_id": [ev.session_id for ev in events],
        "stamp_s": [ev.stamp_s for ev in events],
        "kind": [ev.kind.value for ev in events],
        "source": [ev.source for ev in events],
        "payload_json": [_payload_text(ev) for ev in events],
    }
    pq.write_table(pa.table(columns, schema=PARQUET_SCHEMA), path)


_WRITERS: dict[str, Callable[[list[EventRecord], Path], None]] = {
    "jsonl": _write_jsonl,
    "csv": _write_csv,
    "parquet": _write_parquet,
}


def export_session(
    store: EventStore, session_id: str, fmt: ExportFormat, out_dir: Path
) -> list[Path]:
    """Write ``session.json`` and ``events.<fmt>`` into ``out_dir``; return both paths.

    Session row and events come from one read transaction, so they agree even while the
    session is still running.
    """
    if fmt not in _WRITERS:
        raise ValueError(f"fmt: unknown export format {fmt!r}; known: {', '.join(FORMATS)}")
    session, events = store.snapshot(session_id)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    events_path = out / f"events.{fmt}"
    meta = {
        **session.to_dict(),
        "schema_version": EXPORT_SCHEMA_VERSION,
        "n_events": len(events),
        "events_file": events_path.name,
    }
    _write_atomic(events_path, lambda p: _WRITERS[fmt](events, p))
    session_path = out / "session.json"
    _write_atomic(
        session_path,
        lambda p: p.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n", "utf-8"),
    )
    return [session_path, events_path]


# ------------------------------------------------------------------------- reading back
def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    rows = []
    with path.open(encoding="utf-8") as f:
        for line_no, line in enumerate(f, start=1):
            if not line.strip():
                continue
            try:
                obj = json.loads(line)
            except json.JSONDecodeError as err:
                raise ExportError(f"{path}: line {line_no}: not JSON ({err})") from None
            if not isinstance(obj, dict) or "payload" not in obj:
                raise ExportError(f"{path}: line {line_no}: expected an event object")
            obj["payload_json"] = json.dumps(obj.pop("payload"))
            rows.append(obj)
    return rows


def _read_csv(path: Path) -> list[dict[str, Any]]:
    with path.open(encoding="utf-8", newline="") as f:
        reader = csv.DictReader(f)
        missing = set(COLUMNS) - set(reader.fieldnames or ())
        if missing:
            raise ExportError(f"{path}: missing columns {', '.join(sorted(missing))}")
        return list(reader)


def _read_parquet(path: Path) -> list[dict[str, Any]]:
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as err:
        raise ExportError(f"{path}: not a readable parquet file ({err})") from None
    missing = set(COLUMNS) - set(table.column_names)
    if missing:
        raise ExportError(f"{path}: missing columns {', '.join(sorted(missing))}")
    rows: list[dict[str, Any]] = table.to_pylist()
    return rows


_READERS: dict[str, Callable[[Path], list[dict[str, Any]]]] = {
    ".jsonl": _read_jsonl,
    ".csv": _read_csv,
    ".parquet": _read_parquet,
}


def _event(row: dict[str, Any], where: str, session_id: str) -> dict[str, Any]:
    """One exported row as an event dict, checked field by field."""
    try:
        seq = int(row["seq"])
        stamp_s = finite_stamp(float(row["stamp_s"]))
        kind = event_kind(str(row["kind"]))
        text = validate_payload(kind, str(row["payload_json"]))
    except KeyError as err:
        raise ExportError(f"{where}: missing field {err}") from None
    except (TypeError, ValueError) as err:
        raise ExportError(f"{where}: {err}") from None
    if row.get("session_id") != session_id:
        raise ExportError(
            f"{where}: session_id {row.get('session_id')!r} is not the export's {session_id!r}"
        )
    return {
        "seq": seq,
        "session_id": session_id,
        "stamp_s": stamp_s,
        "kind": kind.value,
        "source": str(row.get("source", "")),
        "payload": json.loads(text),
    }


def read_exported_events(path_or_dir: Path | str) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Read an export (its directory, or its events file with ``session.json`` beside it).

    Returns ``(session, events)``: ``session`` is ``session.json``; each event is a dict with
    ``seq, session_id, stamp_s, kind, source, payload`` in seq order, its payload validated
    against its kind.
    """
    path = Path(path_or_dir)
    folder = path if path.is_dir() else path.parent
    session_path = folder / "session.json"
    try:
        session = json.loads(session_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ExportError(f"{session_path}: missing (every export has one)") from None
    except json.JSONDecodeError as err:
        raise ExportError(f"{session_path}: not JSON ({err})") from None
    if not isinstance(session, dict) or not isinstance(session.get("id"), str):
        raise ExportError(f"{session_path}: expected an object with a string 'id'")
    version = session.get("schema_version")
    if not isinstance(version, int) or version > EXPORT_SCHEMA_VERSION:
        raise ExportError(
            f"{session_path}: schema_version {version!r}; this cnr reads up to "
            f"{EXPORT_SCHEMA_VERSION}"
        )
    events_path = path if not path.is_dir() else folder / str(session.get("events_file", ""))
    reader = _READERS.get(events_path.suffix)
    if reader is None or not events_path.is_file():
        raise ExportError(f"{events_path}: no events file of a known format ({', '.join(FORMATS)})")
    rows = reader(events_path)
    events = [
        _event(row, f"{events_path}: row {i}", session["id"]) for i, row in enumerate(rows, 1)
    ]
    if any(a["seq"] >= b["seq"] for a, b in itertools.pairwise(events)):
        raise ExportError(f"{events_path}: seq is not strictly increasing")
    expected = session.get("n_events")
    if expected is not None and expected != len(events):
        raise ExportError(
            f"{events_path}: {len(events)} events but session.json says n_events={expected} "
            "(truncated or mixed export?)"
        )
    return session, events
