"""A fake Nav2 robot for the tests (no tests here), as ``zenoh-bridge-ros2dds`` shows one.

It speaks only ROS 2 messages, serialised as CDR with ``rosbags`` directly (not through
``robot_agent.ros2_msgs``, the code under test), on the bridge's keys (``/cop1/odom`` ->
``cop1/odom``): ``nav_msgs/msg/Odometry`` at 10 Hz in the ``odom`` frame, a
``geometry_msgs/msg/PointStamped`` in the ``map`` frame whenever the target is in its viewcone,
a ``sensor_msgs/msg/CompressedImage`` now and then; it drives toward every
``geometry_msgs/msg/PoseStamped`` on ``goal_pose`` (through the ``nav_msgs/msg/Path`` on
``cnr/path`` of the same stamp, which may come before or after the goal: the two topics are not
ordered with each other), as Nav2 would. It moves with the simulator's unicycle so it never
crosses a wall.
"""

from __future__ import annotations

import io
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh
from PIL import Image
from rosbags.typesys import Stores, get_typestore

from maps.model import Map, Pose2D
from robot_agent.sim_world import CopSim, viewcone_sees

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types


def _stamp(t: float) -> Any:
    sec = math.floor(t)
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=min(999_999_999,
                                                               round((t - sec) * 1e9)))


def _header(t: float, frame: str) -> Any:
    return T["std_msgs/msg/Header"](stamp=_stamp(t), frame_id=frame)


def _stamp_of(msg: Any) -> tuple[int, int]:
    return msg.header.stamp.sec, msg.header.stamp.nanosec


def cdr(msg: Any) -> bytes:
    return bytes(TS.serialize_cdr(msg, msg.__msgtype__))


def odometry(t: float, x: float, y: float, yaw: float, v: float, omega: float,
             frame: str = "odom") -> Any:
    vec, cov = T["geometry_msgs/msg/Vector3"], np.zeros(36)
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                       w=math.cos(yaw / 2)))
    twist = T["geometry_msgs/msg/Twist"](linear=vec(x=v, y=0.0, z=0.0),
                                         angular=vec(x=0.0, y=0.0, z=omega))
    return T["nav_msgs/msg/Odometry"](
        header=_header(t, frame), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov.copy()))


def point(t: float, x: float, y: float, frame: str = "map") -> Any:
    return T["geometry_msgs/msg/PointStamped"](
        header=_header(t, frame), point=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0))


def jpeg(width: int = 64, height: int = 48) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (width, height), (30, 120, 200)).save(buf, format="JPEG")
    return buf.getvalue()


def image(t: float, data: bytes) -> Any:
    return T["sensor_msgs/msg/CompressedImage"](
        header=_header(t, "camera_link"), format="jpeg", data=np.frombuffer(data, np.uint8))


class FakeRos2Robot:
    """Runs on its own thread from :meth:`start` to :meth:`stop` on the given session."""

    def __init__(self, session: zenoh.Session, namespace: str, world: Map,
                 target: Callable[[], tuple[float, float] | None] = lambda: None,
                 start: Pose2D | None = None, rate_hz: float = 10.0) -> None:
        self.session, self.ns, self.world, self.target = session, namespace.strip("/"), world, \
            target
        self.sim = CopSim(world, start or world.cop_start)
        self.period = 1.0 / rate_hz
        self.goals: list[tuple[Any, float]] = []  # (PoseStamped, receive wall time)
        self.paths: list[Any] = []
        self._route_of: tuple[int, int] | None = None  # stamp of the goal driven to
        self.detections = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._entities: list[Any] = []

    def key(self, topic: str) -> str:
        return f"{self.ns}/{topic}"

    def start(self) -> FakeRos2Robot:
        s = self.session
        self._entities += [s.declare_subscriber(self.key("goal_pose"), self._on_goal),
                           s.declare_subscriber(self.key("cnr/path"), self._on_path)]
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        for e in self._entities:
            e.undeclare()

    def __enter__(self) -> FakeRos2Robot:
        return self.start()

    def __exit__(self, *_: object) -> None:
        self.stop()

    def _on_path(self, sample: zenoh.Sample) -> None:
        msg = TS.deserialize_cdr(sample.payload.to_bytes(), "nav_msgs/msg/Path")
        with self._lock:
            self.paths.append(msg)
            if self.goals and _stamp_of(msg) == self._route_of:  # the goal came first
                self._route(self.goals[-1][0], msg)

    def _on_goal(self, sample: zenoh.Sample) -> None:
        now = time.time()
        goal = TS.deserialize_cdr(sample.payload.to_bytes(), "geometry_msgs/msg/PoseStamped")
        with self._lock:
            self.goals.append((goal, now))
            self._route_of = _stamp_of(goal)
            path = next((p for p in reversed(self.paths) if _stamp_of(p) == self._route_of),
                        None)
            self._route(goal, path)

    def _route(self, goal: Any, path: Any | None) -> None:
        """Drive to ``goal``, through ``path`` when it ends there (caller holds the lock)."""
        gx, gy = goal.pose.position.x, goal.pose.position.y
        pts = [(gx, gy)]
        if path is not None and path.poses:
            last = path.poses[-1].pose.position
            if (last.x, last.y) == (gx, gy):
                pts = [(p.pose.position.x, p.pose.position.y) for p in path.poses]
        self.sim.set_waypoints(pts)

    def _run(self) -> None:
        tick = 0
        while not self._stop.wait(self.period):
            with self._lock:
                pose = self.sim.step(self.period)
                v, w = self.sim.v_mps, self.sim.omega_rps
            now = time.time()
            # The odom frame coincides with the map here (the adapter's identity transform).
            self.session.put(self.key("odom"), cdr(odometry(now, pose.x_m, pose.y_m,
                                                             pose.heading_rad, v, w)))
            tgt = self.target()
            if tgt is not None and viewcone_sees(self.world, pose, tgt):
                self.session.put(self.key("cnr/detection"), cdr(point(now, *tgt)))
                self.detections += 1
            if tick % 5 == 0:
                self.session.put(self.key("camera/image_raw/compressed"),
                                 cdr(image(now, jpeg())))
            tick += 1
