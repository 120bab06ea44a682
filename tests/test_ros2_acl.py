"""A ROS 2 robot under the site's access control: ``zenoh-bridge-ros2dds`` (identity role
``ros2-bridge``) and ``cnr ros2`` (``ros2-adapter``) each authenticate, the robot's topics
reach the server through the adapter and the server's goals reach the robot, while neither
identity may speak outside its part (the bridge puts no cnr key; another cop puts no ROS
topic of this robot)."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import ros2_fake_robot as fake
import zenoh
from test_server_support import free_port, wait_for

from maps.model import Map
from robot_agent import wire
from robot_agent.ros2_adapter import Ros2Adapter
from robot_agent.zenoh_acl import Identity, access_control, new_credentials, write_usrpwd_file
from robot_agent.zenoh_config import ZenohSettings

SITE = "lab"
IDENTITIES = [Identity("cop1", "ros2-adapter", ("cop1",)),
              Identity("bridge1", "ros2-bridge", ("cop1",)),
              Identity("cop2", "cop", ("cop2",))]


class Inbox:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.got: list[tuple[str, bytes]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.got.append((str(sample.key_expr), sample.payload.to_bytes()))

    def count(self, key: str) -> int:
        with self.lock:
            return sum(k == key for k, _ in self.got)

    def payloads(self, key: str) -> list[bytes]:
        with self.lock:
            return [p for k, p in self.got if k == key]


def test_the_ros2_path_works_under_the_acl_and_stays_in_its_lane(tmp_path: Path,
                                                                 map_a: Map) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    creds = new_credentials([*(i.name for i in IDENTITIES), "server"])
    users = write_usrpwd_file(tmp_path / "users.txt", creds)

    def client(name: str) -> ZenohSettings:
        return ZenohSettings(mode="client", connect=(endpoint,), username=name,
                             password=creds[name])

    router = ZenohSettings(mode="router", listen=(endpoint,), usrpwd_dictionary_file=users,
                           access_control=access_control(SITE, IDENTITIES)).open()
    entities: list[Any] = []
    try:
        with client("server").open() as server, client("bridge1").open() as bridge, \
                client("cop1").open() as adapter_s, client("cop2").open() as cop2:
            heard = Inbox()
            entities.append(server.declare_subscriber(f"{wire.PREFIX}/{SITE}/**", heard))
            robot = fake.FakeRos2Robot(bridge, "/cop1", map_a)
            with robot, Ros2Adapter(adapter_s, SITE, "cop1", "/cop1") as ad:
                odom_key = wire.odom_key(SITE, "cop1")
                wait_for(lambda: heard.count(odom_key) >= 3, timeout_s=20.0,
                         what="the robot's odometry at the server, through the adapter")
                x, y = map_a.room("kitchen").centroid_xy

                def goal_arrived() -> bool:  # re-sent: the first may precede the links
                    server.put(wire.waypoint_key(SITE, "cop1"), wire.encode(wire.Waypoint(
                        session_id="s1", robot_id="cop1", stamp_s=time.time(), x_m=x,
                        y_m=y, path=[])))
                    return bool(robot.goals)

                wait_for(goal_arrived, timeout_s=20.0, what="the server's goal at the robot",
                         poll_s=0.3)
                goal = robot.goals[-1][0]
                assert (goal.pose.position.x, goal.pose.position.y) == (x, y)
                # Out of its lane: the bridge writes cnr odometry itself; cop2 forges the
                # robot's ROS odometry; neither gets through.
                before_odom, before_fwd = heard.count(odom_key), ad.forwarded["odom"]
                odom = wire.Odometry(robot_id="cop1", stamp_s=time.time(), x_m=0.0, y_m=0.0,
                                     heading_rad=0.0, v_mps=0.0, omega_rps=0.0)
                forged = wire.encode(odom)
                for _ in range(5):
                    bridge.put(odom_key, forged)
                    cop2.put("cop1/odom", fake.cdr(fake.odometry(1.0, 9.0, 9.0, 0.0, 0.0,
                                                                  0.0)))
                time.sleep(0.5)  # what could arrive has: the legitimate stream keeps flowing
                wait_for(lambda: heard.count(odom_key) > before_odom + 2, timeout_s=10.0,
                         what="more legitimate odometry")
                received = heard.payloads(odom_key)
                assert forged not in received, "the bridge put cnr odometry itself"
                poses = [wire.decode(odom_key, b) for b in received]
                assert all((o.x_m, o.y_m) != (9.0, 9.0) for o in poses), \
                    "cop2's forged ROS odometry was forwarded"
                assert ad.stats.rejected == {}, ad.stats.rejected
                assert ad.forwarded["odom"] > before_fwd
    finally:
        for e in entities:
            e.undeclare()
        router.close()
