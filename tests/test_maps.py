"""Map format and loader: the bundled maps, their geometry, digest and YAML round trip.

Validation rules and ``cnr maps check``: tests/test_maps_validation.py; the original testbed
format and ``cnr maps import-cnr2``: tests/test_maps_import.py."""

from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from maps import BUNDLED, bundled_map_path
from maps import geometry as geo
from maps.loader import dump_map_yaml, load_map, parse_map, to_yaml_dict
from maps.model import Map, MapObject, Room, content_digest

# --- bundled maps ------------------------------------------------------------------------


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_maps_load(name: str) -> None:
    m = load_map(bundled_map_path(name))
    assert m.name == name
    assert len(m.rooms) == 6 and len(m.objects) == 10
    assert m.area_m2 == pytest.approx(50.0)
    assert {c.room for c in m.cameras} == set(m.room_names())  # a camera per room
    for c in m.cameras:
        assert m.room(c.room).contains(*c.position_xy)
    assert m.room_at(m.cop_start.x_m, m.cop_start.y_m) is not None


def test_unknown_bundled_name_lists_the_available_ones() -> None:
    with pytest.raises(ValueError, match="mapA, mapC"):
        bundled_map_path("mapB")


def test_mapa_room_graph_follows_the_original_walls(map_a: Map) -> None:
    # Read off the walls by hand: the hallway opens onto every room; a 0.75 m stretch of
    # x = 1 below wall_10 joins study and library; wall_1 + wall_15 close dining|study and
    # wall_7 + wall_13 close kitchen|billiard room.
    assert map_a.adjacency() == {
        "study": ("hallway", "library"),
        "hallway": ("study", "library", "billiard room", "dining room", "kitchen"),
        "library": ("study", "hallway"),
        "billiard room": ("hallway",),
        "dining room": ("hallway",),
        "kitchen": ("hallway",),
    }
    kitchen_doors = sorted(
        (min(d.a_xy[0], d.b_xy[0]), max(d.a_xy[0], d.b_xy[0]))
        for d in map_a.doors_between("hallway", "kitchen")
    )
    assert kitchen_doors == [(-5.0, -3.75), (0.0, 1.425)]  # either side of wall_4..wall_6
    (study_library,) = map_a.doors_between("study", "library")
    assert {study_library.a_xy, study_library.b_xy} == {(1.0, -2.5), (1.0, -1.75)}


def test_mapc_room_graph(map_c: Map) -> None:
    assert map_c.adjacency() == {
        "study": ("billiard room", "hallway", "conservatory"),
        "billiard room": ("study", "conservatory"),
        "kitchen": ("hallway", "dining room"),
        "hallway": ("study", "kitchen", "dining room"),
        "conservatory": ("study", "billiard room", "dining room"),
        "dining room": ("kitchen", "hallway", "conservatory"),
    }


@pytest.mark.parametrize("name", BUNDLED)
def test_objects_are_in_their_declared_rooms(name: str) -> None:
    m = load_map(bundled_map_path(name))
    for o in m.objects:
        assert m.room_at(*o.centroid_xy) == o.room, o.name


@pytest.mark.parametrize(
    ("name", "obj", "front"),
    [
        ("mapA", "fern", (0.0, -1.0)),  # 180 degrees: faces south, into the hallway
        ("mapA", "desk", (0.0, 1.0)),
        ("mapA", "chair", (-1.0, 0.0)),  # 90 degrees counter-clockwise: faces west
        ("mapC", "desk", (1.0, 0.0)),  # 270: "faces right" says the original's comment
        ("mapC", "fern", (math.sqrt(0.5), math.sqrt(0.5))),  # 315: "face upper right"
    ],
)
def test_front_vectors(name: str, obj: str, front: tuple[float, float]) -> None:
    o = load_map(bundled_map_path(name)).object(obj)
    assert o.front_unit_xy == pytest.approx(front, abs=1e-12)


def test_fern_faces_the_hallway_with_its_back_to_the_kitchen(map_a: Map) -> None:
    fern = map_a.object("fern")
    (cx, cy), (fx, fy) = fern.centroid_xy, fern.front_unit_xy
    assert map_a.room_at(cx + 0.5 * fx, cy + 0.5 * fy) == "hallway"
    assert map_a.room_at(cx - 0.5 * fx, cy - 0.5 * fy) == "kitchen"


