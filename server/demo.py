"""``cnr demo``: the server, a simulated cop, robber and cameras on map A, one running session.

The agents are separate processes (``cnr robot``, ``cnr camera``) with their own Zenoh
sessions, connected to the server's loopback listener. The session starts with the policy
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
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

from policies.planning.solve_map import UPPER_TASK
from server.auth import operator_id
from server.event_payloads import Condition
from server.panel_links import panel_link
from server.planner import load_hierarchical
from server.policy_file import default_policy_path
from server.sessions import FINAL
from server.settings import Settings, split_csv
from server.solve_progress import SolveProgress, SolvingFallback, follow

CNR = [sys.executable, "-c", "from cnr.cli import main; main()"]


def agent_commands(settings: Settings) -> list[list[str]]:
    """The ``cnr robot``/``cnr camera`` command lines of the demo's simulated agents."""
    listen = split_csv(settings.zenoh_listen)
    endpoint = (split_csv(settings.zenoh_connect) or listen or ("tcp/127.0.0.1:7447",))[0]
    common = ["--site", settings.site, "--map", "mapA", "--connect", endpoint]
    return [
        [*CNR, "robot", "--role", "cop", "--id", settings.default_robot_id, *common],
        [*CNR, "robot", "--role", "robber", "--id", "robber1", "--mode", "goal", "--seed", "3",
         *common],
        [*CNR, "camera", *common],
    ]


def start_process(cmd: list[str], **kwargs: Any) -> subprocess.Popen[bytes]:
    """``cmd`` in a process group of its own, so that :func:`stop_processes` stops what it
    starts too (``cnr solve``'s worker processes)."""
    return subprocess.Popen(cmd, start_new_session=True, **kwargs)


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
def agents(settings: Settings) -> Iterator[list[subprocess.Popen[bytes]]]:
    procs = [start_process(cmd, stdout=subprocess.DEVNULL) for cmd in agent_commands(settings)]
    try:
        yield procs
    finally:
        stop_processes(procs)


def _solve_in_background(app: Any, settings: Settings,
                         stopping: threading.Event) -> subprocess.Popen[bytes] | None:
    """Start ``cnr solve`` for map A when no policy is cached; a thread loads its result.
    The process is returned so that the demo can stop it when it stops itself."""
    manager = app.state.manager
    world = manager.worlds["mapA"]
    path = default_policy_path(world, settings.policy_dir or settings.data_dir)
    if path.is_file():
        return None
    print(f"solving the map A policies into {path} (fallback planner until done)")
    # Its progress lines go to the API, the panel and (summarised) this console.
    progress = SolveProgress(world.name, [*world.room_names(), UPPER_TASK])
    manager.set_planner(world, SolvingFallback(world, progress))
    proc = start_process([*CNR, "solve", "mapA", "--out", str(path)], stderr=subprocess.PIPE)
    lines = (b.decode(errors="replace") for b in proc.stderr or ())
    threading.Thread(target=follow, args=(lines, progress, lambda m: print(m, flush=True)),
                     name="cnr-demo-solve-progress", daemon=True).start()

    def load() -> None:
        code = proc.wait()
        if stopping.is_set():
            return  # stopped with the demo: nothing failed
        planner = load_hierarchical(world, settings.policy_dir or settings.data_dir)
        if code != 0 or planner is None:
            progress.finish(False, f"cnr solve exited with code {code}" if code else
                            "the solved policy file could not be loaded")
            print("solving failed: the demo keeps the fallback planner")
            return
        progress.finish(True)
        manager.set_planner(world, planner)
        print("hierarchical policy loaded")

    threading.Thread(target=load, name="cnr-demo-solve", daemon=True).start()
    return proc


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def run_demo(settings: Settings, solve: bool = True) -> None:
    """Run until Ctrl-C or SIGTERM; either stops the agents and the solver it started."""
    import uvicorn

    from server.app import create_app
    from server.http_guard import uvicorn_config

    operator, experimenter = secrets.token_urlsafe(16), secrets.token_urlsafe(16)
    cfg = settings.model_copy(update={"operator_tokens": operator,
                                      "experimenter_tokens": experimenter})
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
    session = manager.create("mapA", Condition.BOTH)
    app.state.grants.grant(session.id, operator_id(operator), time.time())  # its own operator
    session.start()
    # SIGTERM (kill, a service manager) takes Ctrl-C's way out: by default it would end this
    # process alone and leave the cop, robber, cameras and solver running without it.
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _interrupt) if main else None
    stopping = threading.Event()
    solver = _solve_in_background(app, cfg, stopping) if solve else None
    base = f"http://{cfg.host}:{cfg.port}"
    try:
        with agents(cfg):
            print(f"\ncnr demo: session {session.id} on map A ({session.planner.name} planner)")
            # The token rides in the fragment: browsers never send it, so no log can hold it.
            print(f"  operator:     {panel_link(base, operator, session.id)}")
            print(f"  experimenter: {panel_link(base, experimenter, session.id, 'experimenter')}")
            if cfg.viser_enabled:
                print("  3-D scene:    in the panel's 3-D view (with truth on the experimenter's)")
            print(f"  API docs:     {base}/docs   health: {base}/api/health")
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
        stopping.set()
        stop_processes([solver] if solver is not None else [])
        if main:
            signal.signal(signal.SIGTERM, previous)
