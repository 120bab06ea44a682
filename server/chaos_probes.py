"""Fault probes for ``cnr bench chaos``: each runs real parts, returns one figure, cleans up.

* :func:`freeze_detect_ms`: SIGSTOP of a real ``cnr robot`` process -> its session pauses for
  stale odometry (the Zenoh lease alone would take 10 s).
* :func:`kill_detect_ms`: SIGKILL of a real ``cnr robot`` -> its session pauses (the link
  closes, so liveliness usually says it first; staleness is the fallback).
* :func:`replay_equal`: policy steps failed on purpose (an exception before fusion, another in
  the planner after it) and absurd odometry among good odometry, with statements and answers
  acknowledged throughout -> is the live belief exactly the belief replayed from the store?

The server side is in process (a :class:`SessionManager`, a :class:`ZenohBridge` on a free
loopback port, SQLite in a temporary folder), as ``cnr serve`` builds it, minus HTTP.
"""

from __future__ import annotations

import os
import signal
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from maps import bundled_map_path
from maps.loader import load_map
from maps.model import Map
from policies.mixtures.gaussian import GaussianMixture
from robot_agent import wire
from robot_agent.zenoh_config import ZenohSettings
from server.event_payloads import Condition
from server.local_run import CNR, free_port
from server.manager import SessionManager
from server.planner import FallbackPlanner, Plan, Planner
from server.session_replay import replay_belief, step_inputs_from_events
from server.session_supervision import LOST, STALE
from server.sessions import LiveSession
from server.settings import REPO_ROOT
from server.store import EventStore
from server.store_schema import SessionStatus
from server.zenoh_bridge import ZenohBridge

SITE, ROBOT = "lab", "cop1"