def test_face_halfplanes_order_front_right_behind_left(map_a: Map) -> None:
    fern = map_a.object("fern")
    normals, offsets = fern.face_halfplanes()
    front = np.array(fern.front_unit_xy)
    right = np.array([front[1], -front[0]])  # front rotated by -90 degrees
    np.testing.assert_allclose(normals, [front, right, -front, -right], atol=1e-12)
    c = np.array(fern.centroid_xy)
    assert np.all(normals @ c + offsets < 0)
    ahead = c + 0.2 * front  # the fern is 0.17 m deep: this is just past its front
    assert list(normals @ ahead + offsets > 0) == [True, False, False, False]


def test_footprint_is_ccw_and_matches_the_faces() -> None:
    o = MapObject("box", "r", (1.0, 2.0), (0.4, 0.2), 0.7, "rectangle", "red")
    poly = o.footprint_polygon_xy()
    assert geo.polygon_area(poly) == pytest.approx(0.08)
    normals, offsets = o.face_halfplanes()
    for v in poly:  # every corner lies on two faces and inside the other two
        d = normals @ np.array(v) + offsets
        assert np.sum(np.abs(d) < 1e-12) == 2 and np.all(d < 1e-12)


def test_room_halfplanes_are_unit_outward() -> None:
    room = Room("r", geo.box_polygon(0.0, 0.0, 2.0, 1.0))
    normals, offsets = room.halfplanes()
    np.testing.assert_allclose(normals, [[0, -1], [1, 0], [0, 1], [-1, 0]], atol=1e-12)
    np.testing.assert_allclose(offsets, [0, -2, -1, 0], atol=1e-12)
    assert room.contains(1.0, 0.5) and room.contains(2.0, 1.0) and not room.contains(2.1, 0.5)
    assert room.centroid_xy == pytest.approx((1.0, 0.5)) and room.bounds == (0, 0, 2, 1)


def test_wall_segments_cover_the_boundaries_except_the_doors(map_a: Map) -> None:
    walls = map_a.wall_segments()
    # Outer 30 m, plus y = -0.5 and y = 1 (10 m each), x = -3.5, x = 1 (2 m each), x = 1.5.
    unique_boundary = 30.0 + 10 + 10 + 2 + 2 + 1.5
    length = sum(math.dist(*w) for w in walls) + sum(d.width_m for d in map_a.doors)
    assert length == pytest.approx(unique_boundary)
    for d in map_a.doors:
        assert all(geo.point_segment_distance(d.midpoint_xy, *w) > 1e-6 for w in walls)


def test_cop_start_is_the_logged_one(map_a: Map) -> None:
    p = map_a.cop_start
    assert map_a.room_at(p.x_m, p.y_m) == "hallway"
    assert (p.x_m, p.y_m) == pytest.approx((4.33, 0.29)) and p.heading_rad == pytest.approx(math.pi)


def test_map_types_are_immutable(map_a: Map) -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        map_a.rooms[0].name = "x"  # type: ignore[misc]
    r = Room("r", [[0, 0], [1, 0], [1, 1]])  # type: ignore[arg-type]
    assert r.polygon_xy == ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0))


def test_digest_tracks_content_not_order_or_name(map_a: Map) -> None:
    data = to_yaml_dict(map_a)
    assert parse_map(data, "copy").digest == map_a.digest
    shuffled = copy.deepcopy(data)
    shuffled["rooms"].reverse()
    shuffled["name"] = "renamed"
    assert parse_map(shuffled, "shuffled").digest == map_a.digest
    moved = copy.deepcopy(data)
    moved["objects"][0]["centroid"][0] += 0.01
    assert parse_map(moved, "moved").digest != map_a.digest
    assert content_digest(map_a) == map_a.digest


def test_yaml_round_trip_is_exact(map_c: Map, tmp_path: Path) -> None:
    out = tmp_path / "m.yaml"
    out.write_text(dump_map_yaml(map_c, "header"), encoding="utf-8")
    assert load_map(out) == map_c

