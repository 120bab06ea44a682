"""The wire contract: keys, message round trips, and every reason a payload is rejected."""

from __future__ import annotations

import json
import math
import struct

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from robot_agent import wire
from robot_agent.wire import (
    Detection,
    Frame,
    Odometry,
    RobberTruth,
    Waypoint,
    WireError,
    WireStats,
    decode,
    encode,
)

SITE = "lab"
JPEG = b"\xff\xd8\xff\xe0fake-jpeg-body\xff\xd9"


def odom(**kw: object) -> Odometry:
    base: dict[str, object] = dict(robot_id="cop1", stamp_s=12.5, x_m=1.0, y_m=-2.0,
                                   heading_rad=0.5, v_mps=0.2, omega_rps=-0.1)
    return Odometry.model_validate(base | kw)


def odom_json(**kw: object) -> bytes:
    obj = json.loads(encode(odom()))
    obj.update(kw)
    return json.dumps(obj).encode()


def reason(key: str, payload: bytes) -> str:
    with pytest.raises(WireError) as info:
        decode(key, payload)
    return info.value.reason


# ---------------------------------------------------------------------------- keys


def test_key_builders_and_parse_key_round_trip() -> None:
    keys = {
        wire.odom_key(SITE, "cop1"): ("robot", "cop1", "odom"),
        wire.detection_key(SITE, "cop1"): ("robot", "cop1", "detection"),
        wire.waypoint_key(SITE, "cop1"): ("robot", "cop1", "waypoint"),
        wire.robot_frame_key(SITE, "cop1"): ("robot", "cop1", "frame"),
        wire.truth_key(SITE, "robber1"): ("robot", "robber1", "truth"),
        wire.camera_frame_key(SITE, "study-camera"): ("camera", "study-camera", "frame"),
        wire.liveliness_key(SITE, "camera", "study-camera"): ("camera", "study-camera", "alive"),
    }
    assert wire.odom_key(SITE, "cop1") == "cnr/lab/robot/cop1/odom"
    for key, (kind, ident, topic) in keys.items():
        assert wire.parse_key(key) == wire.KeyInfo(SITE, kind, ident, topic)


def test_wildcards_match_concrete_keys_and_nothing_else() -> None:
    odom_all = zenoh.KeyExpr(wire.robot_sub(SITE, "odom"))
    assert str(odom_all) == "cnr/lab/robot/*/odom"
    assert odom_all.intersects(zenoh.KeyExpr(wire.odom_key(SITE, "cop7")))
    assert not odom_all.intersects(zenoh.KeyExpr(wire.detection_key(SITE, "cop7")))
    assert not odom_all.intersects(zenoh.KeyExpr(wire.odom_key("other", "cop7")))
    frames = zenoh.KeyExpr(wire.camera_frames_sub(SITE))
    assert frames.intersects(zenoh.KeyExpr(wire.camera_frame_key(SITE, "kitchen-camera")))
    assert not frames.intersects(zenoh.KeyExpr(wire.robot_frame_key(SITE, "cop1")))
    alive = zenoh.KeyExpr(wire.liveliness_sub(SITE))
    assert alive.intersects(zenoh.KeyExpr(wire.liveliness_key(SITE, "robot", "cop1")))
    assert alive.intersects(zenoh.KeyExpr(wire.liveliness_key(SITE, "camera", "c1")))
    assert not alive.intersects(zenoh.KeyExpr(wire.odom_key(SITE, "cop1")))


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "$x", "a#", "what?", "x" * 65])
def test_invalid_ids_are_refused_with_the_field_named(bad: str) -> None:
    with pytest.raises(ValueError, match="robot id"):
        wire.odom_key(SITE, bad)
    with pytest.raises(ValueError, match="site"):
        wire.odom_key(bad, "cop1")
    with pytest.raises(ValidationError):
        odom(robot_id=bad)


def test_id_limits_and_camera_slugs() -> None:
    assert wire.validate_id("x" * 64) == "x" * 64
    assert wire.camera_id_for("Billiard Room  camera") == "billiard-room-camera"
    with pytest.raises(ValueError, match="kind"):
        wire.liveliness_key(SITE, "drone", "d1")
    with pytest.raises(ValueError, match="topic"):
        wire.robot_sub(SITE, "battery")


