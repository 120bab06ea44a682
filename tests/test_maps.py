"""Map format, loader, validation rules, the original-format import and ``cnr maps``."""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from cnr.maps_cli import maps_app
from maps import BUNDLED, bundled_map_path
from maps import geometry as geo
from maps.import_cnr2 import MIN_DOOR_WIDTH_M, Wall, derive_doors
from maps.loader import MapError, dump_map_yaml, load_map, parse_map, to_yaml_dict
from maps.model import Map, MapObject, Room, content_digest

# The original testbed's map files, unchanged (tests/data/cnr2_maps/README.md).
ORIGINALS = Path(__file__).parent / "data" / "cnr2_maps"


@pytest.fixture(scope="module")
def mapa() -> Map:
    return load_map(bundled_map_path("mapA"))


@pytest.fixture(scope="module")
def mapc() -> Map:
    return load_map(bundled_map_path("mapC"))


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


def test_mapa_room_graph_follows_the_original_walls(mapa: Map) -> None:
    # Read off the walls by hand: the hallway opens onto every room; a 0.75 m stretch of
    # x = 1 below wall_10 joins study and library; wall_1 + wall_15 close dining|study and
    # wall_7 + wall_13 close kitchen|billiard room.
    assert mapa.adjacency() == {
        "study": ("hallway", "library"),
        "hallway": ("study", "library", "billiard room", "dining room", "kitchen"),
        "library": ("study", "hallway"),
        "billiard room": ("hallway",),
        "dining room": ("hallway",),
        "kitchen": ("hallway",),
    }
    kitchen_doors = sorted(
        (min(d.a_xy[0], d.b_xy[0]), max(d.a_xy[0], d.b_xy[0]))
        for d in mapa.doors_between("hallway", "kitchen")
    )
    assert kitchen_doors == [(-5.0, -3.75), (0.0, 1.425)]  # either side of wall_4..wall_6
    (study_library,) = mapa.doors_between("study", "library")
    assert {study_library.a_xy, study_library.b_xy} == {(1.0, -2.5), (1.0, -1.75)}


def test_mapc_room_graph(mapc: Map) -> None:
    assert mapc.adjacency() == {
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


def test_fern_faces_the_hallway_with_its_back_to_the_kitchen(mapa: Map) -> None:
    fern = mapa.object("fern")
    (cx, cy), (fx, fy) = fern.centroid_xy, fern.front_unit_xy
    assert mapa.room_at(cx + 0.5 * fx, cy + 0.5 * fy) == "hallway"
    assert mapa.room_at(cx - 0.5 * fx, cy - 0.5 * fy) == "kitchen"


def test_face_halfplanes_order_front_right_behind_left(mapa: Map) -> None:
    fern = mapa.object("fern")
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


def test_wall_segments_cover_the_boundaries_except_the_doors(mapa: Map) -> None:
    walls = mapa.wall_segments()
    # Outer 30 m, plus y = -0.5 and y = 1 (10 m each), x = -3.5, x = 1 (2 m each), x = 1.5.
    unique_boundary = 30.0 + 10 + 10 + 2 + 2 + 1.5
    length = sum(math.dist(*w) for w in walls) + sum(d.width_m for d in mapa.doors)
    assert length == pytest.approx(unique_boundary)
    for d in mapa.doors:
        assert all(geo.point_segment_distance(d.midpoint_xy, *w) > 1e-6 for w in walls)


def test_cop_start_is_the_logged_one(mapa: Map) -> None:
    p = mapa.cop_start
    assert mapa.room_at(p.x_m, p.y_m) == "hallway"
    assert (p.x_m, p.y_m) == pytest.approx((4.33, 0.29)) and p.heading_rad == pytest.approx(math.pi)


def test_map_types_are_immutable(mapa: Map) -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        mapa.rooms[0].name = "x"  # type: ignore[misc]
    r = Room("r", [[0, 0], [1, 0], [1, 1]])  # type: ignore[arg-type]
    assert r.polygon_xy == ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0))