def _until(pred: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.002) -> float:
    """Poll ``pred``; the monotonic time it first held, or TimeoutError naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while True:
        now = time.monotonic()
        if pred():
            return now
        if now > deadline:
            raise TimeoutError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(poll_s)


@dataclass
class Rig:
    manager: SessionManager
    bridge: ZenohBridge
    store: EventStore
    world: Map
    endpoint: str


@contextmanager
def rig(data_dir: Path | None = None, *, odom_stale_s: float = 1.0,
        rate_hz: float = 2.0) -> Iterator[Rig]:
    """The server's session side on a free loopback port, SQLite under ``data_dir`` (default:
    a temporary folder removed afterwards)."""
    with tempfile.TemporaryDirectory(prefix="cnr-chaos-") as tmp:
        folder = Path(data_dir) if data_dir is not None else Path(tmp)
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        world = load_map(bundled_map_path("mapA"))
        store = EventStore(folder / "chaos.sqlite")
        bridge = ZenohBridge(ZenohSettings(listen=(endpoint,)), SITE)
        manager: SessionManager | None = None
        try:
            bridge.start()
            manager = SessionManager(store, bridge, {world.name: world}, rate_hz=rate_hz,
                                     default_robot_id=ROBOT, odom_stale_s=odom_stale_s)
            yield Rig(manager, bridge, store, world, endpoint)
        finally:
            if manager is not None:
                manager.close()
            bridge.close()
            store.close()


@contextmanager
def robot_process(endpoint: str, robot_id: str = ROBOT) -> Iterator[subprocess.Popen[bytes]]:
    """A simulated cop, ``cnr robot``, in its own process connecting to ``endpoint``."""
    cmd = [*CNR, "robot", "--role", "cop", "--id", robot_id, "--site", SITE, "--map", "mapA",
           "--connect", endpoint]
    proc = subprocess.Popen(cmd, cwd=REPO_ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()  # SIGKILL ends a stopped process too
        proc.wait(timeout=10)


def _running_with_robot(r: Rig, start_timeout_s: float) -> LiveSession:
    session = r.manager.create(r.world.name, Condition.NO_HUMAN)
    session.start()

    def steady() -> bool:
        agent = r.bridge.robot(ROBOT)
        return (agent is not None and agent.alive and agent.odom is not None
                and session.status is SessionStatus.RUNNING and session.log.cop_pose is not None)

    _until(steady, start_timeout_s, "the robot's odometry in a running session", poll_s=0.02)
    return session


def freeze_detect_ms(data_dir: Path | None = None, *, odom_stale_s: float = 1.0,
                     rate_hz: float = 2.0, timeout_s: float = 30.0,
                     start_timeout_s: float = 60.0) -> float:
    """Milliseconds from SIGSTOP of a running robot process until its session pauses for stale
    odometry; then SIGCONT, and the session must run again (else TimeoutError). A slow policy
    loop (``rate_hz``) leaves the noticing to the watchdog."""
    with rig(data_dir, odom_stale_s=odom_stale_s, rate_hz=rate_hz) as r, \
            robot_process(r.endpoint) as proc:
        session = _running_with_robot(r, start_timeout_s)
        os.kill(proc.pid, signal.SIGSTOP)
        t0 = time.monotonic()
        t1 = _until(lambda: STALE in session.holds, timeout_s, "the frozen robot to be noticed")
        os.kill(proc.pid, signal.SIGCONT)
        _until(lambda: session.status is SessionStatus.RUNNING, timeout_s,
               "the session to run again once the robot thaws")
        proc.kill()
        _gone(r, session, timeout_s)
        return (t1 - t0) * 1000.0


def kill_detect_ms(data_dir: Path | None = None, *, odom_stale_s: float = 1.0,
                   timeout_s: float = 30.0, start_timeout_s: float = 60.0) -> float:
    """Milliseconds from SIGKILL of a running robot process until its session pauses (for the
    lost robot or its stale odometry, whichever the server sees first)."""
    with rig(data_dir, odom_stale_s=odom_stale_s) as r, robot_process(r.endpoint) as proc:
        session = _running_with_robot(r, start_timeout_s)
        proc.kill()
        t0 = time.monotonic()
        t1 = _until(lambda: bool({LOST, STALE} & set(session.holds)), timeout_s,
                    "the killed robot to be noticed")
        _gone(r, session, timeout_s)
        return (t1 - t0) * 1000.0


def _gone(r: Rig, session: LiveSession, timeout_s: float) -> None:
    # Wait for the token's DELETE to be handled: in flight at teardown, it would reach a
    # closed store (Zenoh's close does not wait for a running callback).
    _until(lambda: LOST in session.holds, timeout_s, "the robot's liveliness token to vanish")
    with session.lock:  # the hold's status change, under way, is done once this is free
        pass


# ---------------------------------------------------------------------------- replay


class FailingPlanner:
    """``inner``, except that the calls numbered in ``fail_calls`` (from 1) raise."""

    def __init__(self, inner: Planner, fail_calls: frozenset[int]) -> None:
        self.inner, self.fail_calls, self.calls = inner, fail_calls, 0
        self.name = f"failing-{inner.name}"

    def decide(self, belief: GaussianMixture, cop_pose: tuple[float, float, float] | None,
               n_questions: int = 3, previous: Plan | None = None) -> Plan:
        self.calls += 1
        if self.calls in self.fail_calls:
            raise RuntimeError(f"injected planner failure (call {self.calls})")
        return self.inner.decide(belief, cop_pose, n_questions, previous)


@dataclass(frozen=True, slots=True)
class ReplayCheck:
    equal: bool  # live belief == replayed belief, every array bit for bit
    steps_ok: int
    steps_failed: int
    inputs_acked: int  # statements and yes/no answers acknowledged
    inputs_fused: int  # statements in the replayed steps' inputs
    inputs_pending: int  # acknowledged, waiting for the next step
    odometry_rejected: dict[str, int]


def same_mixture(a: GaussianMixture, b: GaussianMixture) -> bool:
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ("log_w", "means", "covs"))


def _injected(fail_attempts: frozenset[int]) -> Callable[[int], None]:
    def fault(attempt: int) -> None:
        if attempt in fail_attempts:
            raise RuntimeError(f"injected step failure (attempt {attempt})")
    return fault


def replay_check(data_dir: Path | None = None, *, steps: int = 14,
                 fail_attempts: frozenset[int] = frozenset({3, 4, 9}),
                 fail_planner_calls: frozenset[int] = frozenset({5, 6})) -> ReplayCheck:
    """Drive ``steps`` policy steps of a session by hand, with real odometry over Zenoh (before
    every third step also an absurd one: off the map, a heading of 1e308, stamped in the past,
    or a teleport), a statement and an
    answer acknowledged before every step, and the given steps failing; compare the beliefs."""
    # Stale after 30 s: a slow step here must not pause the session between hand-made steps.
    with rig(data_dir, rate_hz=0.01, odom_stale_s=30.0) as r, \
            ZenohSettings.agent_default(r.endpoint).open() as zs:
        session = r.manager.create(r.world.name, Condition.BOTH)
        session.planner = FailingPlanner(FallbackPlanner(r.world), fail_planner_calls)
        session.step_fault = _injected(fail_attempts)
        session.start()
        session.stop_loop()  # steps by hand only: the failures land where they are asked
        rooms = [room.name for room in r.world.rooms]
        start = r.world.cop_start
        acked = ok = failed = 0
        t = time.time()
        for k in range(steps):
            good = wire.Odometry(robot_id=ROBOT, stamp_s=t + k, x_m=start.x_m,
                                 y_m=start.y_m, heading_rad=start.heading_rad + 0.4 * k,
                                 v_mps=0.0, omega_rps=0.4)
            bad = [good.model_copy(update={"x_m": 1e300}),
                   good.model_copy(update={"heading_rad": 1e308}),
                   good.model_copy(update={"stamp_s": t - 100.0}),
                   good.model_copy(update={"x_m": start.x_m - 4.0, "stamp_s": t + k + 0.5})]
            n = r.bridge.odom_stats.accepted + r.bridge.odom_stats.rejected_total
            msgs = [good] + ([bad[(k // 3) % len(bad)]] if k % 3 == 2 else [])
            for msg in msgs:
                zs.put(wire.odom_key(SITE, ROBOT), wire.encode(msg))
            want = n + len(msgs)

            def arrived(want: int = want) -> bool:
                return r.bridge.odom_stats.accepted + r.bridge.odom_stats.rejected_total >= want

            _until(arrived, 10.0, "odometry to arrive")
            session.statement(k % 2 == 0, "inside", rooms[k % len(rooms)], "human")
            acked += 1
            questions = session.questions()
            if questions:
                session.answer(questions[0]["id"], "no" if k % 2 else "yes", "human")
                acked += 1
            try:
                session.tick()
                ok += 1
            except RuntimeError:
                failed += 1
        events = [(e.kind, e.payload, e.seq, e.stamp_s) for e in r.store.events(session.id)]
        replayed, log = replay_belief(r.world, events)
        fused = _fused_statements(r.world, events)
        return ReplayCheck(same_mixture(session.belief, replayed), ok, failed, acked, fused,
                           log.pending_statements, r.bridge.odom_stats.rejected)


def _fused_statements(world: Map, events: list[tuple[Any, Any, int, float]]) -> int:
    steps = step_inputs_from_events(world, [
        {"kind": k, "payload": p, "seq": s, "stamp_s": t} for k, p, s, t in events])
    return sum(len(s.statements) for s in steps)


def replay_equal(data_dir: Path | None = None, **kwargs: Any) -> bool:
    """True if, after injected step failures and absurd odometry, the live belief is exactly
    the belief replayed from the event store and no acknowledged input was dropped."""
    c = replay_check(data_dir, **kwargs)
    return c.equal and c.inputs_fused + c.inputs_pending == c.inputs_acked