@pytest.mark.parametrize("key", [
    "cnr/lab/robot/cop1", "ros/lab/robot/cop1/odom", "cnr/lab/drone/d1/odom",
    "cnr/lab/robot/*/odom", "cnr//robot/cop1/odom", "cnr/lab/robot/cop1/odom/extra",
])
def test_parse_key_rejects_malformed_keys(key: str) -> None:
    assert reason(key, encode(odom())) == "bad_key"


# ---------------------------------------------------------------------------- round trips


def test_every_message_round_trips() -> None:
    msgs: list[tuple[str, wire.Message]] = [
        (wire.odom_key(SITE, "cop1"), odom()),
        (wire.detection_key(SITE, "cop1"), Detection(
            robot_id="cop1", stamp_s=3.0, target_x_m=1.5, target_y_m=0.25, confidence=0.9)),
        (wire.waypoint_key(SITE, "cop1"), Waypoint(
            session_id="s-1", robot_id="cop1", stamp_s=4.0, x_m=2.0, y_m=1.0,
            path=[(0.5, 0.5), [1.0, 0.75]])),  # type: ignore[list-item]
        (wire.truth_key(SITE, "robber1"), RobberTruth(
            robot_id="robber1", stamp_s=5.0, x_m=-1.0, y_m=0.0, heading_rad=3.0, v_mps=0.25)),
        (wire.robot_frame_key(SITE, "cop1"), Frame(
            source_id="cop1", label="cop1 forward camera", stamp_s=6.0, width_px=320,
            height_px=240, pose_x_m=1.0, pose_y_m=2.0, pose_heading_rad=0.0, jpeg=JPEG)),
        (wire.camera_frame_key(SITE, "study-camera"), Frame(
            source_id="study-camera", stamp_s=7.0, width_px=32, height_px=24, jpeg=JPEG)),
    ]
    for key, msg in msgs:
        back = decode(key, encode(msg))
        assert back == msg
        assert type(back) is type(msg)


def test_frame_framing_is_length_header_json_then_jpeg() -> None:
    f = Frame(source_id="c1", stamp_s=1.0, width_px=4, height_px=3, jpeg=JPEG)
    raw = encode(f)
    (n,) = struct.unpack(">I", raw[:4])
    header = json.loads(raw[4:4 + n])
    assert header["schema_version"] == wire.SCHEMA_VERSION
    assert header["source_id"] == "c1" and "jpeg" not in header
    assert raw[4 + n:] == JPEG


def test_waypoint_points_end_at_the_goal_once() -> None:
    w = Waypoint(session_id="s", robot_id="cop1", stamp_s=0.0, x_m=2.0, y_m=1.0,
                 path=[(0.0, 0.0), (2.0, 1.0)])
    assert w.points() == [(0.0, 0.0), (2.0, 1.0)]
    assert w.model_copy(update={"path": []}).points() == [(2.0, 1.0)]


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=200, deadline=None)
@given(x=finite, y=finite, th=finite, v=finite)
def test_any_finite_floats_round_trip_exactly(x: float, y: float, th: float, v: float) -> None:
    msg = odom(x_m=x, y_m=y, heading_rad=th, v_mps=v)
    assert decode(wire.odom_key(SITE, "cop1"), encode(msg)) == msg


@settings(max_examples=50, deadline=None)
@given(bad=st.sampled_from([math.nan, math.inf, -math.inf]),
       field=st.sampled_from(["stamp_s", "x_m", "y_m", "heading_rad", "v_mps", "omega_rps"]))
def test_non_finite_floats_are_refused_in_python_and_on_the_wire(bad: float, field: str) -> None:
    with pytest.raises(ValidationError, match=field):
        odom(**{field: bad})
    # json.dumps writes NaN / Infinity, which strict JSON does not have.
    assert reason(wire.odom_key(SITE, "cop1"), odom_json(**{field: bad})) == "bad_json"


