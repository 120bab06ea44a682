"""Door-to-door paths: optimal against brute force, and every segment stays in the walls."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maps.model import Door, Map
from policies.planning.room_paths import DOOR_OFFSET_M, room_path, waypoints

Point = tuple[float, float]


def brute_force(world: Map, start_room: str, start: Point, goal_room: str,
                goal: Point) -> tuple[float, tuple[str, ...]]:
    """Shortest length and room sequence over every simple room path and every door choice."""
    best: tuple[float, tuple[str, ...]] = (math.inf, ())

    def walk(room: str, xy: Point, length: float, rooms: tuple[str, ...]) -> None:
        nonlocal best
        if room == goal_room:
            best = min(best, (length + math.dist(xy, goal), rooms))
            return
        for d in world.doors:
            if room in d.rooms and d.other_room(room) not in rooms:
                nxt = d.other_room(room)
                walk(nxt, d.midpoint_xy, length + math.dist(xy, d.midpoint_xy), (*rooms, nxt))

    walk(start_room, start, 0.0, (start_room,))
    return best


def route_length(world: Map, rooms: tuple[str, ...], start: Point, goal: Point) -> float:
    """Shortest length through door midpoints along a given room sequence (DP over doors)."""
    frontier = {start: 0.0}
    for a, b in itertools.pairwise(rooms):
        doors = world.doors_between(a, b)
        assert doors, f"{a} and {b} are not adjacent"
        frontier = {d.midpoint_xy: min(v + math.dist(p, d.midpoint_xy)
                                       for p, v in frontier.items()) for d in doors}
    return min(v + math.dist(p, goal) for p, v in frontier.items())


def test_room_paths_on_map_a(map_a: Map) -> None:
    assert room_path(map_a, "kitchen", "kitchen") == ("kitchen",)
    assert room_path(map_a, "kitchen", "library") == ("kitchen", "hallway", "library")
    assert room_path(map_a, "dining room", "billiard room") == (
        "dining room", "hallway", "billiard room")
    # The study's two doors make study the shortcut from the library into the hallway's west.
    assert room_path(map_a, "library", "dining room") == (
        "library", "study", "hallway", "dining room")


@pytest.mark.parametrize("name", ["map_a", "map_c"])
def test_room_path_is_the_brute_force_optimum(name: str, request: pytest.FixtureRequest) -> None:
    world: Map = request.getfixturevalue(name)
    for a in world.room_names():
        for b in world.room_names():
            ca, cb = world.room(a).centroid_xy, world.room(b).centroid_xy
            path = room_path(world, a, b)
            assert path[0] == a and path[-1] == b
            length, rooms = brute_force(world, a, ca, b, cb)
            # Sums of a few metre-scale distances: 1e-9 m is rounding.
            assert route_length(world, path, ca, cb) == pytest.approx(length, abs=1e-9)
            assert path == rooms


def test_unknown_rooms_and_points_outside_are_named(map_a: Map) -> None:
    with pytest.raises(ValueError, match="unknown from room 'attic'"):
        room_path(map_a, "attic", "study")
    with pytest.raises(ValueError, match="unknown to room 'cellar'"):
        room_path(map_a, "study", "cellar")
    with pytest.raises(ValueError, match=r"start_xy = \(9.0, 9.0\) lies in no room"):
        waypoints(map_a, (9.0, 9.0), (0.0, 0.0))
    with pytest.raises(ValueError, match="goal_xy"):
        waypoints(map_a, (0.0, 0.0), (-7.0, 0.0))


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def _segments_intersect(p: Point, q: Point, a: Point, b: Point, strict: bool) -> bool:
    """Do p-q and a-b intersect (strict: cross at interior points of both)?"""
    P, Q, A, B = (np.asarray(x, float) for x in (p, q, a, b))
    d1, d2 = _cross(A, B, P), _cross(A, B, Q)
    d3, d4 = _cross(P, Q, A), _cross(P, Q, B)
    eps = 1e-12  # cross products of metre-scale vectors: far above rounding, far below 1 mm^2
    if strict:
        return d1 * d2 < -eps and d3 * d4 < -eps
    return d1 * d2 <= eps and d3 * d4 <= eps


def _rooms_at(world: Map, xy: Point) -> set[str]:
    return {r.name for r in world.rooms if r.contains(*xy)}


def check_path(world: Map, pts: list[Point]) -> None:
    for p in pts:
        assert _rooms_at(world, p), f"waypoint {p} outside every room"
    walls = world.wall_segments()
    for p, q in itertools.pairwise(pts):
        rp, rq = _rooms_at(world, p), _rooms_at(world, q)
        if not rp & rq:  # not inside one convex room: must go through a door between them
            doors: list[Door] = [d for d in world.doors
                                 if set(d.rooms) & rp and set(d.rooms) & rq]
            assert any(_segments_intersect(p, q, d.a_xy, d.b_xy, strict=False) for d in doors), (
                f"segment {p} -> {q} changes room outside a door")
        for a, b in walls:
            assert not _segments_intersect(p, q, a, b, strict=True), (p, q, a, b)


def test_waypoints_kitchen_to_dining_room_use_the_west_door(map_a: Map) -> None:
    pts = waypoints(map_a, (-4.5, 2.0), (-4.5, -2.0))
    kd = map_a.doors_between("hallway", "kitchen")
    west = next(d for d in kd if d.midpoint_xy[0] < -4.0)
    # Before/after the kitchen's west door: 0.3 m either side of its midpoint, along -y.
    assert pts[1] == pytest.approx((west.midpoint_xy[0], 1.0 + DOOR_OFFSET_M))
    assert pts[2] == pytest.approx((west.midpoint_xy[0], 1.0 - DOOR_OFFSET_M))
    assert len(pts) == 6 and pts[0] == (-4.5, 2.0) and pts[-1] == (-4.5, -2.0)
    check_path(map_a, pts)
    # The checker itself rejects a straight line through the walls, and one wall-crossing.
    with pytest.raises(AssertionError):
        check_path(map_a, [pts[0], pts[-1]])
    with pytest.raises(AssertionError):
        check_path(map_a, [(-2.0, 1.5), (-2.0, 0.5)])  # kitchen -> hallway, no door at x=-2
    assert waypoints(map_a, (-4.5, 2.0), (0.0, 2.0)) == [(-4.5, 2.0), (0.0, 2.0)]


def _point_in(world: Map, index: int, u: float, v: float) -> tuple[str, Point]:
    room = world.rooms[index % len(world.rooms)]
    x0, y0, x1, y1 = room.bounds
    # 5 cm inside the bounds (both maps' rooms are boxes, so that is inside the room).
    xy = (x0 + 0.05 + u * (x1 - x0 - 0.1), y0 + 0.05 + v * (y1 - y0 - 0.1))
    assert room.contains(*xy)
    return room.name, xy


unit = st.floats(0.0, 1.0)


@settings(max_examples=60, deadline=None)
@given(which=st.sampled_from(["map_a", "map_c"]), i=st.integers(0, 5), j=st.integers(0, 5),
       u0=unit, v0=unit, u1=unit, v1=unit)
def test_waypoints_stay_in_rooms_or_cross_doors(
    which: str, i: int, j: int, u0: float, v0: float, u1: float, v1: float,
    map_a: Map, map_c: Map,
) -> None:
    world = map_a if which == "map_a" else map_c
    ra, start = _point_in(world, i, u0, v0)
    rb, goal = _point_in(world, j, u1, v1)
    assert (world.room_at(*start), world.room_at(*goal)) == (ra, rb)
    pts = waypoints(world, start, goal)
    assert pts[0] == start and pts[-1] == goal and len(pts) % 2 == 0
    check_path(world, pts)
    # Door waypoints come in pairs straddling a door midpoint, 2 * 0.3 m apart.
    for before, after in zip(pts[1:-1:2], pts[2:-1:2], strict=True):
        mid = ((before[0] + after[0]) / 2, (before[1] + after[1]) / 2)
        assert any(math.dist(mid, d.midpoint_xy) < 1e-9 for d in world.doors)
        assert math.dist(before, after) == pytest.approx(2 * DOOR_OFFSET_M, abs=1e-9)
    # The doors used are a shortest route (brute force over simple room paths).
    mids = [((b[0] + a[0]) / 2, (b[1] + a[1]) / 2) for b, a in zip(pts[1:-1:2], pts[2:-1:2],
                                                                      strict=True)]
    length = sum(math.dist(p, q) for p, q in zip([start, *mids], [*mids, goal], strict=True))
    assert length == pytest.approx(brute_force(world, ra, start, rb, goal)[0], abs=1e-9)


def test_trim_passed_drops_the_approach_point_behind_the_cop(map_a: Map) -> None:
    # Re-planned from between a door's approach point and the door, the route must not send
    # the cop back to the approach point (it would shuttle there and back forever).
    from policies.planning.room_paths import trim_passed

    door = map_a.doors_between("study", "hallway")[0]
    mid = door.midpoint_xy
    approach = (mid[0], mid[1] - 0.3)
    here = (mid[0], mid[1] - 0.15)  # past the approach point, short of the door
    path = ((approach[0], approach[1]), (mid[0], mid[1] + 0.3), (0.0, 0.5))
    trimmed = trim_passed(path, here, 0.3)
    assert trimmed[0] == path[1]
    assert trim_passed(path, (approach[0], approach[1] - 0.5), 0.3) == path  # not passed yet
