"""The original testbed's map format: loading it, its quirks, doors derived from wall gaps, and
``cnr maps import-cnr2``."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from cnr.maps_cli import maps_app
from maps import BUNDLED, bundled_map_path
from maps import geometry as geo
from maps.import_cnr2 import MIN_DOOR_WIDTH_M, Wall, derive_doors
from maps.loader import MapError, load_map, parse_map
from maps.model import Room

# The original testbed's map files, unchanged (tests/data/cnr2_maps/README.md).
ORIGINALS = Path(__file__).parent / "data" / "cnr2_maps"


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
