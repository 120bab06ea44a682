"""A building drawn to scale (``cnr maps show``, the experimenter page's map list), for people
checking the map they wrote.

Rooms filled and named, walls, doors as gaps with a green bar, objects as their footprints
with an arrow out of the front (the side "in front of" refers to), cameras as their field of
view (a wedge of the camera's range), the cop's start as a triangle. Labels are moved apart
by adjustText so none overlaps another; a moved label keeps a thin line to what it names.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import BinaryIO

import matplotlib

matplotlib.use("Agg")  # files only: no display on servers and CI

import matplotlib.pyplot as plt
from adjustText import adjust_text
from matplotlib.patches import Polygon, Wedge
from matplotlib.text import Text
from matplotlib.transforms import Bbox

from maps.model import Map

#: Pastel1's 9 colours, then Pastel2's 8: neighbouring rooms rarely share one.
ROOM_COLOURS = ([plt.get_cmap("Pastel1")(i) for i in range(9)]
                + [plt.get_cmap("Pastel2")(i) for i in range(8)])
CAMERA_COLOUR = "tab:purple"


def draw_map(world: Map, out: Path | BinaryIO,
             dpi: int = 130) -> tuple[Path | BinaryIO, list[Bbox]]:
    """Draw ``world`` into the PNG ``out`` (a path or a binary file); returns ``out`` and the
    labels' boxes as placed (display pixels)."""
    x0, y0, x1, y1 = world.bounds
    width = x1 - x0
    height = y1 - y0
    scale = min(14.0 / width, 10.0 / height)
    fig, ax = plt.subplots(figsize=(max(6.0, width * scale), max(4.5, height * scale) + 0.6))
    labels: list[Text] = []
    for i, room in enumerate(world.rooms):
        ax.add_patch(Polygon(room.polygon_xy, closed=True, facecolor=ROOM_COLOURS[i % len(
            ROOM_COLOURS)], edgecolor="none", zorder=0))
        cx, cy = room.centroid_xy
        labels.append(ax.text(cx, cy, room.name.upper(), ha="center", va="center", fontsize=9,
                              weight="bold", color="0.25", zorder=5))
    for a, b in world.wall_segments():
        ax.plot([a[0], b[0]], [a[1], b[1]], color="black", lw=2.2, zorder=2,
                solid_capstyle="butt")
    for d in world.doors:
        ax.plot([d.a_xy[0], d.b_xy[0]], [d.a_xy[1], d.b_xy[1]], color="tab:green", lw=4,
                alpha=0.7, zorder=3, solid_capstyle="butt")
    for o in world.objects:
        ax.add_patch(Polygon(o.footprint_polygon_xy(), closed=True, facecolor="0.55",
                             edgecolor="0.2", lw=0.8, zorder=3))
        fx, fy = o.front_unit_xy
        ex = max(o.size_xy) * 0.5 + 0.25
        cx, cy = o.centroid_xy
        ax.annotate("", xy=(cx + fx * ex, cy + fy * ex), xytext=(cx, cy),
                    arrowprops={"arrowstyle": "->", "color": "tab:orange", "lw": 1.2},
                    zorder=4)
        labels.append(ax.text(cx, cy, o.name, ha="center", va="center", fontsize=7,
                              color="0.1", zorder=6))
    for c in world.cameras:
        half = math.degrees(c.fov_rad) / 2
        heading = math.degrees(c.heading_rad)
        ax.add_patch(Wedge(c.position_xy, min(c.range_m, 1.5), heading - half, heading + half,
                           facecolor=CAMERA_COLOUR, alpha=0.18, edgecolor=CAMERA_COLOUR,
                           lw=0.6, zorder=1))
        ax.plot(*c.position_xy, "s", color=CAMERA_COLOUR, markersize=5, zorder=4)
    s = world.cop_start
    ax.plot(s.x_m, s.y_m, marker=(3, 0, math.degrees(s.heading_rad) - 90), color="tab:blue",
            markersize=11, zorder=6)
    labels.append(ax.text(s.x_m, s.y_m, "cop start", fontsize=7, color="tab:blue", zorder=6))
    ax.set_xlim(x0 - 0.2, x1 + 0.2)
    ax.set_ylim(y0 - 0.2, y1 + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{world.name}: {len(world.rooms)} rooms, {len(world.doors)} doors, "
                 f"{len(world.objects)} objects, {len(world.cameras)} cameras "
                 "(green: doors; orange arrow: an object's front; purple: camera views)",
                 fontsize=9)
    adjust_text(labels, ax=ax, expand=(1.1, 1.3), ensure_inside_axes=True,
                arrowprops={"arrowstyle": "-", "color": "0.4", "lw": 0.5})
    if isinstance(out, Path):
        out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, bbox_inches="tight", format="png")
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    boxes = [t.get_window_extent(renderer) for t in labels]
    plt.close(fig)
    return out, boxes
