"""Stale odometry, dead and stuck policy loops, absurd odometry and rates, through the app.

Real parts: the app's lifespan (SQLite in tmp_path, a Zenoh peer on a free loopback port), a
second Zenoh session publishing odometry as a robot would; the session's own policy loop and
the manager's watchdog run as in ``cnr serve``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from fastapi.testclient import TestClient
from test_server_support import EX_H, OP_H, OP_ID, free_port, settings, wait_for

from maps.model import Map
from robot_agent import wire
from robot_agent.zenoh_config import ZenohSettings
from server.app import create_app
from server.chaos_probes import rig
from server.event_payloads import Condition
from server.planner import FallbackPlanner
from server.session_supervision import LOST, STALE, STALL_MIN_S, STALL_PERIODS
from server.sessions import LiveSession
from server.store import EventStore

pytestmark = pytest.mark.slow


@pytest.fixture
def env(tmp_path: Path) -> Iterator[tuple[TestClient, zenoh.Session]]:
    port = free_port()
    app = create_app(settings(tmp_path, port, policy_rate_hz=4.0, viser_enabled=False))
    with TestClient(app) as client, \
            ZenohSettings.agent_default(f"tcp/127.0.0.1:{port}").open() as zs:
        yield client, zs


class Publisher:
    """Odometry at 10 Hz from a thread, standing still at the map's cop start, until stopped."""

    def __init__(self, zs: zenoh.Session, world: Map) -> None:
        self.zs, self.start_pose = zs, world.cop_start
        self.halt = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self.halt.wait(0.1):
            p = self.start_pose
            self.zs.put(wire.odom_key("lab", "cop1"), wire.encode(wire.Odometry(
                robot_id="cop1", stamp_s=time.time(), x_m=p.x_m, y_m=p.y_m,
                heading_rad=p.heading_rad, v_mps=0.0, omega_rps=0.0)))

    def __enter__(self) -> Publisher:
        self.thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self.halt.set()
        self.thread.join()


def _start(c: TestClient, condition: str = "both") -> str:
    sid = c.post("/api/sessions", json={"map": "mapA", "condition": condition,
                                        "operators": [OP_ID]}, headers=EX_H).json()["id"]
    assert c.post(f"/api/sessions/{sid}/start", headers=EX_H).status_code == 200
    return str(sid)


def _session(c: TestClient, sid: str) -> dict[str, Any]:
    return dict(c.get(f"/api/sessions/{sid}", headers=OP_H).json())


def _live(c: TestClient, sid: str) -> LiveSession:
    live = c.app.state.manager.get(sid)  # type: ignore[attr-defined]
    assert isinstance(live, LiveSession)
    return live


def _kinds(c: TestClient, sid: str) -> list[str]:
    return [e["kind"] for e in c.get(f"/api/sessions/{sid}/events", headers=OP_H).json()]


def test_stale_odometry_pauses_with_the_reason_and_fresh_odometry_resumes(
        env: tuple[TestClient, zenoh.Session], map_a: Map) -> None:
    c, zs = env
    sid = _start(c)
    with Publisher(zs, map_a):
        wait_for(lambda: _live(c, sid).log.cop_pose is not None, what="a step with the pose")
    stopped = time.time()  # the robot freezes: its token stays, its odometry stops
    s = wait_for(lambda: (lambda s: s if s["status"] == "paused" else None)(_session(c, sid)),
                 what="the session to pause")
    stale = next(e for e in c.get(f"/api/sessions/{sid}/events", headers=OP_H).json()
                 if e["kind"] == "robot_stale")
    assert stale["stamp_s"] - stopped < 1.5  # when the server noticed, not when we polled
    assert "CNR_ODOM_STALE_S" in s["status_reason"] and "cop1" in s["status_reason"]
    n_steps = _kinds(c, sid).count("belief_summary")
    # Inputs are still taken while paused, and fused once the robot is back.
    c.post(f"/api/sessions/{sid}/statements", headers=OP_H,
           json={"positive": True, "relation": "inside", "reference": "study"})
    time.sleep(0.6)  # over two loop periods: a step would have been logged by now
    assert _kinds(c, sid).count("belief_summary") == n_steps, "a frozen pose was fused"
    with Publisher(zs, map_a):
        s = wait_for(lambda: (lambda s: s if s["status"] == "running" else None)(
            _session(c, sid)), what="the session to run again")
        assert s["status_reason"] is None
        wait_for(lambda: _kinds(c, sid).count("belief_summary") > n_steps, what="a new step")
    kinds = _kinds(c, sid)
    assert kinds.index("robot_stale") < kinds.index("statement") < kinds.index("robot_fresh")
    assert _live(c, sid).log.pending_statements == 0


class LoopKiller(BaseException):
    """Not an Exception: the loop's per-step handler lets it through, the thread dies."""


