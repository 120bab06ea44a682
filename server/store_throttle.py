"""Which odometry stamps to store (re-exported by :mod:`server.store`)."""

from __future__ import annotations

import math

from server.store_schema import finite_stamp


class OdometryThrottle:
    """Decides which odometry stamps to store, at most one per ``min_interval_s`` per robot.

    A stamp is kept when it is at least ``min_interval_s`` after the robot's last kept stamp
    (less a 1 µs slack, so that 10 Hz stamps written as 0.1 s steps are not lost to rounding);
    stamps going back in time are dropped.
    """

    SLACK_S = 1e-6

    def __init__(self, min_interval_s: float) -> None:
        interval = finite_stamp(min_interval_s, "min_interval_s")
        if interval < 0.0:
            raise ValueError(f"min_interval_s: must be >= 0, got {min_interval_s!r}")
        self.min_interval_s = interval
        self._last_s: dict[str, float] = {}

    def should_store(self, stamp_s: float, robot_id: str = "") -> bool:
        stamp = finite_stamp(stamp_s)
        last = self._last_s.get(robot_id, -math.inf)
        if stamp - last < self.min_interval_s - self.SLACK_S or stamp < last:
            return False
        self._last_s[robot_id] = stamp
        return True