def test_digest_tracks_content_not_order_or_name(mapa: Map) -> None:
    data = to_yaml_dict(mapa)
    assert parse_map(data, "copy").digest == mapa.digest
    shuffled = copy.deepcopy(data)
    shuffled["rooms"].reverse()
    shuffled["name"] = "renamed"
    assert parse_map(shuffled, "shuffled").digest == mapa.digest
    moved = copy.deepcopy(data)
    moved["objects"][0]["centroid"][0] += 0.01
    assert parse_map(moved, "moved").digest != mapa.digest
    assert content_digest(mapa) == mapa.digest


def test_yaml_round_trip_is_exact(mapc: Map, tmp_path: Path) -> None:
    out = tmp_path / "m.yaml"
    out.write_text(dump_map_yaml(mapc, "header"), encoding="utf-8")
    assert load_map(out) == mapc


# --- validation rules: a good tiny map, then exactly one defect each -----------------------


def tiny() -> dict[str, Any]:
    return {
        "format": "cnr-map/1",
        "name": "tiny",
        "units": "metres, radians",
        "bounds": [0, 0, 4, 2],
        "rooms": [
            {"name": "west", "box": [0, 0, 2, 2]},
            {"name": "east", "polygon": [[2, 0], [4, 0], [4, 2], [2, 2]]},
        ],
        "doors": [{"name": "middle", "rooms": ["west", "east"], "segment": [[2, 0.5], [2, 1.5]]}],
        "objects": [
            {"name": "desk", "room": "west", "centroid": [1, 1], "size": [1, 0.5],
             "orientation_rad": 0, "shape": "rectangle", "color": "brown"},
        ],
        "cameras": [
            {"name": "cam", "room": "east", "position": [3.9, 0.1], "heading_rad": 2.5,
             "fov_rad": 1.5, "range_m": 4, "height_m": 2},
        ],
        "cop_start": {"x": 1, "y": 1, "heading_rad": 0},
    }


def problems_of(data: Any) -> list[tuple[str, str]]:
    with pytest.raises(MapError) as err:
        parse_map(data, "tiny.yaml")  # raising means no Map is returned
    assert all(p.file == "tiny.yaml" for p in err.value.problems)
    return [(p.field, p.reason) for p in err.value.problems]


def test_tiny_map_is_valid() -> None:
    m = parse_map(tiny(), "tiny.yaml")
    assert m.adjacency() == {"west": ("east",), "east": ("west",)}
    assert m.room_at(3, 1) == "east" and m.room_at(5, 1) is None


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    """Mutation that sets ``data[a][b]...`` (list indices as ints) to ``value``."""

    def apply(data: dict[str, Any]) -> None:
        *parents, last = [int(k) if k.isdigit() else k for k in path.split("/")]
        node: Any = data
        for k in parents:
            node = node[k]
        node[last] = value

    return apply


def _delete(path: str) -> Callable[[dict[str, Any]], None]:
    def apply(data: dict[str, Any]) -> None:
        *parents, last = [int(k) if k.isdigit() else k for k in path.split("/")]
        node: Any = data
        for k in parents:
            node = node[k]
        del node[last]

    return apply


def _append(section: str, entry: dict[str, Any]) -> Callable[[dict[str, Any]], None]:
    return lambda data: data[section].append(entry)


def _touching_corner_door(data: dict[str, Any]) -> None:
    data["bounds"] = [0, 0, 4, 3]
    data["rooms"].append({"name": "annex", "box": [2, 2, 4, 3]})  # west's corner (2, 2) only
    data["doors"].append({"name": "annex door", "rooms": ["west", "annex"],
                          "segment": [[2, 2], [2, 2]]})


DESK = tiny()["objects"][0]
CAM = tiny()["cameras"][0]

