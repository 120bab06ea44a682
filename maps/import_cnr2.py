"""Reading the original Cops and Robots 2.0 testbed map format into a :class:`Draft`.

That format has a top-level ``info`` (name, bounds, axis-aligned ``rooms`` with their object
names), one top-level entry per object, and ``wall_N`` rectangles. Its quirks, handled here:

- orientations are in degrees (the file's comment says radians); objects face +y before
  rotation, rotation counter-clockwise (the desk and fern comments of mapC confirm this);
- YAML 1.1 reads ``-.745`` as a string: numbers are read through :meth:`Fields.number`;
- there are no doors: a stretch of at least :data:`MIN_DOOR_WIDTH_M` of a boundary shared by two
  rooms that no wall rectangle covers is a door (:func:`derive_doors`);
- there are no cameras: one per room is generated at a corner (:func:`corner_cameras`);
- there is no cop start: :data:`KNOWN_COP_STARTS`, else the hallway (or first room) centre.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from maps import geometry as geo
from maps.fields import MISSING, Fields, join
from maps.geometry import Point
from maps.model import SHAPES, TOL_M, Bounds, Camera, Door, MapObject, Pose2D, Room
from maps.validation import Draft, Located

#: Narrowest uncovered stretch of a shared boundary that counts as a door [m]. The original
#: walls leave slivers of a few millimetres where their lengths do not quite meet.
MIN_DOOR_WIDTH_M = 0.3
#: Walls are grown by this much [m] before testing whether they cover a boundary, so that a
#: wall ending exactly on it (mapA's wall_1) covers its thickness despite rotation round-off.
_TOUCH_M = 1e-7
#: Generated cameras sit this far from both walls of their corner [m].
CAMERA_INSET_M = 0.1
#: Assumed mounting height of generated cameras [m] (the original gives none).
CAMERA_HEIGHT_M = 2.0
#: Start poses known from the testbed's logs: mapA's is the median step-0 ``cop_pose`` of the
#: 12 published runs (east end of the hallway, facing west).
KNOWN_COP_STARTS: Mapping[str, Pose2D] = {"MapA": Pose2D(4.33, 0.29, math.pi)}
#: Derived coordinates are rounded to a micrometre so written files stay readable.
_DECIMALS = 6

_BOX = ("min_x", "min_y", "max_x", "max_y")
_RECT = ("name", "color", "centroid_x", "centroid_y", "x_len", "y_len", "orientation", "shape")


@dataclass(frozen=True, slots=True)
class Wall:
    """An original ``wall_N`` rectangle: sizes along its own axes before rotation."""

    name: str
    centroid_xy: Point
    size_xy: Point
    orientation_rad: float

    def footprint(self) -> tuple[Point, ...]:
        return geo.oriented_box(self.centroid_xy, self.size_xy, self.orientation_rad)


def is_cnr2(data: Any) -> bool:
    """Whether ``data`` looks like the original format (a top-level ``info`` with ``rooms``)."""
    return isinstance(data, dict) and isinstance(data.get("info"), dict) and "rooms" in data["info"]


def _r(v: float) -> float:
    return round(v, _DECIMALS) + 0.0


def _rp(p: Point) -> Point:
    return (_r(p[0]), _r(p[1]))


def parse_cnr2(data: dict[str, Any], f: Fields) -> Draft:
    """Read an original-format map; problems go to ``f``."""
    d = Draft(bounds_path="info.bounds")
    info = f.mapping(data["info"], "info") or {}
    f.known_keys(info, ("name", "bounds", "origin", "rooms"), "info")
    d.name = f.text(f.get(info, "name", "info"), "info.name")
    bounds = f.mapping(f.get(info, "bounds", "info"), "info.bounds")
    d.bounds = None if bounds is None else _box(bounds, "info.bounds", f)
    _check_origin(f.get(info, "origin", "info", required=False), f)
    rooms_raw = f.mapping(info["rooms"], "info.rooms")
    d.rooms_known = rooms_raw is not None
    listed = _read_rooms(rooms_raw or {}, d, f)

    walls: list[Wall] = []
    walls_ok = True
    described: set[str] = set()
    for key, entry in data.items():
        if key == "info":
            continue
        path = str(key)
        if path.startswith("wall_"):
            wall = _read_wall(key, entry, f)
            walls_ok = walls_ok and wall is not None
            walls += [wall] if wall is not None else []
        else:
            described.add(path)
            _read_object(key, entry, listed, d, f)
    for name, (_, where) in listed.items():
        if name not in described:
            f.add(where, f"no top-level entry describes object {name!r}")

    rooms = [r.item for r in d.rooms]
    if d.incomplete or d.broken_rooms or not walls_ok:
        d.incomplete = True  # no doors without every room and wall: reachability unknown
    else:
        d.doors = [Located(f"doors.{x.name} (derived from walls)", x)
                   for x in derive_doors(rooms, walls)]
        d.cameras = [Located(f"cameras.{c.name} (generated)", c)
                     for c in corner_cameras(rooms, [x.item for x in d.doors])]
    if d.name is not None and rooms:
        d.cop_start = Located("cop_start (not in the original)", default_cop_start(d.name, rooms))
    return d


def _box(e: dict[str, Any], path: str, f: Fields) -> Bounds | None:
    v = [f.number(f.get(e, k, path), join(path, k)) for k in _BOX]
    if any(x is None for x in v):
        return None
    lo_x, lo_y, hi_x, hi_y = (float(x) for x in v if x is not None)
    ok = True
    for lo, hi, key in ((lo_x, hi_x, "x"), (lo_y, hi_y, "y")):
        if hi <= lo:
            f.add(join(path, f"max_{key}"), f"must be greater than min_{key} ({lo:g}), got {hi:g}")
            ok = False
    return (lo_x, lo_y, hi_x, hi_y) if ok else None


def _check_origin(origin: Any, f: Fields) -> None:
    o = f.mapping(origin, "info.origin")
    if o is None:
        return
    for k in ("x_coord", "y_coord"):
        x = f.number(f.get(o, k, "info.origin"), f"info.origin.{k}")
        if x is not None and x != 0:
            f.add(f"info.origin.{k}", f"a non-zero origin is not supported, got {x:g}")


def _read_rooms(rooms: dict[Any, Any], d: Draft, f: Fields) -> dict[str, tuple[str, str]]:
    """Rooms into ``d``; returns object name -> (room, field path of its listing)."""
    listed: dict[str, tuple[str, str]] = {}
    for key, entry in rooms.items():
        path = f"info.rooms.{key}"
        name = f.text(key, path, lower=True)
        e = f.mapping(entry, path)
        if name is None or e is None:
            d.incomplete, d.rooms_known = True, False
            continue
        f.known_keys(e, (*_BOX, "objects"), path)
        objs = f.seq(f.get(e, "objects", path, required=False), join(path, "objects")) or []
        for i, raw in enumerate(objs):
            where = f"{path}.objects[{i}]"
            obj = f.text(raw, where, lower=True)
            if obj is not None and obj in listed:
                f.add(where, f"object {obj!r} is already listed in room {listed[obj][0]!r}")
            elif obj is not None:
                listed[obj] = (name, where)
        box = _box(e, path, f)
        if box is None:
            d.broken_rooms.add(name)
        else:
            d.rooms.append(Located(path, Room(name, geo.box_polygon(*box)), {"polygon": path}))
    return listed


def _read_rect(key: Any, entry: Any, f: Fields) -> tuple[str, dict[str, Any], list[Any]] | None:
    """Common fields of objects and walls: (name, entry, [cx, cy, x_len, y_len, deg])."""
    path = str(key)
    name = f.text(key, path, lower=True)
    e = f.mapping(entry, path)
    if name is None or e is None:
        return None
    f.known_keys(e, _RECT, path)
    declared = e.get("name", name)
    if declared != name:
        f.add(join(path, "name"), f"{declared!r} differs from its key {name!r}")
    values: list[Any] = [f.number(f.get(e, k, path), join(path, k))
                         for k in ("centroid_x", "centroid_y")]
    values += [f.positive(f.get(e, k, path), join(path, k)) for k in ("x_len", "y_len")]
    values.append(f.number(f.get(e, "orientation", path), join(path, "orientation")))
    return name, e, values


def _read_wall(key: Any, entry: Any, f: Fields) -> Wall | None:
    read = _read_rect(key, entry, f)
    if read is None or any(v is None for v in read[2]):
        return None
    name, _, (cx, cy, sx, sy, deg) = read
    return Wall(name, (cx, cy), (sx, sy), math.radians(deg))


def _read_object(
    key: Any, entry: Any, listed: Mapping[str, tuple[str, str]], d: Draft, f: Fields
) -> None:
    path = str(key)
    read = _read_rect(key, entry, f)
    if read is None:
        return
    name, e, values = read
    shape = f.get(e, "shape", path)
    if shape is not MISSING and shape not in SHAPES:
        f.add(join(path, "shape"), f"expected one of {', '.join(SHAPES)}, got {shape!r}")
    color = f.text(f.get(e, "color", path), join(path, "color"))
    if name not in listed:
        f.add(path, "not listed in any info.rooms.<room>.objects, so its room is unknown")
        return
    room, where = listed[name]
    if any(v is None for v in values) or shape not in SHAPES or color is None:
        return
    cx, cy, sx, sy, deg = values
    renames = {
        "name": path, "room": where, "centroid": f"{path}.centroid_x/centroid_y",
        "size": f"{path}.x_len/y_len", "orientation_rad": f"{path}.orientation",
    }
    obj = MapObject(name, room, (cx, cy), (sx, sy), math.radians(deg), shape, color)
    d.objects.append(Located(path, obj, renames))



def derive_doors(rooms: Sequence[Room], walls: Sequence[Wall]) -> list[Door]:
    """Doors where no wall covers at least ``MIN_DOOR_WIDTH_M`` of a shared room boundary.

    A wall covers the part of the boundary its rectangle (its real thickness) crosses.
    Named ``"<room a>-<room b>"`` (map order), with ``-1``, ``-2``... along the boundary when
    one pair of rooms has several openings.
    """
    blocks = [(n, o - _TOUCH_M) for n, o in (geo.halfplanes(w.footprint()) for w in walls)]
    doors: list[Door] = []
    for i, a in enumerate(rooms):
        for b in rooms[i + 1:]:
            gaps: list[tuple[Point, Point]] = []
            for seg in geo.shared_boundary(a.polygon_xy, b.polygon_xy, TOL_M):
                cuts = [iv for n, o in blocks
                        if (iv := geo.segment_interval_in_convex(seg, n, o)) is not None]
                for lo, hi in geo.subtract_intervals((0.0, math.dist(*seg)), cuts):
                    if hi - lo >= MIN_DOOR_WIDTH_M - 1e-9:
                        gaps.append((geo.point_on_edge(seg, lo), geo.point_on_edge(seg, hi)))
            base = f"{a.name}-{b.name}"
            for k, (p, q) in enumerate(gaps):
                name = base if len(gaps) == 1 else f"{base}-{k + 1}"
                doors.append(Door(name, (a.name, b.name), _rp(p), _rp(q)))
    return doors


def corner_cameras(rooms: Sequence[Room], doors: Sequence[Door]) -> list[Camera]:
    """One camera per room, in the corner farthest from the room's doors, facing its centre.

    Farthest means: largest distance to the nearest door opening, ties broken by distance to
    the nearest door midpoint (in a hallway every corner is in a doorway), then vertex order.
    The camera sits ``CAMERA_INSET_M`` from both corner walls; its field of view is the corner's
    interior angle and its range reaches the room's farthest vertex.
    """
    cameras = []
    for room in rooms:
        poly = room.polygon_xy
        own = [d for d in doors if room.name in d.rooms]
        scores = [_corner_score(v, own) for v in poly]
        best = scores.index(max(scores))
        corner, prev, nxt = poly[best], poly[best - 1], poly[(best + 1) % len(poly)]
        u1, u2 = _unit(corner, prev), _unit(corner, nxt)
        angle = math.acos(max(-1.0, min(1.0, u1[0] * u2[0] + u1[1] * u2[1])))
        bis = _unit((0.0, 0.0), (u1[0] + u2[0], u1[1] + u2[1]))
        inset = CAMERA_INSET_M / math.sin(angle / 2.0)
        pos = _rp((corner[0] + inset * bis[0], corner[1] + inset * bis[1]))
        cx, cy = room.centroid_xy
        reach = max(math.dist(pos, v) for v in poly)
        cameras.append(Camera(
            name=f"{room.name} camera", room=room.name, position_xy=pos,
            heading_rad=_r(math.atan2(cy - pos[1], cx - pos[0])), fov_rad=_r(angle),
            range_m=math.ceil(reach * 10 - 1e-9) / 10, height_m=CAMERA_HEIGHT_M,
        ))
    return cameras


def _corner_score(v: Point, doors: Sequence[Door]) -> tuple[float, float]:
    if not doors:
        return (0.0, 0.0)
    # Rounded so that float noise cannot decide between equally good corners.
    return (
        round(min(geo.point_segment_distance(v, d.a_xy, d.b_xy) for d in doors), 9),
        round(min(math.dist(v, d.midpoint_xy) for d in doors), 9),
    )


def _unit(a: Point, b: Point) -> Point:
    length = math.dist(a, b)
    return ((b[0] - a[0]) / length, (b[1] - a[1]) / length)


def default_cop_start(map_name: str, rooms: Sequence[Room]) -> Pose2D:
    """Known start for ``map_name``, else the centre of the hallway (or first room), facing +x."""
    if map_name in KNOWN_COP_STARTS:
        return KNOWN_COP_STARTS[map_name]
    room = next((r for r in rooms if r.name == "hallway"), rooms[0])
    x, y = room.centroid_xy
    return Pose2D(_r(x), _r(y), 0.0)
