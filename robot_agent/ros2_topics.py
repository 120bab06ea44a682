"""The ROS 2 topics a robot's adapter uses, and the Zenoh keys ``zenoh-bridge-ros2dds`` carries
them on. No Zenoh here: the command line's help and the access control read the defaults."""

from __future__ import annotations

from dataclasses import dataclass

_BAD_KEY_CHARS = frozenset("*$#?")


@dataclass(frozen=True, slots=True)
class Topics:
    """ROS topic names, relative to the namespace unless they start with ``/``."""

    odom: str = "odom"
    goal: str = "goal_pose"
    path: str = "cnr/path"
    image: str = "camera/image_raw/compressed"
    detection: str = "cnr/detection"


def bridge_key(namespace: str, topic: str) -> str:
    """The Zenoh key ``zenoh-bridge-ros2dds`` uses for ``topic`` under ``namespace``."""
    name = topic if topic.startswith("/") else f"{namespace.rstrip('/')}/{topic}"
    key = name.strip("/")
    chunks = key.split("/")
    if not key or "" in chunks or set(key) & _BAD_KEY_CHARS:
        raise ValueError(f"topic {topic!r} in namespace {namespace!r} gives key {key!r}: "
                         f"expected names like /cop1/odom (no empty part, none of * $ # ?)")
    return key
