"""The plan view's heatmap and the camera images in a real browser (tests/test_web_support.py):
pixels against the server's heatmap colours, and the hottest drawn pixel where the belief
peaks."""

from __future__ import annotations

import base64
import math

import numpy as np
import pytest
from matplotlib import colormaps
from scipy.spatial import cKDTree
from test_server_support import wait_for
from test_web_support import Stack, Tab, open_panel, png

from maps import bundled_map_path
from maps.loader import load_map

pytestmark = [pytest.mark.slow, pytest.mark.browser]


def palette_distance(rgb: np.ndarray, palette: np.ndarray) -> np.ndarray:
    """Per pixel, the RGB distance to the nearest colour of ``palette`` (k, 3)."""
    dist, _ = cKDTree(palette.astype(float)).query(rgb.reshape(-1, 3).astype(float))
    return np.asarray(dist).reshape(rgb.shape[:2])



def test_heatmap_and_camera_pixels(stack: Stack, tab: Tab) -> None:
    sid = stack.new_session()
    page = open_panel(stack, tab, sid)
    shot = png(page.locator("#map").screenshot())
    heat = stack.api.get(f"/sessions/{sid}/belief").json()["heatmap"]["png_base64"]
    palette = np.unique(png(base64.b64decode(heat)).reshape(-1, 3), axis=0)
    # Most of the map shows the server's heatmap colours; with no heatmap drawn it is white.
    # 30 (RGB distance) absorbs the browser's smoothing and the translucent overlays.
    near = (palette_distance(shot, palette) < 30.0).mean()
    assert near > 0.4, f"only {near:.3f} of the map shows heatmap colours"
    assert len(np.unique(shot.reshape(-1, 3), axis=0)) > 200, "the map looks flat"
    n_cams = len(load_map(bundled_map_path("mapA")).cameras) + 1  # + the cop's camera
    page.wait_for_function(f"() => document.querySelectorAll('.cam img:not(.hidden)').length"
                           f" >= {n_cams}", timeout=10000)
    for img in page.locator(".cam img:not(.hidden)").all():
        pix = png(img.screenshot())
        # A rendered frame has walls, floor and labels: far from one flat colour.
        assert pix.std() > 10.0, f"camera {img.get_attribute('alt')} looks blank"
    tab.check_console()


VIRIDIS = colormaps["viridis"](np.arange(256), bytes=True)[:, :3].astype(np.int16)
# The plan view's translucent overlays that may lie over the heatmap (web/js/mapview.js): the
# security cameras' fields of view and the cop's viewcone, as (RGB, alpha).
TINTS = (((31, 95, 191), 0.12), ((255, 159, 28), 0.35))


def heat_index(rgb: np.ndarray, tol: float) -> np.ndarray:
    """Per pixel, the viridis index (0 cold .. 255 hot) of the nearest heatmap colour, plain or
    under one of the plan view's translucent overlays; -1 where no such colour is within
    ``tol`` (walls, labels, objects, the cop: not heatmap)."""
    palettes = [VIRIDIS] + [np.round((1 - a) * VIRIDIS + a * np.array(c)) for c, a in TINTS]
    dist, idx = cKDTree(np.vstack(palettes).astype(float)).query(
        rgb.reshape(-1, 3).astype(float))
    out = np.where(np.asarray(dist) <= tol, np.asarray(idx) % 256, -1)
    return out.reshape(rgb.shape[:2])


