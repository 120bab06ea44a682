"""robot_agent/ros2_msgs.py: ROS 2 CDR <-> the wire contract. The robot side of every message is
built with rosbags directly (tests/ros2_fake_robot.py), not with the code under test."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
import ros2_fake_robot as fake

from robot_agent import ros2_msgs as rm
from robot_agent import wire

FRAMES = rm.Frames()


def _fields(msg: Any) -> dict[str, Any]:
    """Every leaf field of a rosbags message, by dotted name (arrays as lists)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(msg):
        v = getattr(msg, f.name)
        if dataclasses.is_dataclass(v):
            out |= {f"{f.name}.{k}": x for k, x in _fields(v).items()}
        elif isinstance(v, list):
            for i, item in enumerate(v):
                out |= {f"{f.name}[{i}].{k}": x for k, x in _fields(item).items()}
        else:
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
    return out


def _samples() -> list[Any]:
    cov = np.arange(36, dtype=np.float64)
    odom = fake.odometry(1_700_000_000.25, 1.5, -2.0, 0.7, 0.2, -0.1)
    odom.pose.covariance[:] = cov
    odom.twist.covariance[:] = -cov
    wp = wire.Waypoint(session_id="s1", robot_id="cop1", stamp_s=12.5, x_m=3.0, y_m=4.0,
                       path=[(1.0, 1.0), (2.0, 1.0)])
    goal = rm.typestore().deserialize_cdr(rm.goal_to_cdr(wp, FRAMES), rm.POSE_STAMPED)
    path = rm.typestore().deserialize_cdr(rm.path_to_cdr(wp, FRAMES), rm.PATH)
    return [odom, fake.point(5.5, 1.0, 2.0), fake.image(6.0, fake.jpeg()), goal, path]


@pytest.mark.parametrize("msg", _samples(), ids=lambda m: m.__msgtype__)
def test_cdr_round_trip_keeps_every_field(msg: Any) -> None:
    back = rm.decode(rm.encode(msg), msg.__msgtype__, "test")
    assert _fields(back) == _fields(msg)
    assert len(_fields(msg)) >= 7  # the comparison really walked the message


def test_odometry_maps_pose_twist_and_stamp() -> None:
    raw = fake.cdr(fake.odometry(100.5, 1.5, -2.0, 0.7, 0.2, -0.1))
    o = rm.odometry_from_cdr(raw, "cop1", FRAMES)
    assert (o.robot_id, o.stamp_s, o.x_m, o.y_m) == ("cop1", pytest.approx(100.5), 1.5, -2.0)
    assert o.heading_rad == pytest.approx(0.7) and o.v_mps == 0.2 and o.omega_rps == -0.1
    # The map frame is taken as it is; the odometry frame goes through the static transform.
    tf = rm.Frames(odom_to_map=rm.StaticTransform(10.0, 20.0, math.pi / 2))
    o2 = rm.odometry_from_cdr(raw, "cop1", tf)
    assert (o2.x_m, o2.y_m) == (pytest.approx(12.0), pytest.approx(21.5))
    assert o2.heading_rad == pytest.approx(0.7 + math.pi / 2)
    in_map = fake.cdr(fake.odometry(100.5, 1.5, -2.0, 0.7, 0.2, -0.1, frame="map"))
    assert rm.odometry_from_cdr(in_map, "cop1", tf).x_m == 1.5


def test_detection_and_image_map_to_wire_messages() -> None:
    d = rm.detection_from_cdr(fake.cdr(fake.point(7.25, 3.0, 4.0)), "cop1", FRAMES, 0.8)
    assert (d.target_x_m, d.target_y_m, d.confidence, d.stamp_s) == (3.0, 4.0, 0.8, 7.25)
    pose = wire.Odometry(robot_id="cop1", stamp_s=1.0, x_m=1.0, y_m=2.0, heading_rad=0.5,
                         v_mps=0.0, omega_rps=0.0)
    jpeg = fake.jpeg(80, 60)
    f = rm.frame_from_cdr(fake.cdr(fake.image(8.0, jpeg)), "cop1", pose)
    assert (f.width_px, f.height_px, f.jpeg, f.stamp_s) == (80, 60, jpeg, 8.0)
    assert (f.pose_x_m, f.pose_y_m, f.pose_heading_rad) == (1.0, 2.0, 0.5)
    assert wire.decode(wire.robot_frame_key("lab", "cop1"), wire.encode(f)) == f


