"""The server's side of the Zenoh wire contract (``robot_agent/wire.py``).

One Zenoh session for the whole server. Subscribers decode every sample through
:class:`robot_agent.wire.WireStats` (malformed or unknown messages are counted and logged, never
raised), keep the latest pose and frame of each agent, and tell listeners about detections and
presence changes (liveliness tokens). Odometry also passes :class:`server.odom_gate.OdomGate`
(map bounds, stamps, speed): refusals are counted in ``odom_stats``. Zenoh callbacks run on
Zenoh's threads: they only update state under a lock and call listeners, which must be quick
and thread-safe.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from robot_agent import wire
from robot_agent.zenoh_config import ZenohSettings
from server.odom_gate import Bounds, OdomGate, OdomLimits

log = logging.getLogger(__name__)
PresenceListener = Callable[[str, str, bool], None]  # (kind, id, alive)
DetectionListener = Callable[[wire.Detection], None]
TruthListener = Callable[[wire.RobberTruth], None]
BoundsOf = Callable[[str], Bounds | None]  # robot id -> the map it drives in, if known


@dataclass
class AgentState:
    id: str
    kind: str  # robot | camera
    role: str  # cop | robber | camera | unknown
    alive: bool = False
    odom: wire.Odometry | None = None
    odom_rx_s: float | None = None  # wall time the last odometry arrived
    odom_rx_mono: float | None = None  # the same on the monotonic clock (staleness)


@dataclass(frozen=True, slots=True)
class FrameEntry:
    frame: wire.Frame
    rx_s: float


#: Limits on what unauthenticated senders can make the server hold: agents tracked per site
#: (robots and cameras; more ids are counted as ``too_many_agents`` and ignored), and the size
#: of one camera frame sample (``frame_too_large``; a 640x480 JPEG is ~50 kB).
MAX_AGENTS = 256
MAX_FRAME_BYTES = 2 * 1024 * 1024


class ZenohBridge:
    """Open with :meth:`start`, close with :meth:`close`; everything else is thread-safe."""

    def __init__(self, settings: ZenohSettings, site: str,
                 odom_limits: OdomLimits | None = None, *, max_agents: int = MAX_AGENTS,
                 max_frame_bytes: int = MAX_FRAME_BYTES) -> None:
        self.settings, self.site = settings, wire.validate_id(site, "site")
        self.max_agents, self.max_frame_bytes = max_agents, max_frame_bytes
        self.stats = wire.WireStats()
        #: Odometry that decoded: accepted by the gate, or rejected by reason.
        self.odom_stats = wire.WireStats()
        self.odom_gate = OdomGate(odom_limits)
        self._bounds_of: BoundsOf = lambda _robot_id: None
        self.session: zenoh.Session | None = None
        self._lock = threading.Lock()
        self._agents: dict[tuple[str, str], AgentState] = {}
        self._frames: dict[str, FrameEntry] = {}
        self._truth: dict[str, wire.RobberTruth] = {}
        self._entities: list[Any] = []
        self._presence: list[PresenceListener] = []
        self._detection: list[DetectionListener] = []
        self._odom_listeners: list[Callable[[wire.Odometry], None]] = []
        self._truth_listeners: list[TruthListener] = []
        self.error: str | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> ZenohBridge:
        self.session = self.settings.open()
        s, site = self.session, self.site
        for topic in ("odom", "detection", "frame", "truth"):
            self._entities.append(s.declare_subscriber(wire.robot_sub(site, topic),
                                                       self._on_sample))
        self._entities.append(s.declare_subscriber(wire.camera_frames_sub(site),
                                                   self._on_sample))
        # Everything else under the site too, so unknown topics are counted, not ignored.
        self._entities.append(s.declare_subscriber(f"{wire.PREFIX}/{site}/**",
                                                   self._on_other))
        self._entities.append(s.liveliness().declare_subscriber(
            wire.liveliness_sub(site), self._on_liveliness, history=True))
        return self

    def close(self) -> None:
        for ent in reversed(self._entities):
            try:
                ent.undeclare()
            except zenoh.ZError:
                pass
        self._entities.clear()
        if self.session is not None:
            self.session.close()
            self.session = None

    def on_presence(self, fn: PresenceListener) -> None:
        self._presence.append(fn)

    def on_detection(self, fn: DetectionListener) -> None:
        self._detection.append(fn)

    def on_odometry(self, fn: Callable[[wire.Odometry], None]) -> None:
        self._odom_listeners.append(fn)

    def set_odom_bounds(self, fn: BoundsOf) -> None:
        """``fn(robot_id)``: the bounds odometry of that robot must fall in (None: no check)."""
        self._bounds_of = fn

    def on_truth(self, fn: TruthListener) -> None:
        """Call ``fn`` with every robber truth message (experimenters' views only)."""
        self._truth_listeners.append(fn)

    # ------------------------------------------------------------------ callbacks
    def _agent(self, kind: str, ident: str) -> AgentState:
        """The agent's state (caller holds the lock); WireError past ``max_agents``."""
        a = self._agents.get((kind, ident))
        if a is None:
            if len(self._agents) >= self.max_agents:
                raise wire.WireError("too_many_agents", f"{kind} {ident!r}: the site already "
                                     f"has {self.max_agents} agents")
            a = AgentState(ident, kind, "camera" if kind == "camera" else "unknown")
            self._agents[(kind, ident)] = a
        return a

    def _on_other(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        parts = key.split("/")
        known = {"odom", "detection", "frame", "truth", "waypoint", "alive"}
        if len(parts) == 5 and parts[2] in wire.KINDS and parts[4] in known:
            return  # handled by the specific subscribers (or our own waypoints)
        try:
            wire.parse_key(key)
            self.stats.reject(wire.WireError("unknown_topic", key))
        except wire.WireError as err:
            self.stats.reject(err)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        key = str(sample.key_expr)
        if len(sample.payload) > self.max_frame_bytes:  # before copying or decoding it
            self.stats.reject(wire.WireError("frame_too_large", f"{key}: {len(sample.payload)} "
                                             f"bytes > {self.max_frame_bytes}"))
            return
        msg = self.stats.decode(key, sample.payload.to_bytes())
        if msg is None:
            return
        now = time.time()
        try:
            self._handle(key, msg, now)
        except wire.WireError as err:
            self.stats.reject(err)
        except Exception:  # a listener bug must not kill Zenoh's callback thread
            log.exception("handling %s failed", key)

    def _handle(self, key: str, msg: wire.Message, now: float) -> None:
        if isinstance(msg, wire.Odometry):
            bounds = self._bounds_of(msg.robot_id)
            with self._lock:
                try:
                    self.odom_gate.check(msg, bounds)
                except wire.WireError as err:
                    self.odom_stats.reject(err)
                    return
                self.odom_stats.accept()
                a = self._agent("robot", msg.robot_id)
                a.role, a.odom, a.odom_rx_s = "cop", msg, now
                a.odom_rx_mono = time.monotonic()
            for fn in self._odom_listeners:
                fn(msg)
        elif isinstance(msg, wire.Detection):
            for det in self._detection:
                det(msg)
        elif isinstance(msg, wire.Frame):
            kind = wire.parse_key(key).kind
            fid = msg.source_id if kind == "camera" else f"cop:{msg.source_id}"
            with self._lock:
                self._frames[fid] = FrameEntry(msg, now)
        elif isinstance(msg, wire.RobberTruth):
            with self._lock:
                self._agent("robot", msg.robot_id).role = "robber"
                self._truth[msg.robot_id] = msg  # the latest per robber of this site
            for on_truth in self._truth_listeners:
                on_truth(msg)

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        try:
            info = wire.parse_key(str(sample.key_expr))
        except wire.WireError as err:
            self.stats.reject(err)
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        try:
            with self._lock:
                a = self._agent(info.kind, info.id)
                changed = a.alive != alive
                a.alive = alive
                if changed and info.kind == "robot":
                    self.odom_gate.reset(info.id)  # a robot that comes back may have been moved
        except wire.WireError as err:
            self.stats.reject(err)
            return
        if changed:
            log.info("%s %s is %s", info.kind, info.id, "alive" if alive else "lost")
            for fn in self._presence:
                try:
                    fn(info.kind, info.id, alive)
                except Exception:
                    log.exception("presence listener failed")

    # ------------------------------------------------------------------ queries
    def robot(self, robot_id: str) -> AgentState | None:
        with self._lock:
            a = self._agents.get(("robot", robot_id))
            return None if a is None else AgentState(**a.__dict__)

    def agents(self) -> list[AgentState]:
        with self._lock:
            return [AgentState(**a.__dict__) for a in self._agents.values()]

    def frame(self, source_id: str) -> FrameEntry | None:
        with self._lock:
            return self._frames.get(source_id)

    def truth(self) -> dict[str, wire.RobberTruth]:
        with self._lock:
            return dict(self._truth)

    def publish_waypoint(self, wp: wire.Waypoint) -> None:
        if self.session is None:
            return
        self.session.put(wire.waypoint_key(self.site, wp.robot_id), wire.encode(wp),
                         encoding=zenoh.Encoding(wire.JSON_ENCODING),
                         congestion_control=zenoh.CongestionControl.BLOCK)
