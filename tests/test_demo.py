"""``cnr demo`` as a user runs it: server, simulated agents and the background solver come up,
and SIGTERM (``kill``, a service manager) stops every process the demo started, the solver's
workers included, instead of leaving the cop, robber, cameras and solver running on their
own. SIGKILL, which the demo cannot catch, ends them too (each watches the demo's pipe), and
the agents joined the demo's Zenoh router with this run's credentials: the printed command
for one more robot works, and no password reaches the log."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from test_server_support import free_port, wait_for

pytestmark = pytest.mark.slow


def _parents() -> dict[int, int]:
    """Live process -> its parent (Linux /proc; zombies count as gone)."""
    out = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                status = (entry / "status").read_text()
            except OSError:
                continue  # gone meanwhile
            fields = dict(line.split(":\t", 1) for line in status.splitlines() if ":\t" in line)
            if not fields.get("State", "").startswith("Z"):
                out[int(entry.name)] = int(fields.get("PPid", "0"))
    return out


def _children(pid: int) -> set[int]:
    return {p for p, parent in _parents().items() if parent == pid}


def _descendants(pid: int) -> set[int]:
    """Children, their children, and so on."""
    parents = _parents()
    found: set[int] = set()
    frontier = {pid}
    while frontier:
        frontier = {p for p, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


def _alive(pid: int) -> bool:
    try:
        state = next(line for line in Path(f"/proc/{pid}/status").read_text().splitlines()
                     if line.startswith("State:"))
    except (OSError, StopIteration):
        return False
    return "Z" not in state.split()[1]


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc")
def test_sigterm_stops_every_process_the_demo_started(tmp_path: Path) -> None:
    port = free_port()
    # Another free port for Zenoh: a second free_port() may hand back the first, not yet bound.
    zenoh_port = wait_for(lambda: (p if (p := free_port()) != port else None), what="a port")
    cmd = [sys.executable, "-c", "from cnr.cli import main; main()", "demo", "--port", str(port),
           "--data-dir", str(tmp_path), "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}"]
    # The fault handler: a crash on the way out says in the log where it happened.
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONFAULTHANDLER": "1"}
    log = (tmp_path / "demo.log").open("wb")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
    children: set[int] = set()
    try:
        def robots_alive() -> bool:
            text = (tmp_path / "demo.log").read_text()
            assert proc.poll() is None, text
            # The printed experimenter link carries its token in the fragment.
            found = re.search(r"experimenter: \S+#token=(\S+)", text)
            if found is None:
                return False
            try:
                health = httpx.get(f"http://127.0.0.1:{port}/api/health", headers={
                    "Authorization": f"Bearer {found.group(1)}"}).json()
            except httpx.TransportError:
                return False
            return {r["id"] for r in health["robots"] if r["alive"]} >= {"cop1", "robber1"}

        wait_for(robots_alive, timeout_s=60.0, what="the demo's cop and robber", poll_s=0.2)
        # Cop, robber, cameras and the solver (no policy is cached in a fresh data folder).
        def four_children() -> set[int] | None:
            kids = _children(proc.pid)
            return kids if len(kids) >= 4 else None

        children = wait_for(four_children, timeout_s=20.0, what="the demo's four child processes")
        # The solver's own worker processes too: stopping the demo must stop them.
        children = wait_for(lambda: (d if len(d := _descendants(proc.pid)) > len(children)
                                     else None),
                            timeout_s=60.0, what="the solver's worker processes")
        # Issue #16: the solve's progress on the demo's console (it said nothing until done),
        # and an experimenter link that opens the experimenter's page.
        wait_for(lambda: "background solve of mapA: " in (tmp_path / "demo.log").read_text(),
                 timeout_s=60.0, what="the solve's progress on the demo's console", poll_s=0.2)
        assert "&page=experimenter" in (tmp_path / "demo.log").read_text()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0, (tmp_path / "demo.log").read_text()
        wait_for(lambda: not any(_alive(c) for c in children), timeout_s=15.0,
                 what="every process the demo started to end", poll_s=0.1)
        assert "solve failed" not in (tmp_path / "demo.log").read_text()  # stopped, not failed
    finally:
        # Whatever failed above, leave no process of the demo behind.
        for pid in {proc.pid, *children, *_descendants(proc.pid)}:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        log.close()


def _health_robots(port: int, log_path: Path) -> set[str]:
    """The live robots health names, asked with the experimenter token the demo printed
    (without a token health says only up or down)."""
    found = re.search(r"experimenter: \S+#token=(\S+)", log_path.read_text())
    if found is None:
        return set()
    try:
        health = httpx.get(f"http://127.0.0.1:{port}/api/health",
                           headers={"Authorization": f"Bearer {found.group(1)}"}).json()
    except httpx.TransportError:
        return set()
    return {r["id"] for r in health["robots"] if r["alive"]}


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc")
def test_sigkill_of_the_demo_ends_every_process_it_started(tmp_path: Path) -> None:
    port = free_port()
    zenoh_port = wait_for(lambda: (p if (p := free_port()) != port else None), what="a port")
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    cmd = [sys.executable, "-c", "from cnr.cli import main; main()", "demo", "--port", str(port),
           "--data-dir", str(tmp_path), "--zenoh-listen", endpoint]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("CNR_ZENOH_USER", None), env.pop("CNR_ZENOH_PASSWORD", None)
    log_path = tmp_path / "demo.log"
    log = log_path.open("wb")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
    started: set[int] = set()
    extra: subprocess.Popen[bytes] | None = None
    folder: Path | None = None
    try:
        def robots_alive() -> bool:
            assert proc.poll() is None, log_path.read_text()
            return _health_robots(port, log_path) >= {"cop1", "robber1"}

        wait_for(robots_alive, timeout_s=60.0, what="the demo's cop and robber", poll_s=0.2)
        hint = wait_for(lambda: re.search(r"one more robot: env \$\(cat (\S+)\) cnr robot "
                                          r"(.*)", log_path.read_text()),
                        what="the hint for one more robot")
        env_file = Path(hint.group(1))
        folder = env_file.parent
        creds = dict(line.split("=", 1) for line in env_file.read_text().splitlines())
        assert oct(env_file.stat().st_mode & 0o777) == "0o600"
        # The printed command, run as printed (with the demo's interpreter for `cnr`).
        args = hint.group(2).split()
        assert args[args.index("--connect") + 1] == endpoint
        extra = subprocess.Popen([*cmd[:3], "robot", *args], env={**env, **creds},
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wait_for(lambda: "cop2" in _health_robots(port, log_path), timeout_s=60.0,
                 what="the extra robot started with the printed command", poll_s=0.2)
        started = wait_for(lambda: (d if len(d := _descendants(proc.pid)) > 4 else None),
                           timeout_s=60.0, what="the agents, the solver and its workers")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        wait_for(lambda: not any(_alive(c) for c in started), timeout_s=20.0,
                 what="every process the SIGKILLed demo started to end", poll_s=0.1)
        text = log_path.read_text()
        assert creds["CNR_ZENOH_PASSWORD"] not in text
    finally:
        for pid in {proc.pid, *started, *_descendants(proc.pid)}:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        if extra is not None:
            extra.kill()
            extra.wait()
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)  # what SIGKILL left: a dead run's
        log.close()


def test_demo_runs_on_a_map_of_ones_own(tmp_path: Path) -> None:
    """`cnr demo --map FILE`: the session, the robots and the cameras on that building."""
    from maps.generate import generate_map
    from maps.loader import dump_map_yaml

    world = generate_map(5, seed=7, cycles=1)
    floor = tmp_path / "floor.yaml"
    floor.write_text(dump_map_yaml(world))
    bad = tmp_path / "bad.yaml"
    bad.write_text("format: cnr-map/1\nname: bad\n")
    base = [sys.executable, "-c", "from cnr.cli import main; main()", "demo", "--data-dir",
            str(tmp_path / "data"), "--no-solve"]
    refused = subprocess.run([*base, "--map", str(bad), "--port", str(free_port())],
                             capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and f"{bad}: " in refused.stderr, refused.stderr
    port = free_port()
    zenoh_port = wait_for(lambda: (p if (p := free_port()) != port else None), what="a port")
    log_path = tmp_path / "demo.log"
    log = log_path.open("wb")
    proc = subprocess.Popen([*base, "--map", str(floor), "--port", str(port),
                             "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}"],
                            stdout=log, stderr=subprocess.STDOUT,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    cameras = {c.name.replace(" ", "-") for c in world.cameras}
    try:
        def everyone() -> bool:
            assert proc.poll() is None, log_path.read_text()
            return _health_robots(port, log_path) >= {"cop1", "robber1"} | cameras

        wait_for(everyone, timeout_s=90.0, what="the cop, robber and the map's cameras",
                 poll_s=0.3)
        text = log_path.read_text()
        assert f"on {world.name} (" in text
        token = re.search(r"experimenter: \S+#token=(\S+)", text).group(1)  # type: ignore[union-attr]
        sessions = httpx.get(f"http://127.0.0.1:{port}/api/sessions",
                             headers={"Authorization": f"Bearer {token}"}).json()
        running = [s for s in sessions if s["status"] == "running"]
        assert [s["map"] for s in running] == [world.name]
        assert (tmp_path / "data" / "maps" / f"{world.name}.yaml").is_file()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        log.close()
