"""Simulated agents over real Zenoh peers on loopback (multicast off, a free TCP port).

A "hub" session listens like the server would; the agents' session connects to it.
"""

from __future__ import annotations

import io
import json
import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh
from PIL import Image

from maps.model import Map
from robot_agent import wire
from robot_agent.nodes import CameraNode, CopNode, RobberNode
from robot_agent.zenoh_config import ZenohSettings

SITE = "test"
TIMEOUT_S = 10.0  # generous: a loaded 2-core machine; conditions usually hold in < 1 s


def wait_for(cond: Callable[[], bool], timeout_s: float = TIMEOUT_S, what: str = "") -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what or cond}")
        time.sleep(0.01)  # polling interval, not a guess at how long things take


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def matched_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher on ``key`` once a remote subscriber is known (a put before that is lost)."""
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    wait_for(lambda: pub.matching_status, what=f"a subscriber on {key}")
    return pub


class Collector:
    """Thread-safe list of (key, kind, payload, arrival time) from a Zenoh callback."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.items: list[tuple[str, zenoh.SampleKind, bytes, float]] = []

    def __call__(self, s: zenoh.Sample) -> None:
        with self.lock:
            self.items.append((str(s.key_expr), s.kind, s.payload.to_bytes(), time.monotonic()))

    def snapshot(self) -> list[tuple[str, zenoh.SampleKind, bytes, float]]:
        with self.lock:
            return list(self.items)

    def messages(self) -> list[wire.Message]:
        return [wire.decode(k, p) for k, kind, p, _ in self.snapshot()
                if kind == zenoh.SampleKind.PUT]


@pytest.fixture
def sessions() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    hub = ZenohSettings(listen=(endpoint,)).open()
    agent = ZenohSettings(connect=(endpoint,)).open()
    try:
        wait_for(lambda: bool(agent.info.peers_zid()), what="the agent peer to connect")
        yield hub, agent
    finally:
        agent.close()
        hub.close()


def test_cop_publishes_odometry_at_10_hz(
    sessions: tuple[zenoh.Session, zenoh.Session], map_a: Map
) -> None:
    hub, agent = sessions
    got = Collector()
    sub = hub.declare_subscriber(wire.robot_sub(SITE, "odom"), got)
    with CopNode(agent, SITE, "cop1", map_a, np.random.default_rng(0), frame_hz=0):
        wait_for(lambda: len(got.snapshot()) >= 1, what="first odometry")
        t0 = got.snapshot()[0][3]
        wait_for(lambda: got.snapshot()[-1][3] >= t0 + 2.0, what="2 s of odometry")
    sub.undeclare()
    in_window = [item for item in got.snapshot() if item[3] < t0 + 2.0]
    # 2 s at 10 Hz is 20 samples; the loop re-schedules rather than bursts after a stall, so a
    # loaded machine loses some: accept 14..22 (a wrong rate such as 5 or 20 Hz still fails).
    assert 14 <= len(in_window) <= 22, len(in_window)
    msgs = got.messages()
    assert all(isinstance(m, wire.Odometry) and m.robot_id == "cop1" for m in msgs)
    start = map_a.cop_start
    first = msgs[0]
    assert isinstance(first, wire.Odometry)
    assert (first.x_m, first.y_m) == pytest.approx((start.x_m, start.y_m), abs=1e-9)


def _latest_odom(got: Collector) -> wire.Odometry:
    msg = got.messages()[-1]
    assert isinstance(msg, wire.Odometry)
    return msg


def test_waypoint_makes_the_cop_move_toward_it(
    sessions: tuple[zenoh.Session, zenoh.Session], map_a: Map
) -> None:
    hub, agent = sessions
    got = Collector()
    hub.declare_subscriber(wire.odom_key(SITE, "cop1"), got)
    goal = (map_a.cop_start.x_m - 1.5, map_a.cop_start.y_m)  # 1.5 m ahead, same hallway
    with CopNode(agent, SITE, "cop1", map_a, np.random.default_rng(0), frame_hz=0) as cop:
        wait_for(lambda: len(got.snapshot()) >= 1, what="first odometry")
        wp = wire.Waypoint(session_id="s1", robot_id="cop1", stamp_s=time.time(),
                           x_m=goal[0], y_m=goal[1])
        matched_publisher(hub, wire.waypoint_key(SITE, "cop1")).put(wire.encode(wp))

        def close_to_goal() -> bool:
            o = _latest_odom(got)
            return math.dist((o.x_m, o.y_m), goal) < 0.5

        # 1 m at 0.3 m/s takes ~3.5 s of simulated driving.
        wait_for(close_to_goal, what="the cop to drive within 0.5 m of the waypoint")
        assert cop.waypoint == wp
        assert cop.stats.accepted >= 1
    assert any(m.v_mps > 0.1 for m in got.messages() if isinstance(m, wire.Odometry))


