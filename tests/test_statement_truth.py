"""Crisp truth of statements: object sides, rooms, the cop; agreement with the soft models."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maps.geometry import polygon_area
from maps.model import Map, MapObject, Pose2D
from policies.belief.codebook import (
    Codebook,
    CodebookError,
    ReferenceKind,
    Statement,
    make_statement,
)
from policies.belief.observation_models import SIDE_RELATIONS, Relation
from policies.belief.params import FusionParams
from robot_agent.statement_truth import (
    flip_distance_m,
    statement_holds,
    statement_holds_at,
    statement_region,
)

PARAMS = FusionParams()


def _face_frame(obj: MapObject, rel: Relation) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Outward normal ``u`` of the face ``rel`` names, the face direction ``t``, and the box's
    half-extents along ``u`` and ``t`` (size_xy is before rotation: x across, y along front)."""
    f = np.array(obj.front_unit_xy)
    r = np.array(obj.right_unit_xy)
    half_x, half_y = obj.size_xy[0] / 2, obj.size_xy[1] / 2
    u, h_u, h_t = {
        Relation.IN_FRONT_OF: (f, half_y, half_x),
        Relation.BEHIND: (-f, half_y, half_x),
        Relation.RIGHT_OF: (r, half_x, half_y),
        Relation.LEFT_OF: (-r, half_x, half_y),
    }[rel]
    return u, np.array([-u[1], u[0]]), h_u, h_t


def _holds(world: Map, positive: bool, rel: Relation, ref: str, xy, cop=None) -> bool:
    return statement_holds(world, make_statement(world, positive, rel, ref), xy, cop)


def test_desk_front_and_behind(map_a: Map) -> None:
    # The desk (1.0 x 0.62 m, orientation 0) faces +y: its front face is at y = -2.19 + 0.31.
    in_front = (-2.0, -2.19 + 0.31 + 0.5)
    assert _holds(map_a, True, Relation.IN_FRONT_OF, "desk", in_front)
    assert not _holds(map_a, True, Relation.BEHIND, "desk", in_front)
    assert not _holds(map_a, True, Relation.LEFT_OF, "desk", in_front)
    assert not _holds(map_a, True, Relation.RIGHT_OF, "desk", in_front)
    assert not _holds(map_a, False, Relation.IN_FRONT_OF, "desk", in_front)
    assert _holds(map_a, False, Relation.BEHIND, "desk", in_front)


def test_each_side_of_each_object_from_its_geometry(map_a: Map) -> None:
    checked = 0
    for obj in map_a.objects:
        room = map_a.room(obj.room)
        for rel in SIDE_RELATIONS:
            u, _, h_u, _ = _face_frame(obj, rel)
            pt = np.array(obj.centroid_xy) + (h_u + 0.5) * u  # 0.5 m out from the face
            holds = {other: _holds(map_a, True, other, obj.name, pt) for other in SIDE_RELATIONS}
            if room.contains(*pt):
                assert holds[rel], (obj.name, rel, pt)
                assert sum(holds.values()) == 1, (obj.name, rel, holds)
                checked += 1
            else:
                # Through the wall (e.g. behind a poster): the region stops at the room.
                assert not any(holds.values()), (obj.name, rel, holds)
    # 29 of mapA's 40 object sides have their test point in the room; the rest face a wall.
    assert checked >= 25


def test_side_wedge_follows_the_corner_diagonal(map_a: Map) -> None:
    desk = map_a.object("desk")
    u, t, h_u, h_t = _face_frame(desk, Relation.IN_FRONT_OF)
    c = np.array(desk.centroid_xy)
    # Front-right of the desk: further out in front (0.4 m) than to the side (0.2 m) is front.
    mostly_front = c + (h_u + 0.4) * u - (h_t + 0.2) * t
    mostly_right = c + (h_u + 0.2) * u - (h_t + 0.4) * t
    assert _holds(map_a, True, Relation.IN_FRONT_OF, "desk", mostly_front)
    assert not _holds(map_a, True, Relation.RIGHT_OF, "desk", mostly_front)
    assert _holds(map_a, True, Relation.RIGHT_OF, "desk", mostly_right)
    assert not _holds(map_a, True, Relation.IN_FRONT_OF, "desk", mostly_right)


