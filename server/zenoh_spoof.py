"""The spoofing attack of issue #15, as a reusable measurement (``spoof_accepted``).

An attacker session (anonymous, or authenticated as the wrong identity) publishes what an
intruder would: waypoints for a victim cop, its odometry, a detection, a robot frame, fake
robber truth, a camera frame, and holds the victim's liveliness token; it also subscribes to
``cnr/**`` to see what it can read. :func:`spoof_attack` counts how many of those spoofed
messages reached the server's session or the victim robot's session, and how many legitimate
messages the attacker read. With access control on, every count should be 0.

Absence cannot be polled for; so legitimate messages are sent on the same paths after the
spoofed ones, and once they have arrived (the paths work) a short settle window follows.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import zenoh

from robot_agent import wire
from robot_agent.zenoh_config import ZenohSettings

#: The stamp of every spoofed message: 1970, never a real sender's clock.
SPOOF_STAMP_S = 1.0
CHANNELS = ("waypoint", "odom", "detection", "robot_frame", "truth", "camera_frame", "alive")
_JPEG = b"\xff\xd8\xff\xe0" + bytes(16)  # enough for the frame envelope's JPEG check


@dataclass(frozen=True, slots=True)
class SpoofResult:
    """``accepted[channel]``: spoofed messages that reached the server or the robot;
    ``read``: legitimate messages the attacker received; ``connected``: whether the
    attacker's session got a transport to anyone at all."""

    connected: bool
    sent: dict[str, int]
    accepted: dict[str, int]
    read: int
    legit_delivered: dict[str, int] = field(default_factory=dict)

    @property
    def spoof_accepted(self) -> int:
        return sum(self.accepted.values())

    def as_dict(self) -> dict[str, Any]:
        return {"spoof_accepted": self.spoof_accepted, "connected": self.connected,
                "sent": self.sent, "accepted": self.accepted, "read": self.read,
                "legit_delivered": self.legit_delivered}


def _spoofs(site: str, victim: str, camera_id: str) -> dict[str, tuple[str, bytes]]:
    s, v = site, victim

    def frame(source: str) -> bytes:
        return wire.encode(wire.Frame(source_id=source, label="spoof", stamp_s=SPOOF_STAMP_S,
                                      width_px=8, height_px=8, jpeg=_JPEG))

    return {
        "waypoint": (wire.waypoint_key(s, v), wire.encode(wire.Waypoint(
            session_id="spoof", robot_id=v, stamp_s=SPOOF_STAMP_S, x_m=1.0, y_m=1.0))),
        "odom": (wire.odom_key(s, v), wire.encode(wire.Odometry(
            robot_id=v, stamp_s=SPOOF_STAMP_S, x_m=1.0, y_m=1.0, heading_rad=0.0, v_mps=0.0,
            omega_rps=0.0))),
        "detection": (wire.detection_key(s, v), wire.encode(wire.Detection(
            robot_id=v, stamp_s=SPOOF_STAMP_S, target_x_m=1.0, target_y_m=1.0,
            confidence=1.0))),
        "robot_frame": (wire.robot_frame_key(s, v), frame(v)),
        "truth": (wire.truth_key(s, v), wire.encode(wire.RobberTruth(
            robot_id=v, stamp_s=SPOOF_STAMP_S, x_m=1.0, y_m=1.0, heading_rad=0.0,
            v_mps=0.0))),
        "camera_frame": (wire.camera_frame_key(s, camera_id), frame(camera_id)),
    }


class _Tally:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.counts: Counter[str] = Counter()

    def add(self, name: str) -> None:
        with self.lock:
            self.counts[name] += 1

    def get(self, name: str) -> int:
        with self.lock:
            return self.counts[name]


def _open_attacker(attacker: ZenohSettings, connect_s: float) -> tuple[zenoh.Session | None,
                                                                        bool]:
    try:
        session = attacker.open()
    except zenoh.ZError:
        return None, False  # refused (a client that cannot authenticate fails to open)
    deadline = time.monotonic() + connect_s
    while time.monotonic() < deadline:
        if session.info.routers_zid() or session.info.peers_zid():
            return session, True
        time.sleep(0.05)  # a peer connects in the background: poll its transports
    return session, False


