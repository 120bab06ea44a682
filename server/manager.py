"""All sessions of one server: creation, lookup, restore after a restart, Zenoh routing."""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Any

from maps import BUNDLED, bundled_map_path
from policies.map_loader import load_map
from policies.map_model import Map
from robot_agent import wire
from server.event_payloads import Condition
from server.planner import Planner, make_planner
from server.sessions import FINAL, InputRefused, LiveSession
from server.store import EventStore
from server.store_schema import SessionStatus, UnknownSession
from server.zenoh_bridge import ZenohBridge

log = logging.getLogger(__name__)


def load_worlds() -> dict[str, Map]:
    return {name: load_map(bundled_map_path(name)) for name in BUNDLED}


class SessionManager:
    def __init__(self, store: EventStore, bridge: ZenohBridge | None, worlds: dict[str, Map], *,
                 rate_hz: float = 2.0, question_refresh_s: float = 15.0,
                 default_robot_id: str = "cop1", policy_dir: Path | None = None,
                 scene: Any = None) -> None:
        self.store, self.bridge, self.worlds = store, bridge, worlds
        self.rate_hz, self.question_refresh_s = rate_hz, question_refresh_s
        self.default_robot_id, self.policy_dir, self.scene = default_robot_id, policy_dir, scene
        self._lock = threading.Lock()
        self._live: dict[str, LiveSession] = {}
        self._planners: dict[str, Planner] = {}
        if bridge is not None:
            bridge.on_presence(self._on_presence)
            bridge.on_detection(self._on_detection)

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
                           on_belief=self._on_belief if self.scene is not None else None)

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
            n += 1
        return n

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
            params["rate_hz"] = rate_hz
        rec = self.store.create_session(world.name, world.digest, condition,
                                        stamp_s=time.time(), params=params, source="experimenter")
        return self.get(rec.id)

    def _sessions_of(self, robot_id: str) -> list[LiveSession]:
        with self._lock:
            return [s for s in self._live.values()
                    if s.robot_id == robot_id and s.status not in FINAL]

    def _on_presence(self, kind: str, ident: str, alive: bool) -> None:
        if kind == "robot":
            for s in self._sessions_of(ident):
                s.presence(alive)

    def _on_detection(self, msg: wire.Detection) -> None:
        for s in self._sessions_of(msg.robot_id):
            s.add_detection(msg)

    def _on_belief(self, session: LiveSession, view: dict[str, Any]) -> None:
        scene = self.scene
        if scene is None or session.world.name != scene.world.name:
            return
        try:
            scene.update_belief(view["_rgb"], session.world.bounds, view["room_probs"])
            plan = session.plan
            path = [] if plan is None else [*plan.path_xy, plan.goal_xy]
            pose = session.cop_pose()
            if pose is not None:
                scene.update_cop(pose, path)
        except Exception:  # the 3-D view is optional: never let it stop the policy loop
            log.exception("scene update failed")

    def close(self) -> None:
        with self._lock:
            sessions = list(self._live.values())
        for s in sessions:
            s.stop_loop()


__all__ = ["SessionManager", "UnknownSession", "load_worlds"]
