"""ROS 2 messages <-> the cnr wire contract (``robot_agent/wire.py``), as CDR.

Serialisation is ``rosbags``' (pure Python, ships the standard ROS 2 message types), so
neither running nor testing needs a ROS installation. Everything here is pure: bytes in,
:mod:`robot_agent.wire` models out, and back. Bad input raises :class:`wire.WireError` with a
reason the adapter counts:

- ``bad_cdr``: not CDR, or too short (truncated, or a smaller message type on this topic);
  ``wrong_type``: decodes with bytes left over (a larger message type on this topic);
- ``non_finite``: NaN or infinity in a field used; ``bad_quaternion``: zero-length orientation;
- ``bad_frame_id``: ``header.frame_id`` is neither the map frame nor the odometry frame;
- ``bad_image``: a ``CompressedImage`` that is not a JPEG.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from functools import cache
from typing import Any, Final

import numpy as np
from PIL import Image, UnidentifiedImageError
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore

from robot_agent import wire

ODOMETRY: Final = "nav_msgs/msg/Odometry"
POSE_STAMPED: Final = "geometry_msgs/msg/PoseStamped"
PATH: Final = "nav_msgs/msg/Path"
COMPRESSED_IMAGE: Final = "sensor_msgs/msg/CompressedImage"
POINT_STAMPED: Final = "geometry_msgs/msg/PointStamped"
#: The adapter's default detection confidence: a PointStamped carries none.
DEFAULT_CONFIDENCE: Final = 1.0
WireError = wire.WireError


@cache
def typestore() -> Any:
    """The standard message types (these five are identical from Humble to Jazzy)."""
    return get_typestore(Stores.ROS2_HUMBLE)


def cls(typename: str) -> Any:
    """The rosbags dataclass of ``typename``, e.g. ``cls(ODOMETRY)``."""
    return typestore().types[typename]


def encode(msg: Any) -> bytes:
    """CDR (little endian, with the 4-byte encapsulation header DDS and Zenoh carry)."""
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def decode(payload: bytes | bytearray | memoryview, typename: str, what: str) -> Any:
    """The ``typename`` message in ``payload``; ``WireError('bad_cdr' | 'wrong_type')``."""
    try:
        return typestore().deserialize_cdr(bytes(payload), typename)
    except SerdeError as err:
        reason = "wrong_type" if "size mismatch" in str(err) else "bad_cdr"
        raise WireError(reason, f"{what}: not a {typename}: {err}") from None
    except Exception as err:  # a hostile payload must give a reason, never a traceback
        raise WireError("bad_cdr", f"{what}: not a {typename}: {type(err).__name__}: {err}"
                        ) from None


# ---------------------------------------------------------------------------- small pieces


def stamp_s(stamp: Any) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def to_stamp(t_s: float) -> Any:
    sec = math.floor(t_s)
    nanosec = min(999_999_999, round((t_s - sec) * 1e9))
    return cls("builtin_interfaces/msg/Time")(sec=int(sec), nanosec=int(nanosec))


def header(t_s: float, frame_id: str) -> Any:
    return cls("std_msgs/msg/Header")(stamp=to_stamp(t_s), frame_id=frame_id)


def yaw_quaternion(yaw_rad: float) -> Any:
    return cls("geometry_msgs/msg/Quaternion")(
        x=0.0, y=0.0, z=math.sin(yaw_rad / 2.0), w=math.cos(yaw_rad / 2.0))


def yaw_of(q: Any, what: str) -> float:
    """Heading of a quaternion (rotation about z; roll and pitch are dropped)."""
    norm = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
    if norm < 1e-6:
        raise WireError("bad_quaternion", f"{what}: orientation has length {norm:g}")
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _finite(what: str, **fields: float) -> None:
    for name, value in fields.items():
        if not math.isfinite(value):
            raise WireError("non_finite", f"{what}: {name} is {value}")


@dataclass(frozen=True, slots=True)
class StaticTransform:
    """Pose of the odometry frame in the map frame: ``p_map = R(yaw) p_odom + (x, y)``."""

    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "yaw_rad"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"odom_to_map.{name} must be finite, got {getattr(self, name)}")

    def apply(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return self.x_m + c * x - s * y, self.y_m + s * x + c * y, yaw + self.yaw_rad

    def invert(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        dx, dy = x - self.x_m, y - self.y_m
        return c * dx + s * dy, -s * dx + c * dy, yaw - self.yaw_rad


@dataclass(frozen=True, slots=True)
class Frames:
    """Frame ids the robot uses. Poses in ``map_frame`` are cnr's map frame as they are; poses
    in ``odom_frame`` go through ``odom_to_map``. Goals and paths are sent in ``goal_frame``
    (the frame Nav2's global costmap uses: ``map`` if the robot localises in our map)."""

    map_frame: str = "map"
    odom_frame: str = "odom"
    goal_frame: str = "map"
    odom_to_map: StaticTransform = StaticTransform()

    def __post_init__(self) -> None:
        if self.goal_frame not in (self.map_frame, self.odom_frame):
            raise ValueError(f"goal_frame {self.goal_frame!r} must be map_frame "
                             f"{self.map_frame!r} or odom_frame {self.odom_frame!r}")

    def to_map(self, frame_id: str, x: float, y: float, yaw: float,
               what: str) -> tuple[float, float, float]:
        if frame_id == self.map_frame:
            return x, y, yaw
        if frame_id == self.odom_frame:
            return self.odom_to_map.apply(x, y, yaw)
        raise WireError("bad_frame_id", f"{what}: header.frame_id {frame_id!r}, expected "
                        f"{self.map_frame!r} or {self.odom_frame!r}")

    def from_map(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        if self.goal_frame == self.map_frame:
            return x, y, yaw
        return self.odom_to_map.invert(x, y, yaw)


# ---------------------------------------------------------------------------- robot -> cnr


def odometry_from_cdr(payload: bytes, robot_id: str, frames: Frames,
                      what: str = "odom") -> wire.Odometry:
    """``nav_msgs/msg/Odometry`` -> :class:`wire.Odometry` in the map frame; ``stamp_s`` is
    ``header.stamp`` (the robot's clock: wall time, not simulation time)."""
    m = decode(payload, ODOMETRY, what)
    p, q = m.pose.pose.position, m.pose.pose.orientation
    lin, ang = m.twist.twist.linear, m.twist.twist.angular
    _finite(what, **{"pose.position.x": p.x, "pose.position.y": p.y,
                     "pose.orientation.x": q.x, "pose.orientation.y": q.y,
                     "pose.orientation.z": q.z, "pose.orientation.w": q.w,
                     "twist.linear.x": lin.x, "twist.angular.z": ang.z})
    x, y, yaw = frames.to_map(m.header.frame_id, p.x, p.y, yaw_of(q, what), what)
    try:
        return wire.Odometry(robot_id=robot_id, stamp_s=stamp_s(m.header.stamp), x_m=x, y_m=y,
                             heading_rad=yaw, v_mps=lin.x, omega_rps=ang.z)
    except ValueError as err:  # pydantic: e.g. a bad robot id
        raise WireError("schema", f"{what}: {err}") from None


def detection_from_cdr(payload: bytes, robot_id: str, frames: Frames,
                       confidence: float = DEFAULT_CONFIDENCE,
                       what: str = "detection") -> wire.Detection:
    """``geometry_msgs/msg/PointStamped`` (where the detector saw the target) -> Detection."""
    m = decode(payload, POINT_STAMPED, what)
    _finite(what, **{"point.x": m.point.x, "point.y": m.point.y})
    x, y, _ = frames.to_map(m.header.frame_id, m.point.x, m.point.y, 0.0, what)
    try:
        return wire.Detection(robot_id=robot_id, stamp_s=stamp_s(m.header.stamp), target_x_m=x,
                              target_y_m=y, confidence=confidence)
    except ValueError as err:  # pydantic: e.g. a confidence outside [0, 1]
        raise WireError("schema", f"{what}: {err}") from None


def frame_from_cdr(payload: bytes, robot_id: str, pose: wire.Odometry | None,
                   what: str = "image") -> wire.Frame:
    """``sensor_msgs/msg/CompressedImage`` (JPEG) -> Frame, posed at the latest odometry."""
    m = decode(payload, COMPRESSED_IMAGE, what)
    jpeg = bytes(m.data)
    if "jpeg" not in m.format.lower() or not jpeg.startswith(wire.JPEG_MAGIC):
        raise WireError("bad_image", f"{what}: format {m.format!r}, expected a JPEG")
    try:
        with Image.open(io.BytesIO(jpeg)) as img:  # reads the header only
            width, height = img.size
    except (UnidentifiedImageError, OSError) as err:
        raise WireError("bad_image", f"{what}: {err}") from None
    try:
        return wire.Frame(
            source_id=robot_id, label=f"{robot_id} camera", stamp_s=stamp_s(m.header.stamp),
            width_px=width, height_px=height, jpeg=jpeg,
            pose_x_m=None if pose is None else pose.x_m,
            pose_y_m=None if pose is None else pose.y_m,
            pose_heading_rad=None if pose is None else pose.heading_rad)
    except ValueError as err:  # e.g. a 10000-pixel-wide image
        raise WireError("bad_image", f"{what}: {err}") from None


# ---------------------------------------------------------------------------- cnr -> robot


def _pose(x: float, y: float, yaw: float) -> Any:
    point = cls("geometry_msgs/msg/Point")(x=x, y=y, z=0.0)
    return cls("geometry_msgs/msg/Pose")(position=point, orientation=yaw_quaternion(yaw))


def _headings(points: list[tuple[float, float]], start_yaw: float) -> list[float]:
    """Each point faces away from the point before it (the first keeps ``start_yaw``)."""
    yaws, yaw = [], start_yaw
    for prev, cur in zip([None, *points[:-1]], points, strict=True):
        if prev is not None and cur != prev:
            yaw = math.atan2(cur[1] - prev[1], cur[0] - prev[0])
        yaws.append(yaw)
    return yaws


def _stamped(wp: wire.Waypoint, frames: Frames, start: wire.Odometry | None) -> list[Any]:
    pts = wp.points()
    if start is not None:  # the first leg's heading: from where the robot is
        yaws = _headings([(start.x_m, start.y_m), *pts], start.heading_rad)[1:]
    else:
        yaws = _headings(pts, 0.0)
    out = []
    for (x, y), yaw in zip(pts, yaws, strict=True):
        fx, fy, fyaw = frames.from_map(x, y, yaw)
        out.append(cls(POSE_STAMPED)(header=header(wp.stamp_s, frames.goal_frame),
                                     pose=_pose(fx, fy, fyaw)))
    return out


def route_to_cdr(wp: wire.Waypoint, frames: Frames,
                 start: wire.Odometry | None = None) -> tuple[bytes, bytes]:
    """``(path, goal)``: the whole route (door points, then the goal) as ``nav_msgs/msg/Path``
    and its goal as ``geometry_msgs/msg/PoseStamped``, in ``frames.goal_frame``, stamped
    ``wp.stamp_s``, each pose facing along the leg that reaches it (one set of poses for
    both)."""
    poses = _stamped(wp, frames, start)
    path = encode(cls(PATH)(header=header(wp.stamp_s, frames.goal_frame), poses=poses))
    return path, encode(poses[-1])


def goal_to_cdr(wp: wire.Waypoint, frames: Frames, start: wire.Odometry | None = None) -> bytes:
    """The goal of :func:`route_to_cdr`."""
    return route_to_cdr(wp, frames, start)[1]


def path_to_cdr(wp: wire.Waypoint, frames: Frames, start: wire.Odometry | None = None) -> bytes:
    """The path of :func:`route_to_cdr`."""
    return route_to_cdr(wp, frames, start)[0]


# ---------------------------------------------------------------------------- for robots/tests


def odometry_msg(t_s: float, x: float, y: float, yaw: float, v: float = 0.0, omega: float = 0.0,
                 frame_id: str = "odom", child_frame_id: str = "base_link") -> Any:
    """A ``nav_msgs/msg/Odometry`` as a robot's driver would publish it."""
    vec = cls("geometry_msgs/msg/Vector3")
    twist = cls("geometry_msgs/msg/Twist")(linear=vec(x=v, y=0.0, z=0.0),
                                           angular=vec(x=0.0, y=0.0, z=omega))
    cov = np.zeros(36, dtype=np.float64)
    return cls(ODOMETRY)(
        header=header(t_s, frame_id), child_frame_id=child_frame_id,
        pose=cls("geometry_msgs/msg/PoseWithCovariance")(pose=_pose(x, y, yaw), covariance=cov),
        twist=cls("geometry_msgs/msg/TwistWithCovariance")(twist=twist, covariance=cov.copy()))
