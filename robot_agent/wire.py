"""The Zenoh wire contract between the server and robots/cameras: keys, messages, framing.

This is the only definition of the contract; the server and every agent import it, and
``robot_agent/README.md`` documents it for robots written in other languages.

Keys: ``cnr/<site>/<kind>/<id>/<topic>``, ``kind`` in ``robot``/``camera``. Payloads: UTF-8 JSON
objects carrying ``schema_version`` (frames: a binary envelope, see :func:`encode_frame`).
Units: metres, radians counter-clockwise from +x, map frame; ``stamp_s`` is the sender's Unix
time in seconds.
"""

from __future__ import annotations

import json
import logging
import re
import struct
import threading
from collections import Counter
from dataclasses import dataclass
from typing import Annotated, Any, Final, Literal

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, ValidationError

SCHEMA_VERSION: Final = 1
PREFIX: Final = "cnr"
MAX_ID_LEN: Final = 64
MAX_PATH_POINTS: Final = 256
FORBIDDEN_ID_CHARS: Final = frozenset("/*$#?")

Kind = Literal["robot", "camera"]
KINDS: Final[tuple[str, ...]] = ("robot", "camera")
#: Topics allowed under each kind; ``alive`` is the liveliness token's own key.
TOPICS: Final[dict[str, tuple[str, ...]]] = {
    "robot": ("odom", "detection", "waypoint", "frame", "truth", "alive"),
    "camera": ("frame", "alive"),
}

#: Zenoh encodings publishers set (receivers decode by key, never by encoding).
JSON_ENCODING: Final = "application/json"
FRAME_ENCODING: Final = "application/octet-stream;cnr-frame"

log = logging.getLogger(__name__)


class WireError(ValueError):
    """A key or payload that breaks the contract; ``reason`` is a short counter label."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


# ---------------------------------------------------------------------------- ids and keys


def validate_id(value: str, field: str = "id") -> str:
    """``value`` if it can be one chunk of a key expression, else ``ValueError`` naming it."""
    if not isinstance(value, str) or not value:
        raise ValueError(f"{field} must be a non-empty string, got {value!r}")
    if len(value) > MAX_ID_LEN:
        raise ValueError(f"{field} {value[:20]!r}... is {len(value)} chars; max {MAX_ID_LEN}")
    bad = sorted(set(value) & FORBIDDEN_ID_CHARS)
    if bad:
        raise ValueError(f"{field} {value!r} contains forbidden character(s) {''.join(bad)!r}")
    return value


def camera_id_for(name: str) -> str:
    """Key-friendly id of a map camera's name: ``"study camera"`` -> ``"study-camera"``."""
    return validate_id(re.sub(r"\s+", "-", name.strip().lower()), "camera name")


def _key(site: str, kind: str, ident: str, topic: str) -> str:
    validate_id(site, "site")
    if ident != "*":
        validate_id(ident, f"{kind} id")
    return f"{PREFIX}/{site}/{kind}/{ident}/{topic}"


def odom_key(site: str, robot_id: str) -> str:
    return _key(site, "robot", robot_id, "odom")


def detection_key(site: str, robot_id: str) -> str:
    return _key(site, "robot", robot_id, "detection")


def waypoint_key(site: str, robot_id: str) -> str:
    return _key(site, "robot", robot_id, "waypoint")


def robot_frame_key(site: str, robot_id: str) -> str:
    """A cop's forward-camera frames."""
    return _key(site, "robot", robot_id, "frame")


def truth_key(site: str, robot_id: str) -> str:
    """The simulated robber's true pose: for simulators and experimenters, never the planner."""
    return _key(site, "robot", robot_id, "truth")


def camera_frame_key(site: str, camera_id: str) -> str:
    return _key(site, "camera", camera_id, "frame")


def liveliness_key(site: str, kind: str, ident: str) -> str:
    """Key of the liveliness token an agent holds while it runs."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    return _key(site, kind, ident, "alive")


def robot_sub(site: str, topic: str) -> str:
    """Wildcard over every robot's ``topic``, e.g. ``cnr/lab/robot/*/odom``."""
    if topic not in TOPICS["robot"]:
        raise ValueError(f"robot topic must be one of {TOPICS['robot']}, got {topic!r}")
    return _key(site, "robot", "*", topic)


def camera_frames_sub(site: str) -> str:
    return _key(site, "camera", "*", "frame")


def liveliness_sub(site: str) -> str:
    """Every agent's liveliness token at ``site`` (robots and cameras)."""
    return f"{PREFIX}/{validate_id(site, 'site')}/*/*/alive"


@dataclass(frozen=True, slots=True)
class KeyInfo:
    site: str
    kind: str
    id: str
    topic: str


