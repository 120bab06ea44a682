"""Zenoh nodes for the simulated cop, robber and security cameras.

Each node gets an open ``zenoh.Session`` (it does not own it), declares its publishers,
subscribers and liveliness token in :meth:`start` (``zenoh_entities.Entities``), runs its step
at a fixed rate on its own thread and undeclares everything in :meth:`stop`. Zenoh callbacks run
on Zenoh's threads, one per subscriber: they only decode (counting rejects in ``stats``) and
hand the message over under a lock.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, Self

import numpy as np
import zenoh

from maps.model import Camera, Map, Pose2D
from robot_agent import wire
from robot_agent.render import FRAME_SIZE, render_camera_frame, render_cop_frame
from robot_agent.sim_world import (
    CopSim,
    Point,
    RobberMode,
    RobberSim,
    camera_sees,
    viewcone_sees,
)
from robot_agent.zenoh_entities import Entities

log = logging.getLogger(__name__)
Clock = Callable[[], float]
#: A robber pose older than this is not used for detections or drawing (robber gone).
TRUTH_STALE_S = 1.0
#: The simulator never integrates more than this in one step (a stalled thread must not
#: teleport a robot through a wall).
MAX_DT_S = 0.5


class _Node:
    """Fixed-rate loop on a thread, with Zenoh entities undeclared on stop."""

    kind = "robot"

    def __init__(self, session: zenoh.Session, site: str, ident: str, rate_hz: float,
                 clock: Clock = time.monotonic, wall_clock: Clock = time.time) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self.session, self.site, self.id = session, wire.validate_id(site, "site"), ident
        self.rate_hz = rate_hz
        self.clock, self.wall_clock = clock, wall_clock
        self.stats = wire.WireStats()
        self.ticks = 0
        self.tick_errors = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._entities = Entities(session, f"{self.kind} {ident}")

    # -- lifecycle
    def start(self) -> Self:
        if self._thread is not None:
            raise RuntimeError(f"{type(self).__name__} {self.id!r} already started")
        self._entities.open()
        self._declare()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"cnr-{self.id}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._entities.close()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- helpers for subclasses
    def _publisher(self, key: str, encoding: str, reliable: bool = False) -> zenoh.Publisher:
        return self._entities.publisher(key, encoding, reliable)

    def _subscribe(self, key: str, handle: Callable[[wire.Message], None]) -> None:
        def on_payload(key: str, payload: bytes) -> None:
            msg = self.stats.decode(key, payload)
            if msg is not None:
                handle(msg)
        self._entities.subscribe(key, on_payload)

    def _token(self, kind: str, ident: str) -> None:
        self._entities.token(self.site, kind, ident)

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        last = self.clock()
        next_t = last
        while not self._stop.is_set():
            now = self.clock()
            dt = min(MAX_DT_S, max(0.0, now - last))
            last = now
            try:
                self._tick(now, dt)
            except Exception:  # keep the robot alive; the log says what broke
                self.tick_errors += 1
                log.exception("%s %s: step failed", self.kind, self.id)
            self.ticks += 1
            next_t += period
            delay = next_t - self.clock()
            if delay < -period:  # fell behind (loaded machine): restart the schedule, no burst
                next_t = self.clock()
            self._stop.wait(max(0.0, delay))

    def _declare(self) -> None:
        raise NotImplementedError

    def _tick(self, now_s: float, dt_s: float) -> None:
        raise NotImplementedError


class _TruthListener(_Node):
    """A node that keeps the latest true pose of every simulated robber at the site."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._robbers: dict[str, tuple[wire.RobberTruth, float]] = {}

    def _on_truth(self, msg: wire.Message) -> None:
        if isinstance(msg, wire.RobberTruth):
            with self._lock:
                self._robbers[msg.robot_id] = (msg, self.clock())

    def fresh_robbers(self) -> list[wire.RobberTruth]:
        now = self.clock()
        with self._lock:
            return [m for m, t in self._robbers.values() if now - t <= TRUTH_STALE_S]


