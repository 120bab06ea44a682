"""docker-compose.yml's ROS 2 example: zenoh-bridge-ros2dds beside the router and `cnr ros2`
mapping its keys (the whole file is validated by `docker-compose config` in
tests/test_server_compose.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from typer.testing import CliRunner

from cnr.cli import app
from robot_agent.ros2_topics import bridge_key

COMPOSE = Path(__file__).resolve().parents[1] / "docker-compose.yml"


def _services() -> dict[str, Any]:
    services: dict[str, Any] = yaml.safe_load(COMPOSE.read_text(encoding="utf-8"))["services"]
    return services


def _opt(cmd: list[str], name: str) -> str:
    return cmd[cmd.index(name) + 1]


def test_bridge_and_adapter_agree_on_router_namespace_and_version() -> None:
    s = _services()
    bridge, adapter = s["ros2-bridge"], s["ros2-adapter"]
    # The bridge is Zenoh too: its version must be the router's.
    assert bridge["image"].split(":")[1] == s["zenohd"]["image"].split(":")[1]
    assert bridge["image"].startswith("eclipse/zenoh-bridge-ros2dds:")
    b, a = bridge["command"], adapter["command"]
    # Host network (to see the robot's DDS traffic): the router is on the host's port 7447.
    assert bridge["network_mode"] == "host" and "7447:7447" in s["zenohd"]["ports"]
    assert _opt(b, "--connect") == "tcp/127.0.0.1:7447" and _opt(b, "--mode") == "client"
    assert "--no-multicast-scouting" in b
    assert a[:2] == ["cnr", "ros2"] and _opt(a, "--connect") == "tcp/zenohd:7447"
    assert _opt(a, "--zenoh-mode") == "client"
    # The bridge prefixes its namespace to every topic; the adapter expects that prefix.
    ns = _opt(b, "--namespace")
    assert bridge_key(_opt(a, "--namespace"), "odom") == bridge_key(ns, "odom") == "cop2/odom"


def test_adapter_command_parses_with_the_real_cli() -> None:
    cmd = _services()["ros2-adapter"]["command"]
    result = CliRunner().invoke(app, [cmd[1], "--help"])
    assert result.exit_code == 0, result.output
    for opt in (c for c in cmd[2:] if c.startswith("--")):
        assert opt in result.output, opt