ONE_DEFECT = {
    "missing section": (_delete("cop_start"), "cop_start", "required field is missing"),
    "missing field": (_delete("objects/0/color"), "objects.desk.color",
                      "required field is missing"),
    "wrong format": (_set("format", "cnr-map/2"), "format", "unsupported format"),
    "missing format": (_delete("format"), "format", "required field is missing"),
    "wrong units": (_set("units", "feet"), "units", "expected 'metres, radians'"),
    "unknown field": (_set("objects/0/colour", "red"), "objects.desk.colour", "unknown field"),
    "section type": (_set("rooms", {"west": [0, 0, 2, 2]}), "rooms", "expected a list"),
    "name type": (_set("objects/0/name", 5), "objects[0].name", "expected a non-empty string"),
    "upper-case name": (_set("objects/0/name", "Desk"), "objects.Desk.name", "lower-case"),
    "nan": (_set("objects/0/centroid", [float("nan"), 1]), "objects.desk.centroid",
            "x: must be finite"),
    "inf": (_set("cameras/0/range_m", float("inf")), "cameras.cam.range_m", "must be finite"),
    "non-numeric string": (_set("cop_start/x", "abc"), "cop_start.x", "expected a number"),
    "boolean as number": (_set("cop_start/y", True), "cop_start.y", "expected a number"),
    "zero size": (_set("objects/0/size", [1, 0]), "objects.desk.size", "y: must be > 0"),
    "negative range": (_set("cameras/0/range_m", -1), "cameras.cam.range_m", "must be > 0"),
    "zero fov": (_set("cameras/0/fov_rad", 0), "cameras.cam.fov_rad", "must be > 0"),
    "fov over a turn": (_set("cameras/0/fov_rad", 7), "cameras.cam.fov_rad", "(0, 2π]"),
    "bad shape": (_set("objects/0/shape", "star"), "objects.desk.shape", "rectangle, oval"),
    "empty box": (_set("rooms/0/box", [0, 0, 0, 2]), "rooms.west.box", "max must exceed min"),
    "box and polygon": (_set("rooms/0/polygon", [[0, 0], [2, 0], [2, 2]]), "rooms.west",
                        "either box or polygon"),
    "non-convex": (_set("rooms/1/polygon", [[2, 0], [4, 0], [3, 1], [4, 2], [2, 2]]),
                   "rooms.east.polygon[2]", "reflex vertex"),
    "clockwise": (_set("rooms/1/polygon", [[2, 0], [2, 2], [4, 2], [4, 0]]),
                  "rooms.east.polygon", "clockwise"),
    "collinear vertex": (_set("rooms/1/polygon", [[2, 0], [3, 0], [4, 0], [4, 2], [2, 2]]),
                         "rooms.east.polygon[1]", "collinear"),
    "repeated vertex": (_set("rooms/1/polygon", [[2, 0], [4, 0], [4, 0], [4, 2], [2, 2]]),
                        "rooms.east.polygon[2]", "repeats the previous vertex"),
    "zero area": (_set("rooms/1/polygon", [[2, 0], [3, 0], [4, 0]]), "rooms.east.polygon",
                  "zero area"),
    "too few vertices": (_set("rooms/1/polygon", [[2, 0], [3, 0]]), "rooms.east.polygon",
                         "at least 3"),
    "vertex not a point": (_set("rooms/1/polygon/1", [4, "x"]), "rooms.east.polygon[1]",
                           "y: expected a number"),
    "overlapping rooms": (_set("rooms/1/polygon", [[1.5, 0], [4, 0], [4, 2], [1.5, 2]]),
                          "rooms.east.polygon", "overlaps room 'west' (1 m² in common)"),
    "room outside bounds": (_set("rooms/0/box", [-1, 0, 2, 2]), "rooms.west.box",
                            "lies outside the map bounds"),
    "object outside every room": (_set("objects/0/centroid", [5, 1]), "objects.desk.centroid",
                                  "outside every room"),
    "object in another room": (_set("objects/0/centroid", [3, 1]), "objects.desk.centroid",
                               "lies in room 'east', not in its declared room 'west'"),
    "unknown room in door": (_set("doors/0/rooms", ["west", "attic"]), "doors.middle.rooms",
                             "unknown room 'attic'"),
    "unknown room in object": (_set("objects/0/room", "attic"), "objects.desk.room",
                               "unknown room 'attic'"),
    "unknown room in camera": (_set("cameras/0/room", "attic"), "cameras.cam.room",
                               "unknown room 'attic'"),
    "duplicate room": (_append("rooms", {"name": "west", "box": [0, 0, 2, 2]}), "rooms[2].name",
                       "duplicate room name 'west' (also rooms[0])"),
    "duplicate object": (_append("objects", DESK), "objects[1].name",
                         "duplicate object name 'desk' (also objects[0])"),
    "duplicate camera": (_append("cameras", CAM), "cameras[1].name", "duplicate camera name"),
    "object named like a room": (_set("objects/0/name", "west"), "objects.west.name",
                                 "also a room name"),
    "reserved name": (_set("objects/0/name", "cop"), "objects.cop.name", "reserved"),
    "door off the boundary": (_set("doors/0/segment", [[2, 0.5], [2.5, 1.5]]),
                              "doors.middle.segment", "does not lie on the shared boundary"),
    "rooms share no boundary": (_touching_corner_door, "doors.annex door.segment",
                                "rooms 'west' and 'annex' share no boundary"),
    "door joins a room to itself": (_set("doors/0/rooms", ["west", "west"]),
                                    "doors.middle.rooms", "two different rooms"),
    "unreachable room": (_set("doors", []), "rooms.east", "not reachable from 'west'"),
    "camera outside its room": (_set("cameras/0/position", [1, 1]), "cameras.cam.position",
                                "is not inside its room 'east'"),
    "cop start outside": (_set("cop_start/x", 5), "cop_start", "outside every room"),
}


