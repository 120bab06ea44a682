"""robot_agent/ros2_adapter.py over real Zenoh on loopback: a fake Nav2 robot (CDR only, in
zenoh-bridge-ros2dds' key layout) behind the adapter, and a real server that sees it as an
ordinary robot, through a session to a confirmed capture."""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import ros2_fake_robot as fake
import zenoh
from fastapi.testclient import TestClient
from test_server_support import EX_H, OP_H, OP_ID, free_port, settings, wait_for

from maps.model import Map
from robot_agent import ros2_msgs as rm
from robot_agent import wire
from robot_agent.nodes import RobberNode
from robot_agent.ros2_adapter import Ros2Adapter
from robot_agent.ros2_topics import Topics, bridge_key
from robot_agent.zenoh_config import ZenohSettings
from server.app import create_app


@pytest.fixture
def pair() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """(adapter side, robot side): the robot's session connects to the adapter's listener."""
    port = free_port()
    with ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",)).open() as a, \
            ZenohSettings.agent_default(f"tcp/127.0.0.1:{port}").open() as r:
        yield a, r


class Inbox:
    """Native cnr messages seen on the adapter's side, decoded by the real contract."""

    def __init__(self, session: zenoh.Session) -> None:
        self.msgs: list[wire.Message] = []
        self.alive: list[str] = []
        self.sub = session.declare_subscriber("cnr/lab/robot/*/*", self._on)
        self.live = session.liveliness().declare_subscriber(
            wire.liveliness_sub("lab"), lambda s: self.alive.append(str(s.key_expr)),
            history=True)

    def _on(self, s: zenoh.Sample) -> None:
        if not str(s.key_expr).endswith("/waypoint"):
            self.msgs.append(wire.decode(str(s.key_expr), s.payload.to_bytes()))

    def of(self, kind: type) -> list[Any]:
        return [m for m in self.msgs if isinstance(m, kind)]


def test_bridge_keys_follow_the_ros2dds_layout() -> None:
    assert bridge_key("/cop1", "odom") == "cop1/odom"
    assert bridge_key("/cop1/", "cnr/path") == "cop1/cnr/path"
    assert bridge_key("/cop1", "/tb4/odom") == "tb4/odom"  # absolute names ignore the namespace
    with pytest.raises(ValueError, match=r"topic 'od\*m'"):
        bridge_key("/cop1", "od*m")


