"""Simulated robber and cop moving inside a map's walls, and what they can see. Pure: no Zenoh.

Agents are points kept a margin away from every wall segment (``Map.wall_segments()``: room
boundaries minus door openings), so they change room only through a door. Map frame, metres,
radians counter-clockwise from +x. Randomness comes from a ``np.random.Generator`` passed in.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from itertools import pairwise
from typing import Literal

import numpy as np

from maps.model import TOL_M, Camera, Door, Map, Pose2D

Point = tuple[float, float]
RobberMode = Literal["random", "goal"]
#: A robber point stays this far from walls: door openings (>= 0.3 m) stay passable.
ROBBER_MARGIN_M = 0.1
#: The cop is steered by waypoints through door centres; a smaller margin lets it graze jambs.
COP_MARGIN_M = 0.05
# The goal-mode robber dwells up to this long at each goal, and replans after this long stuck [s].
_DWELL_MAX_S = 15.0
_STUCK_REPLAN_S = 20.0
#: Door passage points sit this far from the door line on either side.
DOOR_APPROACH_M = 0.3

@dataclass(frozen=True, slots=True)
class _Geometry:
    """Per-map precomputed walls and room half-planes as plain floats (pure Python beats
    numpy on a few dozen segments: the simulators call these every step)."""

    walls: tuple[tuple[float, float, float, float], ...]  # ax, ay, bx, by
    rooms: tuple[tuple[str, tuple[tuple[float, float, float], ...]], ...]  # name, (nx, ny, o)


_geometry_cache: dict[str, _Geometry] = {}


def _geometry(world: Map) -> _Geometry:
    geo = _geometry_cache.get(world.digest)
    if geo is None:
        walls = tuple((a[0], a[1], b[0], b[1]) for a, b in world.wall_segments())
        rooms = []
        for r in world.rooms:
            normals, offsets = r.halfplanes()
            rooms.append((r.name, tuple((float(n[0]), float(n[1]), float(o))
                                        for n, o in zip(normals, offsets, strict=True))))
        geo = _Geometry(walls, tuple(rooms))
        _geometry_cache[world.digest] = geo
    return geo


def wall_array(world: Map) -> np.ndarray:
    """``(N, 2, 2)`` wall segments ``[[ax, ay], [bx, by]]``."""
    return np.array(_geometry(world).walls, dtype=float).reshape(-1, 2, 2)


def room_at(world: Map, xy: Point, tol: float = TOL_M) -> str | None:
    """Same answer as ``Map.room_at``, from the cached half-planes."""
    x, y = xy
    for name, planes in _geometry(world).rooms:
        if all(nx * x + ny * y + o <= tol for nx, ny, o in planes):
            return name
    return None


def wrap_angle(a: float) -> float:
    """Angle in ``[-pi, pi)``."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def segment_hits(segs: Iterable[tuple[float, float, float, float]], p: Point, q: Point,
                 eps: float = 1e-9) -> bool:
    """Whether segment ``p q`` touches any segment ``(ax, ay, bx, by)``, endpoints included.

    Parametric test: p + t d = a + u e with t = (a-p)xe / dxe, u = (a-p)xd / dxe, both in
    [0, 1]; parallel pairs intersect only if collinear with overlapping projections.
    """
    px, py = p
    dx, dy = q[0] - px, q[1] - py
    for ax, ay, bx, by in segs:
        ex, ey = bx - ax, by - ay
        apx, apy = ax - px, ay - py
        den = dx * ey - dy * ex
        num_t = apx * ey - apy * ex
        num_u = apx * dy - apy * dx
        if abs(den) > eps:
            t, u = num_t / den, num_u / den
            if -eps <= t <= 1 + eps and -eps <= u <= 1 + eps:
                return True
        elif abs(num_u) <= eps:
            # Collinear: compare the projections of both segments on the wall direction.
            el2 = ex * ex + ey * ey
            s0 = -(apx * ex + apy * ey) / el2
            s1 = s0 + (dx * ex + dy * ey) / el2
            if max(s0, s1) >= -eps and min(s0, s1) <= 1 + eps:
                return True
    return False


