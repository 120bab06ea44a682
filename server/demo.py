"""``cnr demo``: the server, a simulated cop, robber and cameras on map A (or ``--map FILE``),
one running session.

The agents are separate processes (``cnr robot``, ``cnr camera``) with their own Zenoh
sessions, connected as clients to the server's loopback listener, which is a Zenoh router
enforcing this run's access control (``server/demo_zenoh.py``): each agent authenticates
with its own random password. They end with the demo, even a SIGKILLed one
(``robot_agent/parent_watch.py``). The session starts with the policy
cached in the data folder if there is one; otherwise with the fallback planner while ``cnr
solve`` runs in the background (its progress bar on this terminal), and switches to the
hierarchical policy when the solved file lands.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from maps import BUNDLED, bundled_map_path, resolve_map_path
from maps.fields import MapError, MapProblem
from maps.loader import load_map
from maps.model import Map
from robot_agent.parent_watch import ParentPipe
from server.auth import operator_id
from server.demo_zenoh import DemoZenoh, make_demo_zenoh
from server.event_payloads import Condition
from server.local_run import CNR
from server.map_library import replace_map_file
from server.panel_links import panel_link
from server.sessions import FINAL
from server.settings import Settings, split_csv


def agent_endpoint(settings: Settings) -> str:
    listen = split_csv(settings.zenoh_listen)
    return (split_csv(settings.zenoh_connect) or listen or ("tcp/127.0.0.1:7447",))[0]


def agent_commands(settings: Settings, map_ref: str = "mapA") -> list[tuple[str, list[str]]]:
    """(Zenoh identity, ``cnr robot``/``cnr camera`` command line) of each simulated agent;
    ``map_ref`` is a bundled map's name or a map file's path."""
    common = ["--site", settings.site, "--map", map_ref, "--zenoh-mode", "client",
              "--connect", agent_endpoint(settings)]
    cop = settings.default_robot_id
    return [
        (cop, [*CNR, "robot", "--role", "cop", "--id", cop, *common]),
        ("robber1", [*CNR, "robot", "--role", "robber", "--id", "robber1", "--mode", "goal",
                     "--seed", "3", *common]),
        ("cameras", [*CNR, "camera", *common]),
    ]


def start_process(cmd: list[str], parent: ParentPipe, env: dict[str, str] | None = None,
                  **kwargs: Any) -> subprocess.Popen[bytes]:
    """``cmd`` in a process group of its own, so that :func:`stop_processes` stops what it
    starts too (``cnr solve``'s worker processes), watching ``parent`` so that the group
    also ends when the demo dies without stopping it."""
    child_env = parent.child_env({**os.environ, **(env or {})})
    return subprocess.Popen(cmd, start_new_session=True, env=child_env,
                            pass_fds=(parent.read_fd,), **kwargs)


def _signal_group(p: subprocess.Popen[bytes], sig: int) -> None:
    with contextlib.suppress(ProcessLookupError):  # the whole group has ended
        os.killpg(p.pid, sig)


def stop_processes(procs: list[subprocess.Popen[bytes]]) -> None:
    """SIGTERM to each process's group, then wait; SIGKILL to what is still up after 5 s."""
    for p in procs:
        _signal_group(p, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            _signal_group(p, signal.SIGKILL)
            p.wait()


@contextlib.contextmanager
def agents(settings: Settings, parent: ParentPipe, zenoh: DemoZenoh | None,
           map_ref: str = "mapA") -> Iterator[list[subprocess.Popen[bytes]]]:
    procs = [start_process(cmd, parent, zenoh.env(name) if zenoh else None,
                           stdout=subprocess.DEVNULL)
             for name, cmd in agent_commands(settings, map_ref)]
    try:
        yield procs
    finally:
        stop_processes(procs)


def _solve_in_background(app: Any, settings: Settings, parent: ParentPipe,
                         demo_map: DemoMap) -> None:
    """Start the server's background solve of the demo's map when no current policy is
    cached (``server.solve_jobs``: sessions run the fallback planner, which carries the
    solve's progress, until the policy is loaded). The solver watches the demo's parent
    pipe, so it ends with the demo even when the demo is killed; the server stops it with
    the demo otherwise."""
    world = app.state.manager.worlds[demo_map.name]
    if app.state.manager.planner(world).name == "hierarchical":  # a current policy loaded
        return
    job = app.state.solve_jobs.start(
        world, demo_map.ref,
        spawn=lambda cmd: start_process(cmd, parent, stdout=subprocess.DEVNULL,
                                        stderr=subprocess.PIPE),
        echo=lambda line: print(line, flush=True))
    print(f"solving the {world.name} policies into {job.policy_path} (fallback planner until "
          "done)")


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


@dataclass(frozen=True, slots=True)
class DemoMap:
    """The demo's building: its name on the server and what the agents are given."""

    name: str
    ref: str  # a bundled name, or the map file's path (agents and cnr solve take either)
    world: Map


def demo_map(settings: Settings, map_file: Path | None) -> DemoMap:
    """Map A, or ``map_file`` checked and copied into the server's maps folder (so the
    server knows it, now and after a restart; an older copy of the same map name is
    replaced: the file given is the one the demo runs). ``MapError`` names its problems."""
    if map_file is None:
        return DemoMap("mapA", "mapA", load_map(bundled_map_path("mapA")))
    path = resolve_map_path(map_file)
    world = load_map(path)
    if world.name in BUNDLED:
        bundled = load_map(bundled_map_path(world.name))
        if bundled.digest != world.digest:
            raise MapError([MapProblem(str(path), "name", f"{world.name!r} is a bundled map's "
                                       "name; give your map another")])
        return DemoMap(world.name, world.name, bundled)
    kept = replace_map_file(settings.maps_folder, world, path)
    return DemoMap(world.name, str(kept), world)


def run_demo(settings: Settings, solve: bool = True, map_file: Path | None = None) -> None:
    """Run until Ctrl-C or SIGTERM; either stops the agents and the solver it started.
    With ``--zenoh-connect`` (an outside router) access control is that router's; otherwise
    the server's session is the router, with this run's credentials and ACL."""
    building = demo_map(settings, map_file)
    settings = settings.model_copy(update={"viser_map": building.name})
    parent = ParentPipe()
    zenoh = (None if split_csv(settings.zenoh_connect)
             else make_demo_zenoh(settings.site, settings.default_robot_id, building.world))
    try:
        _run_demo(settings, solve, parent, zenoh, building)
    finally:
        if zenoh is not None:
            zenoh.close()
        parent.close()


def _more_robot_hint(cfg: Settings, zenoh: DemoZenoh) -> str:
    """How to start one more robot with this run's spare identity (no password printed)."""
    return (f"  one more robot: env $(cat {zenoh.spare_env_file}) cnr robot --role cop "
            f"--id {zenoh.spare_robot} --site {cfg.site} --zenoh-mode client "
            f"--connect {agent_endpoint(cfg)}")


def _run_demo(settings: Settings, solve: bool, parent: ParentPipe,
              zenoh: DemoZenoh | None, building: DemoMap) -> None:
    import uvicorn

    from server.app import create_app
    from server.http_guard import uvicorn_config

    operator, experimenter = secrets.token_urlsafe(16), secrets.token_urlsafe(16)
    update: dict[str, Any] = {"operator_tokens": operator, "experimenter_tokens": experimenter}
    if zenoh is not None:
        update.update(zenoh_mode="router", zenoh_usrpwd_file=zenoh.usrpwd_file,
                      zenoh_acl_file=zenoh.acl_file)
    cfg = settings.model_copy(update=update)
    app = create_app(cfg)
    server = uvicorn.Server(uvicorn_config(app, cfg, log_level="warning"))
    # The main thread waits on this event, not on Thread.join: in Python 3.11 a Ctrl-C that
    # interrupts join() marks the thread finished while it runs, and the demo would then exit
    # before the server's lifespan has closed Zenoh and SQLite.
    served = threading.Event()

    def serve() -> None:
        try:
            server.run()
        finally:
            served.set()

    threading.Thread(target=serve, name="cnr-demo-http", daemon=True).start()
    deadline = time.monotonic() + 60
    while not server.started:
        if served.is_set() or time.monotonic() > deadline:
            raise SystemExit(
                f"the server did not start: is port {cfg.port} (HTTP) or a Zenoh endpoint "
                f"({cfg.zenoh_listen or 'none'}) already in use? (see the log above)"
            )
        time.sleep(0.05)  # polling uvicorn's own flag: it has no event to wait on
    manager = app.state.manager
    # A demo drives one simulated cop: sessions left running by an earlier demo on the same
    # data folder would steer it too, so they end here (their logs stay).
    for old in manager.all():
        if old.status not in FINAL:
            old.stop("superseded by a new demo session")
    session = manager.create(building.name, Condition.BOTH)
    app.state.grants.grant(session.id, operator_id(operator), time.time())  # its own operator
    session.start()
    # SIGTERM (kill, a service manager) takes Ctrl-C's way out: by default it would end this
    # process alone and leave the cop, robber, cameras and solver running without it.
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _interrupt) if main else None
    if solve:
        _solve_in_background(app, cfg, parent, building)
    base = f"http://{cfg.host}:{cfg.port}"
    try:
        with agents(cfg, parent, zenoh, building.ref):
            print(f"\ncnr demo: session {session.id} on {building.name} "
                  f"({session.planner.name} planner)")
            # The token rides in the fragment: browsers never send it, so no log can hold it.
            print(f"  operator:     {panel_link(base, operator, session.id)}")
            print(f"  experimenter: {panel_link(base, experimenter, session.id, 'experimenter')}")
            if cfg.viser_enabled:
                print("  3-D scene:    in the panel's 3-D view (with truth on the experimenter's)")
            print(f"  API docs:     {base}/docs   health: {base}/api/health")
            if zenoh is not None:
                print(_more_robot_hint(cfg, zenoh))
            print("Ctrl-C to stop.")
            try:
                served.wait()
            except KeyboardInterrupt:
                pass
            finally:
                # The server first (its lifespan closes Zenoh, then SQLite), then the agents:
                # an agent's departure then reaches no closed store.
                server.should_exit = True
                served.wait(timeout=10)
    finally:
        if main:
            signal.signal(signal.SIGTERM, previous)