# ---------------------------------------------------------------------------- rejections


@pytest.mark.parametrize(("payload", "why"), [
    (b"{not json", "bad_json"),
    (b"\xff\xfe\x00", "bad_json"),
    (b"[1, 2]", "bad_json"),
    (b'"odom"', "bad_json"),
    (odom_json(schema_version=2), "bad_version"),
    (odom_json(schema_version="1"), "bad_version"),
    (odom_json(schema_version=None), "bad_version"),
    (odom_json(x_m="1.0"), "schema"),
    (odom_json(x_m=12345.0).replace(b"12345.0", b"1e400"), "schema"),  # overflows to inf
    (odom_json(extra_field=1), "schema"),
    (odom_json(robot_id="cop2"), "id_mismatch"),
])
def test_each_bad_json_payload_gets_its_reason(payload: bytes, why: str) -> None:
    assert reason(wire.odom_key(SITE, "cop1"), payload) == why


def test_missing_field_and_range_errors_name_the_field() -> None:
    obj = json.loads(encode(odom()))
    del obj["heading_rad"]
    with pytest.raises(WireError, match=r"Odometry\.heading_rad"):
        decode(wire.odom_key(SITE, "cop1"), json.dumps(obj).encode())
    det = Detection(robot_id="cop1", stamp_s=0.0, target_x_m=0.0, target_y_m=0.0,
                    confidence=1.0)
    raw = encode(det).replace(b'"confidence":1.0', b'"confidence":1.5')
    with pytest.raises(WireError, match="confidence") as info:
        decode(wire.detection_key(SITE, "cop1"), raw)
    assert info.value.reason == "schema"


def test_unknown_topics_and_liveliness_keys_carry_no_messages() -> None:
    assert reason("cnr/lab/robot/cop1/battery", b"{}") == "unknown_topic"
    assert reason("cnr/lab/camera/c1/odom", b"{}") == "unknown_topic"
    assert reason(wire.liveliness_key(SITE, "robot", "cop1"), b"{}") == "unknown_topic"


def test_bad_frames_are_refused() -> None:
    key = wire.camera_frame_key(SITE, "c1")
    good = encode(Frame(source_id="c1", stamp_s=1.0, width_px=4, height_px=3, jpeg=JPEG))
    (n,) = struct.unpack(">I", good[:4])
    assert reason(key, b"\x00\x00") == "bad_frame"
    assert reason(key, struct.pack(">I", 10_000) + good[4:]) == "bad_frame"
    assert reason(key, good[:4 + n] + b"PNG...") == "bad_frame"
    assert reason(key, struct.pack(">I", 3) + b"{x}" + JPEG) == "bad_json"
    other = encode(Frame(source_id="c2", stamp_s=1.0, width_px=4, height_px=3, jpeg=JPEG))
    assert reason(key, other) == "id_mismatch"
    zero = good.replace(b'"width_px":4', b'"width_px":0')
    assert reason(key, struct.pack(">I", n) + zero[4:]) == "schema"


def test_stats_count_by_reason_and_never_raise() -> None:
    stats = WireStats()
    key = wire.odom_key(SITE, "cop1")
    assert isinstance(stats.decode(key, encode(odom())), Odometry)
    assert stats.decode(key, b"nope") is None
    assert stats.decode(key, odom_json(schema_version=9)) is None
    assert stats.decode(key, odom_json(schema_version=9)) is None
    assert stats.decode("garbage", b"{}") is None
    assert stats.snapshot() == {
        "accepted": 1, "rejected": {"bad_json": 1, "bad_version": 2, "bad_key": 1}}
    assert stats.rejected_total == 4


@settings(max_examples=300, deadline=None)
@given(payload=st.binary(max_size=200),
       topic=st.sampled_from(["odom", "detection", "waypoint", "truth", "frame"]))
def test_arbitrary_bytes_never_escape_as_exceptions(payload: bytes, topic: str) -> None:
    stats = WireStats(log_first=0)
    stats.decode(f"cnr/lab/robot/cop1/{topic}", payload)
    assert stats.accepted + stats.rejected_total == 1