def test_side_depth_is_the_fusions(map_a: Map) -> None:
    # Right of the desk is +x; its right face is at x = -1.5 and the study reaches x = 1.0.
    depth = PARAMS.relation_depth_m
    assert _holds(map_a, True, Relation.RIGHT_OF, "desk", (-1.5 + depth - 0.1, -2.19))
    assert not _holds(map_a, True, Relation.RIGHT_OF, "desk", (-1.5 + depth + 0.1, -2.19))
    shallow = FusionParams(relation_depth_m=1.0)
    s = make_statement(map_a, True, Relation.RIGHT_OF, "desk")
    assert not statement_holds(map_a, s, (-1.5 + 1.5, -2.19), None, shallow)


def test_rooms(map_a: Map) -> None:
    for room in map_a.rooms:
        c = room.centroid_xy
        for other in map_a.rooms:
            assert _holds(map_a, True, Relation.INSIDE, other.name, c) == (other is room)
            assert _holds(map_a, False, Relation.INSIDE, other.name, c) == (other is not room)


def test_boundary_counts_as_inside(map_a: Map) -> None:
    # (0, -0.5) is on the wall the study shares with the hallway: inside both, as Room.contains.
    on_wall = (0.0, -0.5)
    assert _holds(map_a, True, Relation.INSIDE, "study", on_wall)
    assert _holds(map_a, True, Relation.INSIDE, "hallway", on_wall)
    assert not _holds(map_a, False, Relation.INSIDE, "study", on_wall)


def test_bad_positions_are_refused(map_a: Map) -> None:
    s = make_statement(map_a, True, Relation.INSIDE, "study")
    with pytest.raises(ValueError, match="robber_xy"):
        statement_holds(map_a, s, (np.nan, 0.0), None)
    with pytest.raises(ValueError, match="robber_xy"):
        statement_holds(map_a, s, (1.0, 2.0, 3.0), None)
    with pytest.raises(ValueError, match="cop_pose"):
        statement_holds(map_a, s, (1.0, 2.0), (0.0, 0.0))


def test_cop_relative_relations(map_a: Map) -> None:
    cop = Pose2D(0.0, 0.25, 0.0)  # in the hallway facing east: left is north
    cases = {
        Relation.IN_FRONT_OF: (1.0, 0.25),
        Relation.BEHIND: (-1.0, 0.25),
        Relation.LEFT_OF: (0.0, 0.9),
        Relation.RIGHT_OF: (0.0, -0.4),
    }
    for rel, pt in cases.items():
        for other in SIDE_RELATIONS:
            assert _holds(map_a, True, other, "cop", pt, cop) == (other is rel), (rel, other)
    # Turning the cop turns its sides: facing north, (1.0, 0.25) is on its right.
    north = (0.0, 0.25, np.pi / 2)
    assert _holds(map_a, True, Relation.RIGHT_OF, "cop", (1.0, 0.25), north)
    assert not _holds(map_a, True, Relation.IN_FRONT_OF, "cop", (1.0, 0.25), north)
    with pytest.raises(CodebookError, match="pose"):
        _holds(map_a, True, Relation.BEHIND, "cop", (1.0, 0.25), None)


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-3.0, 3.0),
    y=st.floats(-1.0, 1.0),
    heading=st.floats(-np.pi, np.pi),
    side=st.sampled_from(range(4)),
    dist=st.floats(0.4, 1.4),
)
def test_cop_sides_rotate_with_heading(
    map_a: Map, x: float, y: float, heading: float, side: int, dist: float
) -> None:
    # A point straight ahead / left / behind / right of the cop, beyond its 0.2 m half-size
    # and well within the 3 m depth and the 10 x 5 m map (|x| <= 4.4, |y| <= 2.4).
    rel = (Relation.IN_FRONT_OF, Relation.LEFT_OF, Relation.BEHIND, Relation.RIGHT_OF)[side]
    angle = heading + side * np.pi / 2
    pt = (x + dist * np.cos(angle), y + dist * np.sin(angle))
    cop = (x, y, heading)
    holds = {r: _holds(map_a, True, r, "cop", pt, cop) for r in SIDE_RELATIONS}
    assert holds[rel]
    assert sum(holds.values()) == 1


def _all_statements(world: Map) -> list[Statement]:
    out = []
    for positive in (True, False):
        out += [make_statement(world, positive, Relation.INSIDE, r.name) for r in world.rooms]
        for ref in [o.name for o in world.objects] + ["cop"]:
            out += [make_statement(world, positive, rel, ref) for rel in SIDE_RELATIONS]
    return out