def test_robber_in_view_produces_a_detection(
    sessions: tuple[zenoh.Session, zenoh.Session], map_a: Map
) -> None:
    hub, agent = sessions
    dets, truths = Collector(), Collector()
    hub.declare_subscriber(wire.robot_sub(SITE, "detection"), dets)
    hub.declare_subscriber(wire.robot_sub(SITE, "truth"), truths)
    s = map_a.cop_start  # facing west along the hallway
    robber_xy = (s.x_m + 0.8 * math.cos(s.heading_rad), s.y_m + 0.8 * math.sin(s.heading_rad))
    cop = CopNode(agent, SITE, "cop1", map_a, np.random.default_rng(1), frame_hz=0)
    robber = RobberNode(agent, SITE, "robber1", map_a, np.random.default_rng(2),
                        start_xy=robber_xy, speed_mps=0.01)  # 1 cm/s: stays in view
    with cop, robber:
        wait_for(lambda: len(dets.snapshot()) >= 3, what="detections")
    det = dets.messages()[0]
    assert isinstance(det, wire.Detection) and det.robot_id == "cop1"
    # Detections are the truth plus N(0, 0.05^2) noise per axis: 0.3 m is 6 sigma.
    assert math.dist((det.target_x_m, det.target_y_m), robber_xy) < 0.3
    assert 0.5 <= det.confidence <= 1.0
    assert all(isinstance(m, wire.RobberTruth) for m in truths.messages())


def test_robber_out_of_view_produces_no_detection(
    sessions: tuple[zenoh.Session, zenoh.Session], map_a: Map
) -> None:
    hub, agent = sessions
    dets = Collector()
    hub.declare_subscriber(wire.robot_sub(SITE, "detection"), dets)
    cop = CopNode(agent, SITE, "cop1", map_a, np.random.default_rng(1), frame_hz=0)
    robber = RobberNode(agent, SITE, "robber1", map_a, np.random.default_rng(2),
                        start_xy=(-2.0, -1.5), speed_mps=0.01)  # in the study
    with cop, robber:
        wait_for(lambda: len(cop.fresh_robbers()) >= 1, what="the cop to hear the robber")
        ticks = cop.ticks
        wait_for(lambda: cop.ticks >= ticks + 10, what="ten more cop steps")
    assert dets.snapshot() == []
    assert cop.detections == 0


def test_malformed_waypoints_are_counted_and_the_cop_keeps_running(
    sessions: tuple[zenoh.Session, zenoh.Session], map_a: Map
) -> None:
    hub, agent = sessions
    key = wire.waypoint_key(SITE, "cop1")
    good = wire.Waypoint(session_id="s1", robot_id="cop1", stamp_s=1.0, x_m=3.0, y_m=0.25)
    good_json = wire.encode(good)
    bad = [
        b"\x00\x01 not json",
        b"[]",
        good_json.replace(b'"schema_version":1', b'"schema_version":7'),
        good_json.replace(b'"x_m":3.0', b'"x_m":"3"'),
        good_json.replace(b'"robot_id":"cop1"', b'"robot_id":"cop2"'),
        good_json[:-1] + b',"speed":1}',
    ]
    with CopNode(agent, SITE, "cop1", map_a, np.random.default_rng(0), frame_hz=0) as cop:
        pub = matched_publisher(hub, key)
        for payload in bad:
            pub.put(payload)
        wait_for(lambda: cop.stats.rejected_total == len(bad), what="all rejects counted")
        assert cop.stats.rejected == {"bad_json": 2, "bad_version": 1, "schema": 2,
                                      "id_mismatch": 1}
        ticks = cop.ticks
        wait_for(lambda: cop.ticks >= ticks + 5, what="the loop to keep stepping")
        assert cop.running and cop.tick_errors == 0
        assert cop.waypoint is None  # nothing bad was followed
        pub.put(good_json)
        wait_for(lambda: cop.waypoint == good, what="a good waypoint after the bad ones")


def test_liveliness_token_appears_and_is_deleted_on_stop(
    sessions: tuple[zenoh.Session, zenoh.Session], map_a: Map
) -> None:
    hub, agent = sessions
    alive = Collector()
    hub.liveliness().declare_subscriber(wire.liveliness_sub(SITE), alive, history=True)
    key = wire.liveliness_key(SITE, "robot", "robber1")

    def kinds() -> list[zenoh.SampleKind]:
        return [kind for k, kind, _, _ in alive.snapshot() if k == key]

    robber = RobberNode(agent, SITE, "robber1", map_a, np.random.default_rng(0))
    robber.start()
    try:
        wait_for(lambda: kinds() == [zenoh.SampleKind.PUT], what="the token")
    finally:
        robber.stop()
    wait_for(lambda: kinds() == [zenoh.SampleKind.PUT, zenoh.SampleKind.DELETE],
             what="the token's DELETE")
    assert not robber.running