def test_adapter_forwards_rejects_and_keeps_running(
        pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    a, r = pair
    inbox = Inbox(a)
    with Ros2Adapter(a, "lab", "cop1", "/cop1", frame_hz=0.0) as ad:
        wait_for(lambda: "cnr/lab/robot/cop1/alive" in inbox.alive, what="liveliness token")
        # The token says the adapter runs, not that r has learnt of its subscribers yet: puts
        # before that go nowhere. Warm up until one odometry is through, then count afresh.
        warm = fake.cdr(fake.odometry(49.0, 0.5, 0.5, 0.0, 0.0, 0.0))
        wait_for(lambda: r.put("cop1/odom", warm) or ad.forwarded["odom"] > 0,
                 what="the adapter's subscribers reachable", poll_s=0.1)
        wait_for(lambda: inbox.of(wire.Odometry), what="the warm-up odometry forwarded")
        good = fake.cdr(fake.odometry(50.0, 1.0, 2.0, 0.3, 0.1, 0.0))
        bad = [
            ("cop1/odom", good[:-9]),  # truncated
            ("cop1/odom", fake.cdr(fake.point(1.0, 1.0, 1.0))),  # a wrong type
            ("cop1/cnr/detection", fake.cdr(fake.image(1.0, fake.jpeg()))),  # a wrong type
            ("cop1/odom", fake.cdr(fake.odometry(1.0, math.nan, 2.0, 0.0, 0.0, 0.0))),
            ("cop1/odom", fake.cdr(fake.odometry(1.0, 1.0, 2.0, 0.0, 0.0, 0.0,
                                                 frame="base_link"))),
        ]
        for key, payload in bad:
            r.put(key, payload)
        wait_for(lambda: ad.stats.rejected_total == len(bad), what="rejections")
        assert ad.stats.rejected == {"bad_cdr": 2, "wrong_type": 1, "non_finite": 1,
                                     "bad_frame_id": 1}
        r.put("cop1/odom", good)
        # Each topic has its own callback thread: the frame is posed at the good odometry
        # only once that is through (warm-up odometry may still trickle in meanwhile).
        (o,) = wait_for(lambda: [m for m in inbox.of(wire.Odometry) if m.stamp_s == 50.0],
                        what="the good odometry forwarded")
        r.put("cop1/cnr/detection", fake.cdr(fake.point(51.0, 3.0, 4.0)))
        r.put("cop1/camera/image_raw/compressed", fake.cdr(fake.image(52.0, fake.jpeg())))

        def latest() -> list[Any] | None:
            found = [inbox.of(wire.Detection), inbox.of(wire.Frame)]
            return found if all(found) else None

        (d,), (f,) = wait_for(latest, what="detection and frame forwarded")
        assert (o.x_m, o.y_m, o.stamp_s, o.v_mps) == (1.0, 2.0, 50.0, 0.1)
        assert (d.target_x_m, d.target_y_m, d.confidence) == (3.0, 4.0, 1.0)
        assert (f.source_id, f.width_px, f.pose_x_m) == ("cop1", 64, 1.0)
        assert (ad.forwarded["detection"], ad.forwarded["frame"]) == (1, 1)
        assert ad.forwarded["odom"] >= 2  # the warm-up and the good one
    wait_for(lambda: inbox.alive.count("cnr/lab/robot/cop1/alive") == 2, what="token deleted")


def test_stop_while_the_robot_streams(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    """zenoh-python runs each subscriber's callbacks on a thread of its own, and runs those
    already queued after the subscriber is undeclared: stop() must neither fail on a publisher
    a callback is using ("Already borrowed") nor leave callbacks that put on undeclared ones."""
    a, r = pair
    odom = fake.cdr(fake.odometry(1.0, 1.0, 2.0, 0.0, 0.0, 0.0))
    done = threading.Event()

    def stream() -> None:  # as fast as it can, still sending while the adapter stops
        while not done.is_set():
            r.put("cop1/odom", odom)

    streamer = threading.Thread(target=stream, daemon=True)
    streamer.start()
    stopped: list[tuple[Ros2Adapter, int]] = []
    try:
        for _ in range(20):
            ad = Ros2Adapter(a, "lab", "cop1", "/cop1", frame_hz=0.0).start()
            wait_for(lambda ad=ad: ad.forwarded["odom"] > 30, what="odometry streaming through")
            ad.stop()
            stopped.append((ad, ad.forwarded["odom"]))
    finally:
        done.set()
        streamer.join(timeout=5)
    for ad, n in stopped:  # nothing handled after stop() returned, nothing failed
        assert (ad.forwarded["odom"], ad.stats.rejected) == (n, {})


def test_waypoint_becomes_path_then_goal(pair: tuple[zenoh.Session, zenoh.Session]) -> None:
    a, r = pair
    got: list[tuple[str, bytes]] = []
    r.declare_subscriber("tb/**", lambda s: got.append((str(s.key_expr),
                                                         s.payload.to_bytes())))
    topics = Topics(goal="/tb/navigate/goal", path="/tb/plan")  # names overridable
    with Ros2Adapter(a, "lab", "cop1", "/cop1", topics=topics):
        wp = wire.Waypoint(session_id="s1", robot_id="cop1", stamp_s=3.5, x_m=2.0, y_m=1.0,
                           path=[(1.0, 1.0)])
        wait_for(lambda: _put_until(r, wp, got), what="goal on the overridden topic")
        r.put(wire.waypoint_key("lab", "cop1"), b"{not json")
    keys = [k for k, _ in got]
    assert keys[:2] == ["tb/plan", "tb/navigate/goal"]
    goal = rm.typestore().deserialize_cdr(dict(got)["tb/navigate/goal"], rm.POSE_STAMPED)
    assert (goal.pose.position.x, goal.pose.position.y, goal.header.frame_id) == (2.0, 1.0, "map")


def _put_until(r: zenoh.Session, wp: wire.Waypoint, got: list[tuple[str, bytes]]) -> bool:
    # The adapter's subscriber may not have reached the robot's session yet: resend.
    if not got:
        r.put(wire.waypoint_key("lab", "cop1"), wire.encode(wp))
    return len(got) >= 2


# ------------------------------------------------------------------------------ end to end

def _operator_step(c: TestClient, sid: str, world: Map, robber: RobberNode) -> bool:
    """Answer open questions truthfully, judge detections by the truth; True once captured."""
    p = robber.sim.pose
    for q in c.get(f"/api/sessions/{sid}/questions", headers=OP_H).json():
        room = q["text"].removeprefix("Is the robber inside the ").removesuffix("?")
        c.post(f"/api/sessions/{sid}/questions/{q['id']}/answer", headers=OP_H,
               json={"answer": "yes" if room == world.room_at(p.x_m, p.y_m) else "no"})
    for d in c.get(f"/api/sessions/{sid}/detections", headers=OP_H).json():
        near = math.hypot(d["x_m"] - p.x_m, d["y_m"] - p.y_m) < 0.5
        r = c.post(f"/api/sessions/{sid}/detections/{d['seq']}/"
                   f"{'confirm' if near else 'reject'}", headers=OP_H)
        if r.status_code == 200 and r.json()["captured"]:
            return True
    return False


@pytest.mark.slow
def test_nav2_robot_behind_the_bridge_runs_to_capture(tmp_path: Path, map_a: Map) -> None:
    sport, aport = free_port(), free_port()
    app = create_app(settings(tmp_path, sport, policy_rate_hz=4.0, question_refresh_s=2.0))
    server = f"tcp/127.0.0.1:{sport}"
    with TestClient(app) as c, \
            ZenohSettings(listen=(f"tcp/127.0.0.1:{aport}",), connect=(server,)).open() as a, \
            ZenohSettings.agent_default(f"tcp/127.0.0.1:{aport}").open() as r, \
            ZenohSettings.agent_default(server).open() as sim:
        robber = RobberNode(sim, "lab", "robber1", map_a, np.random.default_rng(1),
                            start_xy=(3.3, 2.2), speed_mps=0.02)
        robot = fake.FakeRos2Robot(r, "/cop1", map_a,
                                   target=lambda: (robber.sim.pose.x_m, robber.sim.pose.y_m))
        with robber, robot, Ros2Adapter(a, "lab", "cop1", "/cop1") as ad:
            wait_for(lambda: any(x.id == "cop1" and x.alive and x.odom
                                 for x in app.state.bridge.agents()), what="cop1 online")
            sid = c.post("/api/sessions", json={"map": "mapA", "condition": "both",
                                                "robot_id": "cop1", "operators": [OP_ID]},
                         headers=EX_H).json()["id"]
            assert c.post(f"/api/sessions/{sid}/start", headers=EX_H).status_code == 200
            # 15-20 s on an idle machine; a loaded one (2 cores shared with other tests) has
            # taken over 60 s, the robot driving through the adapter at each step's pace.
            wait_for(lambda: _operator_step(c, sid, map_a, robber), timeout_s=150.0,
                     what="capture", poll_s=0.3)
            assert ad.stats.rejected == {}
            assert robot.detections > 0 and ad.forwarded["frame"] > 0
        s = c.get(f"/api/sessions/{sid}", headers=OP_H).json()
        events = c.get(f"/api/sessions/{sid}/events", headers=OP_H).json()
    assert s["status"] == "captured"
    assert robot.goals, "the robot never got a goal"
    logged = [e["payload"] for e in events if e["kind"] == "waypoint"]
    for goal, _ in robot.goals:  # every goal: a valid PoseStamped in the map frame
        assert goal.header.frame_id == "map"
        q = goal.pose.orientation
        assert q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w == pytest.approx(1.0)
        assert any((w["x_m"], w["y_m"]) == (goal.pose.position.x, goal.pose.position.y)
                   for w in logged)
    odom = [e["payload"] for e in events if e["kind"] == "odometry"]
    assert odom and all(o["robot_id"] == "cop1" for o in odom)


@pytest.mark.slow
def test_bench_service_reports_the_adapter_latency_beside_the_native_one() -> None:
    from cnr.bench.service import run

    out = run(1, 3.0)
    native, ros2 = out["odom_to_waypoint"], out["ros2_odom_to_goal"]
    assert native["n"] > 0 and ros2["n"] > 0, out
    # Under a second even on a loaded 2-core machine: the step runs at 2 Hz.
    assert 0.0 < ros2["p50_ms"] <= ros2["p99_ms"] < 1000.0


def test_camera_frames_are_thinned_to_frame_hz(pair: tuple[zenoh.Session,
                                                         zenoh.Session]) -> None:
    a, r = pair
    inbox = Inbox(a)
    now = [100.0]
    looked: list[float] = []  # the adapter reads the clock once per image, in arrival order

    def clock() -> float:
        looked.append(now[0])
        return now[0]

    robot_saw: list[str] = []
    r.liveliness().declare_subscriber("cnr/lab/robot/cop1/alive",
                                      lambda s: robot_saw.append(str(s.kind)), history=True)
    with Ros2Adapter(a, "lab", "cop1", "/cop1", frame_hz=2.0, clock=clock) as ad:
        # The adapter declares its token after its subscribers, and a session learns another's
        # declarations in order: once the robot's side sees the token, no put of it is lost.
        wait_for(lambda: robot_saw, what="the adapter's token at the robot's side")
        image = fake.cdr(fake.image(1.0, fake.jpeg()))
        for _ in range(3):  # a 30 Hz camera: within half a second, one frame goes on
            r.put("cop1/camera/image_raw/compressed", image)
        # Images are handled in order, one thread per topic: the third clock reading comes
        # after the first two images are done with, and the third is judged by it.
        wait_for(lambda: len(looked) == 3, what="the three images handled")
        assert ad.forwarded["frame"] == 1
        now[0] += 0.5
        r.put("cop1/camera/image_raw/compressed", image)
        wait_for(lambda: ad.forwarded["frame"] == 2, what="the next frame half a second on")
    wait_for(lambda: len(inbox.of(wire.Frame)) == 2, what="two frames at the server side")
    assert ad.stats.rejected == {}
