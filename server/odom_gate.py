"""Plausibility checks on a robot's odometry before the server keeps it.

The wire contract (``robot_agent.wire``) only guarantees finite numbers; a pose of x = 1e300 is
finite and still made every policy step fail. This gate refuses, per robot, a pose outside the
map's bounds (plus a margin), a stamp that is not after the last accepted one, and a jump the
robot cannot have driven. Each refusal is a :class:`robot_agent.wire.WireError` whose
``reason`` is the counter label. A refused message changes nothing: the last good pose stays.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

from robot_agent import wire

Bounds = tuple[float, float, float, float]  # xmin, ymin, xmax, ymax [m]

OUTSIDE_MAP = "odom_outside_map"
STAMP_BACK = "odom_stamp_back"
TOO_FAST = "odom_too_fast"
BAD_HEADING = "odom_heading"


@dataclass(frozen=True, slots=True)
class OdomLimits:
    max_speed_mps: float = 2.0
    #: Tolerance around the map's bounds (localisation noise near an outer wall).
    margin_m: float = 1.0
    #: Allowed on top of ``max_speed * dt``: a localiser's correction, timestamp jitter.
    jump_slack_m: float = 0.5
    #: Unwrapped headings are fine; beyond this the angle has no precision left.
    max_abs_heading_rad: float = 1e4


class OdomGate:
    """Thread-safe; :meth:`reset` a robot when it (re)appears, it may have been moved."""

    def __init__(self, limits: OdomLimits | None = None) -> None:
        self.limits = limits or OdomLimits()
        self._last: dict[str, wire.Odometry] = {}
        self._lock = threading.Lock()

    def reset(self, robot_id: str) -> None:
        with self._lock:
            self._last.pop(robot_id, None)

    def check(self, msg: wire.Odometry, bounds: Bounds | None) -> None:
        """Accept ``msg`` (it becomes the reference for the next one) or raise ``WireError``."""
        lim, rid = self.limits, msg.robot_id
        if abs(msg.heading_rad) > lim.max_abs_heading_rad:
            raise wire.WireError(BAD_HEADING, f"robot {rid}: heading_rad {msg.heading_rad!r} "
                                 f"beyond +-{lim.max_abs_heading_rad:g}")
        if bounds is not None:
            x0, y0, x1, y1 = bounds
            m = lim.margin_m
            if not (x0 - m <= msg.x_m <= x1 + m and y0 - m <= msg.y_m <= y1 + m):
                raise wire.WireError(OUTSIDE_MAP, f"robot {rid}: (x_m, y_m) = ({msg.x_m!r}, "
                                     f"{msg.y_m!r}) outside the map {bounds} + {m:g} m")
        with self._lock:
            last = self._last.get(rid)
            if last is not None:
                dt = msg.stamp_s - last.stamp_s
                if not dt > 0.0:
                    raise wire.WireError(STAMP_BACK, f"robot {rid}: stamp_s {msg.stamp_s!r} "
                                         f"is not after the last accepted {last.stamp_s!r}")
                dist = math.hypot(msg.x_m - last.x_m, msg.y_m - last.y_m)
                # Grows with the gap: after a real relocalisation the pose is accepted again
                # once the robot could have got there.
                allowed = lim.max_speed_mps * dt + lim.jump_slack_m
                if dist > allowed:
                    raise wire.WireError(TOO_FAST, f"robot {rid}: moved {dist:.3g} m in "
                                         f"{dt:.3g} s (max {lim.max_speed_mps:g} m/s + "
                                         f"{lim.jump_slack_m:g} m)")
            self._last[rid] = msg
