"""A map and its mirror image, joined by one door: the scaling figures' doubled map.

``make_doubled_map`` reflects every entity of the map across its top edge (``y -> 2 max_y -
y``), renames the copies ``"<name> 2"``, and adds a door between a room touching the top edge
and its own mirror image. The result goes through the same validation as a map file
(``maps.loader.parse_map``), so it is a map like any other.
"""

from __future__ import annotations

import math
from typing import Any

from maps.loader import FORMAT_ID, FRAME, UNITS, parse_map
from maps.model import TOL_M, Map

__all__ = ["make_doubled_map"]

#: Width of the joining door [m] (the testbed's doors are 0.75-2 m wide).
JOIN_DOOR_M = 1.0


def _suffix(name: str) -> str:
    return f"{name} 2"


def make_doubled_map(world: Map, name: str | None = None) -> Map:
    """``world`` plus its mirror image across ``y = max_y``: twice the rooms, doors, objects
    and cameras, plus one door joining the two halves.

    A reflection maps direction ``(dx, dy)`` to ``(dx, -dy)``: a heading ``h`` becomes ``-h``,
    an object's front ``(-sin t, cos t)`` becomes that of orientation ``pi - t``, and polygon
    vertices are listed in reverse to stay counter-clockwise.
    """
    min_x, min_y, max_x, max_y = world.bounds

    def my(y: float) -> float:
        return 2.0 * max_y - y

    top = [r for r in world.rooms
           if sum(abs(y - max_y) <= TOL_M for _, y in r.polygon_xy) >= 2]
    if not top:
        raise ValueError(f"map {world.name!r} has no room with an edge on its top side "
                         f"y = {max_y}: nothing to join its mirror image to")
    join = max(top, key=lambda r: r.area_m2)
    edge_xs = sorted(x for x, y in join.polygon_xy if abs(y - max_y) <= TOL_M)
    mid = 0.5 * (edge_xs[0] + edge_xs[-1])
    half = min(JOIN_DOOR_M, edge_xs[-1] - edge_xs[0]) / 2.0

    rooms: list[dict[str, Any]] = [{"name": r.name, "polygon": [list(p) for p in r.polygon_xy]}
                                   for r in world.rooms]
    rooms += [{"name": _suffix(r.name),
               "polygon": [[x, my(y)] for x, y in reversed(r.polygon_xy)]} for r in world.rooms]
    doors: list[dict[str, Any]] = []
    for d in world.doors:
        doors.append({"name": d.name, "rooms": list(d.rooms),
                      "segment": [list(d.a_xy), list(d.b_xy)]})
    for d in world.doors:
        doors.append({"name": _suffix(d.name), "rooms": [_suffix(r) for r in d.rooms],
                      "segment": [[d.a_xy[0], my(d.a_xy[1])], [d.b_xy[0], my(d.b_xy[1])]]})
    doors.append({"name": f"{join.name} join", "rooms": [join.name, _suffix(join.name)],
                  "segment": [[mid - half, max_y], [mid + half, max_y]]})
    objects: list[dict[str, Any]] = []
    for mirrored in (False, True):
        for o in world.objects:
            cx, cy = o.centroid_xy
            objects.append({
                "name": _suffix(o.name) if mirrored else o.name,
                "room": _suffix(o.room) if mirrored else o.room,
                "centroid": [cx, my(cy) if mirrored else cy], "size": list(o.size_xy),
                "orientation_rad": math.pi - o.orientation_rad if mirrored else o.orientation_rad,
                "shape": o.shape, "color": o.color,
            })
    cameras: list[dict[str, Any]] = []
    for mirrored in (False, True):
        for c in world.cameras:
            px, py = c.position_xy
            cameras.append({
                "name": _suffix(c.name) if mirrored else c.name,
                "room": _suffix(c.room) if mirrored else c.room,
                "position": [px, my(py) if mirrored else py],
                "heading_rad": -c.heading_rad if mirrored else c.heading_rad,
                "fov_rad": c.fov_rad, "range_m": c.range_m, "height_m": c.height_m,
            })
    p = world.cop_start
    data = {
        "format": FORMAT_ID, "name": name or f"{world.name}-doubled", "units": UNITS,
        "frame": FRAME,
        "bounds": [min_x, min_y, max_x, my(min_y)],
        "rooms": rooms, "doors": doors, "objects": objects, "cameras": cameras,
        "cop_start": {"x": p.x_m, "y": p.y_m, "heading_rad": p.heading_rad},
    }
    return parse_map(data, f"make_doubled_map({world.name!r})")