def clearance_m(world: Map, xy: Point) -> float:
    """Distance from ``xy`` to the nearest wall segment."""
    px, py = xy
    best2 = math.inf
    for ax, ay, bx, by in _geometry(world).walls:
        ex, ey = bx - ax, by - ay
        t = ((px - ax) * ex + (py - ay) * ey) / (ex * ex + ey * ey)
        t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
        cx, cy = ax + t * ex - px, ay + t * ey - py
        d2 = cx * cx + cy * cy
        if d2 < best2:
            best2 = d2
    return math.sqrt(best2)


def line_of_sight(world: Map, a: Point, b: Point) -> bool:
    """No wall segment between ``a`` and ``b``."""
    return not segment_hits(_geometry(world).walls, a, b)


def can_step(world: Map, p: Point, q: Point, margin_m: float) -> bool:
    """A move ``p -> q`` is allowed: ``q`` inside a room, clear of walls, no wall crossed."""
    return (
        room_at(world, q) is not None
        and clearance_m(world, q) >= margin_m
        and not segment_hits(_geometry(world).walls, p, q)
    )


def _in_wedge(origin: Point, heading_rad: float, half_fov_rad: float, range_m: float,
              target: Point) -> bool:
    dx, dy = target[0] - origin[0], target[1] - origin[1]
    dist = math.hypot(dx, dy)
    if dist > range_m:
        return False
    return dist == 0.0 or abs(wrap_angle(math.atan2(dy, dx) - heading_rad)) <= half_fov_rad


def viewcone_sees(world: Map, cop_pose: Pose2D, target_xy: Point, range_m: float = 1.5,
                  half_fov_rad: float = math.radians(30)) -> bool:
    """Target within ``range_m``, within ``half_fov_rad`` of the heading, and no wall between."""
    origin = (cop_pose.x_m, cop_pose.y_m)
    return _in_wedge(origin, cop_pose.heading_rad, half_fov_rad, range_m, target_xy) and (
        line_of_sight(world, origin, target_xy)
    )


def camera_sees(world: Map, camera: Camera, target_xy: Point) -> bool:
    """Target inside the camera's field-of-view wedge and range, with no wall between."""
    return _in_wedge(camera.position_xy, camera.heading_rad, camera.fov_rad / 2.0,
                     camera.range_m, target_xy) and (
        line_of_sight(world, camera.position_xy, target_xy)
    )


# ---------------------------------------------------------------------------- routes


def door_passage(world: Map, door: Door, from_room: str) -> tuple[Point, Point]:
    """Points ``DOOR_APPROACH_M`` before and after the door's midpoint, along its normal."""
    (ax, ay), (bx, by) = door.a_xy, door.b_xy
    mx, my = door.midpoint_xy
    length = math.hypot(bx - ax, by - ay)
    nx, ny = -(by - ay) / length, (bx - ax) / length
    near = (mx + DOOR_APPROACH_M * nx, my + DOOR_APPROACH_M * ny)
    far = (mx - DOOR_APPROACH_M * nx, my - DOOR_APPROACH_M * ny)
    if not world.room(from_room).contains(*near):
        near, far = far, near
    return near, far


def room_path(world: Map, start: str, goal: str) -> list[str]:
    """Fewest-doors room sequence from ``start`` to ``goal`` (breadth-first search)."""
    adj = world.adjacency()
    prev: dict[str, str | None] = {start: None}
    queue = deque([start])
    while queue:
        room = queue.popleft()
        if room == goal:
            break
        for nbr in adj.get(room, ()):
            if nbr not in prev:
                prev[nbr] = room
                queue.append(nbr)
    if goal not in prev:
        raise ValueError(f"no route from room {start!r} to room {goal!r} in map {world.name!r}")
    path = [goal]
    while (p := prev[path[-1]]) is not None:
        path.append(p)
    return path[::-1]


def route_waypoints(world: Map, start_xy: Point, goal_xy: Point) -> list[Point]:
    """Waypoints from ``start_xy`` to ``goal_xy``: through each door on the room path (its
    widest door), then the goal. Straight legs stay inside one convex room."""
    start_room, goal_room = world.room_at(*start_xy), world.room_at(*goal_xy)
    if start_room is None or goal_room is None:
        raise ValueError(f"start {start_xy} or goal {goal_xy} is outside every room")
    rooms = room_path(world, start_room, goal_room)
    pts: list[Point] = []
    for here, there in pairwise(rooms):
        door = max(world.doors_between(here, there), key=lambda d: d.width_m)
        pts.extend(door_passage(world, door, here))
    pts.append((float(goal_xy[0]), float(goal_xy[1])))
    return pts