def parse_key(key: str) -> KeyInfo:
    """Split a concrete key into its parts; ``WireError('bad_key' | 'unknown_topic')``."""
    parts = str(key).split("/")
    if len(parts) != 5 or parts[0] != PREFIX:
        raise WireError("bad_key", f"expected {PREFIX}/<site>/<kind>/<id>/<topic>, got {key!r}")
    _, site, kind, ident, topic = parts
    try:
        validate_id(site, "site")
        validate_id(ident, "id")
    except ValueError as err:
        raise WireError("bad_key", f"{key!r}: {err}") from None
    if kind not in KINDS:
        raise WireError("bad_key", f"{key!r}: kind {kind!r} not in {KINDS}")
    if topic not in TOPICS[kind]:
        raise WireError("unknown_topic", f"{key!r}: {kind} topic {topic!r} not in {TOPICS[kind]}")
    return KeyInfo(site, kind, ident, topic)


# ---------------------------------------------------------------------------- messages

Id = Annotated[str, AfterValidator(validate_id)]


def _list_to_tuple(v: Any) -> Any:
    # Strict mode takes only tuples from Python; let callers write [x, y] as JSON does.
    return tuple(v) if isinstance(v, list) else v


PointXY = Annotated[tuple[float, float], BeforeValidator(_list_to_tuple)]
Version = Literal[1]


class _Msg(BaseModel):
    # strict: no "1.5" -> 1.5 coercion; allow_inf_nan=False: every float is finite.
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)
    schema_version: Version = SCHEMA_VERSION


class Odometry(_Msg):
    """A robot's pose and velocity in the map frame, published at 10 Hz."""

    robot_id: Id
    stamp_s: float
    x_m: float
    y_m: float
    heading_rad: float
    v_mps: float
    omega_rps: float


class Detection(_Msg):
    """The robot's own viewcone saw the target at ``(target_x_m, target_y_m)``."""

    robot_id: Id
    stamp_s: float
    target_x_m: float
    target_y_m: float
    confidence: float = Field(ge=0.0, le=1.0)


class Waypoint(_Msg):
    """Server -> robot: drive along ``path`` (may be empty) and stop at ``(x_m, y_m)``."""

    session_id: Id
    robot_id: Id
    stamp_s: float
    x_m: float
    y_m: float
    path: list[PointXY] = Field(default_factory=list, max_length=MAX_PATH_POINTS)

    def points(self) -> list[tuple[float, float]]:
        """The full route: ``path`` then the goal (unless the path already ends there)."""
        goal = (self.x_m, self.y_m)
        pts = list(self.path)
        return pts if pts and pts[-1] == goal else [*pts, goal]


class RobberTruth(_Msg):
    """The simulated robber's true pose (ground truth for experiments)."""

    robot_id: Id
    stamp_s: float
    x_m: float
    y_m: float
    heading_rad: float
    v_mps: float


class Frame(_Msg):
    """One JPEG image with its metadata; on the wire see :func:`encode_frame`.

    ``pose_*`` is where the camera was (map frame) when the image was taken, if known.
    """

    source_id: Id
    label: str = Field(default="", max_length=200)
    stamp_s: float
    width_px: int = Field(gt=0, le=8192)
    height_px: int = Field(gt=0, le=8192)
    pose_x_m: float | None = None
    pose_y_m: float | None = None
    pose_heading_rad: float | None = None
    jpeg: bytes = Field(exclude=True, repr=False)


Message = Odometry | Detection | Waypoint | RobberTruth | Frame
_JSON_MODELS: Final[dict[str, type[_Msg]]] = {
    "odom": Odometry, "detection": Detection, "waypoint": Waypoint, "truth": RobberTruth,
}
_HEADER_LEN = struct.Struct(">I")
MAX_HEADER_BYTES: Final = 64 * 1024
JPEG_MAGIC: Final = b"\xff\xd8\xff"


def encode_frame(frame: Frame) -> bytes:
    """``u32 big-endian header length | UTF-8 JSON header | JPEG bytes``."""
    header = frame.model_dump_json().encode("utf-8")
    return _HEADER_LEN.pack(len(header)) + header + frame.jpeg


def encode(msg: Message) -> bytes:
    """Bytes to put on the message's key."""
    if isinstance(msg, Frame):
        return encode_frame(msg)
    return msg.model_dump_json().encode("utf-8")


def _reject_constant(name: str) -> Any:
    raise ValueError(f"non-finite number {name} in JSON")