def _red_pixels(jpeg: bytes) -> int:
    rgb = np.asarray(Image.open(io.BytesIO(jpeg)).convert("RGB")).astype(int)
    # The robber is (220, 20, 20); JPEG shifts colours by tens of levels, so a wide box that
    # still excludes the map's "brown" furniture (165, 42, 42).
    return int(np.sum((rgb[..., 0] > 190) & (rgb[..., 1] < 70) & (rgb[..., 2] < 70)))


def test_camera_frames_are_jpegs_of_the_expected_size_with_the_robber_drawn(
    sessions: tuple[zenoh.Session, zenoh.Session], map_a: Map
) -> None:
    hub, agent = sessions
    frames = Collector()
    hub.declare_subscriber(wire.camera_frames_sub(SITE), frames)
    cam = next(c for c in map_a.cameras if c.room == "study")
    cid = wire.camera_id_for(cam.name)
    camera = CameraNode(agent, SITE, map_a, [cid], rate_hz=5.0, size=(160, 120))
    with camera:
        wait_for(lambda: len(frames.snapshot()) >= 1, what="a frame without robber")
        robber = RobberNode(agent, SITE, "robber1", map_a, np.random.default_rng(0),
                            start_xy=map_a.room("study").centroid_xy, speed_mps=0.01)
        with robber:
            wait_for(lambda: any(_red_pixels(f.jpeg) > 20 for f in frames.messages()
                                 if isinstance(f, wire.Frame)), what="a frame with the robber")
    msgs = frames.messages()
    assert all(isinstance(f, wire.Frame) for f in msgs)
    first = msgs[0]
    assert isinstance(first, wire.Frame)
    assert first.source_id == cid and first.label == cam.name
    img = Image.open(io.BytesIO(first.jpeg))
    assert img.format == "JPEG" and img.size == (160, 120)
    assert (first.width_px, first.height_px) == (160, 120)
    assert _red_pixels(first.jpeg) == 0  # no robber yet: nothing red in the room


def test_cop_forward_camera_frames_decode(
    sessions: tuple[zenoh.Session, zenoh.Session], map_a: Map
) -> None:
    hub, agent = sessions
    frames = Collector()
    hub.declare_subscriber(wire.robot_sub(SITE, "frame"), frames)
    with CopNode(agent, SITE, "cop1", map_a, np.random.default_rng(0), frame_hz=5.0):
        wait_for(lambda: len(frames.snapshot()) >= 2, what="two cop frames")
    f = frames.messages()[0]
    assert isinstance(f, wire.Frame) and f.source_id == "cop1"
    assert Image.open(io.BytesIO(f.jpeg)).size == (480, 360) == (f.width_px, f.height_px)
    assert f.pose_x_m == pytest.approx(map_a.cop_start.x_m, abs=0.05)


def test_usrpwd_auth_admits_the_right_password_only(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    users = tmp_path / "users.txt"
    users.write_text("robot:secret\n")
    hub = ZenohSettings(listen=(endpoint,), usrpwd_dictionary_file=users).open()
    # The wrong password tries first, so it has had at least as long as the right one.
    bad = ZenohSettings(connect=(endpoint,), username="robot", password="wrong").open()
    good = ZenohSettings(connect=(endpoint,), username="robot", password="secret").open()
    try:
        wait_for(lambda: bool(good.info.peers_zid()), what="the right password to connect")
        assert bad.info.peers_zid() == []
        assert len(hub.info.peers_zid()) == 1
    finally:
        for s in (good, bad, hub):
            s.close()


def test_zenoh_settings_default_to_loopback_peers_and_refuse_bad_values() -> None:
    entries = ZenohSettings().as_json5()
    assert entries["mode"] == "peer"
    assert entries["scouting/multicast/enabled"] is False
    assert entries["listen/endpoints"] == ["tcp/127.0.0.1:0"]
    conf = ZenohSettings.agent_default().to_config()
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    tls = ZenohSettings(mode="client", connect=("tls/robots.example:7447",),
                        tls_root_ca=Path("ca.pem")).as_json5()
    assert tls["transport/link/tls/root_ca_certificate"] == "ca.pem"
    with pytest.raises(ValueError, match="connect"):
        ZenohSettings(connect=("127.0.0.1:7447",))
    with pytest.raises(ValueError, match="client"):
        ZenohSettings(mode="client")
    with pytest.raises(ValueError, match="password"):
        ZenohSettings(username="robot")
    with pytest.raises(ValueError, match="mode"):
        ZenohSettings(mode="broker")  # type: ignore[arg-type]
