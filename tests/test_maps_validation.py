"""Map validation: a good tiny map, then exactly one defect each; YAML errors; ``cnr maps
check``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from cnr.maps_cli import maps_app
from maps import bundled_map_path
from maps.loader import MapError, load_map, parse_map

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


# --- cnr maps check ----------------------------------------------------------------------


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


def test_check_names_binary_latin1_and_empty_files_and_goes_on(tmp_path: Path) -> None:
    binary, latin, empty, nul = (tmp_path / n for n in ("b.yaml", "l.yaml", "e.yaml", "n.yaml"))
    binary.write_bytes(b"\x00\x01\xff\xfe")
    latin.write_bytes("name: café\n".encode("latin-1"))
    empty.write_bytes(b"")
    nul.write_bytes(b"\x00\x01abc")
    files = [binary, latin, empty, nul, bundled_map_path("mapA")]
    r = CliRunner().invoke(maps_app, ["check", *map(str, files)])
    assert r.exit_code == 1
    assert r.exception is None or isinstance(r.exception, SystemExit)  # no traceback
    out = r.output
    assert f"{binary}: (file): not UTF-8 text: byte 0xff at offset 2" in out
    assert f"{latin}: (file): not UTF-8 text: byte 0xe9 at offset 9" in out
    assert f"{empty}: (document): expected a mapping at the top level, got an empty file" in out
    assert f"{nul}: (file): not a text file (it holds NUL bytes)" in out
    assert "mapA: 6 rooms" in out  # the files after the bad ones are still checked
