"""All sessions of one server: creation, lookup, restore after a restart, Zenoh routing, and
feeding the 3-D scenes."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from maps.model import Map
from policies.belief.observation_models import clipped, viewcone_polygon
from robot_agent import wire
from server.checkpoints import CheckpointStore
from server.event_payloads import Condition
from server.planner import Planner, make_planner
from server.session_supervision import WATCH_PERIOD_S
from server.sessions import FINAL, InputRefused, LiveSession
from server.settings import RATE_HZ_MAX, RATE_HZ_MIN
from server.store import EventStore
from server.store_schema import SessionStatus, UnknownSession
from server.zenoh_bridge import ZenohBridge

log = logging.getLogger(__name__)
#: The experimenter's scene redraws the robber's truth at most this often (robbers publish at
#: 10 Hz; every redraw resends the whole track to the browser).
TRUTH_PERIOD_S = 0.2


class SessionManager:
    """Owns the live sessions; feeds ``scenes`` (:class:`server.scene.SceneServer`, all of one
    map) with the belief, room probabilities, cop pose, viewcone and plan of one session.
    A watchdog thread calls every live session's :meth:`LiveSession.watch` each
    ``WATCH_PERIOD_S`` (stale odometry, a dead or stuck policy loop); the bridge checks each
    robot's odometry against the bounds of the map its session uses.

    Only one session drives the scenes at a time: the most recently started session of the
    scenes' map that is running now (:meth:`scene_driver`); the others' steps leave them alone.
    The robber's truth from the Zenoh bridge goes only to scenes built with ``show_truth``
    (the experimenter's); the operator's scene is never handed it.
    """

    def __init__(self, store: EventStore, bridge: ZenohBridge | None, worlds: dict[str, Map], *,
                 rate_hz: float = 2.0, question_refresh_s: float = 15.0,
                 default_robot_id: str = "cop1", policy_dir: Path | None = None,
                 scenes: Sequence[Any] = (), robot_grace_s: float = 10.0,
                 odom_stale_s: float = 1.0,
                 checkpoints: CheckpointStore | None = None) -> None:
        self.store, self.bridge, self.worlds = store, bridge, worlds
        self.odom_stale_s = odom_stale_s
        self.checkpoints = checkpoints
        self.robot_grace_s = robot_grace_s
        self._grace_timers: list[threading.Timer] = []
        self.rate_hz, self.question_refresh_s = rate_hz, question_refresh_s
        self.default_robot_id, self.policy_dir = default_robot_id, policy_dir
        self.scenes = tuple(scenes)
        if len({sc.world.name for sc in self.scenes}) > 1:
            raise ValueError(f"scenes: all must show one map, got "
                             f"{sorted({sc.world.name for sc in self.scenes})}")
        self._lock = threading.Lock()
        self._start_lock = threading.Lock()  # check-then-start of one robot's sessions
        self._live: dict[str, LiveSession] = {}
        self._planners: dict[str, Planner] = {}
        self._truth_due_s = 0.0
        self._closed = False
        self._watch_stop = threading.Event()
        self._watchdog = threading.Thread(target=self._watch, name="cnr-watchdog", daemon=True)
        self._watchdog.start()
        if bridge is not None:
            bridge.set_odom_bounds(self._robot_bounds)
            bridge.on_presence(self._on_presence)
            bridge.on_detection(self._on_detection)
            if any(sc.show_truth for sc in self.scenes):
                bridge.on_truth(self._on_truth)

    def planner(self, world: Map) -> Planner:
        with self._lock:
            p = self._planners.get(world.name)
            if p is None:
                p = self._planners[world.name] = make_planner(world, self.policy_dir)
                log.info("map %s: %s planner", world.name, p.name)
            return p

    def set_planner(self, world: Map, planner: Planner) -> None:
        """Use ``planner`` for ``world`` from now on, in live sessions too."""
        with self._lock:
            self._planners[world.name] = planner
            for s in self._live.values():
                if s.world.name == world.name:
                    s.planner = planner

    def world(self, name: str) -> Map:
        try:
            return self.worlds[name]
        except KeyError:
            raise InputRefused(f"map: unknown map {name!r}; known: "
                               f"{', '.join(sorted(self.worlds))}", 422) from None

    def _build(self, session_id: str) -> LiveSession:
        rec = self.store.get_session(session_id)
        world = self.world(rec.map_name)
        if world.digest != rec.map_digest:
            log.warning("session %s: map %s changed since it was created", rec.id, rec.map_name)
        return LiveSession(rec, world, self.store, self.bridge, self.planner(world),
                           rate_hz=self.rate_hz, question_refresh_s=self.question_refresh_s,
                           on_belief=self._on_belief if self.scenes else None,
                           odom_stale_s=self.odom_stale_s, checkpoints=self.checkpoints)

    def restore(self) -> int:
        """Rebuild every unfinished session from its events; restart the running ones."""
        n = 0
        for rec in self.store.list_sessions():
            if rec.status in FINAL:
                continue
            live = self._build(rec.id)
            with self._lock:
                self._live[rec.id] = live
            if live.status in (SessionStatus.RUNNING, SessionStatus.PAUSED):
                live.start_loop()
            if live.status is SessionStatus.RUNNING and self.bridge is not None:
                # Its robot was alive before the restart; if it does not reappear, no token
                # will ever vanish to say so: give it robot_grace_s, then mark it lost.
                timer = threading.Timer(self.robot_grace_s, self._lost_unless_back, (rec.id,))
                timer.daemon = True
                timer.start()
                self._grace_timers.append(timer)
            n += 1
        return n

    def _lost_unless_back(self, session_id: str) -> None:
        with self._lock:
            live = None if self._closed else self._live.get(session_id)
        if live is None or self.bridge is None:
            return
        agent = self.bridge.robot(live.robot_id)
        if agent is None or not agent.alive:
            log.info("session %s: robot %s not back %.0f s after the restart", session_id,
                     live.robot_id, self.robot_grace_s)
            live.presence(False)

    def get(self, session_id: str) -> LiveSession:
        with self._lock:
            live = self._live.get(session_id)
        if live is not None:
            return live
        live = self._build(session_id)  # a finished session, for reading (UnknownSession)
        with self._lock:
            return self._live.setdefault(session_id, live)

    def all(self) -> list[LiveSession]:
        return [self.get(rec.id) for rec in self.store.list_sessions()]

    def create(self, map_name: str, condition: Condition, robot_id: str | None = None,
               rate_hz: float | None = None) -> LiveSession:
        world = self.world(map_name)
        rid = wire.validate_id(robot_id or self.default_robot_id, "robot_id")
        params: dict[str, Any] = {"robot_id": rid}
        if rate_hz is not None:
            if not RATE_HZ_MIN <= rate_hz <= RATE_HZ_MAX:  # False for NaN too
                raise InputRefused(f"rate_hz: {rate_hz!r} is outside [{RATE_HZ_MIN:g}, "
                                   f"{RATE_HZ_MAX:g}] Hz", 422)
            params["rate_hz"] = rate_hz
        rec = self.store.create_session(world.name, world.digest, condition,
                                        stamp_s=time.time(), params=params, source="experimenter")
        return self.get(rec.id)

    def start(self, live: LiveSession) -> None:
        """Start ``live``, unless its robot already has a running (or paused) session: two
        sessions would both drive it (InputRefused 409 naming the other)."""
        with self._start_lock:
            busy = [s.id for s in self._sessions_of(live.robot_id) if s is not live
                    and s.status in (SessionStatus.RUNNING, SessionStatus.PAUSED)]
            if busy:
                raise InputRefused(f"robot_id: robot {live.robot_id!r} is already driven by "
                                   f"running session {busy[0]}; stop it first", 409)
            live.start()

    def _sessions_of(self, robot_id: str) -> list[LiveSession]:
        with self._lock:
            return [s for s in self._live.values()
                    if s.robot_id == robot_id and s.status not in FINAL]

    def _robot_bounds(self, robot_id: str) -> tuple[float, float, float, float] | None:
        """The map the robot's open session uses; without one, all maps' union (a pose off
        every map is absurd anywhere)."""
        sessions = self._sessions_of(robot_id)
        worlds = [s.world for s in sessions] or list(self.worlds.values())
        if not worlds:
            return None
        bs = [w.bounds for w in worlds]
        return (min(b[0] for b in bs), min(b[1] for b in bs), max(b[2] for b in bs),
                max(b[3] for b in bs))

    def _watch(self) -> None:
        while not self._watch_stop.wait(WATCH_PERIOD_S):
            with self._lock:
                sessions = [s for s in self._live.values() if s.status not in FINAL]
            for s in sessions:
                try:
                    s.watch()
                except Exception:  # one session's trouble must not blind the others
                    log.exception("session %s: watch failed", s.id)

    def failed(self) -> list[dict[str, str]]:
        """Sessions whose policy loop has failed: ``{id, reason}`` each (health)."""
        with self._lock:
            sessions = list(self._live.values())
        return [{"id": s.id, "reason": s.status_reason or ""} for s in sessions
                if s.status_text == "failed"]

    def _on_presence(self, kind: str, ident: str, alive: bool) -> None:
        # Closed: the store may be closing too; a robot leaving now is no session's news.
        if kind == "robot" and not self._closed:
            for s in self._sessions_of(ident):
                s.presence(alive)

    def _on_detection(self, msg: wire.Detection) -> None:
        for s in self._sessions_of(msg.robot_id):
            s.add_detection(msg)

    # ------------------------------------------------------------------ 3-D scenes
    def scene_driver(self) -> LiveSession | None:
        """The session the scenes show: of the scenes' map, running, started last."""
        if not self.scenes:
            return None
        name = self.scenes[0].world.name
        with self._lock:
            running = [s for s in self._live.values() if s.world.name == name
                       and s.status is SessionStatus.RUNNING]
        return max(running, key=lambda s: s.record.started_s or 0.0, default=None)

    def _on_belief(self, session: LiveSession, view: dict[str, Any]) -> None:
        # Runs under the session's lock, in its policy loop: quick, and never raising.
        if self._closed or session is not self.scene_driver():
            return
        try:
            plan = session.plan
            path = [] if plan is None else [*plan.path_xy, plan.goal_xy]
            pose = session.cop_pose()
            cone = None
            if pose is not None:
                room = session.world.room_at(pose[0], pose[1])
                clip = None if room is None else np.asarray(
                    session.world.room(room).polygon_xy, dtype=float)
                # The cone the fusion assumes: the camera's wedge cut to the cop's room.
                cone = clipped(viewcone_polygon(pose, session.params.viewcone_range_m,
                                                session.params.viewcone_half_fov_rad), clip)
            for scene in self.scenes:
                scene.update_belief(view["_rgb"], tuple(view["heatmap"]["bounds"]),
                                    view["room_probs"])
                if pose is not None:
                    scene.update_cop(pose, path, cone)
        except Exception:  # the 3-D view is optional: never let it stop the policy loop
            log.exception("scene update failed")

    def _on_truth(self, msg: wire.RobberTruth) -> None:
        # On a Zenoh thread, at the robber's rate: drop redraws closer than TRUTH_PERIOD_S.
        now = time.monotonic()
        with self._lock:
            if self._closed or now < self._truth_due_s:
                return
            self._truth_due_s = now + TRUTH_PERIOD_S
        for scene in self.scenes:
            if scene.show_truth:  # the operator's scene never gets the truth
                try:
                    scene.update_truth((msg.x_m, msg.y_m))
                except Exception:
                    log.exception("truth update failed")

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._watch_stop.set()
            sessions = list(self._live.values())
            for timer in self._grace_timers:
                timer.cancel()
        if self._watchdog is not threading.current_thread():
            self._watchdog.join(timeout=5.0)
        for s in sessions:
            s.stop_loop()


__all__ = ["SessionManager", "UnknownSession"]
