"""A finished session's robots as its event log last recorded them.

Once a session is captured or stopped, the robot holding its id may serve another session (or
be gone): live presence would say nothing true about this one. The stored events do: the last
``odometry`` event is where the cop was, and the last ``robot_lost``/``robot_returned`` says
whether it was there at the end.
"""

from __future__ import annotations

from typing import Any

from server.event_payloads import EventKind
from server.store import EventStore


def recorded_robots(store: EventStore, session_id: str, robot_id: str) -> list[dict[str, Any]]:
    """``[{id, role, alive: False, recorded: True, pose, last_seen_s, lost_at_end}]``."""
    odom = store.last_event(session_id, [EventKind.ODOMETRY])
    presence = store.last_event(session_id, [EventKind.ROBOT_LOST, EventKind.ROBOT_RETURNED])
    pose = None if odom is None else (odom.payload["x_m"], odom.payload["y_m"],
                                      odom.payload["heading_rad"])
    seen = None if odom is None else odom.stamp_s
    lost = presence is not None and presence.kind is EventKind.ROBOT_LOST
    return [{"id": robot_id, "role": "cop", "alive": False, "recorded": True, "pose": pose,
             "last_seen_s": seen, "lost_at_end": lost}]
