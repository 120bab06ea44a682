"""Door-to-door paths through the room graph.

The graph's nodes are the door midpoints (plus the start and goal points); two nodes are
linked when they lie in a common room, with the Euclidean length of the straight segment as
weight. Rooms are convex, so such a segment stays inside the room. The shortest route is
found with Dijkstra's algorithm (Dijkstra 1959) on a binary heap.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from maps.model import Door, Map

Point = tuple[float, float]

#: How far before and after a door the waypoints sit [m]: clear of the door frame for a
#: Turtlebot-sized robot (radius ~0.18 m), small against the rooms.
DOOR_OFFSET_M = 0.3
#: Distance [m] within which a door midpoint counts as lying on a room's face.
_ON_FACE_M = 1e-6


def _check_room(world: Map, room: str, field: str) -> None:
    if room not in world.room_names():
        raise ValueError(f"unknown {field} room {room!r}; rooms: {list(world.room_names())}")


def _room_of(world: Map, xy: Point, field: str) -> str:
    room = world.room_at(float(xy[0]), float(xy[1]))
    if room is None:
        raise ValueError(f"{field} = {tuple(xy)} lies in no room of map {world.name!r}")
    return room


def _shortest_doors(
    world: Map, start_room: str, start_xy: Point, goal_room: str, goal_xy: Point
) -> list[tuple[Door, str, str]]:
    """Doors on the shortest start -> goal route as ``(door, from_room, to_room)``.

    Dijkstra over states ``(node, room walked through to reach it)``; nodes are ``-1`` (the
    start), door indices and ``len(doors)`` (the goal). From a door reached through room X
    the walk continues in the door's other room: every door on the route is crossed (turning
    back into X is never shorter than going straight there, by the triangle inequality).
    """
    doors = world.doors
    goal = len(doors)

    def xy_of(node: int) -> Point:
        return start_xy if node == -1 else goal_xy if node == goal else doors[node].midpoint_xy

    State = tuple[int, str]
    first: State = (-1, start_room)
    dist: dict[State, float] = {first: 0.0}
    prev: dict[State, State] = {}
    heap: list[tuple[float, int, str]] = [(0.0, -1, start_room)]
    done: set[State] = set()
    end: State | None = None
    while heap:
        d, node, via = heapq.heappop(heap)
        state = (node, via)
        if state in done:
            continue
        done.add(state)
        if node == goal:
            end = state
            break
        room = start_room if node == -1 else doors[node].other_room(via)
        succ = [i for i, dr in enumerate(doors) if room in dr.rooms and i != node]
        if room == goal_room:
            succ.append(goal)
        for nxt in succ:
            nd = d + math.dist(xy_of(node), xy_of(nxt))
            if nd < dist.get((nxt, room), math.inf):
                dist[(nxt, room)] = nd
                prev[(nxt, room)] = state
                heapq.heappush(heap, (nd, nxt, room))
    if end is None:
        raise ValueError(f"no door route from room {start_room!r} to room {goal_room!r} "
                         f"in map {world.name!r}")
    route: list[tuple[Door, str, str]] = []
    state = prev[end]
    while state[0] != -1:
        door = doors[state[0]]
        route.append((door, state[1], door.other_room(state[1])))
        state = prev[state]
    route.reverse()
    return route


def room_path(world: Map, from_room: str, to_room: str) -> tuple[str, ...]:
    """Rooms visited on the shortest route between the two rooms' centroids through door
    midpoints, both ends included (``(room,)`` when they are the same room)."""
    _check_room(world, from_room, "from")
    _check_room(world, to_room, "to")
    if from_room == to_room:
        return (from_room,)
    route = _shortest_doors(world, from_room, world.room(from_room).centroid_xy,
                            to_room, world.room(to_room).centroid_xy)
    return (from_room, *(to for _, _, to in route))


def door_normal(world: Map, door: Door, from_room: str) -> np.ndarray:
    """Unit normal of ``door`` pointing out of ``from_room``: the outward normal of the room's
    face holding the door midpoint (works for point doors too)."""
    room = world.room(from_room)
    normals, offsets = room.halfplanes()
    m = np.asarray(door.midpoint_xy)
    gap = np.abs(normals @ m + offsets)
    on = np.flatnonzero(gap <= _ON_FACE_M)
    if len(on) == 1:
        return np.asarray(normals[on[0]])
    # A door at a corner (two faces) or off the face: head from the room's centre to the door.
    v = m - np.asarray(room.centroid_xy)
    return v / np.linalg.norm(v)


def _offset_point(world: Map, mid: np.ndarray, step: np.ndarray, room: str) -> Point:
    """``mid + t * step`` with the largest ``t`` in (0, 1] (halving) that lies in ``room``, so a
    room thinner than the offset still gets a waypoint inside it."""
    r = world.room(room)
    t = 1.0
    for _ in range(30):
        p = mid + t * step
        if r.contains(float(p[0]), float(p[1]), tol=0.0):
            return (float(p[0]), float(p[1]))
        t *= 0.5
    raise ValueError(f"no waypoint inside room {room!r} next to door at {tuple(mid)}")


def waypoints(world: Map, start_xy: Point, goal_xy: Point) -> list[Point]:
    """Start, then ``DOOR_OFFSET_M`` before and after each door midpoint along the door's
    normal (before: in the room being left; after: in the room entered), then the goal.

    Consecutive points share a room (a segment inside a convex room), or straddle one door
    and cross it at its midpoint.
    """
    start = (float(start_xy[0]), float(start_xy[1]))
    goal = (float(goal_xy[0]), float(goal_xy[1]))
    a = _room_of(world, start, "start_xy")
    b = _room_of(world, goal, "goal_xy")
    out = [start]
    if a != b:
        for door, frm, to in _shortest_doors(world, a, start, b, goal):
            mid = np.asarray(door.midpoint_xy)
            n = door_normal(world, door, frm) * DOOR_OFFSET_M
            out.append(_offset_point(world, mid, -n, frm))
            out.append(_offset_point(world, mid, n, to))
    out.append(goal)
    return out


def trim_passed(
    path: tuple[Point, ...], here: Point, near_m: float
) -> tuple[Point, ...]:
    """Drop leading points the cop has already passed: within ``near_m`` of ``p0`` and beyond
    it toward ``p1``, ``(c - p0) . (p1 - p0) > 0``. A route re-planned every step from a point
    between a door's approach point and the door otherwise starts by turning back to the
    approach point, and the cop shuttles there and back forever."""
    while len(path) >= 2:
        (ax, ay), (bx, by) = path[0], path[1]
        ahead = (here[0] - ax) * (bx - ax) + (here[1] - ay) * (by - ay)
        if ahead > 0 and math.dist(here, path[0]) < near_m:
            path = path[1:]
        else:
            break
    return path