def random_free_point(world: Map, rng: np.random.Generator, room: str | None = None,
                      margin_m: float = 0.2) -> Point:
    """A uniform point of ``room`` (default: a random room, area-weighted) clear of walls."""
    rooms = [world.room(room)] if room is not None else list(world.rooms)
    areas = np.array([r.area_m2 for r in rooms])
    for _ in range(10_000):
        r = rooms[int(rng.choice(len(rooms), p=areas / areas.sum()))]
        x0, y0, x1, y1 = r.bounds
        p = (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)))
        if r.contains(*p) and clearance_m(world, p) >= margin_m:
            return p
    raise ValueError(f"no point {margin_m} m clear of walls found in {room or 'the map'}")


def object_front_points(world: Map, standoff_m: float = 0.35) -> list[Point]:
    """Points ``standoff_m`` in front of each object, kept if inside its room and clear."""
    pts = []
    for o in world.objects:
        fx, fy = o.front_unit_xy
        d = o.size_xy[1] / 2.0 + standoff_m
        p = (o.centroid_xy[0] + d * fx, o.centroid_xy[1] + d * fy)
        if world.room(o.room).contains(*p) and clearance_m(world, p) >= ROBBER_MARGIN_M * 1.5:
            pts.append(p)
    return pts


# ---------------------------------------------------------------------------- agents


class RobberSim:
    """A robber wandering inside the walls.

    ``random``: heading random walk, th' = th + N(0, turn_sigma^2 dt), x' = x + s dt (cos th,
    sin th); a step that would hit or cross a wall is rejected and the heading redrawn
    uniformly. ``goal``: walks to objects' front points along :func:`route_waypoints` (door
    passage points), with heading noise, dwelling a little at each goal.
    """

    def __init__(self, world: Map, rng: np.random.Generator, start_xy: Point | None = None,
                 mode: RobberMode = "random", speed_mps: float = 0.25,
                 turn_sigma_rps: float = 1.0) -> None:
        if mode not in ("random", "goal"):
            raise ValueError(f"mode must be 'random' or 'goal', got {mode!r}")
        if not speed_mps > 0:
            raise ValueError(f"speed_mps must be positive, got {speed_mps}")
        self.world, self.rng, self.mode = world, rng, mode
        self.speed_mps, self.turn_sigma_rps = speed_mps, turn_sigma_rps
        start = start_xy if start_xy is not None else random_free_point(world, rng)
        if world.room_at(*start) is None or clearance_m(world, start) < ROBBER_MARGIN_M:
            raise ValueError(f"start_xy {start} must be inside a room, "
                             f">= {ROBBER_MARGIN_M} m from walls")
        self.x_m, self.y_m = float(start[0]), float(start[1])
        self.heading_rad = float(rng.uniform(-math.pi, math.pi))
        self.v_mps = 0.0
        self.route: list[Point] = []
        self._goals = object_front_points(world) or [r.centroid_xy for r in world.rooms]
        # Timers in seconds, so the behaviour does not depend on the caller's step.
        self._dwell_s = 0.0
        self._stuck_s = 0.0

    @property
    def pose(self) -> Pose2D:
        return Pose2D(self.x_m, self.y_m, self.heading_rad)

    def step(self, dt_s: float) -> Pose2D:
        """Advance ``dt_s`` seconds; returns the new pose."""
        if self.mode == "goal":
            self._steer_to_goal()
        else:
            self.heading_rad = wrap_angle(
                self.heading_rad + self.rng.normal(0.0, self.turn_sigma_rps * math.sqrt(dt_s)))
        if self._dwell_s > 0.0:
            self._dwell_s -= dt_s
            self.v_mps = 0.0
            return self.pose
        p = (self.x_m, self.y_m)
        d = self.speed_mps * dt_s
        q = (p[0] + d * math.cos(self.heading_rad), p[1] + d * math.sin(self.heading_rad))
        if can_step(self.world, p, q, ROBBER_MARGIN_M):
            self.x_m, self.y_m = q
            self.v_mps = self.speed_mps
            self._stuck_s = 0.0
        else:
            self.heading_rad = float(self.rng.uniform(-math.pi, math.pi))
            self.v_mps = 0.0
            self._stuck_s += dt_s
        return self.pose

    def _steer_to_goal(self) -> None:
        here = (self.x_m, self.y_m)
        while self.route and math.dist(here, self.route[0]) < 0.15:
            self.route.pop(0)
            if not self.route:
                self._dwell_s = float(self.rng.uniform(0.0, _DWELL_MAX_S))
        if not self.route or self._stuck_s > _STUCK_REPLAN_S:
            goal = self._goals[int(self.rng.integers(len(self._goals)))]
            self.route = route_waypoints(self.world, here, goal)
            self._stuck_s = 0.0
        tx, ty = self.route[0]
        # Heading noise keeps the walk from looking scripted; 0.2 rad still converges.
        self.heading_rad = wrap_angle(
            math.atan2(ty - self.y_m, tx - self.x_m) + self.rng.normal(0.0, 0.2))


