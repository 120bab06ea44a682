"""The viser scenes inside the real server: behind its tokens, fed by the live session, and the
robber's truth on the experimenter's scene only.

Real parts: ``create_app`` with a SQLite file in tmp_path and a Zenoh peer on a free loopback
port; two real viser servers on loopback; a second Zenoh session publishing as robots would.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketDenialResponse
from test_scene import SUBPROTOCOL, node_names, replay
from test_server_support import EX, EX_H, OP, OP_ID, free_port, settings, wait_for

from robot_agent import wire
from robot_agent.zenoh_config import ZenohSettings
from server.app import create_app
from server.scene_proxy import SCENE_COOKIE

Env = tuple[TestClient, zenoh.Session]


@pytest.fixture
def env(tmp_path: Path) -> Iterator[Env]:
    port = free_port()
    app = create_app(settings(tmp_path, port, viser_enabled=True, policy_rate_hz=5.0))
    with TestClient(app) as client, \
            ZenohSettings.agent_default(f"tcp/127.0.0.1:{port}").open() as zs:
        yield client, zs


def _scenes(c: TestClient) -> tuple[Any, Any]:
    state = c.app.state  # type: ignore[attr-defined]
    return state.scene, state.scene_exp


def _started(c: TestClient, robot_id: str = "cop1") -> str:
    sid = c.post("/api/sessions", json={"map": "mapA", "condition": "both", "robot_id": robot_id,
                                        "operators": [OP_ID]}, headers=EX_H).json()["id"]
    assert c.post(f"/api/sessions/{sid}/start", headers=EX_H).status_code == 200
    return str(sid)


def _ticket(c: TestClient, token: str, scene: str = "operator") -> str:
    r = c.post(f"/api/scene-ticket?scene={scene}", headers={"Authorization": f"Bearer {token}"})
    assert r.status_code == 200, r.text
    return str(r.json()["ticket"])


def _cookie(c: TestClient, path: str, token: str) -> str:
    """The scene cookie a browser gets for ``path`` by loading it with a fresh ticket."""
    scene = "experimenter" if "exp" in path else "operator"
    c.cookies.clear()
    page = c.get(f"{path}?ticket={_ticket(c, token, scene)}")
    assert page.status_code == 200, page.text
    return str(c.cookies[SCENE_COOKIE])


def _names(c: TestClient, path: str, token: str) -> set[str]:
    """Scene nodes a browser on ``path`` receives (the page's WebSocket, cookie-authenticated)."""
    cookie = _cookie(c, path.rstrip("/") + "/", token)
    c.cookies.clear()
    c.cookies.set(SCENE_COOKIE, cookie)
    with c.websocket_connect(path, subprotocols=[SUBPROTOCOL]) as ws:
        return node_names(replay(ws.receive_bytes))


def test_scenes_need_the_right_ticket(env: Env) -> None:
    c, _ = env
    assert c.get("/viser/").status_code == 401
    assert c.get("/viser/?ticket=nope").status_code == 403
    assert c.get(f"/viser/?token={OP}").status_code == 401  # a token in the URL is no credential
    assert c.get("/viser-exp/").status_code == 401
    ex = {"Authorization": f"Bearer {OP}"}
    assert c.post("/api/scene-ticket?scene=experimenter", headers=ex).status_code == 403
    assert c.post("/api/scene-ticket").status_code == 401
    # A ticket is for one scene, and works once.
    op_ticket = _ticket(c, OP)
    assert c.get(f"/viser-exp/?ticket={op_ticket}").status_code == 403  # operators: no truth
    op_ticket = _ticket(c, OP)
    assert c.get(f"/viser/?ticket={op_ticket}").status_code == 200
    c.cookies.clear()
    assert c.get(f"/viser/?ticket={op_ticket}").status_code == 403  # used
    for path, token in (("/viser/", OP), ("/viser/", EX), ("/viser-exp/", EX)):
        c.cookies.clear()
        scene = "experimenter" if "exp" in path else "operator"
        page = c.get(f"{path}?ticket={_ticket(c, token, scene)}")
        assert page.status_code == 200, (path, token)
        assert "<title>Viser</title>" in page.text
        assert token not in page.headers.get("set-cookie", "")  # the cookie is not the token
    # The WebSocket the page opens: an operator's cookie cannot reach the experimenter's scene.
    cookie = _cookie(c, "/viser/", OP)
    c.cookies.clear()
    c.cookies.set(SCENE_COOKIE, cookie)
    with pytest.raises(WebSocketDenialResponse) as denied, \
            c.websocket_connect("/viser-exp", subprotocols=[SUBPROTOCOL]):
        pass
    assert denied.value.status_code == 403


def test_health_lists_paths_not_ports(env: Env) -> None:
    c, _ = env
    body = c.get("/api/health", headers=EX_H).json()
    assert body["viser"] == {"operator": "/viser/", "experimenter": "/viser-exp/"}
    assert body["viser_port"] is None  # raw loopback ports skip the token check


def test_health_without_scenes(tmp_path: Path) -> None:
    with TestClient(create_app(settings(tmp_path, free_port(), viser_enabled=False))) as c:
        body = c.get("/api/health", headers=EX_H).json()
        assert body["viser"] is None and body["viser_port"] is None
        assert c.get("/viser/?ticket=x").status_code == 404  # nothing mounted


def test_session_steps_feed_both_scenes(env: Env) -> None:
    c, zs = env
    op, ex = _scenes(c)
    before = (op.image_sends, ex.image_sends, op.cop_draws)
    odom = wire.Odometry(robot_id="cop1", stamp_s=1.0, x_m=-3.0, y_m=-1.5, heading_rad=0.0,
                         v_mps=0.0, omega_rps=0.0)

    def cop_known() -> bool:
        zs.put(wire.odom_key("lab", "cop1"), wire.encode(odom))
        return c.app.state.bridge.robot("cop1") is not None  # type: ignore[attr-defined]

    wait_for(cop_known, what="the cop's odometry at the server")
    sid = _started(c)
    wait_for(lambda: op.image_sends > before[0] and ex.image_sends > before[1]
             and op.cop_draws > before[2], what="a step drawn on both scenes")
    assert c.app.state.manager.scene_driver().id == sid  # type: ignore[attr-defined]
    names = _names(c, "/viser", OP)
    assert {"/belief/heatmap", "/cop/body", "/cop/path", "/cop/viewcone"} <= names


def test_latest_started_running_session_drives(env: Env) -> None:
    c, _ = env
    manager = c.app.state.manager  # type: ignore[attr-defined]
    assert manager.scene_driver() is None  # nothing running yet
    first = _started(c)
    second = _started(c, "cop2")  # one running session per robot
    assert manager.scene_driver().id == second
    assert c.post(f"/api/sessions/{second}/stop", headers=EX_H).status_code == 200
    assert manager.scene_driver().id == first
    assert c.post(f"/api/sessions/{first}/stop", headers=EX_H).status_code == 200
    assert manager.scene_driver() is None


def test_truth_reaches_the_experimenters_scene_only(env: Env) -> None:
    c, zs = env
    op, ex = _scenes(c)
    truth = wire.RobberTruth(robot_id="robber1", stamp_s=1.0, x_m=2.0, y_m=1.0,
                             heading_rad=0.0, v_mps=0.0)

    def drawn() -> bool:
        # Re-published until seen: the first samples may precede the subscription's route.
        zs.put(wire.truth_key("lab", "robber1"), wire.encode(truth))
        return bool(ex.truth_draws > 0)

    wait_for(drawn, what="the truth drawn on the experimenter's scene")
    assert op.truth_draws == 0
    assert "/truth/robber" in _names(c, "/viser-exp", EX)
    assert not {n for n in _names(c, "/viser", OP) if n.startswith("/truth")}
    assert not {n for n in _names(c, "/viser", EX) if n.startswith("/truth")}