def test_goal_and_path_are_valid_nav2_messages_in_the_map_frame() -> None:
    wp = wire.Waypoint(session_id="s1", robot_id="cop1", stamp_s=12.5, x_m=3.0, y_m=4.0,
                       path=[(1.0, 1.0), (3.0, 1.0)])
    start = wire.Odometry(robot_id="cop1", stamp_s=1.0, x_m=1.0, y_m=0.0, heading_rad=0.0,
                          v_mps=0.0, omega_rps=0.0)
    goal = rm.typestore().deserialize_cdr(rm.goal_to_cdr(wp, FRAMES, start), rm.POSE_STAMPED)
    assert goal.header.frame_id == "map" and rm.stamp_s(goal.header.stamp) == 12.5
    assert (goal.pose.position.x, goal.pose.position.y) == (3.0, 4.0)
    q = goal.pose.orientation
    assert q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w == pytest.approx(1.0)
    assert rm.yaw_of(q, "goal") == pytest.approx(math.pi / 2)  # facing along (3,1) -> (3,4)
    path = rm.typestore().deserialize_cdr(rm.path_to_cdr(wp, FRAMES, start), rm.PATH)
    xy = [(p.pose.position.x, p.pose.position.y) for p in path.poses]
    assert xy == [(1.0, 1.0), (3.0, 1.0), (3.0, 4.0)] and path.header.frame_id == "map"
    assert [rm.yaw_of(p.pose.orientation, "p") for p in path.poses] == pytest.approx(
        [math.pi / 2, 0.0, math.pi / 2])
    # Goals for a robot that does not localise in our map: in its odom frame, transformed back.
    tf = rm.Frames(goal_frame="odom", odom_to_map=rm.StaticTransform(10.0, 20.0, math.pi / 2))
    g2 = rm.typestore().deserialize_cdr(rm.goal_to_cdr(wp, tf), rm.POSE_STAMPED)
    assert g2.header.frame_id == "odom"
    back = tf.odom_to_map.apply(g2.pose.position.x, g2.pose.position.y, 0.0)
    assert back[:2] == (pytest.approx(3.0), pytest.approx(4.0))


def _odom_with(**change: float) -> bytes:
    m = fake.odometry(1.0, 1.0, 2.0, 0.0, 0.0, 0.0)
    for name, value in change.items():
        setattr(m.pose.pose.position if name in "xy" else m.pose.pose.orientation, name, value)
    return fake.cdr(m)


@pytest.mark.parametrize(("payload", "reason", "names"), [
    (fake.cdr(fake.odometry(1.0, 1.0, 2.0, 0.0, 0.0, 0.0))[:-20], "bad_cdr", "Odometry"),
    (b"", "bad_cdr", "Odometry"),
    (b"\x07\x07garbage", "bad_cdr", "Odometry"),
    (fake.cdr(fake.point(1.0, 1.0, 2.0)), "bad_cdr", "Odometry"),  # a shorter type
    (_odom_with(x=math.nan), "non_finite", "pose.position.x"),
    (_odom_with(w=math.inf), "non_finite", "pose.orientation.w"),
    (_odom_with(z=0.0, w=0.0), "bad_quaternion", "orientation"),
    (fake.cdr(fake.odometry(1.0, 1.0, 2.0, 0.0, 0.0, 0.0, frame="base_link")), "bad_frame_id",
     "'base_link'"),
])
def test_bad_odometry_is_rejected_with_a_named_reason(payload: bytes, reason: str,
                                                      names: str) -> None:
    with pytest.raises(wire.WireError) as err:
        rm.odometry_from_cdr(payload, "cop1", FRAMES, "cop1/odom")
    assert err.value.reason == reason and names in err.value.detail
    assert "cop1/odom" in err.value.detail


def test_wrong_type_and_bad_image_are_named() -> None:
    image = fake.cdr(fake.image(1.0, fake.jpeg()))
    with pytest.raises(wire.WireError) as err:
        rm.detection_from_cdr(image, "cop1", FRAMES)  # an image on the detection topic
    assert err.value.reason == "wrong_type" and "PointStamped" in err.value.detail
    png = fake.image(1.0, b"\x89PNG\r\n\x1a\n" + b"0" * 50)
    png.format = "png"
    with pytest.raises(wire.WireError) as err:
        rm.frame_from_cdr(fake.cdr(png), "cop1", None)
    assert err.value.reason == "bad_image" and "'png'" in err.value.detail
    with pytest.raises(wire.WireError) as err:
        rm.detection_from_cdr(fake.cdr(fake.point(1.0, math.nan, 0.0)), "cop1", FRAMES)
    assert err.value.reason == "non_finite" and "point.x" in err.value.detail


def test_settings_errors_name_the_field() -> None:
    with pytest.raises(ValueError, match="goal_frame 'base_link'"):
        rm.Frames(goal_frame="base_link")
    with pytest.raises(ValueError, match=r"odom_to_map.yaw_rad"):
        rm.StaticTransform(0.0, 0.0, math.nan)


def test_unix_stamps_survive_sec_nanosec_exactly() -> None:
    # The benchmark and the tests match a goal to its waypoint by stamp_s.
    rng = np.random.default_rng(0)
    for t in 1.7e9 + rng.uniform(0.0, 1e8, 20000):
        assert rm.stamp_s(rm.to_stamp(float(t))) == float(t)
    assert rm.to_stamp(12.5).sec == 12 and rm.to_stamp(12.5).nanosec == 500_000_000
