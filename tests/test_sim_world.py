"""Simulated robber and cop stay inside the walls; viewcone and cameras respect walls."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from maps.model import Map, Pose2D
from robot_agent import sim_world as sw

Seg = tuple[tuple[float, float], tuple[float, float]]


def _orient(a: tuple[float, float], b: tuple[float, float], c: tuple[float, float]) -> float:
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def crosses(p: tuple[float, float], q: tuple[float, float], seg: Seg) -> bool:
    """Independent check (orientation signs): p-q and seg intersect, touching included."""
    a, b = seg
    d1, d2 = _orient(a, b, p), _orient(a, b, q)
    d3, d4 = _orient(p, q, a), _orient(p, q, b)
    return d1 * d2 <= 0 and d3 * d4 <= 0 and not (d1 == d2 == d3 == d4 == 0)


def walk_robber(world: Map, mode: sw.RobberMode, steps: int, seed: int) -> tuple[int, set[str]]:
    """Runs the robber, asserting every step; returns (room changes, rooms visited)."""
    rng = np.random.default_rng(seed)
    robber = sw.RobberSim(world, rng, mode=mode)
    walls = world.wall_segments()
    p = (robber.x_m, robber.y_m)
    room = world.room_at(*p)
    changes, visited = 0, {room}
    for i in range(steps):
        robber.step(0.1)
        q = (robber.x_m, robber.y_m)
        new_room = world.room_at(*q)
        assert new_room is not None, f"step {i}: {q} left every room"
        if q != p:
            hit = [w for w in walls if crosses(p, q, w)]
            assert not hit, f"step {i}: {p} -> {q} crosses wall {hit[0]}"
        if new_room != room:
            assert room is not None
            doors = world.doors_between(room, new_room)
            assert any(crosses(p, q, (d.a_xy, d.b_xy)) for d in doors), (
                f"step {i}: {room} -> {new_room} at {p} -> {q} without a door")
            changes += 1
        p, room = q, new_room
        visited.add(room)
    return changes, {r for r in visited if r is not None}


@pytest.mark.parametrize("mode", ["random", "goal"])
@pytest.mark.parametrize("map_name", ["map_a", "map_c"])
def test_robber_stays_inside_walls_and_changes_room_only_through_doors(
    map_name: str, mode: sw.RobberMode, request: pytest.FixtureRequest
) -> None:
    world: Map = request.getfixturevalue(map_name)
    changes, visited = walk_robber(world, mode, 10_000, seed=7)
    # 10k steps at 0.25 m/s, 0.1 s is 250 m of walking: it must really have moved between
    # rooms, or the door assertions above tested nothing.
    assert changes >= 5
    assert len(visited) >= 3


def test_goal_mode_reaches_objects_front_points(map_a: Map) -> None:
    robber = sw.RobberSim(map_a, np.random.default_rng(3), mode="goal")
    goals = sw.object_front_points(map_a)
    assert len(goals) >= len(map_a.objects) // 2
    reached = set()
    for _ in range(6000):
        robber.step(0.1)
        for g in goals:
            # Route points count as reached within 0.15 m (RobberSim's own threshold).
            if math.dist((robber.x_m, robber.y_m), g) < 0.15:
                reached.add(g)
    assert len(reached) >= 3


def test_can_step_refuses_wall_crossings_and_accepts_door_passages(map_a: Map) -> None:
    # The study/hallway wall y = -0.5 is solid at x = -2 (the door spans -1.075..0.925).
    assert not sw.can_step(map_a, (-2.0, -0.4), (-2.0, -0.6), sw.ROBBER_MARGIN_M)
    assert sw.can_step(map_a, (0.0, -0.45), (0.0, -0.55), 0.0)
    assert not sw.can_step(map_a, (4.0, 0.0), (6.0, 0.0), 0.0)  # out of the building


def test_segment_hits_handles_collinear_and_touching_segments() -> None:
    wall = [(0.0, 0.0, 1.0, 0.0)]
    assert sw.segment_hits(wall, (0.5, -1.0), (0.5, 1.0))
    assert sw.segment_hits(wall, (1.0, 0.0), (1.0, 1.0))  # touches the end
    assert sw.segment_hits(wall, (-1.0, 0.0), (0.1, 0.0))  # collinear overlap
    assert not sw.segment_hits(wall, (1.1, 0.0), (2.0, 0.0))  # collinear, apart
    assert not sw.segment_hits(wall, (0.0, 0.1), (1.0, 0.1))  # parallel


@pytest.mark.parametrize("map_name", ["map_a", "map_c"])
def test_route_legs_never_cross_walls(map_name: str, request: pytest.FixtureRequest) -> None:
    world: Map = request.getfixturevalue(map_name)
    rng = np.random.default_rng(11)
    walls = world.wall_segments()
    for _ in range(40):
        a, b = sw.random_free_point(world, rng), sw.random_free_point(world, rng)
        pts = [a, *sw.route_waypoints(world, a, b)]
        assert pts[-1] == b
        for p, q in itertools.pairwise(pts):
            assert not any(crosses(p, q, w) for w in walls), f"leg {p} -> {q} hits a wall"


@pytest.mark.parametrize(("map_name", "goal"), [
    ("map_a", (-2.0, -1.5)),  # hallway start -> study
    ("map_a", (-4.2, -1.2)),  # -> dining room, two doors away through the hallway
    ("map_c", (3.8, -2.0)),  # hallway start -> dining room
])
def test_cop_reaches_a_waypoint_in_another_room(
    map_name: str, goal: tuple[float, float], request: pytest.FixtureRequest
) -> None:
    world: Map = request.getfixturevalue(map_name)
    cop = sw.CopSim(world, world.cop_start)
    assert world.room_at(*goal) != world.room_at(cop.x_m, cop.y_m)
    cop.set_waypoints(sw.route_waypoints(world, (cop.x_m, cop.y_m), goal))
    walls = world.wall_segments()
    for _ in range(3000):  # 300 s: far more than the ~60 s the longest route takes
        p = (cop.x_m, cop.y_m)
        cop.step(0.1)
        q = (cop.x_m, cop.y_m)
        assert not any(crosses(p, q, w) for w in walls if p != q)
        assert abs(cop.v_mps) <= cop.v_max_mps + 1e-12
        assert abs(cop.omega_rps) <= cop.omega_max_rps + 1e-12
        if cop.arrived:
            break
    assert cop.arrived
    # Arrival is declared within arrive_tol_m (0.1 m) of the goal.
    assert math.dist((cop.x_m, cop.y_m), goal) < cop.arrive_tol_m


def test_cop_does_not_drive_through_a_wall(map_a: Map) -> None:
    cop = sw.CopSim(map_a, Pose2D(-2.0, 0.0, -math.pi / 2))
    cop.set_waypoints([(-2.0, -1.5)])  # straight south through the solid study wall
    for _ in range(200):
        cop.step(0.1)
    assert map_a.room_at(cop.x_m, cop.y_m) == "hallway"
    assert cop.blocked
    assert cop.y_m > -0.5


def test_unicycle_step_follows_the_kinematics(map_a: Map) -> None:
    cop = sw.CopSim(map_a, Pose2D(3.0, 0.25, 0.0))
    cop.set_waypoints([(4.5, 0.25)])  # straight ahead: no turning
    cop.step(0.1)
    # v = min(v_max, k_v * 1.5 m) = 0.3 m/s for 0.1 s along +x; exact up to rounding.
    assert cop.x_m == pytest.approx(3.03, abs=1e-12)
    assert cop.y_m == pytest.approx(0.25, abs=1e-12)


def test_viewcone_respects_range_fov_and_walls(map_a: Map) -> None:
    cop = Pose2D(-2.0, -0.2, -math.pi / 2)  # hallway, facing south toward the study wall
    assert not sw.viewcone_sees(map_a, cop, (-2.0, -1.0))  # 0.8 m away, behind the wall
    through_door = Pose2D(0.0, -0.2, -math.pi / 2)  # facing the study-hallway door
    assert sw.viewcone_sees(map_a, through_door, (0.0, -1.0))
    assert not sw.viewcone_sees(map_a, through_door, (0.0, -1.8))  # 1.6 m > 1.5 m range
    assert not sw.viewcone_sees(map_a, through_door, (0.7, -0.8))  # 49 deg off the axis
    assert sw.viewcone_sees(map_a, through_door, (0.7, -0.8), half_fov_rad=math.radians(50))
    in_hall = Pose2D(2.0, 0.25, 0.0)
    assert sw.viewcone_sees(map_a, in_hall, (3.0, 0.25))
    assert not sw.viewcone_sees(map_a, in_hall, (1.0, 0.25))  # behind


def test_camera_sees_its_room_not_through_walls(map_a: Map) -> None:
    cam = next(c for c in map_a.cameras if c.room == "study")
    assert sw.camera_sees(map_a, cam, map_a.room("study").centroid_xy)
    assert not sw.camera_sees(map_a, cam, (-2.0, 0.25))  # hallway, behind the study wall
    assert not sw.camera_sees(map_a, cam, (-3.45, -2.45))  # behind the camera
    hall = next(c for c in map_a.cameras if c.room == "hallway")
    assert sw.camera_sees(map_a, hall, (-4.5, 0.25))  # the far end of the hallway, 9.4 m
    far = (4.9 + 10.5 * math.cos(hall.heading_rad), -0.4 + 10.5 * math.sin(hall.heading_rad))
    assert not sw.camera_sees(map_a, hall, far)  # beyond range_m = 10


def test_random_free_point_is_clear_of_walls(map_c: Map) -> None:
    rng = np.random.default_rng(5)
    for _ in range(50):
        p = sw.random_free_point(map_c, rng, margin_m=0.2)
        assert map_c.room_at(*p) is not None
        assert sw.clearance_m(map_c, p) >= 0.2
