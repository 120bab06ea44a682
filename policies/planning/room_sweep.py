"""Sweeping a room: boustrophedon goal points, and the rule for moving from one to the next.

The greedy baselines (``cnr experiment``) and the server's fallback planner search a room by
driving its centroid and then these lanes in a loop, so a cop that reached the room's centre
without seeing the robber keeps looking instead of standing still facing one way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from maps.geometry import point_segment_distance
from maps.model import Map, Room

Point = tuple[float, float]

#: Sweep lanes this far apart [m]: about the viewcone's diameter at its 1.5 m range
#: (2 * 1.5 * sin 30 deg = 1.5 m), so neighbouring lanes' cones just meet.
LANE_SPACING_M = 1.5
#: Sweep points stay this far inside a room's walls [m] (Turtlebot radius plus a margin).
SWEEP_INSET_M = 0.45
#: A sweep point stays at least this far from every wall [m].
MIN_CLEARANCE_M = 0.25
#: A sweep point counts as reached within this distance [m] (CopSim stops at 0.1 m).
REACHED_M = 0.3
#: Give up on a sweep point not reached in this many decisions (blocked or unreachable).
PATIENCE_STEPS = 120


def sweep_points(world: Map, room: str) -> tuple[Point, ...]:
    """Boustrophedon lanes along the room's long axis, ``LANE_SPACING_M`` apart, each lane's
    two ends ``SWEEP_INSET_M`` inside the room's bounding box; ends that fall outside a
    (convex, non-box) room or near a wall are pulled toward the centroid until they fit."""
    r = world.room(room)
    x0, y0, x1, y1 = r.bounds
    cx, cy = r.centroid_xy
    along_x = (x1 - x0) >= (y1 - y0)
    short_lo, short_hi = (y0, y1) if along_x else (x0, x1)
    long_lo, long_hi = (x0, x1) if along_x else (y0, y1)
    n_lanes = max(1, round((short_hi - short_lo) / LANE_SPACING_M))
    width = (short_hi - short_lo) / n_lanes
    a = min(long_lo + SWEEP_INSET_M, (long_lo + long_hi) / 2)
    b = max(long_hi - SWEEP_INSET_M, (long_lo + long_hi) / 2)
    walls = world.wall_segments()
    pts: list[Point] = []
    for i in range(n_lanes):
        s = short_lo + (i + 0.5) * width
        ends = [(a, s), (b, s)] if i % 2 == 0 else [(b, s), (a, s)]
        for u, v in ends:
            p = (u, v) if along_x else (v, u)
            pts.append(_pull_inside(r, walls, p, (cx, cy)))
    return tuple(dict.fromkeys(pts))  # a one-lane point room repeats its centre


def room_goals(world: Map, room: str) -> tuple[Point, ...]:
    """What a greedy search of ``room`` drives, in order and then again: its centroid, then
    its sweep points."""
    return (world.room(room).centroid_xy, *sweep_points(world, room))


def _pull_inside(r: Room, walls: Sequence[tuple[Point, Point]], p: Point,
                 centre: Point) -> Point:
    for k in range(11):
        t = k / 10
        q = (p[0] + t * (centre[0] - p[0]), p[1] + t * (centre[1] - p[1]))
        if r.contains(*q, tol=0.0) and min(
                point_segment_distance(q, a, b) for a, b in walls) >= MIN_CLEARANCE_M:
            return q
    return centre


def next_goal(goals: Sequence[Point], index: int, waited: int, here: Point) -> tuple[int, int]:
    """The goal to drive after this decision, as ``(index, waited)``: the current goal
    ``goals[index]`` is kept until the cop is within ``REACHED_M`` of it or has driven it for
    ``PATIENCE_STEPS`` decisions, then the next one (cyclically); ``waited`` counts this
    decision."""
    for _ in range(len(goals)):
        if math.dist(here, goals[index]) >= REACHED_M and waited < PATIENCE_STEPS:
            break
        index, waited = (index + 1) % len(goals), 0
    return index, waited + 1
