"""REST API: auth, validation of bad input (422, never 500), the input flow, malformed Zenoh.

Real parts: the app's lifespan opens a real SQLite file in tmp_path and a real Zenoh peer on
a free loopback port; a second Zenoh session publishes as a robot would.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from fastapi.testclient import TestClient
from test_server_support import EX_H, OP, OP_H, OP_ID, free_port, settings, wait_for

from robot_agent import wire
from robot_agent.zenoh_config import ZenohSettings
from server.app import create_app


@pytest.fixture
def env(tmp_path: Path) -> Iterator[tuple[TestClient, int]]:
    port = free_port()
    # A slow loop (0.2 Hz): the inputs here are fused when they wake it, not by the timer.
    app = create_app(settings(tmp_path, port, policy_rate_hz=0.2))
    with TestClient(app) as client:
        yield client, port


def _session(c: TestClient, condition: str = "both") -> str:
    r = c.post("/api/sessions", json={"map": "mapA", "condition": condition,
                                      "operators": [OP_ID]}, headers=EX_H)
    assert r.status_code == 201, r.text
    return str(r.json()["id"])


def test_health_says_up_without_a_token_and_parts_with_one(env: tuple[TestClient, int]) -> None:
    c, _ = env
    assert c.get("/api/health").json() == {"status": "ok"}
    assert c.get("/api/health", headers={"Authorization": "Bearer nope"}).json() == {
        "status": "ok"}
    body = c.get("/api/health", headers=OP_H).json()
    assert body["status"] == "ok" and body["database"] == "ok" and body["zenoh"] == "ok"
    assert body["robots"] == []


@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer nope"},
                                     {"Authorization": f"Basic {OP}"}])
def test_missing_or_wrong_token_is_refused(env: tuple[TestClient, int],
                                           headers: dict[str, str]) -> None:
    c, _ = env
    for path in ("/api/maps", "/api/sessions", "/api/whoami"):
        assert c.get(path, headers=headers).status_code == 401
    r = c.post("/api/sessions", json={"map": "mapA", "condition": "both"}, headers=headers)
    assert r.status_code == 401


def test_roles(env: tuple[TestClient, int]) -> None:
    c, _ = env
    assert c.get("/api/whoami", headers=OP_H).json() == {"role": "operator",
                                                         "operator_id": OP_ID}
    assert c.get("/api/whoami", headers=EX_H).json() == {"role": "experimenter",
                                                         "operator_id": None}
    r = c.post("/api/sessions", json={"map": "mapA", "condition": "both"}, headers=OP_H)
    assert r.status_code == 403
    sid = _session(c)
    assert c.post(f"/api/sessions/{sid}/start", headers=OP_H).status_code == 403
    assert c.get(f"/api/sessions/{sid}/export", headers=OP_H).status_code == 403


def test_websocket_refuses_bad_token(env: tuple[TestClient, int]) -> None:
    from starlette.websockets import WebSocketDisconnect

    c, _ = env
    sid = _session(c)
    ticket = c.post(f"/api/sessions/{sid}/ws-ticket", headers=OP_H).json()["ticket"]
    for query in ("", "?token=wrong", f"?token={OP}", "?ticket=wrong"):
        with pytest.raises(WebSocketDisconnect) as err, \
                c.websocket_connect(f"/api/sessions/{sid}/ws{query}") as ws:
            ws.receive_json()
        assert err.value.code == 1008, query
    with c.websocket_connect(f"/api/sessions/{sid}/ws?ticket={ticket}") as ws:
        assert ws.receive_json()["type"] == "status"
    with pytest.raises(WebSocketDisconnect) as err, \
            c.websocket_connect(f"/api/sessions/{sid}/ws?ticket={ticket}") as ws:
        ws.receive_json()  # a ticket works once
    assert err.value.code == 1008
    with c.websocket_connect(f"/api/sessions/{sid}/ws", headers=OP_H) as ws:
        assert ws.receive_json()["type"] == "status"  # non-browser clients: the header


def test_maps(env: tuple[TestClient, int]) -> None:
    c, _ = env
    names = [m["name"] for m in c.get("/api/maps", headers=OP_H).json()]
    assert "mapA" in names
    m = c.get("/api/maps/mapA", headers=OP_H).json()
    assert {r["name"] for r in m["rooms"]} >= {"kitchen", "study"}
    assert len(m["cop_start"]) == 3 and all(len(o["front"]) == 2 for o in m["objects"])
    assert c.get("/api/maps/nowhere", headers=OP_H).status_code == 404


BAD_NUMBERS = ["NaN", "Infinity", "-Infinity", "1e999"]


@pytest.mark.parametrize("literal", BAD_NUMBERS)
def test_non_finite_numbers_are_422_not_500(env: tuple[TestClient, int], literal: str) -> None:
    c, _ = env
    raw = '{"map": "mapA", "condition": "both", "rate_hz": ' + literal + "}"
    r = c.post("/api/sessions", content=raw,
               headers={**EX_H, "Content-Type": "application/json"})
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["body", "rate_hz"]


def test_bad_input_is_refused_and_accepted_input_kept(env: tuple[TestClient, int]) -> None:
    c, _ = env
    sid = _session(c)
    ok = c.post(f"/api/sessions/{sid}/statements", headers=OP_H,
                json={"positive": True, "relation": "inside", "reference": "kitchen"})
    assert ok.status_code == 200 and ok.json()["text"] == "the robber is inside the kitchen"
    bad = [
        {"positive": "yes", "relation": "inside", "reference": "kitchen"},  # not a bool
        {"positive": True, "relation": "inside", "reference": "garage"},  # unknown reference
        {"positive": True, "relation": "behind", "reference": "kitchen"},  # rooms: inside only
        {"positive": True, "relation": "inside", "reference": "desk"},  # objects: no inside
        {"positive": True, "relation": "under", "reference": "desk"},  # unknown relation
        {"positive": True, "relation": "inside", "reference": "kitchen", "extra": 1},
        {"positive": True, "relation": 3, "reference": "kitchen"},
    ]
    for body in bad:
        r = c.post(f"/api/sessions/{sid}/statements", json=body, headers=OP_H)
        assert r.status_code == 422, (body, r.text)
    r = c.post(f"/api/sessions/{sid}/statements", headers=OP_H,
               json={"positive": True, "relation": "inside", "reference": "garage"})
    assert "garage" in r.json()["detail"]
    r = c.post(f"/api/sessions/{sid}/statements", headers={**OP_H, "Content-Type":
               "application/json"}, content=b"x" * (70 * 1024))
    assert r.status_code == 413
    assert c.post("/api/sessions", json={"map": "mapZ", "condition": "both"},
                  headers=EX_H).status_code == 422
    assert c.post("/api/sessions", json={"map": "mapA", "condition": "all"},
                  headers=EX_H).status_code == 422
    assert c.get(f"/api/sessions/{sid}/events?since=-1", headers=OP_H).status_code == 422
    events = c.get(f"/api/sessions/{sid}/events", headers=OP_H).json()
    statements = [e for e in events if e["kind"] == "statement"]
    assert [e["seq"] for e in statements] == [ok.json()["seq"]]


def test_answer_flow_and_condition_rules(env: tuple[TestClient, int]) -> None:
    c, _ = env
    sid = _session(c)
    assert c.post(f"/api/sessions/{sid}/start", headers=EX_H).json()["status"] == "running"
    # A statement wakes the loop: one step runs, fuses it, and asks the first questions.
    c.post(f"/api/sessions/{sid}/statements", headers=OP_H,
           json={"positive": False, "relation": "inside", "reference": "study"})
    qs = wait_for(lambda: c.get(f"/api/sessions/{sid}/questions", headers=OP_H).json(),
                  what="questions")
    assert 1 <= len(qs) <= 3 and all(q["text"].startswith("Is the robber") for q in qs)
    r = c.post(f"/api/sessions/{sid}/questions/{qs[0]['id']}/answer", json={"answer": "no"},
               headers=OP_H)
    assert r.status_code == 200
    seq = r.json()["seq"]
    again = c.post(f"/api/sessions/{sid}/questions/{qs[0]['id']}/answer",
                   json={"answer": "yes"}, headers=OP_H)
    assert again.status_code == 409
    assert c.post(f"/api/sessions/{sid}/questions/nope/answer", json={"answer": "yes"},
                  headers=OP_H).status_code == 404
    assert c.post(f"/api/sessions/{sid}/questions/{qs[1]['id']}/answer",
                  json={"answer": "maybe"}, headers=OP_H).status_code == 422
    kinds = {e["seq"]: e["kind"] for e in c.get(f"/api/sessions/{sid}/events",
                                                headers=OP_H).json()}
    assert kinds[seq] == "answer"
    # The answer wakes the loop: a newer belief summary follows it.
    wait_for(lambda: c.get(f"/api/sessions/{sid}/belief", headers=OP_H).json()["seq"] > seq,
             what="the answer fused")
    push_less = _session(c, "pull_only")
    r = c.post(f"/api/sessions/{push_less}/statements", headers=OP_H,
               json={"positive": True, "relation": "inside", "reference": "kitchen"})
    assert r.status_code == 409
    assert c.post(f"/api/sessions/{sid}/stop", headers=EX_H).json()["status"] == "stopped"
    r = c.post(f"/api/sessions/{sid}/statements", headers=OP_H,
               json={"positive": True, "relation": "inside", "reference": "kitchen"})
    assert r.status_code == 409


def test_malformed_zenoh_messages_are_counted_not_fatal(env: tuple[TestClient, int]) -> None:
    c, port = env
    bad = {
        wire.odom_key("lab", "cop1"): [b"not json", b'{"schema_version": 1}',
                                       b'{"schema_version": 2}', b"[1, 2]",
                                       b'{"schema_version": 1, "robot_id": "cop1", "stamp_s": '
                                       b'NaN, "x_m": 0, "y_m": 0, "heading_rad": 0, '
                                       b'"v_mps": 0, "omega_rps": 0}'],
        wire.camera_frame_key("lab", "study-camera"): [b"\x00\x00\x00\x02{}", b"\xff" * 3],
        "cnr/lab/robot/cop1/nonsense": [b"{}"],
    }
    good = wire.Odometry(robot_id="cop1", stamp_s=1.0, x_m=1.0, y_m=0.5, heading_rad=0.0,
                         v_mps=0.0, omega_rps=0.0)
    with ZenohSettings.agent_default(f"tcp/127.0.0.1:{port}").open() as zs:
        n_bad = 0
        for key, payloads in bad.items():
            for p in payloads:
                zs.put(key, p, congestion_control=zenoh.CongestionControl.BLOCK)
                n_bad += 1
        zs.put(wire.odom_key("lab", "cop1"), wire.encode(good))

        def counted() -> dict[str, object] | None:
            h = c.get("/api/health", headers=OP_H).json()
            w = h["wire"]
            return h if sum(w["rejected"].values()) >= n_bad and w["accepted"] >= 1 else None

        h = wait_for(counted, what="rejections counted")
    assert h["status"] == "ok" and h["database"] == "ok" and h["zenoh"] == "ok"
    # The exact keys of HealthOut: none dropped, none added unnoticed.
    assert set(h) == {"status", "database", "zenoh", "robots", "viser_port", "viser", "wire",
                      "odometry", "failed_sessions"}
    assert h["viser_port"] is None  # raw loopback ports are never advertised
    # The one good odometry made cop1 known; no liveliness token was declared, so not alive.
    assert h["robots"] == [{"id": "cop1", "role": "cop", "alive": False}]
    # Every message above counted exactly once, under the reason its flaw names: nothing
    # else is sent to this server, so the counts are exact (a message seen by two of the
    # bridge's subscribers must not count twice).
    assert h["wire"] == {"accepted": 1, "rejected": {
        "bad_json": 3,  # not JSON; a list, not an object; NaN
        "schema": 1,  # version 1 but no fields
        "bad_version": 2,  # version 2; the frame header "{}" has no version
        "bad_frame": 1,  # 3 bytes, shorter than the length prefix
        "unknown_topic": 1,  # .../nonsense
    }}
    assert all(type(n) is int for n in [h["wire"]["accepted"], *h["wire"]["rejected"].values()])
