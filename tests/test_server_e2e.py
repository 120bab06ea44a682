"""End to end over real Zenoh on loopback: simulated cop and robber in their own Zenoh session,
the server in a TestClient, a scripted operator answering through the API until capture; and
robot loss and return (liveliness)."""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from fastapi.testclient import TestClient
from test_server_support import EX_H, OP_H, OP_ID, free_port, settings, wait_for

from maps.model import Map, Pose2D
from robot_agent.nodes import CopNode, RobberNode
from robot_agent.zenoh_config import ZenohSettings
from server.app import create_app

pytestmark = pytest.mark.slow


@pytest.fixture
def env(tmp_path: Path) -> Iterator[tuple[TestClient, zenoh.Session]]:
    port = free_port()
    app = create_app(settings(tmp_path, port, policy_rate_hz=4.0, question_refresh_s=2.0))
    with TestClient(app) as client, \
            ZenohSettings.agent_default(f"tcp/127.0.0.1:{port}").open() as zs:
        yield client, zs


def _start(c: TestClient, condition: str = "both") -> str:
    sid = c.post("/api/sessions", json={"map": "mapA", "condition": condition,
                                        "operators": [OP_ID]},
                 headers=EX_H).json()["id"]
    assert c.post(f"/api/sessions/{sid}/start", headers=EX_H).status_code == 200
    return str(sid)


def _operator_step(c: TestClient, sid: str, world: Map, robber: RobberNode) -> bool:
    """Answer every open question truthfully and judge detections; True once captured."""
    p = robber.sim.pose
    truth_room = world.room_at(p.x_m, p.y_m)
    for q in c.get(f"/api/sessions/{sid}/questions", headers=OP_H).json():
        room = q["text"].removeprefix("Is the robber inside the ").removesuffix("?")
        c.post(f"/api/sessions/{sid}/questions/{q['id']}/answer", headers=OP_H,
               json={"answer": "yes" if room == truth_room else "no"})
    for d in c.get(f"/api/sessions/{sid}/detections", headers=OP_H).json():
        # The detector's noise is 0.05 m per axis: 0.5 m is ten sigma, a real sighting.
        near = math.hypot(d["x_m"] - p.x_m, d["y_m"] - p.y_m) < 0.5
        verb = "confirm" if near else "reject"
        r = c.post(f"/api/sessions/{sid}/detections/{d['seq']}/{verb}", headers=OP_H)
        if r.status_code == 200 and r.json()["captured"]:
            return True
    return False


def test_session_runs_until_capture(env: tuple[TestClient, zenoh.Session],
                                    map_a: Map) -> None:
    c, zs = env
    cop = CopNode(zs, "lab", "cop1", map_a, np.random.default_rng(0))
    # A slow robber in the billiard room, next to the cop's hallway: the run stays short.
    robber = RobberNode(zs, "lab", "robber1", map_a, np.random.default_rng(1),
                        start_xy=(3.3, 2.2), speed_mps=0.02)
    with cop, robber:
        sid = _start(c)
        wait_for(lambda: _operator_step(c, sid, map_a, robber), timeout_s=45.0,
                 what="capture", poll_s=0.3)
        s = c.get(f"/api/sessions/{sid}", headers=OP_H).json()
    assert s["status"] == "captured" and s["stopped_s"] is not None
    events = c.get(f"/api/sessions/{sid}/events", headers=OP_H).json()
    kinds = [e["kind"] for e in events]
    assert "capture" in kinds and "answer" in kinds and "waypoint" in kinds
    # Every source is one EXPORT_SCHEMA.md documents (the doc said robot/<id>, human).
    doc = (Path(__file__).resolve().parents[1] / "server" / "EXPORT_SCHEMA.md").read_text()
    row = next(line for line in doc.splitlines() if line.startswith("| `source` |"))
    documented = {s.replace("<id>", "cop1") for s in re.findall(r"`([^`]+)`", row)[1:]}
    assert {e["source"] for e in events} <= documented, {e["source"] for e in events}
    capture = next(e for e in events if e["kind"] == "capture")["payload"]
    p = robber.sim.pose
    assert math.hypot(capture["x_m"] - p.x_m, capture["y_m"] - p.y_m) < 0.5
    belief = c.get(f"/api/sessions/{sid}/belief", headers=OP_H).json()
    assert belief["room_probs"]["billiard room"] > 0.5


def _status(c: TestClient, sid: str) -> str:
    return str(c.get(f"/api/sessions/{sid}", headers=OP_H).json()["status"])


def test_robot_loss_pauses_and_return_resumes(env: tuple[TestClient, zenoh.Session],
                                              map_a: Map) -> None:
    c, zs = env
    sid = _start(c, "no_human")
    cop = CopNode(zs, "lab", "cop1", map_a, np.random.default_rng(0)).start()
    wait_for(lambda: c.get(f"/api/sessions/{sid}", headers=OP_H).json()["robots"][0]["alive"],
             what="cop alive")
    cop.stop()  # undeclares its liveliness token: the server sees a DELETE
    wait_for(lambda: _status(c, sid) == "paused", what="paused on loss")
    seq_paused = c.get(f"/api/sessions/{sid}/belief", headers=OP_H).json()["seq"]
    last = c.get(f"/api/sessions/{sid}/events", headers=OP_H).json()[-1]
    assert last["kind"] in ("robot_lost", "belief_summary", "odometry", "waypoint")
    health = c.get("/api/health", headers=OP_H).json()
    assert {"id": "cop1", "role": "cop", "alive": False} in health["robots"]
    back = CopNode(zs, "lab", "cop1", map_a, np.random.default_rng(2),
                   start=Pose2D(2.0, 0.25, 0.0)).start()
    try:
        wait_for(lambda: _status(c, sid) == "running", what="resumed on return")

        def moved_on() -> Any:
            b = c.get(f"/api/sessions/{sid}/belief", headers=OP_H).json()
            return b["seq"] > seq_paused and b["cop"] and abs(b["cop"][0] - 2.0) < 0.5

        wait_for(moved_on, what="plan resumed with the returned robot's pose")
    finally:
        back.stop()
    kinds = [e["kind"] for e in c.get(f"/api/sessions/{sid}/events", headers=OP_H).json()]
    assert kinds.index("robot_lost") < kinds.index("robot_returned")