class CopNode(_TruthListener):
    """Simulated cop: odometry at ``rate_hz``, follows waypoints, detects robbers in its
    viewcone, forward-camera frames at ``frame_hz``; liveliness token while running."""

    def __init__(self, session: zenoh.Session, site: str, robot_id: str, world: Map,
                 rng: np.random.Generator, start: Pose2D | None = None, rate_hz: float = 10.0,
                 frame_hz: float = 2.0, detect_range_m: float = 1.5,
                 detect_half_fov_rad: float = math.radians(30), detect_sigma_m: float = 0.05,
                 frame_size: tuple[int, int] = FRAME_SIZE, clock: Clock = time.monotonic,
                 wall_clock: Clock = time.time) -> None:
        super().__init__(session, site, wire.validate_id(robot_id, "robot_id"), rate_hz,
                         clock, wall_clock)
        self.world, self.rng = world, rng
        self.sim = CopSim(world, start or world.cop_start)
        self.frame_every = max(1, round(rate_hz / frame_hz)) if frame_hz > 0 else 0
        self.detect_range_m, self.detect_half_fov_rad = detect_range_m, detect_half_fov_rad
        self.detect_sigma_m, self.frame_size = detect_sigma_m, frame_size
        self.waypoint: wire.Waypoint | None = None
        self._pending: wire.Waypoint | None = None
        self.detections = 0

    def _declare(self) -> None:
        s, i = self.site, self.id
        self._odom = self._publisher(wire.odom_key(s, i), wire.JSON_ENCODING)
        self._det = self._publisher(wire.detection_key(s, i), wire.JSON_ENCODING, reliable=True)
        self._frame = self._publisher(wire.robot_frame_key(s, i), wire.FRAME_ENCODING)
        self._subscribe(wire.waypoint_key(s, i), self._on_waypoint)
        self._subscribe(wire.robot_sub(s, "truth"), self._on_truth)
        self._token("robot", i)

    def _on_waypoint(self, msg: wire.Message) -> None:
        if isinstance(msg, wire.Waypoint):
            with self._lock:
                self._pending = msg

    def _tick(self, now_s: float, dt_s: float) -> None:
        with self._lock:
            pending, self._pending = self._pending, None
        if pending is not None:
            self.waypoint = pending
            self.sim.set_waypoints(pending.points())
            log.debug("cop %s: waypoint (%.2f, %.2f) via %d point(s) for session %s", self.id,
                     pending.x_m, pending.y_m, len(pending.path), pending.session_id)
        pose = self.sim.step(dt_s)
        stamp = self.wall_clock()
        self._odom.put(wire.encode(wire.Odometry(
            robot_id=self.id, stamp_s=stamp, x_m=pose.x_m, y_m=pose.y_m,
            heading_rad=pose.heading_rad, v_mps=self.sim.v_mps, omega_rps=self.sim.omega_rps)))
        robbers = self.fresh_robbers()
        for r in robbers:
            if viewcone_sees(self.world, pose, (r.x_m, r.y_m), self.detect_range_m,
                             self.detect_half_fov_rad):
                self._publish_detection(pose, r, stamp)
        if self.frame_every and self.ticks % self.frame_every == 0:
            target = (robbers[0].x_m, robbers[0].y_m) if robbers else None
            jpeg = render_cop_frame(self.world, pose, target, self.frame_size)
            self._frame.put(wire.encode(wire.Frame(
                source_id=self.id, label=f"{self.id} forward camera", stamp_s=stamp,
                width_px=self.frame_size[0], height_px=self.frame_size[1], pose_x_m=pose.x_m,
                pose_y_m=pose.y_m, pose_heading_rad=pose.heading_rad, jpeg=jpeg)))

    def _publish_detection(self, pose: Pose2D, r: wire.RobberTruth, stamp: float) -> None:
        dist = math.hypot(r.x_m - pose.x_m, r.y_m - pose.y_m)
        noise = self.rng.normal(0.0, self.detect_sigma_m, size=2)
        # Confidence falls linearly from 1 at the robot to 0.5 at the edge of the range.
        conf = max(0.0, min(1.0, 1.0 - 0.5 * dist / self.detect_range_m))
        self._det.put(wire.encode(wire.Detection(
            robot_id=self.id, stamp_s=stamp, target_x_m=r.x_m + float(noise[0]),
            target_y_m=r.y_m + float(noise[1]), confidence=conf)))
        self.detections += 1