def test_a_dead_policy_loop_fails_the_session_and_degrades_health(
        env: tuple[TestClient, zenoh.Session]) -> None:
    c, _ = env
    sid = _start(c, "push_only")
    live = _live(c, sid)

    def kill(_: int) -> None:
        raise LoopKiller("injected loop death")

    live.step_fault = kill
    s = wait_for(lambda: (lambda s: s if s["status"] == "failed" else None)(_session(c, sid)),
                 what="the session to be marked failed")
    assert "policy loop died" in s["status_reason"] and "LoopKiller" in s["status_reason"]
    h = c.get("/api/health", headers=EX_H).json()
    assert h["status"] == "degraded"
    assert h["failed_sessions"] == [{"id": sid, "reason": s["status_reason"]}]
    # An input is still taken (and kept) while failed.
    r = c.post(f"/api/sessions/{sid}/statements", headers=OP_H,
               json={"positive": False, "relation": "inside", "reference": "kitchen"})
    assert r.status_code == 200
    live.step_fault = None
    assert c.post(f"/api/sessions/{sid}/start", headers=EX_H).json()["status"] == "running"
    wait_for(lambda: live.log.pending_statements == 0, what="the kept input fused")
    assert c.get("/api/health", headers=EX_H).json()["status"] == "ok"
    kinds = _kinds(c, sid)
    assert kinds.count("policy_failed") == 1 and kinds.count("policy_resumed") == 1


def test_a_stuck_step_fails_the_session_within_three_periods_and_recovers(
        env: tuple[TestClient, zenoh.Session]) -> None:
    c, _ = env
    sid = _start(c, "push_only")
    live = _live(c, sid)
    release, stuck = threading.Event(), threading.Event()

    def hang(_: int) -> None:
        stuck.set()
        release.wait(30.0)  # holds the session's lock, as a hung planner would

    live.step_fault = hang
    wait_for(stuck.is_set, what="a step to hang")
    t0 = time.monotonic()
    wait_for(lambda: c.get("/api/health", headers=EX_H).json()["status"] == "degraded",
             what="health to degrade")
    # 3 periods at 4 Hz are less than the 2 s floor; plus the watch period and some slack.
    assert time.monotonic() - t0 < max(STALL_PERIODS * 0.25, STALL_MIN_S) + 0.5
    s = _session(c, sid)  # readable while the step holds the lock
    assert s["status"] == "failed" and "stalled" in s["status_reason"]
    live.step_fault = None
    release.set()
    wait_for(lambda: _session(c, sid)["status"] == "running", what="the session to recover")
    assert c.get("/api/health", headers=EX_H).json()["failed_sessions"] == []
    kinds = _kinds(c, sid)
    assert kinds.index("policy_failed") < kinds.index("policy_resumed")


def test_absurd_odometry_is_counted_and_never_becomes_the_pose(
        env: tuple[TestClient, zenoh.Session], map_a: Map) -> None:
    c, zs = env
    sid = _start(c, "push_only")
    p, t = map_a.cop_start, time.time()
    good = wire.Odometry(robot_id="cop1", stamp_s=t, x_m=p.x_m, y_m=p.y_m,
                         heading_rad=p.heading_rad, v_mps=0.0, omega_rps=0.0)
    for msg in (good, good.model_copy(update={"stamp_s": t + 0.1, "x_m": 1e300,
                                              "heading_rad": 1.0}),
                good.model_copy(update={"stamp_s": t + 0.2, "heading_rad": 1e308}),
                good.model_copy(update={"stamp_s": t - 5.0}),
                good.model_copy(update={"stamp_s": t + 0.3, "x_m": p.x_m - 3.0})):
        zs.put(wire.odom_key("lab", "cop1"), wire.encode(msg),
               congestion_control=zenoh.CongestionControl.BLOCK)
    want = {"odom_outside_map": 1, "odom_heading": 1, "odom_stamp_back": 1, "odom_too_fast": 1}
    h = wait_for(lambda: (lambda h: h if h["odometry"]["rejected"] == want else None)(
        c.get("/api/health", headers=EX_H).json()), what="the refusals counted")
    assert h["odometry"]["accepted"] == 1 and h["status"] == "ok"
    pose = _session(c, sid)["robots"][0]["pose"]
    assert pose == [p.x_m, p.y_m, p.heading_rad]


@pytest.mark.parametrize("literal", ["5e-324", "0.001", "1e-300"])
def test_an_absurd_rate_is_refused_naming_the_field(env: tuple[TestClient, zenoh.Session],
                                                    literal: str) -> None:
    c, _ = env
    raw = '{"map": "mapA", "condition": "both", "rate_hz": ' + literal + "}"
    r = c.post("/api/sessions", content=raw,
               headers={**EX_H, "Content-Type": "application/json"})
    assert r.status_code == 422 and "rate_hz" in r.text and literal in r.text.replace(
        "1e-03", "0.001"), r.text
    assert c.get("/api/sessions", headers=EX_H).json() == []


