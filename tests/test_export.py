"""Session export in jsonl, csv and parquet, and reading each back, on real SQLite files."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.event_payloads import EventKind
from server.export import FORMATS, ExportError, export_session, read_exported_events
from server.store import EventStore, NewEvent, StoreError, UnknownSession

ROUNDS = ("jsonl", "csv", "parquet")


def fill(store: EventStore) -> str:
    """A short session that uses every event kind (odd floats and text on purpose)."""
    sid = store.create_session(
        "mapA", "ab" * 32, "both", stamp_s=1_765_000_000.125, params={"seed": 7, "k": 0.1}
    ).id
    store.set_status(sid, "running", 1_765_000_001.0)
    t = 1_765_000_001.0
    events: list[tuple[str, str, dict[str, Any]]] = [
        ("session_started", "server", {}),
        ("question_asked", "robot/cop1", {
            "question_id": "q1", "text": 'Is the robber "behind" the desk, really?',
            "relation": "behind", "reference": "desk", "kind": "object", "value": -0.3}),
        ("answer", "human", {"question_id": "q1", "answer": "skip"}),
        ("statement", "human", {
            "positive": True, "relation": "left of", "reference": "cop", "kind": "cop",
            "text": "I know Roy is left of the cop,\nnewline", "cop_x_m": 1.0,
            "cop_y_m": 2.0, "cop_heading_rad": 3.141592653589793}),
        ("detection", "robot/cop1", {"robot_id": "cop1", "x_m": 0.1 + 0.2, "y_m": -1e-300,
                                     "confidence": 0.9}),
        ("detection_rejected", "human", {"detection_seq": 7}),
        ("detection_confirmed", "human", {"detection_seq": 7}),
        ("waypoint", "server", {"robot_id": "cop1", "x_m": 3.5, "y_m": 4.0, "room": "kitchen"}),
        ("odometry", "robot/cop1", {"robot_id": "cop1", "x_m": 1e10, "y_m": 2.0,
                                    "heading_rad": -0.5}),
        ("belief_summary", "server", {"mean_xy": [1.0, 2.0], "cov": [[0.5, 0.1], [0.1, 0.5]],
                                      "room_probs": {"kitchen": 0.75, "hall": 0.25},
                                      "n_mixands": 12}),
        ("robot_lost", "server", {"robot_id": "cop1"}),
        ("robot_returned", "server", {"robot_id": "cop1"}),
        ("robot_stale", "server", {"robot_id": "cop1", "reason": "odometry 1.2 s old"}),
        ("robot_fresh", "server", {"robot_id": "cop1"}),
        ("policy_failed", "server", {"reason": "policy loop died: OverflowError"}),
        ("policy_resumed", "server", {"reason": "a step finished"}),
        ("capture", "server", {"robot_id": "cop1", "x_m": 3.5, "y_m": 4.0, "detection_seq": 7}),
        ("session_stopped", "server", {"reason": "captured"}),
    ]
    store.append_many(sid, [NewEvent(k, src, p, t + 0.1 * i) for i, (k, src, p) in
                            enumerate(events)])
    store.set_status(sid, "captured", t + 2)
    return sid


@pytest.fixture()
def store(tmp_path: Path):
    with EventStore(tmp_path / "events.sqlite") as s:
        yield s


@pytest.mark.parametrize("fmt", ROUNDS)
def test_round_trip_in_every_format(store: EventStore, tmp_path: Path, fmt) -> None:
    sid = fill(store)
    assert {e.kind for e in store.events(sid)} == set(EventKind)  # every kind is exercised
    paths = export_session(store, sid, fmt, tmp_path / "out")
    assert [p.name for p in paths] == ["session.json", f"events.{fmt}"]
    session, events = read_exported_events(tmp_path / "out")
    row = store.get_session(sid).to_dict()
    assert {k: session[k] for k in row} == row
    assert session["schema_version"] == 1 and session["n_events"] == len(events)
    # Exact equality, floats included: every format must carry stamps and payloads bit for bit.
    assert events == [e.to_dict() for e in store.events(sid)]
    assert read_exported_events(paths[1]) == (session, events)  # the events file works too


def test_parquet_columns_are_typed(store: EventStore, tmp_path: Path) -> None:
    sid = fill(store)
    export_session(store, sid, "parquet", tmp_path)
    table = pq.read_table(tmp_path / "events.parquet")
    assert table.schema.field("seq").type == pa.int64()
    assert table.schema.field("stamp_s").type == pa.float64()
    assert [table.schema.field(c).type for c in ("session_id", "kind", "source",
                                                 "payload_json")] == [pa.string()] * 4
    assert table.schema.metadata[b"cnr_export_schema_version"] == b"1"


def test_csv_has_the_documented_header(store: EventStore, tmp_path: Path) -> None:
    export_session(store, fill(store), "csv", tmp_path)
    header = (tmp_path / "events.csv").read_text().splitlines()[0]
    assert header == "seq,session_id,stamp_s,kind,source,payload_json"


@settings(max_examples=15, deadline=None)
@given(
    xs=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=8),
    fmt=st.sampled_from(ROUNDS),
)
def test_any_finite_float_survives_every_format(xs: list[float], fmt) -> None:
    with tempfile.TemporaryDirectory() as d, EventStore(Path(d) / "e.sqlite") as store:
        sid = store.create_session("mapA", "d", "no_human", stamp_s=0.0).id
        store.append_many(sid, [
            NewEvent("odometry", "robot/cop1",
                     {"robot_id": "cop1", "x_m": x, "y_m": -x, "heading_rad": 0.0}, x)
            for x in xs
        ])
        export_session(store, sid, fmt, Path(d) / "out")
        _, events = read_exported_events(Path(d) / "out")
    got = [(e["stamp_s"], e["payload"]["x_m"], e["payload"]["y_m"]) for e in events[1:]]
    assert got == [(x, x, -x) for x in xs]


def test_export_errors(store: EventStore, tmp_path: Path) -> None:
    with pytest.raises(UnknownSession, match="'ghost'"):
        export_session(store, "ghost", "csv", tmp_path)
    sid = fill(store)
    with pytest.raises(ValueError, match="fmt: unknown export format 'xlsx'"):
        export_session(store, sid, "xlsx", tmp_path)  # type: ignore[arg-type]
    assert FORMATS == ROUNDS


def test_reading_a_damaged_export_names_the_problem(store: EventStore, tmp_path: Path) -> None:
    sid = fill(store)
    with pytest.raises(ExportError, match=r"session\.json: missing"):
        read_exported_events(tmp_path)
    export_session(store, sid, "jsonl", tmp_path)
    lines = (tmp_path / "events.jsonl").read_text().splitlines()

    (tmp_path / "events.jsonl").write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(ExportError, match=r"18 events but session\.json says n_events=19"):
        read_exported_events(tmp_path)

    bad = json.loads(lines[3])
    assert bad["kind"] == "answer"
    bad["payload"]["answer"] = "perhaps"
    (tmp_path / "events.jsonl").write_text("\n".join([*lines[:3], json.dumps(bad), *lines[4:]]))
    with pytest.raises(ExportError, match=r"row 4: answer payload is invalid: payload\.answer"):
        read_exported_events(tmp_path)

    (tmp_path / "events.jsonl").write_text("\n".join([*lines[:2], "{oops", *lines[3:]]))
    with pytest.raises(ExportError, match="line 3: not JSON"):
        read_exported_events(tmp_path)

    meta = json.loads((tmp_path / "session.json").read_text())
    (tmp_path / "session.json").write_text(json.dumps({**meta, "schema_version": 2}))
    with pytest.raises(ExportError, match="schema_version 2; this cnr reads up to 1"):
        read_exported_events(tmp_path)


def test_export_of_a_running_session_is_a_consistent_snapshot(
    store: EventStore, tmp_path: Path
) -> None:
    sid = store.create_session("mapA", "d", "both", stamp_s=0.0).id
    store.set_status(sid, "running", 1.0)
    export_session(store, sid, "csv", tmp_path / "a")
    store.append(sid, "robot_lost", "server", {"robot_id": "cop1"}, 2.0)
    export_session(store, sid, "csv", tmp_path / "b")
    a, ea = read_exported_events(tmp_path / "a")
    b, eb = read_exported_events(tmp_path / "b")
    assert (a["status"], a["n_events"], len(ea)) == ("running", 1, 1)
    assert (b["n_events"], eb[:1]) == (2, ea)


def test_the_command_takes_a_unique_prefix_of_a_session_id(store: EventStore,
                                                           tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from cnr.cli import app

    sid = fill(store)
    # Two more sessions whose ids share their first 8 characters with each other.
    twin_a = store.create_session("mapA", "d" * 64, "both", stamp_s=1.0,
                                  session_id="abcdef01" + "0" * 24).id
    twin_b = store.create_session("mapA", "d" * 64, "both", stamp_s=1.0,
                                  session_id="abcdef01" + "1" * 24).id
    db = str(store.path)
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["export", sid[:8], "--format", "csv", "--out", str(out),
                                 "--db", db])
    assert r.exit_code == 0, r.output
    assert json.loads((out / "session.json").read_text())["id"] == sid
    assert store.resolve_session_id(twin_a) == twin_a  # a whole id is never ambiguous
    assert store.resolve_session_id("abcdef011") == twin_b
    with pytest.raises(StoreError, match="'abcdef01' is ambiguous"):
        store.resolve_session_id("abcdef01")
    with pytest.raises(UnknownSession):
        store.resolve_session_id("zz")
    bad = CliRunner().invoke(app, ["export", "zz", "--db", db, "--out", str(out)])
    assert bad.exit_code == 2 and "unknown session 'zz'" in bad.output