@pytest.mark.parametrize("case", list(ONE_DEFECT))
def test_each_validation_rule(case: str) -> None:
    mutate, field, reason = ONE_DEFECT[case]
    data = tiny()
    mutate(data)
    found = problems_of(data)
    assert len(found) >= 1 and found[0][0] == field, found
    assert reason in found[0][1], found
    if case != "room outside bounds":  # that one has a vertex outside, reported once each
        assert len(found) == 1, found


def test_room_outside_bounds_names_each_vertex() -> None:
    data = tiny()
    data["rooms"][1] = {"name": "east", "polygon": [[2, 0], [5, 0], [5, 2], [2, 2]]}
    assert [f for f, _ in problems_of(data)] == ["rooms.east.polygon[1]", "rooms.east.polygon[2]"]


def test_every_problem_is_reported_at_once() -> None:
    data = tiny()
    data["objects"][0]["size"] = [-1, 1]
    data["cameras"][0]["room"] = "attic"
    data["cop_start"]["heading_rad"] = "north"
    fields = [f for f, _ in problems_of(data)]
    assert fields == ["objects.desk.size", "cop_start.heading_rad", "cameras.cam.room"]


def test_numeric_strings_are_numbers_where_numbers_are_expected() -> None:
    data = tiny()
    data["cop_start"]["heading_rad"] = "-.745"
    data["objects"][0]["centroid"] = ["1", " .5 "]
    m = parse_map(data, "tiny.yaml")
    assert m.cop_start.heading_rad == -0.745 and m.object("desk").centroid_xy == (1.0, 0.5)


def test_a_point_door_is_allowed() -> None:
    data = tiny()
    data["doors"][0]["segment"] = [[2, 1], [2, 1]]
    assert parse_map(data, "tiny.yaml").doors[0].width_m == 0


def test_duplicate_yaml_keys_and_syntax_errors(tmp_path: Path) -> None:
    text = yaml.safe_dump(tiny(), sort_keys=False).replace("name: tiny", "name: tiny\nname: x")
    dup = tmp_path / "dup.yaml"
    dup.write_text(text)
    with pytest.raises(MapError) as err:
        load_map(dup)
    assert [(p.field, p.reason[:20]) for p in err.value.problems] == [
        ("line 3", "duplicate key 'name'")
    ]
    broken = tmp_path / "broken.yaml"
    broken.write_text("rooms: [\n")
    with pytest.raises(MapError, match=r"broken.yaml: line \d+: invalid YAML"):
        load_map(broken)
    with pytest.raises(MapError, match="cannot read"):
        load_map(tmp_path / "absent.yaml")


# --- the original testbed format ---------------------------------------------------------