def test_heatmap_is_drawn_where_the_belief_peaks(stack: Stack, tab: Tab) -> None:
    # The robber put in the library (south-east) by the human; the session is then stopped so
    # that the belief holds still (the cop's "no detection" steps would move the peak). The
    # east-west mirror image of the library is the west of the study and the dining room.
    world = load_map(bundled_map_path("mapA"))
    room = "library"
    sid = stack.new_session("push_only")
    for _ in range(3):
        r = stack.api.post(f"/sessions/{sid}/statements",
                           json={"positive": True, "relation": "inside", "reference": room})
        assert r.status_code == 200, r.text
    # Three "inside" statements take the library from 0.15 to ~0.88 (pure core, human error
    # 0.15); 0.8 leaves room for the cop's viewcone steps in between.
    wait_for(lambda: stack.api.get(f"/sessions/{sid}/belief").json()["room_probs"][room] > 0.8,
             15.0, f"the statements to put the robber in the {room}")
    assert stack.api.post(f"/sessions/{sid}/stop").status_code == 200
    page = open_panel(stack, tab, sid)
    got = page.evaluate("""() => {
      const mv = window.cnrPanel.map;
      mv.draw();  // the panel's own drawing, now: the pixels belong to this very heatmap
      return {canvas: mv.canvas.toDataURL("image/png"), heat: mv.heatmap.img.src,
              bounds: mv.heatmap.bounds, x: [mv.X(0), mv.X(1)], y: [mv.Y(0), mv.Y(1)]};
    }""")
    canvas = png(base64.b64decode(got["canvas"].split(",", 1)[1]))
    heat = png(base64.b64decode(got["heat"].split(",", 1)[1]))
    # The plan view's own map -> canvas pixel transform (linear in x and in y).
    (x_0, x_1), (y_0, y_1) = got["x"], got["y"]

    def to_px(x_m: float, y_m: float) -> tuple[float, float]:
        return (x_0 + (x_1 - x_0) * x_m, y_0 + (y_1 - y_0) * y_m)

    # The heatmap the panel drew, cell by cell: a lossless PNG of exact viridis colours.
    cells = heat_index(heat, 0.0)
    assert (cells >= 0).all(), "the heatmap PNG has colours that are not viridis"
    hx0, hy0, hx1, hy1 = got["bounds"]
    ny, nx = cells.shape
    cw, ch = (hx1 - hx0) / nx, (hy1 - hy0) / ny

    def cell_xy(j: int, i: int) -> tuple[float, float]:  # row 0 is north (server.heatmap)
        return (hx0 + (i + 0.5) * cw, hy1 - (j + 0.5) * ch)

    peaks = [cell_xy(int(j), int(i))
             for j, i in zip(*np.nonzero(cells == cells.max()), strict=True)]
    assert {world.room_at(*xy) for xy in peaks} == {room}, peaks
    # The east-west mirror image (about the heatmap's centre line, x = 0 on map A) is clearly
    # another place: another room, and cold there.
    for x, y in peaks:
        mx = hx0 + hx1 - x
        assert world.room_at(mx, y) not in (room, None), (x, y)
        mj, mi = int((hy1 - y) / ch), int((mx - hx0) / cw)
        assert cells[mj, mi] < 128, (x, y, int(cells[mj, mi]))

    # The canvas: each pixel's heat, where it shows the heatmap (walls, labels, objects and
    # markers drawn over it do not). 15 (RGB distance): the browser's bilinear blend of
    # neighbouring cells lies within a few units of the palette, every other drawn colour is
    # further than 15 from it (measured: the same hottest pixels for 3 to 30).
    heat_px = heat_index(canvas, 15.0)
    k = int(heat_px.max())
    # The peak's neighbourhood (here 4 cells at >= 97.7 % of the peak density, ~130 px) is
    # larger than any marker drawn over it: its top colours are visible.
    assert k >= 250, f"the hottest heatmap colour on the canvas is only {k}"
    rows, cols = np.nonzero(heat_px == k)
    hot = [cell_xy(int(j), int(i)) for j, i in zip(*np.nonzero(cells >= k), strict=True)]
    hot_px = np.array([to_px(*xy) for xy in hot])
    # Bilinear smoothing: a pixel is a blend of its 4 nearest cell centres, so it shows the
    # top colour k only within one cell diagonal of a cell of colour >= k; +1 px for the
    # pixel grid.
    reach_px = math.hypot(cw, ch) * abs(x_1 - x_0) + 1.0
    bx0, by0, bx1, by1 = world.room(room).bounds
    (left, top), (right, bottom) = to_px(bx0, by1), to_px(bx1, by0)
    for r_, c_ in zip(rows, cols, strict=True):
        centre = np.array([c_ + 0.5, r_ + 0.5])
        dist = np.linalg.norm(hot_px - centre, axis=1)
        n = int(np.argmin(dist))
        assert dist[n] <= reach_px, (
            f"the hottest canvas pixel ({c_}, {r_}) is {dist[n]:.1f} px from the nearest "
            f"heatmap cell as hot, ({hot[n][0]:.2f}, {hot[n][1]:.2f}) m drawn at "
            f"({hot_px[n][0]:.1f}, {hot_px[n][1]:.1f}) px (allowed {reach_px:.1f} px)")
        assert left <= centre[0] <= right and top <= centre[1] <= bottom, (
            f"the hottest canvas pixel ({c_}, {r_}) is outside the {room}'s drawn area "
            f"x {left:.0f}..{right:.0f}, y {top:.0f}..{bottom:.0f}")
    tab.check_console()


