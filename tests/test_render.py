"""The simulated cameras' JPEG frames (robot_agent/render.py): their size, and text large
enough to read once the panel scales a frame down to a tile (issue #16: PIL's 10 px bitmap font
on a 320 x 240 frame was unreadable)."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from maps.model import Map
from robot_agent.render import FRAME_SIZE, render_camera_frame, render_cop_frame


def _rgb(jpeg: bytes) -> np.ndarray:
    img = Image.open(io.BytesIO(jpeg))
    assert img.format == "JPEG"
    return np.asarray(img.convert("RGB"), dtype=np.int16)


def _longest_run(rows: np.ndarray) -> int:
    """The longest stretch of consecutive True rows."""
    best = run = 0
    for r in rows:
        run = run + 1 if r else 0
        best = max(best, run)
    return best


@pytest.mark.parametrize("size", [FRAME_SIZE, (960, 720), (160, 120)])
def test_frames_have_the_size_asked_for(map_a: Map, size: tuple[int, int]) -> None:
    cam = map_a.cameras[0]
    assert _rgb(render_camera_frame(map_a, cam, None, size)).shape == (size[1], size[0], 3)
    assert _rgb(render_cop_frame(map_a, map_a.cop_start, None, size)).shape == (size[1], size[0],
                                                                                3)


def test_the_default_frame_is_480_by_360(map_a: Map) -> None:
    assert FRAME_SIZE == (480, 360)
    assert _rgb(render_camera_frame(map_a, map_a.cameras[0], None)).shape == (360, 480, 3)
    assert _rgb(render_cop_frame(map_a, map_a.cop_start, None)).shape == (360, 480, 3)


@pytest.mark.parametrize("size", [(8, 240), (320, 5000)])
def test_sizes_out_of_range_are_refused(map_a: Map, size: tuple[int, int]) -> None:
    with pytest.raises(ValueError, match="between 16 and 4096"):
        render_camera_frame(map_a, map_a.cameras[0], None, size)
    with pytest.raises(ValueError, match="between 16 and 4096"):
        render_cop_frame(map_a, map_a.cop_start, None, size)


@pytest.mark.parametrize("size", [FRAME_SIZE, (960, 720)])
def test_title_text_is_sized_to_the_frame(map_a: Map, size: tuple[int, int]) -> None:
    # The title strip: white text on near black. The rows holding bright pixels span the
    # text's height (ascenders to descenders of "study camera"): at least 4 % of the frame's
    # height, 14 px at 360 (the old bitmap font: 10 px at any size).
    cam = next(c for c in map_a.cameras if c.name == "study camera")
    rgb = _rgb(render_camera_frame(map_a, cam, None, size))
    strip = rgb[: round(0.08 * size[1])]
    bright = (strip.min(axis=2) > 160).any(axis=1)
    assert _longest_run(bright) >= 0.04 * size[1], np.flatnonzero(bright)
    assert not bright[0] and not bright[-1], "the text does not fit in its strip"


def test_object_names_in_the_cop_camera_are_sized_to_the_frame(map_a: Map) -> None:
    # From the cop's start the filing cabinet and the fern are in view, their names drawn in
    # dark blue (10, 10, 80): the tallest run of rows holding such pixels is a name's height.
    rgb = _rgb(render_cop_frame(map_a, map_a.cop_start, None))
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    navy = ((b - r > 40) & (r < 90) & (g < 90)).any(axis=1)
    assert _longest_run(navy) >= 0.025 * FRAME_SIZE[1], np.flatnonzero(navy)