class RobberNode(_Node):
    """Simulated robber: moves by :class:`RobberSim`, publishes its true pose at ``rate_hz``."""

    def __init__(self, session: zenoh.Session, site: str, robot_id: str, world: Map,
                 rng: np.random.Generator, mode: RobberMode = "random",
                 start_xy: Point | None = None, speed_mps: float = 0.25, rate_hz: float = 10.0,
                 clock: Clock = time.monotonic, wall_clock: Clock = time.time) -> None:
        super().__init__(session, site, wire.validate_id(robot_id, "robot_id"), rate_hz,
                         clock, wall_clock)
        self.world = world
        self.sim = RobberSim(world, rng, start_xy=start_xy, mode=mode, speed_mps=speed_mps)

    def _declare(self) -> None:
        self._truth = self._publisher(wire.truth_key(self.site, self.id), wire.JSON_ENCODING)
        self._token("robot", self.id)

    def _tick(self, now_s: float, dt_s: float) -> None:
        pose = self.sim.step(dt_s) if dt_s > 0 else self.sim.pose
        self._truth.put(wire.encode(wire.RobberTruth(
            robot_id=self.id, stamp_s=self.wall_clock(), x_m=pose.x_m, y_m=pose.y_m,
            heading_rad=pose.heading_rad, v_mps=self.sim.v_mps)))


class CameraNode(_TruthListener):
    """The map's security cameras (all, or those named): a JPEG plan view of each camera's
    room at ``rate_hz``, the robber drawn when the camera sees it."""

    kind = "camera"

    def __init__(self, session: zenoh.Session, site: str, world: Map,
                 camera_names: Sequence[str] | None = None, rate_hz: float = 2.0,
                 size: tuple[int, int] = FRAME_SIZE, clock: Clock = time.monotonic,
                 wall_clock: Clock = time.time) -> None:
        names = list(camera_names) if camera_names else [c.name for c in world.cameras]
        known = {c.name: c for c in world.cameras} | {
            wire.camera_id_for(c.name): c for c in world.cameras}
        missing = [n for n in names if n not in known]
        if missing:
            raise ValueError(f"camera(s) {missing} not in map {world.name!r}; cameras: "
                             f"{[wire.camera_id_for(c.name) for c in world.cameras]}")
        self.cameras: list[tuple[str, Camera]] = [
            (wire.camera_id_for(known[n].name), known[n]) for n in names]
        super().__init__(session, site, ",".join(i for i, _ in self.cameras), rate_hz, clock,
                         wall_clock)
        self.world, self.size = world, size
        self.frames_published = 0

    def _declare(self) -> None:
        self._pubs = {
            cid: self._publisher(wire.camera_frame_key(self.site, cid), wire.FRAME_ENCODING)
            for cid, _ in self.cameras
        }
        self._subscribe(wire.robot_sub(self.site, "truth"), self._on_truth)
        for cid, _ in self.cameras:
            self._token("camera", cid)

    def _tick(self, now_s: float, dt_s: float) -> None:
        robbers = self.fresh_robbers()
        for cid, cam in self.cameras:
            seen = next((r for r in robbers if camera_sees(self.world, cam, (r.x_m, r.y_m))),
                        None)
            jpeg = render_camera_frame(self.world, cam, None if seen is None else
                                       (seen.x_m, seen.y_m), self.size)
            self._pubs[cid].put(wire.encode(wire.Frame(
                source_id=cid, label=cam.name, stamp_s=self.wall_clock(), width_px=self.size[0],
                height_px=self.size[1], pose_x_m=cam.position_xy[0],
                pose_y_m=cam.position_xy[1], pose_heading_rad=cam.heading_rad, jpeg=jpeg)))
            self.frames_published += 1
