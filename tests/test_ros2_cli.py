"""``cnr ros2`` and its config file: settings errors name the field, and the command really runs
several adapters in one process that authenticates to Zenoh like any robot."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import pytest
import ros2_fake_robot as fake
import zenoh
from test_server_support import free_port, wait_for
from typer.testing import CliRunner

from cnr.cli import app
from robot_agent import wire
from robot_agent.ros2_config import load_config
from robot_agent.ros2_topics import Topics
from robot_agent.zenoh_config import ZenohSettings

TWO = """
site: lab
robots:
  - id: cop1
  - id: tb4
    namespace: /turtle
    topics: {odom: /turtle/odometry/filtered}
    odom_frame: odom
    odom_to_map: [1.0, 2.0, 0.0]
"""


def test_help_names_each_topics_default() -> None:
    out = subprocess.run([sys.executable, "-m", "cnr", "ros2", "--help"], capture_output=True,
                         text=True, check=True, timeout=60, env={**os.environ, "COLUMNS": "200"})
    help_text = " ".join(out.stdout.split())
    for name, default in asdict(Topics()).items():
        assert f"--{name}-topic" in help_text and f"(default {default})" in help_text, name


def test_config_file_reads_several_robots(tmp_path: Path) -> None:
    f = tmp_path / "robots.yaml"
    f.write_text(TWO)
    cfg = load_config(f)
    assert [r.id for r in cfg.robots] == ["cop1", "tb4"]
    assert cfg.robots[0].ros_namespace() == "/cop1"
    assert cfg.robots[1].ros_topics().odom == "/turtle/odometry/filtered"
    assert cfg.robots[1].ros_topics().goal == "goal_pose"
    assert cfg.robots[1].frames().odom_to_map.apply(0.0, 0.0, 0.0) == (1.0, 2.0, 0.0)


@pytest.mark.parametrize(("text", "message"), [
    ("robots:\n  - id: cop1\n    odom_topic: odom\n", "robots.0.odom_topic: Extra inputs"),
    ("robots:\n  - id: cop1\n    odom_to_map: [0, 0, .nan]\n", "robots.0.odom_to_map.2"),
    ("robots:\n  - id: cop1\n    confidence: 2\n", "robots.0.confidence"),
    ("robots:\n  - id: co/p1\n", "forbidden character"),
    ("robots:\n  - id: cop1\n  - id: cop1\n", "['cop1'] appear more than once"),
    ("robots:\n  - id: cop1\n    goal_frame: base_link\n", "robots.0 (cop1): goal_frame"),
    ("robots:\n  - id: cop1\n    topics: {odom: 'a//b'}\n", "robots.0 (cop1): topics.odom"),
    ("robots: []\n", "robots: List should have at least 1 item"),
    ("robots: [\n", "cannot read"),
])
def test_config_errors_name_the_file_field_and_value(tmp_path: Path, text: str,
                                                     message: str) -> None:
    f = tmp_path / "robots.yaml"
    f.write_text(text)
    with pytest.raises(ValueError) as err:
        load_config(f)
    assert str(f) in str(err.value) and message in str(err.value)


def test_bad_flags_are_named() -> None:
    runner = CliRunner()
    r = runner.invoke(app, ["ros2", "--odom-to-map", "1,2"])
    assert r.exit_code == 2 and "--odom-to-map '1,2'" in r.output
    r = runner.invoke(app, ["ros2", "--config", "x.yaml", "--id", "cop2"])
    assert r.exit_code == 2 and "drop --id" in r.output


@pytest.mark.slow
def test_cnr_ros2_runs_a_config_file_with_user_and_password(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    users = tmp_path / "users.txt"
    users.write_text("robot:secret\n")
    (tmp_path / "robots.yaml").write_text(TWO)
    got: list[wire.Message] = []
    alive: list[str] = []
    # The hub stands for the router (or the listening server): it admits the right password.
    with ZenohSettings(listen=(endpoint,), usrpwd_dictionary_file=users).open() as hub:
        hub.declare_subscriber("cnr/lab/robot/*/odom", lambda s: got.append(
            wire.decode(str(s.key_expr), s.payload.to_bytes())))
        hub.liveliness().declare_subscriber(
            wire.liveliness_sub("lab"), lambda s: alive.append(
                f"{s.kind == zenoh.SampleKind.PUT}:{s.key_expr}"), history=True)
        env = {**os.environ, "CNR_ZENOH_USER": "robot", "CNR_ZENOH_PASSWORD": "secret",
               "PYTHONUNBUFFERED": "1"}
        # Started as a non-interactive shell starts a background job, with SIGINT ignored
        # (as when the suite itself runs in the background): Ctrl-C must still stop it.
        cmd = ["sh", "-c", 'trap "" INT; exec "$0" "$@"', sys.executable, "-c",
               "from cnr.cli import main; main()", "ros2", "--config",
               str(tmp_path / "robots.yaml"), "--connect", endpoint]
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        try:
            wait_for(lambda: {"True:cnr/lab/robot/cop1/alive",
                              "True:cnr/lab/robot/tb4/alive"} <= set(alive), timeout_s=30.0,
                     what="both adapters' liveliness tokens")

            def both_forwarded() -> bool:
                hub.put("cop1/odom", fake.cdr(fake.odometry(1.0, 1.0, 1.0, 0.0, 0.0, 0.0)))
                hub.put("turtle/odometry/filtered",
                        fake.cdr(fake.odometry(2.0, 0.5, 0.5, 0.0, 0.0, 0.0)))
                ids = {(m.robot_id, m.x_m, m.y_m) for m in got if isinstance(m, wire.Odometry)}
                return {("cop1", 1.0, 1.0), ("tb4", 1.5, 2.5)} <= ids

            wait_for(both_forwarded, timeout_s=20.0, what="odometry of both robots", poll_s=0.2)
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                out = proc.communicate(timeout=30)[0].decode()
            except subprocess.TimeoutExpired:
                proc.kill()
                out = proc.communicate()[0].decode()
                raise AssertionError(f"cnr ros2 ignored SIGINT:\n{out}") from None
        assert proc.returncode == 0, out
        assert "ros2 tb4: turtle/odometry/filtered -> cnr/lab/robot/tb4/odom" in out
        wait_for(lambda: "False:cnr/lab/robot/tb4/alive" in alive, what="token released")