@pytest.mark.parametrize("name", BUNDLED)
def test_originals_load_to_the_bundled_maps(name: str) -> None:
    original = load_map(ORIGINALS / f"{name}.yaml")
    bundled = load_map(bundled_map_path(name))
    assert original.digest == bundled.digest
    assert dataclasses.replace(original, name=name) == bundled


def test_original_quirks() -> None:
    raw = yaml.safe_load((ORIGINALS / "mapA.yaml").read_text())
    assert raw["filing cabinet"]["centroid_y"] == "-.745"  # YAML 1.1: a string
    m = load_map(ORIGINALS / "mapA.yaml")
    assert m.object("filing cabinet").centroid_xy == (-1.5, -0.745)
    assert m.object("chair").orientation_rad == pytest.approx(math.pi / 2)  # 90 is degrees
    assert {c.room for c in m.cameras} >= {"study", "hallway", "kitchen"}


def test_original_format_problems_name_its_own_fields() -> None:
    raw = yaml.safe_load((ORIGINALS / "mapA.yaml").read_text())
    raw["filing cabinet"]["centroid_y"] = "-.7x5"
    raw["info"]["rooms"]["study"]["objects"].remove("desk")
    raw["bookcase"]["centroid_y"] = 0.2  # listed in the library, now in the hallway
    with pytest.raises(MapError) as err:
        parse_map(raw, "A")
    found = [(p.field, p.reason) for p in err.value.problems]
    assert len(found) == 3, found
    assert found[0][0] == "desk" and "not listed in any info.rooms" in found[0][1]
    assert found[1] == ("filing cabinet.centroid_y", "expected a number, got a string '-.7x5'")
    assert found[2][0] == "bookcase.centroid_x/centroid_y"
    assert "lies in room 'hallway', not in its declared room 'library'" in found[2][1]


def test_doors_are_wall_gaps_of_at_least_the_minimum_width() -> None:
    rooms = [Room("a", geo.box_polygon(0, 0, 2, 2)), Room("b", geo.box_polygon(2, 0, 4, 2))]
    narrow = MIN_DOOR_WIDTH_M - 0.05
    walls = [  # along x = 2: covered [0, 0.5] and [0.5 + narrow, 1.2]; open to y = 2
        Wall("w1", (2.0, 0.25), (0.5, 0.1), math.pi / 2),
        Wall("w2", (2.0, (0.5 + narrow + 1.2) / 2), (1.2 - 0.5 - narrow, 0.1), math.pi / 2),
    ]
    (door,) = derive_doors(rooms, walls)
    assert door.rooms == ("a", "b")
    assert sorted([door.a_xy, door.b_xy]) == [(2.0, 1.2), (2.0, 2.0)]


# --- cnr maps ----------------------------------------------------------------------------


def test_maps_check_command(tmp_path: Path) -> None:
    bad_data = tiny()
    bad_data["objects"][0]["centroid"] = [5, 1]
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(bad_data))
    good = bundled_map_path("mapA")
    runner = CliRunner()
    ok = runner.invoke(maps_app, ["check", str(good)])
    assert ok.exit_code == 0, ok.output
    assert "mapA: 6 rooms, 7 doors, 10 objects, 6 cameras, 50.00 m²" in ok.output
    res = runner.invoke(maps_app, ["check", str(good), str(bad)])
    assert res.exit_code == 1
    assert f"{bad}: objects.desk.centroid: centroid (5, 1) lies outside every room" in res.output
    assert f"{good}: ok" in res.output


def test_import_cnr2_reproduces_the_bundled_file(tmp_path: Path) -> None:
    out = tmp_path / "mapA.yaml"
    res = CliRunner().invoke(
        maps_app, ["import-cnr2", str(ORIGINALS / "mapA.yaml"), "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    assert out.read_text() == bundled_map_path("mapA").read_text()
    not_original = CliRunner().invoke(
        maps_app, ["import-cnr2", str(bundled_map_path("mapC")), "--out", str(out)]
    )
    assert not_original.exit_code == 1 and "not an original testbed map" in not_original.output
