"""Limits and exposure (issue 15): idempotent human inputs, operators scoped to sessions, one
running session per robot, caps on agents and Zenoh sample size, store migration.

Real parts: the app's lifespan opens a real SQLite file and a real Zenoh peer on a free
loopback port; a second Zenoh session publishes as robots would.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from test_server_support import EX_H, OP_H, OP_ID, free_port, settings, wait_for

from robot_agent import wire
from robot_agent.zenoh_config import ZenohSettings
from server.app import create_app
from server.store import EventStore
from server.store_schema import SCHEMA_VERSION

OP2 = "op-token-2"
OP2_H = {"Authorization": f"Bearer {OP2}"}


@pytest.fixture
def env(tmp_path: Path) -> Iterator[tuple[TestClient, int]]:
    port = free_port()
    cfg = settings(tmp_path, port, policy_rate_hz=0.2, operator_tokens=f"op-token-1,{OP2}",
                   max_agents=5, max_frame_bytes=4096)
    with TestClient(create_app(cfg)) as client:
        yield client, port


def _started(c: TestClient, robot_id: str = "cop1", condition: str = "both") -> str:
    r = c.post("/api/sessions", json={"map": "mapA", "condition": condition,
                                      "robot_id": robot_id, "operators": [OP_ID]}, headers=EX_H)
    assert r.status_code == 201, r.text
    sid = str(r.json()["id"])
    assert c.post(f"/api/sessions/{sid}/start", headers=EX_H).status_code == 200
    return sid


def _inputs(c: TestClient, sid: str, kind: str) -> list[dict[str, object]]:
    return [e for e in c.get(f"/api/sessions/{sid}/events", headers=EX_H).json()
            if e["kind"] == kind]


def test_a_retried_statement_is_stored_once(env: tuple[TestClient, int]) -> None:
    c, _ = env
    sid = _started(c)
    body = {"positive": False, "relation": "inside", "reference": "kitchen"}
    key = {"Idempotency-Key": "5f1c2e0a-retry-1"}
    first = c.post(f"/api/sessions/{sid}/statements", json=body, headers={**OP_H, **key})
    again = c.post(f"/api/sessions/{sid}/statements", json=body, headers={**OP_H, **key})
    assert first.status_code == again.status_code == 200
    assert again.json() == first.json()  # the first result, not a second event
    other = c.post(f"/api/sessions/{sid}/statements", json=body,
                   headers={**OP_H, "Idempotency-Key": "another"})
    assert other.json()["seq"] != first.json()["seq"]
    no_key = c.post(f"/api/sessions/{sid}/statements", json=body, headers=OP_H)
    assert no_key.status_code == 200  # the key is optional for API clients
    assert len(_inputs(c, sid, "statement")) == 3
    # A key reused for another kind of input is refused, naming it; nothing is appended.
    r = c.post(f"/api/sessions/{sid}/detections/1/reject", headers={**OP_H, **key})
    assert r.status_code == 422 and "Idempotency-Key" in r.json()["detail"]
    bad = c.post(f"/api/sessions/{sid}/statements", json=body,
                 headers={**OP_H, "Idempotency-Key": "has space"})
    assert bad.status_code == 422 and "Idempotency-Key" in str(bad.json()["detail"])
    assert len(_inputs(c, sid, "statement")) == 3


def test_a_retried_answer_is_stored_once(env: tuple[TestClient, int]) -> None:
    c, _ = env
    sid = _started(c, condition="pull_only")
    c.app.state.manager.get(sid).tick()  # type: ignore[attr-defined]
    qs = wait_for(lambda: c.get(f"/api/sessions/{sid}/questions", headers=OP_H).json(),
                  what="a question")
    url = f"/api/sessions/{sid}/questions/{qs[0]['id']}/answer"
    h = {**OP_H, "Idempotency-Key": "answer-1"}
    first = c.post(url, json={"answer": "no"}, headers=h)
    again = c.post(url, json={"answer": "no"}, headers=h)
    assert first.status_code == again.status_code == 200, again.text
    assert first.json() == again.json()
    assert c.post(url, json={"answer": "no"}, headers=OP_H).status_code == 409  # answered
    assert len(_inputs(c, sid, "answer")) == 1


def test_operators_act_only_on_granted_sessions(env: tuple[TestClient, int]) -> None:
    c, _ = env
    sid = _started(c)
    body = {"positive": True, "relation": "inside", "reference": "study"}
    r = c.post(f"/api/sessions/{sid}/statements", json=body, headers=OP2_H)
    assert r.status_code == 403 and sid in r.json()["detail"]
    assert c.get(f"/api/sessions/{sid}", headers=OP2_H).status_code == 403
    assert c.post(f"/api/sessions/{sid}/ws-ticket", headers=OP2_H).status_code == 403
    assert [s["id"] for s in c.get("/api/sessions", headers=OP2_H).json()] == []
    assert sid in [s["id"] for s in c.get("/api/sessions", headers=OP_H).json()]
    op2 = c.get("/api/whoami", headers=OP2_H).json()["operator_id"]
    assert {o["id"] for o in c.get("/api/operators", headers=EX_H).json()} == {OP_ID, op2}
    assert c.post(f"/api/sessions/{sid}/operators", json={"operator": op2},
                  headers=OP_H).status_code == 403  # only experimenters grant
    bad = c.post(f"/api/sessions/{sid}/operators", json={"operator": "op-nobody"},
                 headers=EX_H)
    assert bad.status_code == 422 and "op-nobody" in bad.json()["detail"]
    ok = c.post(f"/api/sessions/{sid}/operators", json={"operator": op2}, headers=EX_H)
    assert ok.status_code == 200 and sorted(ok.json()["operators"]) == sorted([OP_ID, op2])
    assert c.post(f"/api/sessions/{sid}/statements", json=body, headers=OP2_H).status_code == 200


def test_grants_survive_a_restart(tmp_path: Path) -> None:
    cfg = settings(tmp_path, free_port(), policy_rate_hz=0.2)
    with TestClient(create_app(cfg)) as c:
        sid = _started(c)
    with TestClient(create_app(settings(tmp_path, free_port(), policy_rate_hz=0.2))) as c:
        assert c.get(f"/api/sessions/{sid}", headers=OP_H).status_code == 200


def test_one_running_session_per_robot(env: tuple[TestClient, int]) -> None:
    c, _ = env
    first = _started(c)
    r = c.post("/api/sessions", json={"map": "mapA", "condition": "both"}, headers=EX_H)
    second = r.json()["id"]
    refused = c.post(f"/api/sessions/{second}/start", headers=EX_H)
    assert refused.status_code == 409 and first in refused.json()["detail"]
    assert c.get(f"/api/sessions/{second}", headers=EX_H).json()["status"] == "created"
    assert _started(c, "cop2")  # another robot is free
    assert c.post(f"/api/sessions/{first}/stop", headers=EX_H).status_code == 200
    assert c.post(f"/api/sessions/{second}/start", headers=EX_H).status_code == 200


def test_agents_and_sample_size_are_capped(env: tuple[TestClient, int]) -> None:
    c, port = env
    with ZenohSettings.agent_default(f"tcp/127.0.0.1:{port}").open() as zs:
        tokens = [zs.liveliness().declare_token(wire.liveliness_key("lab", "robot", f"r{i}"))
                  for i in range(12)]

        def capped() -> dict[str, object] | None:
            h = c.get("/api/health", headers=EX_H).json()
            rejected = h["wire"].get("rejected", {})
            return h if rejected.get("too_many_agents", 0) >= 7 else None

        health = wait_for(capped, what="agents past the cap counted")
        assert len(health["robots"]) == 5
        big = wire.Frame(source_id="cam1", stamp_s=1.0, width_px=8, height_px=8,
                         jpeg=wire.JPEG_MAGIC + b"\0" * 8000)

        def refused() -> bool:
            zs.put(wire.camera_frame_key("lab", "cam1"), wire.encode_frame(big))
            h = c.get("/api/health", headers=EX_H).json()
            return bool(h["wire"].get("rejected", {}).get("frame_too_large"))

        wait_for(refused, what="the oversized frame refused")
        for t in tokens:
            t.undeclare()
    assert len(c.get("/api/health").content) < 64  # unauthenticated: up/down only


def test_a_version_1_database_is_migrated_and_kept(tmp_path: Path) -> None:
    path = tmp_path / "v1.sqlite"
    with EventStore(path) as store:
        sid = store.create_session("mapA", "d", "both", stamp_s=1.0).id
    conn = sqlite3.connect(path)  # turn it back into a version-1 file, as cnr 1 wrote it
    conn.executescript("DROP INDEX events_by_idem_key; DROP TABLE operator_grants; "
                       "ALTER TABLE events DROP COLUMN idem_key; PRAGMA user_version = 1;")
    conn.close()
    with EventStore(path) as store:
        assert [e.kind.value for e in store.events(sid)] == ["session_created"]
        store.grant(sid, "op-x", 2.0)
        assert store.grants() == {sid: {"op-x"}}
    conn = sqlite3.connect(path)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    conn.close()
