"""``cnr maps show``: a drawn map, every label readable (none overlaps another)."""

from __future__ import annotations

from itertools import combinations
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from cnr.cli import app
from maps import bundled_map_path
from maps.generate import generate_map
from maps.loader import load_map
from server.map_picture import draw_map


def _overlap_px(a, b) -> float:
    w = min(a.x1, b.x1) - max(a.x0, b.x0)
    h = min(a.y1, b.y1) - max(a.y0, b.y0)
    return max(0.0, w) * max(0.0, h)


@pytest.mark.parametrize("world", [
    pytest.param(lambda: load_map(bundled_map_path("mapA")), id="mapA"),
    pytest.param(lambda: load_map(bundled_map_path("mapC")), id="mapC"),
    pytest.param(lambda: generate_map(12, seed=3, cycles=2), id="gen-12"),
])
def test_labels_do_not_overlap(world, tmp_path: Path) -> None:
    m = world()
    png, boxes = draw_map(m, tmp_path / "map.png")
    # One label per room and object, and the cop start.
    assert len(boxes) == len(m.rooms) + len(m.objects) + 1
    worst = max(_overlap_px(a, b) for a, b in combinations(boxes, 2))
    # A few pixels of touching glyph boxes is not an overlap a reader sees.
    assert worst <= 4.0, f"labels overlap by {worst:.0f} px²"
    pixels = np.asarray(Image.open(png).convert("L"))
    assert pixels.std() > 20


def test_the_command_draws_and_refuses_a_bad_map(tmp_path: Path) -> None:
    out = tmp_path / "a.png"
    ok = CliRunner().invoke(app, ["maps", "show", "mapA", "--out", str(out)])
    assert ok.exit_code == 0 and out.is_file() and "mapA" in ok.output
    bad = tmp_path / "bad.yaml"
    bad.write_text("format: cnr-map/1\nname: x\n")
    refused = CliRunner().invoke(app, ["maps", "show", str(bad), "--out", str(tmp_path / "b.png")])
    assert refused.exit_code == 1 and str(bad) in refused.output
    assert not (tmp_path / "b.png").exists()
