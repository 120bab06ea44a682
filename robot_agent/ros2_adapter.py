"""A ROS 2 robot on Zenoh -> a cnr robot: the adapter between its topics and the wire contract.

ROS 2 reaches Zenoh through ``zenoh-bridge-ros2dds``, which carries each DDS topic as CDR on the
key named like the topic without its leading slash (``/cop1/odom`` -> ``cop1/odom``). The
adapter subscribes to the robot's topics there, converts them with :mod:`robot_agent.ros2_msgs`
and republishes them as the native messages on ``cnr/<site>/robot/<id>/...``, holding the
robot's liveliness token while it runs; each waypoint from the server goes back as a
``nav_msgs/msg/Path`` and a ``geometry_msgs/msg/PoseStamped`` (Nav2's ``goal_pose``). So the
server sees an ordinary robot and needs no change.

The adapter gets an open ``zenoh.Session`` (one per process, shared by all adapters of a config
file): it authenticates like any robot. zenoh-python runs each subscriber's callbacks on a thread
of its own, so the robot's topics are handled in no order relative to one another, and a
callback may still run after its subscriber is undeclared; the callbacks convert, publish and
count, never raise (bad messages are counted by reason in :attr:`stats`), and :meth:`stop`
waits for those in flight before it undeclares the publishers they use
(``zenoh_entities.Entities``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Self

import zenoh

from robot_agent import ros2_msgs as rm
from robot_agent import wire
from robot_agent.ros2_topics import Topics, bridge_key
from robot_agent.zenoh_entities import Entities

log = logging.getLogger(__name__)
class Ros2Adapter:
    """One ROS 2 robot <-> cnr robot ``robot_id`` at ``site``; a context manager."""

    def __init__(self, session: zenoh.Session, site: str, robot_id: str, namespace: str = "",
                 topics: Topics | None = None, frames: rm.Frames | None = None,
                 confidence: float = rm.DEFAULT_CONFIDENCE, frame_hz: float = 2.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.session, self.site = session, wire.validate_id(site, "site")
        self.id = wire.validate_id(robot_id, "robot id")
        self.namespace = namespace if namespace else f"/{robot_id}"
        self.topics, self.frames = topics or Topics(), frames or rm.Frames()
        if not 0.0 <= confidence <= 1.0:
            raise ValueError(f"confidence must be in [0, 1], got {confidence}")
        self.confidence, self.frame_hz, self.clock = confidence, frame_hz, clock
        t = self.topics
        self.keys = {name: bridge_key(self.namespace, getattr(t, name))
                     for name in ("odom", "goal", "path", "image", "detection")}
        self.stats = wire.WireStats()
        self.forwarded: Counter[str] = Counter()  # odom, detection, frame, goal
        self._lock = threading.Lock()
        self._last_odom: wire.Odometry | None = None
        self._last_frame_t = -float("inf")
        self._entities = Entities(session, f"ros2 {self.id}")

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Self:
        e, site, rid = self._entities, self.site, self.id
        e.open()
        # Same QoS as the contract: streams drop when congested, events and goals block.
        self._odom = e.publisher(wire.odom_key(site, rid), wire.JSON_ENCODING)
        self._det = e.publisher(wire.detection_key(site, rid), wire.JSON_ENCODING, reliable=True)
        self._frame = e.publisher(wire.robot_frame_key(site, rid), wire.FRAME_ENCODING)
        self._goal = e.publisher(self.keys["goal"], reliable=True)
        self._path = e.publisher(self.keys["path"], reliable=True)
        for name, handle in (("odom", self._on_odom), ("detection", self._on_detection),
                             ("image", self._on_image)):
            e.subscribe(self.keys[name], self._guard(handle))
        e.subscribe(wire.waypoint_key(site, rid), self._guard(self._on_waypoint))
        e.token(site, "robot", rid)
        return self

    def stop(self) -> None:
        self._entities.close()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    def describe(self) -> str:
        with self._lock:
            forwarded = dict(self.forwarded)
        return (f"ros2 {self.id} ({self.namespace}): forwarded {forwarded}, "
                f"rejected {self.stats.rejected}")

    # ------------------------------------------------------------------ callbacks
    def _guard(self, handle: Callable[[str, bytes], None]) -> Callable[[str, bytes], None]:
        def on_payload(key: str, payload: bytes) -> None:
            try:
                handle(key, payload)
            except wire.WireError as err:
                self.stats.reject(err)
            except Exception as err:  # a Zenoh callback must survive anything a peer sends
                log.exception("ros2 %s: handling %s failed", self.id, key)
                self.stats.reject(wire.WireError("internal", f"{key}: {type(err).__name__}"))
        return on_payload

    def _on_odom(self, key: str, payload: bytes) -> None:
        odom = rm.odometry_from_cdr(payload, self.id, self.frames, key)
        with self._lock:
            self._last_odom = odom
        self._odom.put(wire.encode(odom))
        self._count("odom")

    def _on_detection(self, key: str, payload: bytes) -> None:
        det = rm.detection_from_cdr(payload, self.id, self.frames, self.confidence, key)
        self._det.put(wire.encode(det))
        self._count("detection")

    def _on_image(self, key: str, payload: bytes) -> None:
        now = self.clock()
        with self._lock:
            # The contract's frames are about 2 Hz: a 30 Hz camera is thinned here, not
            # decoded and shipped to the server only to be overwritten.
            if self.frame_hz > 0 and now - self._last_frame_t < 1.0 / self.frame_hz:
                return
            pose = self._last_odom
        frame = rm.frame_from_cdr(payload, self.id, pose, key)
        with self._lock:
            self._last_frame_t = now
        self._frame.put(wire.encode(frame))
        self._count("frame")

    def _on_waypoint(self, key: str, payload: bytes) -> None:
        wp = wire.decode(key, payload)
        if not isinstance(wp, wire.Waypoint):
            raise wire.WireError("unknown_topic", f"{key}: expected a waypoint")
        with self._lock:
            start = self._last_odom
        # The path first, but the two are separate topics, ordered neither by zenoh-python
        # (a thread per subscriber) nor by DDS behind the bridge: both carry the waypoint's
        # stamp, by which a navigator pairs them.
        path, goal = rm.route_to_cdr(wp, self.frames, start)
        self._path.put(path)
        self._goal.put(goal)
        self._count("goal")

    def _count(self, what: str) -> None:
        self.stats.accept()
        with self._lock:
            self.forwarded[what] += 1