class CopSim:
    """A unicycle cop following waypoints (turn-then-go), never crossing a wall.

    x' = x + v cos(th + w dt/2) dt, y' = y + v sin(th + w dt/2) dt, th' = th + w dt, with
    |v| <= v_max, |w| <= w_max; w = clip(k_w e), e the bearing error; v = 0 while |e| >
    ``turn_in_place_rad``, else min(v_max, k_v dist) cos e. A step into a wall keeps the turn.
    """

    def __init__(self, world: Map, start: Pose2D, v_max_mps: float = 0.3,
                 omega_max_rps: float = 1.5, arrive_tol_m: float = 0.1,
                 turn_in_place_rad: float = 0.4, k_v: float = 1.0, k_omega: float = 2.5) -> None:
        if world.room_at(start.x_m, start.y_m) is None:
            raise ValueError(f"start {start} is outside every room of {world.name!r}")
        for name, val in (("v_max_mps", v_max_mps), ("omega_max_rps", omega_max_rps),
                          ("arrive_tol_m", arrive_tol_m)):
            if not val > 0:
                raise ValueError(f"{name} must be positive, got {val}")
        self.world = world
        self.x_m, self.y_m, self.heading_rad = start.x_m, start.y_m, start.heading_rad
        self.v_max_mps, self.omega_max_rps = v_max_mps, omega_max_rps
        self.arrive_tol_m, self.turn_in_place_rad = arrive_tol_m, turn_in_place_rad
        self.k_v, self.k_omega = k_v, k_omega
        self.v_mps = self.omega_rps = 0.0
        self.waypoints: deque[Point] = deque()
        self.blocked = False

    @property
    def pose(self) -> Pose2D:
        return Pose2D(self.x_m, self.y_m, self.heading_rad)

    @property
    def arrived(self) -> bool:
        return not self.waypoints

    def set_waypoints(self, points: list[Point]) -> None:
        """Replace the route (the last point is the goal)."""
        self.waypoints = deque((float(x), float(y)) for x, y in points)

    def step(self, dt_s: float) -> Pose2D:
        """Advance ``dt_s`` seconds toward the current waypoint; returns the new pose."""
        here = (self.x_m, self.y_m)
        while self.waypoints and math.dist(here, self.waypoints[0]) < self.arrive_tol_m:
            self.waypoints.popleft()
        if not self.waypoints:
            self.v_mps = self.omega_rps = 0.0
            return self.pose
        tx, ty = self.waypoints[0]
        dist = math.dist(here, (tx, ty))
        err = wrap_angle(math.atan2(ty - self.y_m, tx - self.x_m) - self.heading_rad)
        omega = float(np.clip(self.k_omega * err, -self.omega_max_rps, self.omega_max_rps))
        v = 0.0 if abs(err) > self.turn_in_place_rad else (
            min(self.v_max_mps, self.k_v * dist) * math.cos(err))
        mid = self.heading_rad + omega * dt_s / 2.0
        q = (self.x_m + v * math.cos(mid) * dt_s, self.y_m + v * math.sin(mid) * dt_s)
        self.blocked = v != 0.0 and not can_step(self.world, here, q, COP_MARGIN_M)
        if self.blocked:
            v = 0.0
        else:
            self.x_m, self.y_m = q
        self.heading_rad = wrap_angle(self.heading_rad + omega * dt_s)
        self.v_mps, self.omega_rps = v, omega
        return self.pose
