"""The panel's camera tiles in real Chromium (tests/test_web_support.py): large enough to read,
enlarged in place by click or keyboard with live frames, and captions that say something
(issue #16: ~180 x 135 px tiles, a 10 px font, "cop1 forward camera cop camera")."""

from __future__ import annotations

import re
import time
from typing import Any

import pytest
from test_web_support import COP_ID, SITE, Stack, Tab, open_panel, screenshot, sync_api

from maps import bundled_map_path
from maps.loader import load_map
from robot_agent import wire
from robot_agent.wire import camera_id_for

expect = sync_api.expect

pytestmark = [pytest.mark.slow, pytest.mark.browser]

N_CAMS = len(load_map(bundled_map_path("mapA")).cameras) + 1  # + the cop's camera
GRID_AND_TILES = """() => ({grid: document.querySelector('#cams').getBoundingClientRect().toJSON(),
  tiles: [...document.querySelectorAll('#cams figure.cam')].map((f) => ({id: f.dataset.camId,
    box: f.getBoundingClientRect().toJSON(), enlarged: f.classList.contains('enlarged'),
    pressed: f.querySelector('button.cam-view').getAttribute('aria-pressed')}))})"""


def _panel_with_frames(stack: Stack, tab: Tab, size: tuple[int, int]) -> Any:
    page = open_panel(stack, tab, stack.new_session())
    page.set_viewport_size({"width": size[0], "height": size[1]})
    page.wait_for_function(f"() => document.querySelectorAll('#cams img:not(.hidden)').length"
                           f" >= {N_CAMS}", timeout=15000)
    return page


@pytest.mark.parametrize("size", [(1440, 900), (1280, 800)])
def test_tiles_are_large_three_a_row(stack: Stack, tab: Tab, size: tuple[int, int]) -> None:
    page = _panel_with_frames(stack, tab, size)
    got = page.evaluate(GRID_AND_TILES)
    tiles = [t["box"] for t in got["tiles"]]
    assert len(tiles) == N_CAMS
    first_row = [b for b in tiles if abs(b["y"] - tiles[0]["y"]) < 1]
    assert len(first_row) == 3, f"{len(first_row)} tiles in the first row at {size}"
    assert min(b["width"] for b in tiles) >= 220, tiles
    # The frames come at 480 x 360 (robot_agent/render.py), sharp when enlarged.
    natural = page.eval_on_selector_all("#cams img", "is => is.map((i) => [i.naturalWidth,"
                                        " i.naturalHeight])")
    assert natural == [[480, 360]] * N_CAMS
    tab.check_console()


def test_a_tile_enlarges_in_place_by_click_or_keyboard(stack: Stack, tab: Tab) -> None:
    page = _panel_with_frames(stack, tab, (1440, 900))

    def wait_enlarged(cam_id: str | None) -> dict[str, Any]:
        # One tile (or none) spans the grid's width and says so (aria-pressed); the others
        # stay tiles. Polled: the layout settles after the click.
        page.wait_for_function(
            f"""(want) => {{ const g = ({GRID_AND_TILES})();
              return g.tiles.every((t) => (t.id === want) === t.enlarged
                && t.pressed === String(t.id === want)
                && (t.id === want ? Math.abs(t.box.width - g.grid.width) <= 1
                                  : t.box.width < g.grid.width / 2)); }}""",
            arg=cam_id, timeout=5000)
        return dict(page.evaluate(GRID_AND_TILES))

    # Keyboard: Tab from the map's tab button reaches the first tile (the cop's camera), a
    # button whose accessible name says what it does.
    page.focus("[data-tab=plan]")
    page.keyboard.press("Tab")
    cop_id = page.evaluate("() => document.activeElement.closest('figure.cam')?.dataset.camId")
    assert cop_id and cop_id.startswith("cop:"), "Tab does not reach the first camera tile"
    label = page.evaluate("() => document.activeElement.getAttribute('aria-label')")
    assert label.startswith("Enlarge ") and "forward camera" in label, label
    page.keyboard.press("Enter")
    wait_enlarged(cop_id)
    # Live frames go on in the enlarged tile: its image is replaced by newer frames.
    src = page.get_attribute(f'figure.cam[data-cam-id="{cop_id}"] img', "src")
    page.wait_for_function(f"""(old) => document.querySelector(
        'figure.cam[data-cam-id="{cop_id}"] img').src !== old""", arg=src, timeout=5000)
    screenshot(page, "camera-enlarged")
    page.keyboard.press("Escape")
    wait_enlarged(None)
    page.keyboard.press(" ")  # focus stayed on the tile: Space toggles it too
    wait_enlarged(cop_id)
    page.keyboard.press(" ")
    wait_enlarged(None)

    # Mouse: a click enlarges, a click on another tile moves the enlargement, a click restores.
    study, kitchen = (camera_id_for(f"{room} camera") for room in ("study", "kitchen"))
    page.locator(f'figure.cam[data-cam-id="{study}"] button.cam-view').click()
    wait_enlarged(study)
    other = page.locator(f'figure.cam[data-cam-id="{kitchen}"]')
    other.locator("button.cam-view").click()
    got = wait_enlarged(kitchen)
    # In place: the grid keeps its width, every tile still shown, none beside the big one.
    assert len(got["tiles"]) == N_CAMS
    big = next(t["box"] for t in got["tiles"] if t["enlarged"])
    assert not [t for t in got["tiles"] if not t["enlarged"]
                and t["box"]["top"] < big["bottom"] and t["box"]["bottom"] > big["top"]]
    other.locator("button.cam-view").click()
    wait_enlarged(None)
    tab.check_console()


def test_captions_name_the_camera_and_where_it_is(stack: Stack, tab: Tab) -> None:
    page = _panel_with_frames(stack, tab, (1440, 900))
    caps = page.eval_on_selector_all(
        "#cams figure.cam", "fs => fs.map((f) => [f.dataset.camId,"
        " f.querySelector('figcaption > span').textContent.trim()])")
    cams = {c["id"]: c for c in stack.api.get(f"/sessions/{stack.sessions[-1]}/cameras").json()}
    for cam_id, text in caps:
        cam = cams[cam_id]
        if cam_id.startswith("cop:"):
            assert text == f"{cam['name']} on the robot", text
        else:  # the room, once: in the name already, or after it
            assert text.startswith(cam["name"]) and text.count(cam["room"]) == 1, text
    tab.check_console()


def test_escape_closes_the_capture_dialog_before_the_enlarged_tile(stack: Stack,
                                                                   tab: Tab) -> None:
    # Both take Esc: the dialog (on top, and the decision waiting) first, the tile next.
    page = open_panel(stack, tab, stack.new_session(), defer_captures=False)
    page.wait_for_selector("#cams figure.cam button.cam-view")
    tile = page.locator("#cams figure.cam").first
    tile.locator("button.cam-view").click()
    expect(tile).to_have_class(re.compile(r"\benlarged\b"))
    det = wire.Detection(robot_id=COP_ID, stamp_s=time.time(), target_x_m=2.5, target_y_m=-1.5,
                         confidence=0.9)
    stack.zenoh.put(wire.detection_key(SITE, COP_ID), wire.encode(det))  # as the robot would
    page.wait_for_selector("dialog.capture[open]", timeout=10000)
    page.keyboard.press("Escape")
    page.wait_for_selector("dialog.capture", state="hidden")
    expect(tile).to_have_class(re.compile(r"\benlarged\b"))
    page.keyboard.press("Escape")
    expect(tile).not_to_have_class(re.compile(r"\benlarged\b"))
    tab.check_console()
