"""Service benchmark: odometry in -> waypoint out through Zenoh (1 and N sessions), the same
through the ROS 2 adapter (one more session, ``cnr/bench/service_ros2.py``), whether the policy
loop holds its rate, and human answer (REST) -> fused belief on the WebSocket.

Run: ``cnr bench service [--json]``. Everything is real:
one server (TestClient over the ASGI app, real SQLite file, real Zenoh peer on loopback), and
one Zenoh session per simulated robot publishing 10 Hz odometry and receiving waypoints.
"""

from __future__ import annotations

import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from cnr.bench.service_ros2 import ROBOT_ID, Ros2BenchRobot
from robot_agent import wire
from robot_agent.zenoh_config import ZenohSettings
from server.local_run import free_port

OP = "bench-op"
EX = "bench-ex"


class BenchRobot:
    """Publishes odometry at 10 Hz from its own Zenoh session; timestamps waypoints received."""

    def __init__(self, endpoint: str, robot_id: str, xy: tuple[float, float]) -> None:
        self.id, self.xy = robot_id, xy
        self.session = ZenohSettings.agent_default(endpoint).open()
        self.received: list[tuple[float, float]] = []  # (waypoint stamp_s, receive time)
        self._stop = threading.Event()
        self.session.declare_subscriber(wire.waypoint_key("lab", robot_id), self._on_wp)
        self.token = self.session.liveliness().declare_token(
            wire.liveliness_key("lab", "robot", robot_id))
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _on_wp(self, sample: zenoh.Sample) -> None:
        now = time.time()
        msg = wire.decode(str(sample.key_expr), sample.payload.to_bytes())
        assert isinstance(msg, wire.Waypoint)
        self.received.append((msg.stamp_s, now))

    def _run(self) -> None:
        key = wire.odom_key("lab", self.id)
        while not self._stop.wait(0.1):
            self.session.put(key, wire.encode(wire.Odometry(
                robot_id=self.id, stamp_s=time.time(), x_m=self.xy[0], y_m=self.xy[1],
                heading_rad=0.0, v_mps=0.0, omega_rps=0.0)))

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2)
        self.session.close()


def _pct(xs: list[float]) -> dict[str, float]:
    a = np.asarray(xs) * 1e3
    return {"n": len(xs), "p50_ms": float(np.percentile(a, 50)) if len(a) else float("nan"),
            "p99_ms": float(np.percentile(a, 99)) if len(a) else float("nan")}


def run(n_sessions: int, seconds: float, rate_hz: float = 2.0) -> dict[str, Any]:
    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.auth import operator_id
    from server.settings import Settings

    zport = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Settings(data_dir=Path(tmp), operator_tokens=OP, experimenter_tokens=EX,
                       zenoh_listen=f"tcp/127.0.0.1:{zport}", policy_rate_hz=rate_hz,
                       web_dir=Path(tmp) / "none")
        app = create_app(cfg)
        hx = {"Authorization": f"Bearer {EX}"}
        with TestClient(app) as c:
            robots, sessions = [], []
            for i in range(n_sessions):
                rid = f"bench{i}"
                robots.append(BenchRobot(f"tcp/127.0.0.1:{zport}", rid, (4.0, 0.3)))
                sid = c.post("/api/sessions", json={
                    "map": "mapA", "condition": "both", "robot_id": rid,
                    "operators": [operator_id(OP)]}, headers=hx).json()["id"]
                live = app.state.manager.get(sid)
                live.always_publish = True
                sessions.append(live)
                c.post(f"/api/sessions/{sid}/start", headers=hx)
            ros = Ros2BenchRobot(f"tcp/127.0.0.1:{zport}", free_port(), (4.0, 0.3))
            ros_sid = c.post("/api/sessions", json={"map": "mapA", "condition": "both",
                                                    "robot_id": ROBOT_ID}, headers=hx).json()["id"]
            ros_live = app.state.manager.get(ros_sid)
            ros_live.always_publish = True
            c.post(f"/api/sessions/{ros_sid}/start", headers=hx)
            answer_lat = _answers(c, sessions[0].id, seconds)
            for r in robots:
                r.close()
            ros.close()
            for s in [*sessions, ros_live]:
                s.stop_loop()
    odom_to_wp, processing, starts, lateness = [], [], [], []
    for s, r in zip(sessions, robots, strict=True):
        by_stamp = {t[4]: t for t in s.tick_log if t[4] is not None}
        mono_to_wall = time.time() - time.monotonic()
        for stamp, recv in r.received:
            t = by_stamp.get(stamp)
            if t is None or t[3] is None:
                continue
            odom_to_wp.append(recv - t[3])
            processing.append(recv - (t[1] + mono_to_wall))
        ts = [t[1] for t in s.tick_log]
        starts.append(np.diff(ts))
        lateness += [t[1] - t[0] for t in s.tick_log]
    gaps = np.concatenate(starts) if starts else np.array([])
    return {
        "sessions": n_sessions, "seconds": seconds, "rate_hz": rate_hz,
        "odom_to_waypoint": _pct(odom_to_wp),
        # One more session, its robot a ROS 2 robot behind the adapter (CDR both ways).
        "ros2_odom_to_goal": _pct(ros.latencies(ros_live.tick_log)),
        "step_start_to_waypoint": _pct(processing),
        "achieved_rate_hz": float(1.0 / gaps.mean()) if len(gaps) else 0.0,
        "step_lateness": _pct(lateness),
        "answer_to_ws_belief": answer_lat,
    }


def _answers(c: Any, sid: str, seconds: float) -> dict[str, float]:
    """Answer every question as it comes; time REST POST -> WebSocket belief with seq > it."""
    h = {"Authorization": f"Bearer {OP}"}
    lat: list[float] = []
    end = time.monotonic() + seconds
    with c.websocket_connect(f"/api/sessions/{sid}/ws", headers=h) as ws:
        while time.monotonic() < end:
            qs = c.get(f"/api/sessions/{sid}/questions", headers=h).json()
            if not qs:
                ws.receive_json()
                continue
            t0 = time.perf_counter()
            r = c.post(f"/api/sessions/{sid}/questions/{qs[0]['id']}/answer",
                       json={"answer": "no"}, headers=h)
            seq = r.json()["seq"]
            while True:
                m = ws.receive_json()
                if m["type"] == "belief" and m["seq"] > seq:
                    lat.append(time.perf_counter() - t0)
                    break
    return _pct(lat)
