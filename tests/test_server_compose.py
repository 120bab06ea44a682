"""docker-compose.yml: a Zenoh router, the server, simulated robots and cameras as services,
every Zenoh client connecting to the router."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

COMPOSE = Path(__file__).resolve().parents[1] / "docker-compose.yml"
ROUTER = "tcp/zenohd:7447"
ENV = {"CNR_OPERATOR_TOKENS": "a", "CNR_EXPERIMENTER_TOKENS": "b",
       **{f"CNR_ZENOH_PASSWORD_{n}": "p" for n in ("SERVER", "COP1", "ROBBER1", "CAMERAS",
                                                    "COP2", "ROS2BRIDGE")}}


def _services() -> dict[str, Any]:
    data = yaml.safe_load(COMPOSE.read_text(encoding="utf-8"))
    services: dict[str, Any] = data["services"]
    return services


def test_services_commands_ports_and_router_endpoints() -> None:
    s = _services()
    assert {"zenohd", "server", "cop", "robber", "cameras"} <= set(s)
    assert s["zenohd"]["image"].startswith("eclipse/zenoh:")
    assert "7447:7447" in s["zenohd"]["ports"]
    assert s["server"]["command"][:2] == ["cnr", "serve"] and "8000:8000" in s["server"]["ports"]
    env = s["server"]["environment"]
    assert env["CNR_ZENOH_CONNECT"] == ROUTER and env["CNR_ZENOH_MODE"] == "client"
    for name, role in (("cop", "robot"), ("robber", "robot"), ("cameras", "camera")):
        cmd = s[name]["command"]
        assert cmd[:2] == ["cnr", role]
        assert cmd[cmd.index("--connect") + 1] == ROUTER
        assert cmd[cmd.index("--zenoh-mode") + 1] == "client"
        assert "zenohd" in s[name]["depends_on"]


def test_commands_parse_with_the_real_cli() -> None:
    # Every service's command must be a valid `cnr` invocation (checked with --help).
    from typer.testing import CliRunner

    from cnr.cli import app

    runner = CliRunner()
    for name in ("server", "cop", "robber", "cameras"):
        cmd = _services()[name]["command"]
        result = runner.invoke(app, [cmd[1], "--help"])
        assert result.exit_code == 0, (name, result.output)
        for opt in (c for c in cmd[2:] if c.startswith("--")):
            assert opt in result.output, (name, opt)


def test_docker_compose_config_validates() -> None:
    exe = shutil.which("docker-compose")
    if exe is None:
        pytest.skip("docker-compose binary not installed: the YAML checks above still ran")
    out = subprocess.run([exe, "-f", str(COMPOSE), "config"], capture_output=True, text=True,
                         env={**os.environ, **ENV}, timeout=60, check=False)
    assert out.returncode == 0, out.stderr
    assert ROUTER in out.stdout
