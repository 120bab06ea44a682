"""The ROS 2 part of ``cnr bench service``: odometry -> goal latency through the adapter.

A ROS 2 robot as ``zenoh-bridge-ros2dds`` shows it (CDR ``nav_msgs/msg/Odometry`` at 10 Hz on
``ros0/odom``, goals received as ``geometry_msgs/msg/PoseStamped`` on ``ros0/goal_pose``) in its
own Zenoh session, behind a :class:`robot_agent.ros2_adapter.Ros2Adapter` in another session
(as ``cnr ros2`` would be), connected to the benchmark's server like the native robots. The
latency is measured the same way as the native contract's: from the odometry stamp the policy
step used to the goal's arrival at the robot.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import zenoh

from robot_agent import ros2_msgs as rm
from robot_agent.ros2_adapter import Ros2Adapter
from robot_agent.zenoh_config import ZenohSettings

ROBOT_ID = "ros0"


class Ros2BenchRobot:
    """Robot session + adapter session; ``received`` holds (goal stamp, receive wall time)."""

    def __init__(self, server_endpoint: str, adapter_port: int, xy: tuple[float, float]) -> None:
        self.xy = xy
        self.received: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self.adapter_session = ZenohSettings(listen=(f"tcp/127.0.0.1:{adapter_port}",),
                                             connect=(server_endpoint,)).open()
        self.adapter = Ros2Adapter(self.adapter_session, "lab", ROBOT_ID).start()
        self.session = ZenohSettings.agent_default(f"tcp/127.0.0.1:{adapter_port}").open()
        self.session.declare_subscriber(f"{ROBOT_ID}/goal_pose", self._on_goal)
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _on_goal(self, sample: zenoh.Sample) -> None:
        now = time.time()
        goal = rm.decode(sample.payload.to_bytes(), rm.POSE_STAMPED, "goal")
        self.received.append((rm.stamp_s(goal.header.stamp), now))

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            msg = rm.odometry_msg(time.time(), self.xy[0], self.xy[1], 0.0)
            self.session.put(f"{ROBOT_ID}/odom", rm.encode(msg))

    def latencies(self, tick_log: Any) -> list[float]:
        """Goal receive time - odometry stamp, for each goal matched to its policy step."""
        # The goal's stamp went through ROS' (sec, nanosec) and back: exact for Unix times, whose
        # float64 resolution (~0.2 us) is coarser than a nanosecond (tests/test_ros2_msgs.py).
        by_stamp = {t[4]: t for t in tick_log if t[4] is not None}
        out = []
        for stamp, recv in self.received:
            t = by_stamp.get(stamp)
            if t is not None and t[3] is not None:
                out.append(recv - t[3])
        return out

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2)
        self.session.close()
        self.adapter.stop()
        self.adapter_session.close()
