"""A live session's status: why it is paused or failed, and the checks that decide it.

A running session pauses while anything *holds* it: its cop is lost (liveliness token gone),
its odometry is stale (older than ``odom_stale_s``: a frozen robot still holds its token until
the Zenoh lease ends, 10 s, while its frozen pose would be fused as "nothing seen here"), or its
policy loop failed (died, or no step finished for :data:`STALL_PERIODS` periods, at least
:data:`STALL_MIN_S`). It runs again
when the last hold is released. Each hold and release is an event, so the log says why. The
sessions table has no ``failed`` status: a failed session is stored as ``paused`` and shown as
``failed`` (:attr:`Supervised.status_text`) with its reason.

:meth:`Supervised.watch` runs every :data:`WATCH_PERIOD_S` on the manager's watchdog thread.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

from server.event_payloads import EventKind
from server.hub import Hub
from server.session_replay import InputLog
from server.store import EventStore, NewEvent
from server.store_schema import SessionRecord, SessionStatus
from server.zenoh_bridge import AgentState, ZenohBridge

log = logging.getLogger(__name__)
FINAL = (SessionStatus.STOPPED, SessionStatus.CAPTURED)
LOST, STALE, FAILED = "lost", "stale", "failed"
#: A loop with no finished step for this many periods, and at least STALL_MIN_S, is failed
#: (the floor: at 50 Hz one slow first step, 0.8 s on a loaded machine, is no stall).
STALL_PERIODS, STALL_MIN_S = 3, 2.0
#: How often the manager's watchdog checks every session; with the default 1 s staleness a
#: frozen robot is noticed within about 1.1 s.
WATCH_PERIOD_S = 0.1
#: The longest the watchdog waits for a session's lock (a step may hold it that long).
LOCK_WAIT_S = 0.3


class InputRefused(ValueError):
    """A human input that does not fit the session (HTTP 409 or 422); ``status`` says which."""

    def __init__(self, message: str, status: int = 409) -> None:
        super().__init__(message)
        self.status = status


class Supervised:
    """Status handling mixed into :class:`server.sessions.LiveSession` (which provides the
    attributes declared here and ``_append``, ``robots``, ``start_loop``, ``stop_loop``)."""

    id: str
    store: EventStore
    bridge: ZenohBridge | None
    robot_id: str
    lock: threading.RLock
    hub: Hub
    status: SessionStatus
    record: SessionRecord
    log: InputLog
    rate_hz: float
    odom_stale_s: float
    holds: dict[str, str]
    beat_mono: float  # when the loop last finished an iteration without an error
    loop_error: str | None
    stalled: str | None  # a stall seen while the stuck step held the lock (not yet logged)
    _sent_goal: tuple[float, float] | None
    _thread: threading.Thread | None
    _stop: threading.Event

    def _append(self, events: list[NewEvent]) -> list[int]:
        raise NotImplementedError

    def robots(self) -> list[dict[str, Any]]:
        raise NotImplementedError

    def start_loop(self) -> None:
        raise NotImplementedError

    def stop_loop(self) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------------ what is shown
    @property
    def status_text(self) -> str:
        """``failed`` while the policy loop's failure holds the session, else the status."""
        failed = FAILED in self.holds or self.stalled is not None
        return "failed" if failed and self.status not in FINAL else self.status.value

    @property
    def status_reason(self) -> str | None:
        """Why the session is paused or failed (``; ``-joined), None when nothing holds it."""
        if self.status in FINAL:
            return None
        reasons = list(self.holds.values())
        if self.stalled is not None and FAILED not in self.holds:
            reasons.append(self.stalled)
        return "; ".join(reasons) or None

    def _publish_status(self) -> None:
        self.hub.publish({"type": "status", "status": self.status_text,
                          "reason": self.status_reason, "started_s": self.record.started_s,
                          "stopped_s": self.record.stopped_s})

    def _set_status(self, status: SessionStatus, now: float) -> None:
        self.record = self.store.set_status(self.id, status, now)
        self.status = self.record.status
        if status in FINAL:
            self.holds.clear()
        self._publish_status()

    # ------------------------------------------------------------------ holds
    def _may_step(self) -> bool:
        """Running, or held only by a failed loop (a step that succeeds clears that)."""
        return self.status is SessionStatus.RUNNING or (
            self.status is SessionStatus.PAUSED and set(self.holds) == {FAILED})

    def _hold(self, cause: str, reason: str, event: NewEvent) -> None:
        """Pause for ``cause`` (caller holds the lock); logs ``event`` once per hold."""
        if self.status not in (SessionStatus.RUNNING, SessionStatus.PAUSED):
            return
        new = cause not in self.holds
        if new:
            log.warning("session %s paused: %s", self.id, reason)
            self._append([event])  # committed before the hold shows
        self.holds[cause] = reason
        if self.status is SessionStatus.RUNNING:
            self._set_status(SessionStatus.PAUSED, event.stamp_s)
        elif new:
            self._publish_status()

    def _release(self, cause: str, event: NewEvent) -> None:
        """End the hold for ``cause`` (caller holds the lock); run again if none is left."""
        if cause not in self.holds or self.status is not SessionStatus.PAUSED:
            return
        del self.holds[cause]
        log.info("session %s: %s", self.id, event.kind)
        self._append([event])
        if not self.holds:
            self._set_status(SessionStatus.RUNNING, event.stamp_s)
        else:
            self._publish_status()

    def presence(self, alive: bool) -> None:
        """The cop's liveliness changed: pause the plan while it is lost, resume on return."""
        with self.lock:
            now = time.time()
            payload = {"robot_id": self.robot_id}
            if not alive:
                self._hold(LOST, f"robot {self.robot_id} lost (its liveliness token vanished)",
                           NewEvent(EventKind.ROBOT_LOST, "zenoh", payload, now))
            elif LOST in self.holds:
                self._sent_goal = None  # a restarted robot has forgotten its route
                self._release(LOST, NewEvent(EventKind.ROBOT_RETURNED, "zenoh", payload, now))
        self.hub.publish({"type": "robots", "robots": self.robots()})

    # ------------------------------------------------------------------ checks
    def _odometry_problem(self, agent: AgentState | None, now_mono: float) -> str | None:
        if self.bridge is None:
            return None  # no robots at all (tests, replays): nothing can be stale
        if agent is None or agent.odom_rx_mono is None:
            if self.log.cop_pose is None:
                return None  # never had a pose: no viewcone is fused, nothing is stale
            return f"no odometry from robot {self.robot_id} since the server started"
        if now_mono - agent.odom_rx_mono > self.odom_stale_s:
            return (f"no odometry from robot {self.robot_id} for more than "
                    f"{self.odom_stale_s:g} s (CNR_ODOM_STALE_S)")
        return None

    def _check_odometry(self, agent: AgentState | None, now_mono: float) -> bool:
        """Hold or release for staleness (caller holds the lock); True if fresh."""
        problem = self._odometry_problem(agent, now_mono)
        payload: dict[str, Any] = {"robot_id": self.robot_id}
        if problem is not None:
            self._hold(STALE, problem, NewEvent(EventKind.ROBOT_STALE, "server",
                                                {**payload, "reason": problem}, time.time()))
        else:
            self._release(STALE, NewEvent(EventKind.ROBOT_FRESH, "server", payload, time.time()))
        return problem is None

    def _loop_problem(self, now_mono: float) -> str | None:
        thread = self._thread
        if thread is None or self._stop.is_set():
            return None  # not started, or being stopped on purpose
        if not thread.is_alive():
            return f"policy loop died: {self.loop_error or 'its thread ended'}"
        period = 1.0 / self.rate_hz
        quiet = now_mono - self.beat_mono
        if quiet > max(STALL_PERIODS * period, STALL_MIN_S):
            last = f"; last error: {self.loop_error}" if self.loop_error else ""
            return (f"policy loop stalled: no step finished for {quiet:.1f} s (limit "
                    f"{STALL_PERIODS} periods of {period:g} s, at least {STALL_MIN_S:g} s){last}")
        return None

    def watch(self, now_mono: float | None = None) -> None:
        """The watchdog's check: odometry staleness, a lost robot back, a dead or stuck loop.

        Looked at without the lock first (the common case, nothing to do, never waits for a
        step); the lock is taken only to act, and not waited for past a step that is stuck.
        """
        now = time.monotonic() if now_mono is None else now_mono
        if self.status not in (SessionStatus.RUNNING, SessionStatus.PAUSED):
            return
        agent = self.bridge.robot(self.robot_id) if self.bridge is not None else None
        stale = self._odometry_problem(agent, now) is not None
        loop = self._loop_problem(now)
        back = LOST in self.holds and agent is not None and agent.alive
        if stale == (STALE in self.holds) and loop is None and not back and not self.stalled:
            return
        if not self.lock.acquire(timeout=LOCK_WAIT_S):
            self.stalled = loop  # a step holds the lock: say so without waiting for it
            return
        try:
            if self.status not in (SessionStatus.RUNNING, SessionStatus.PAUSED):
                return
            self._check_odometry(agent, now)
            if back:
                self.presence(True)  # its token came back while no listener was told
            problem = self._loop_problem(time.monotonic()) or self.stalled
            self.stalled = None
            if problem is not None:
                self._hold(FAILED, problem, NewEvent(EventKind.POLICY_FAILED, "server",
                                                     {"reason": problem}, time.time()))
        finally:
            self.lock.release()

    def _step_done(self) -> None:
        """A step finished (caller holds the lock): a failed loop works again."""
        self.beat_mono = time.monotonic()
        if self.stalled is not None:  # seen while this step held the lock: log it now
            stalled, self.stalled = self.stalled, None
            self._hold(FAILED, stalled, NewEvent(EventKind.POLICY_FAILED, "server",
                                                 {"reason": stalled}, time.time()))
        if FAILED in self.holds:
            self._release(FAILED, NewEvent(EventKind.POLICY_RESUMED, "server",
                                           {"reason": "a policy step finished again"},
                                           time.time()))

    # ------------------------------------------------------------------ experimenter
    def start(self) -> None:
        """Start a created session, or restart a failed session's dead loop."""
        restart = False
        with self.lock:
            if self.status is SessionStatus.CREATED:
                now = time.time()
                self._set_status(SessionStatus.RUNNING, now)
                self._append([NewEvent(EventKind.SESSION_STARTED, "experimenter", {}, now)])
            elif self.status in FINAL:
                raise InputRefused(f"session {self.id} is {self.status.value}")
            restart = FAILED in self.holds and not (self._thread and self._thread.is_alive())
        if restart:
            self.stop_loop()
        self.start_loop()
        if restart:
            with self.lock:
                self._release(FAILED, NewEvent(EventKind.POLICY_RESUMED, "experimenter", {
                    "reason": "the experimenter restarted the policy loop"}, time.time()))

    def stop(self, reason: str = "stopped by the experimenter") -> None:
        with self.lock:
            if self.status not in FINAL:
                now = time.time()
                self._set_status(SessionStatus.STOPPED, now)
                self._append([NewEvent(EventKind.SESSION_STOPPED, "experimenter",
                                       {"reason": reason}, now)])
        self.stop_loop()