def test_a_robot_that_comes_back_is_judged_afresh(env: tuple[TestClient, zenoh.Session],
                                                 map_a: Map) -> None:
    """Restarted elsewhere, with a clock behind: its odometry is not 'stamped in the past'."""
    c, zs = env
    p, t = map_a.cop_start, time.time()
    good = wire.Odometry(robot_id="cop1", stamp_s=t, x_m=p.x_m, y_m=p.y_m,
                         heading_rad=p.heading_rad, v_mps=0.0, omega_rps=0.0)
    key = wire.liveliness_key("lab", "robot", "cop1")

    def odometry() -> dict[str, Any]:
        return dict(c.get("/api/health", headers=EX_H).json()["odometry"])

    token = zs.liveliness().declare_token(key)
    zs.put(wire.odom_key("lab", "cop1"), wire.encode(good))
    wait_for(lambda: odometry().get("accepted") == 1, what="the first odometry")
    token.undeclare()
    wait_for(lambda: not c.get("/api/health", headers=EX_H).json()["robots"][0]["alive"],
             what="robot lost")
    token = zs.liveliness().declare_token(key)
    wait_for(lambda: c.get("/api/health", headers=EX_H).json()["robots"][0]["alive"],
             what="robot back")
    zs.put(wire.odom_key("lab", "cop1"), wire.encode(good.model_copy(update={
        "stamp_s": t - 100.0, "x_m": p.x_m - 3.0})))
    wait_for(lambda: odometry().get("accepted") == 2, what="its odometry accepted")
    assert odometry()["rejected"] == {}
    token.undeclare()


def _odom(zs: zenoh.Session, world: Map, stamp: float) -> None:
    p = world.cop_start
    zs.put(wire.odom_key("lab", "cop1"), wire.encode(wire.Odometry(
        robot_id="cop1", stamp_s=stamp, x_m=p.x_m, y_m=p.y_m, heading_rad=p.heading_rad,
        v_mps=0.0, omega_rps=0.0)), congestion_control=zenoh.CongestionControl.BLOCK)


def test_a_step_itself_refuses_a_stale_pose_and_a_paused_session(map_a: Map) -> None:
    """Without the watchdog (a session the manager does not watch), each step checks too."""
    with rig(odom_stale_s=0.3) as r, ZenohSettings.agent_default(r.endpoint).open() as zs:
        rec = r.store.create_session("mapA", map_a.digest, Condition.PUSH_ONLY, stamp_s=0.0,
                                     params={"robot_id": "cop1", "rate_hz": 0.01})
        live = LiveSession(rec, map_a, r.store, r.bridge, FallbackPlanner(map_a),
                           rate_hz=0.01, question_refresh_s=15.0, odom_stale_s=0.3)
        live.start()
        live.stop_loop()  # steps by hand only

        def steps() -> int:
            return sum(e.kind == "belief_summary" for e in r.store.events(live.id))

        _odom(zs, map_a, time.time())
        wait_for(lambda: r.bridge.robot("cop1") is not None, what="odometry")
        live.tick()
        assert steps() == 1 and live.log.cop_pose is not None
        time.sleep(0.4)  # past the 0.3 s staleness, on purpose
        live.tick()
        assert steps() == 1 and live.status_text == "paused" and STALE in live.holds
        _odom(zs, map_a, time.time() + 1.0)
        wait_for(lambda: live._odometry_problem(r.bridge.robot("cop1"), time.monotonic())
                 is None, what="fresh odometry")
        live.presence(False)  # lost as well: fresh odometry alone must not let a step run
        live.tick()
        assert steps() == 1 and STALE not in live.holds and LOST in live.holds
        live.presence(True)
        live.tick()
        assert steps() == 2 and live.status_text == "running"


@pytest.mark.parametrize(("stored", "runs_at"), [(5e-324, 0.01), (1e9, 50.0), (2.0, 2.0)])
def test_a_session_stored_with_an_absurd_rate_runs_at_a_sane_one(
        tmp_path: Path, map_a: Map, stored: float, runs_at: float) -> None:
    """Stored before the bound (5e-324 Hz killed its loop with an OverflowError)."""
    with EventStore(tmp_path / "s.sqlite") as store:
        rec = store.create_session("mapA", map_a.digest, Condition.PUSH_ONLY, stamp_s=0.0,
                                   params={"robot_id": "cop1", "rate_hz": stored})
        live = LiveSession(rec, map_a, store, None, FallbackPlanner(map_a), rate_hz=2.0,
                           question_refresh_s=15.0)
        assert live.rate_hz == runs_at