def test_truth_agrees_with_the_soft_likelihood(map_a: Map) -> None:
    """Where the fusion's likelihood is confident, the crisp truth agrees, on a 5 cm grid.

    Soft model: ``L = floor + (1 - floor) P(label | x)``, ``n`` faces. Outside a region some
    face logit beats "inside" (``P_in < 1/2``); inside none does (``P_in >= 1/(1+n)``). So a
    positive statement holds where ``L > floor + (1-floor)/2`` and fails where
    ``L < floor + (1-floor)/(1+n)``; a negative one holds where ``L > floor + (1-floor) n/(1+n)``
    and fails where ``L < floor + (1-floor)/2``. The brief's 0.9 is checked as well.
    """
    book = Codebook(map_a, PARAMS)
    cop = (0.5, 0.25, 2.5)
    min_x, min_y, max_x, max_y = map_a.bounds
    # Offset by a quarter cell so no point sits exactly on a wall: on a boundary the soft
    # model is a tie and the crisp truth says "inside" (test_boundary_counts_as_inside).
    off = 0.0125
    gx, gy = np.meshgrid(np.arange(min_x + off, max_x, 0.05), np.arange(min_y + off, max_y, 0.05))
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    floor = book.human_floor
    confident_090 = 0
    informative = 0
    rng = np.random.default_rng(5)
    sub = rng.choice(len(grid), 200, replace=False)
    bound = 0
    for s in _all_statements(map_a):
        region = statement_region(map_a, s, cop, PARAMS)
        if len(region) == 0:
            continue  # e.g. behind a wall poster: the codebook refuses to bind it
        bound += 1
        lik = book.likelihood(s, cop)(grid)
        truth = statement_holds_at(map_a, s, grid, cop, PARAMS)
        # The scalar function is the vectorised one, point by point (on a subsample: speed).
        assert [statement_holds(map_a, s, grid[i], cop, PARAMS) for i in sub] == list(truth[sub])
        n = len(region)
        hi = floor + (1 - floor) * (0.5 if s.positive else n / (1 + n))
        lo = floor + (1 - floor) * (1 / (1 + n) if s.positive else 0.5)
        sure = lik > hi
        # Non-vacuous: every negation, room and cop side reaches its bound somewhere; object
        # sides peak at P ~ 0.3-0.7 at steepness 2.5/m, and only the larger wedges (>= 2 m^2,
        # 2 m deep and ~1 m wide) reliably pass 1/2.
        if not s.positive or s.kind is not ReferenceKind.OBJECT or polygon_area(region) >= 2:
            assert sure.any(), s.text()
            informative += 1
        assert truth[sure].all(), s.text()
        assert not truth[lik < lo].any(), s.text()
        assert truth[lik > 0.9].all(), s.text()
        confident_090 += int((lik > 0.9).sum())
    # 70 of mapA's 90 bindable statements are checked for non-vacuity; this guards the filter.
    assert informative >= 60, (informative, bound)
    assert confident_090 > 10_000  # rooms and negations give many points above 0.9


def test_flip_distance_skips_outer_walls(map_a: Map) -> None:
    """The study is the box [-3.5, 1] x [-2.5, -0.5]; its south wall is the building's."""
    study = make_statement(map_a, True, Relation.INSIDE, "study")
    # Inside, 0.1 m from the outer wall: the nearest edge it could cross is the hallway's,
    # 1.9 m north (the dining room and library walls are 2.25 m away).
    assert flip_distance_m(map_a, study, (-1.25, -2.4), None) == pytest.approx(1.9)
    assert flip_distance_m(map_a, study, (0.8, -1.0), None) == pytest.approx(0.2)  # library
    # Outside, in the hallway: straight to the study's edge; the negation flips in the same place.
    assert flip_distance_m(map_a, study, (-1.25, 0.0), None) == pytest.approx(0.5)
    not_study = make_statement(map_a, False, Relation.INSIDE, "study")
    assert flip_distance_m(map_a, not_study, (-1.25, 0.0), None) == pytest.approx(0.5)


def test_flip_distance_of_an_empty_region_is_infinite(map_a: Map) -> None:
    book = Codebook(map_a, FusionParams())
    for obj in map_a.objects:
        for rel in SIDE_RELATIONS:
            s = make_statement(map_a, True, rel, obj.name)
            if len(book.region(s, None)) < 3:
                assert flip_distance_m(map_a, s, obj.centroid_xy, None) == float("inf")
                return
    pytest.skip("every object side of map A has a region")