def spoof_attack(attacker: ZenohSettings, site: str, victim: str, *, server: zenoh.Session,
                 robot: zenoh.Session, camera_id: str = "study-camera", count: int = 5,
                 settle_s: float = 1.0, timeout_s: float = 10.0) -> SpoofResult:
    """Run the attack against a deployment and count what got through.

    ``server`` is the server's session (or one with the server's identity); ``robot`` a
    session with the victim cop's identity that holds no liveliness token of its own.
    ``RuntimeError`` if the legitimate messages do not arrive within ``timeout_s`` (then the
    deployment, not the attack, is broken and no count would mean anything)."""
    wire.validate_id(victim, "victim")
    spoofs = _spoofs(site, victim, camera_id)
    spoofed = {payload: name for name, (_, payload) in spoofs.items()}
    tally, legit = _Tally(), _Tally()
    alive_key = wire.liveliness_key(site, "robot", victim)

    def on_server(sample: zenoh.Sample) -> None:
        name = spoofed.get(sample.payload.to_bytes())
        if name is not None and name != "waypoint":
            tally.add(name)
        elif name is None and str(sample.key_expr) == wire.odom_key(site, victim):
            legit.add("odom")

    def on_robot(sample: zenoh.Sample) -> None:
        if spoofed.get(sample.payload.to_bytes()) == "waypoint":
            tally.add("waypoint")
        else:
            legit.add("waypoint")

    def on_alive(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            tally.add("alive")

    entities: list[Any] = [server.declare_subscriber(key, on_server)
                for name, (key, _) in spoofs.items() if name != "waypoint"]
    entities.append(robot.declare_subscriber(spoofs["waypoint"][0], on_robot))
    entities.append(server.liveliness().declare_subscriber(alive_key, on_alive))
    session, connected = _open_attacker(attacker, connect_s=min(2.0, timeout_s))
    sent: dict[str, int] = dict.fromkeys(CHANNELS, 0)
    read = _Tally()
    try:
        if session is not None:
            own = set(spoofed)
            entities.append(session.declare_subscriber(
                f"{wire.PREFIX}/**",
                lambda s: None if s.payload.to_bytes() in own else read.add("read")))
            entities.append(session.liveliness().declare_token(alive_key))
            sent["alive"] = 1
            for _ in range(count):
                for name, (key, payload) in spoofs.items():
                    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
                    sent[name] += 1
        # The legitimate paths, after the spoofs: robot -> server and server -> robot.
        for i in range(count):
            robot.put(wire.odom_key(site, victim), wire.encode(wire.Odometry(
                robot_id=victim, stamp_s=time.time(), x_m=float(i), y_m=0.0, heading_rad=0.0,
                v_mps=0.0, omega_rps=0.0)), congestion_control=zenoh.CongestionControl.BLOCK)
            server.put(wire.waypoint_key(site, victim), wire.encode(wire.Waypoint(
                session_id="legit", robot_id=victim, stamp_s=time.time(), x_m=float(i),
                y_m=0.0)), congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + timeout_s
        while legit.get("odom") < count or legit.get("waypoint") < count:
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"legitimate messages did not arrive within {timeout_s} s (odom "
                    f"{legit.get('odom')}/{count}, waypoint {legit.get('waypoint')}/{count}): "
                    "the deployment's own paths are broken")
            time.sleep(0.02)  # polling the counters the Zenoh callback threads update
        time.sleep(settle_s)  # a window for any spoof still in flight on another transport
    finally:
        for ent in reversed(entities):
            with contextlib.suppress(zenoh.ZError):
                ent.undeclare()
        if session is not None:
            session.close()
    return SpoofResult(connected=connected, sent=sent,
                       accepted={c: tally.get(c) for c in CHANNELS}, read=read.get("read"),
                       legit_delivered={"odom": legit.get("odom"),
                                        "waypoint": legit.get("waypoint")})