def _load_object(raw: bytes, what: str) -> dict[str, Any]:
    try:
        obj = json.loads(raw.decode("utf-8"), parse_constant=_reject_constant)
    except (UnicodeDecodeError, ValueError) as err:
        raise WireError("bad_json", f"{what}: {err}") from None
    if not isinstance(obj, dict):
        raise WireError("bad_json", f"{what}: expected a JSON object, got {type(obj).__name__}")
    version = obj.get("schema_version")
    if type(version) is not int:
        raise WireError("bad_version", f"{what}: schema_version missing or not an integer")
    if version != SCHEMA_VERSION:
        raise WireError("bad_version", f"{what}: schema_version {version}, expected "
                        f"{SCHEMA_VERSION}")
    return obj


def _validate(model: type[_Msg], obj: dict[str, Any] | bytes, what: str) -> _Msg:
    # JSON input goes through pydantic's JSON mode: strict there still reads arrays as tuples.
    try:
        if isinstance(obj, bytes):
            return model.model_validate_json(obj)
        return model.model_validate(obj)
    except ValidationError as err:
        first = err.errors()[0]
        field = ".".join(str(p) for p in first["loc"]) or "<message>"
        raise WireError("schema", f"{what}: {model.__name__}.{field}: {first['msg']} "
                        f"({err.error_count()} error(s))") from None


def decode_frame(payload: bytes, what: str = "frame") -> Frame:
    if len(payload) < _HEADER_LEN.size:
        raise WireError("bad_frame", f"{what}: {len(payload)} bytes, shorter than the length")
    (n,) = _HEADER_LEN.unpack_from(payload)
    if n > MAX_HEADER_BYTES or _HEADER_LEN.size + n > len(payload):
        raise WireError("bad_frame", f"{what}: header length {n} does not fit the payload")
    obj = _load_object(payload[_HEADER_LEN.size:_HEADER_LEN.size + n], what)
    jpeg = payload[_HEADER_LEN.size + n:]
    if not jpeg.startswith(JPEG_MAGIC):
        raise WireError("bad_frame", f"{what}: image bytes are not a JPEG (no FF D8 FF)")
    if "jpeg" in obj:
        raise WireError("schema", f"{what}: header must not carry 'jpeg'")
    frame = _validate(Frame, {**obj, "jpeg": jpeg}, what)
    assert isinstance(frame, Frame)
    return frame


def decode(key: str, payload: bytes | bytearray | memoryview) -> Message:
    """The message published on ``key``, checked against the contract; else ``WireError``.

    The id in the message must be the id in the key (a robot cannot speak for another).
    """
    info = parse_key(key)
    raw = bytes(payload)
    if info.topic == "alive":
        raise WireError("unknown_topic", f"{key!r}: liveliness keys carry no messages")
    if info.topic == "frame":
        msg: _Msg = decode_frame(raw, key)
        sender = msg.source_id if isinstance(msg, Frame) else ""
    else:
        _load_object(raw, key)  # JSON and version first, so their errors are named as such
        msg = _validate(_JSON_MODELS[info.topic], raw, key)
        sender = getattr(msg, "robot_id", "")
    if sender != info.id:
        raise WireError("id_mismatch", f"{key!r}: message is from {sender!r}, key says "
                        f"{info.id!r}")
    assert isinstance(msg, Odometry | Detection | Waypoint | RobberTruth | Frame)
    return msg


# ---------------------------------------------------------------------------- receiving


class WireStats:
    """Thread-safe counts of accepted and rejected messages (by reason) for one receiver."""

    def __init__(self, log_first: int = 5) -> None:
        self._lock = threading.Lock()
        self._accepted = 0
        self._rejected: Counter[str] = Counter()
        self._log_first = log_first

    def accept(self) -> None:
        with self._lock:
            self._accepted += 1

    def reject(self, err: WireError) -> None:
        with self._lock:
            self._rejected[err.reason] += 1
            n = self._rejected[err.reason]
        # The first few of each reason in full, then one in a thousand: a flood of bad
        # messages must not become a flood of log lines.
        if n <= self._log_first or n % 1000 == 0:
            log.warning("rejected message #%d (%s): %s", n, err.reason, err.detail)

    @property
    def accepted(self) -> int:
        with self._lock:
            return self._accepted

    @property
    def rejected(self) -> dict[str, int]:
        with self._lock:
            return dict(self._rejected)

    @property
    def rejected_total(self) -> int:
        with self._lock:
            return sum(self._rejected.values())

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {"accepted": self._accepted, "rejected": dict(self._rejected)}

    def decode(self, key: str, payload: bytes | bytearray | memoryview) -> Message | None:
        """:func:`decode`, counting the outcome; ``None`` (never an exception) if rejected."""
        try:
            msg = decode(key, payload)
        except WireError as err:
            self.reject(err)
            return None
        except Exception as err:  # a receiver callback must survive anything a peer sends
            self.reject(WireError("internal", f"{key!r}: {type(err).__name__}: {err}"))
            return None
        self.accept()
        return msg
