"""`cnr bench service --json` prints one JSON object on stdout (viser's banner and "Server
stopped", which it prints even when told not to, went there and broke the JSON; the scene
server now keeps them in its debug log)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_bench_service_json_is_only_json() -> None:
    out = subprocess.run([sys.executable, "-c", "from cnr.cli import main; main()", "bench",
                          "service", "--json", "--seconds", "1", "--sessions", "1"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    figures = json.loads(out.stdout)
    assert figures["sessions_1"]["odom_to_waypoint"]["n"] >= 0
    assert "ros2_odom_to_goal" in figures["sessions_1"]
