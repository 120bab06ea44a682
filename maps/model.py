"""Immutable building map: rooms, doors, objects, cameras and the cop's start pose.

Units are metres and radians; map frame x right (east), y up (north), angles counter-clockwise
from +x. Built and validated by ``maps.loader``; these types do no checking of their own
beyond normalising sequences to tuples of floats.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from maps import geometry as geo
from maps.geometry import FloatArray, Point, Segment

#: Geometric tolerance [m] for "on the boundary", "inside" and "collinear". Small against the
#: 0.15 m walls, large enough to forgive coordinates written with a few decimals.
TOL_M = 1e-4

Shape = Literal["rectangle", "oval"]
SHAPES: tuple[Shape, ...] = ("rectangle", "oval")
Bounds = tuple[float, float, float, float]


def _pt(p: Any) -> Point:
    return (float(p[0]), float(p[1]))


def _set(obj: object, name: str, value: object) -> None:
    # Frozen dataclasses forbid normal assignment; normalising inputs in __post_init__ is the
    # documented escape hatch.
    object.__setattr__(obj, name, value)


@dataclass(frozen=True, slots=True)
class Room:
    """A convex room: polygon vertices counter-clockwise [m]."""

    name: str
    polygon_xy: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        _set(self, "polygon_xy", tuple(_pt(p) for p in self.polygon_xy))

    def contains(self, x: float, y: float, tol: float = TOL_M) -> bool:
        """Inside or on the boundary (within ``tol``).

        Plain floats: called per mixand and per step, where NumPy's call overhead dominates.
        """
        pts = self.polygon_xy
        for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1], strict=True):
            ex, ey = x1 - x0, y1 - y0
            # Outward normal of a CCW edge is (ey, -ex); distance beyond the edge's line.
            if (ey * (x - x0) - ex * (y - y0)) > tol * math.hypot(ex, ey):
                return False
        return True

    @property
    def centroid_xy(self) -> Point:
        return geo.centroid(self.polygon_xy)

    @property
    def area_m2(self) -> float:
        return abs(geo.polygon_area(self.polygon_xy))

    @property
    def bounds(self) -> Bounds:
        xs = [p[0] for p in self.polygon_xy]
        ys = [p[1] for p in self.polygon_xy]
        return (min(xs), min(ys), max(xs), max(ys))

    def halfplanes(self) -> tuple[FloatArray, FloatArray]:
        """Unit outward normals ``(F, 2)`` and offsets ``(F,)``: inside where ``n.x + o < 0``."""
        return geo.halfplanes(self.polygon_xy)

    def edges(self) -> tuple[Segment, ...]:
        return tuple(geo.edges(self.polygon_xy))


@dataclass(frozen=True, slots=True)
class Door:
    """An opening: segment ``a``-``b`` on the shared boundary of two rooms (a point if a == b)."""

    name: str
    rooms: tuple[str, str]
    a_xy: tuple[float, float]
    b_xy: tuple[float, float]

    def __post_init__(self) -> None:
        _set(self, "rooms", (str(self.rooms[0]), str(self.rooms[1])))
        _set(self, "a_xy", _pt(self.a_xy))
        _set(self, "b_xy", _pt(self.b_xy))

    @property
    def midpoint_xy(self) -> Point:
        return ((self.a_xy[0] + self.b_xy[0]) / 2.0, (self.a_xy[1] + self.b_xy[1]) / 2.0)

    @property
    def width_m(self) -> float:
        return math.dist(self.a_xy, self.b_xy)

    def other_room(self, room: str) -> str:
        """The room on the far side of the door from ``room``."""
        a, b = self.rooms
        if room == a:
            return b
        if room == b:
            return a
        raise KeyError(f"door {self.name!r} does not open onto room {room!r}")


@dataclass(frozen=True, slots=True)
class MapObject:
    """A piece of furniture or a poster, an oriented box.

    ``size_xy`` is the length along the object's own x and y before rotation. Before rotation
    the object faces +y; its front is the side it faces and its right is its own +x.
    ``oval`` objects use their bounding box as footprint.
    """

    name: str
    room: str
    centroid_xy: tuple[float, float]
    size_xy: tuple[float, float]
    orientation_rad: float
    shape: Shape
    color: str

    def __post_init__(self) -> None:
        _set(self, "centroid_xy", _pt(self.centroid_xy))
        _set(self, "size_xy", _pt(self.size_xy))
        _set(self, "orientation_rad", float(self.orientation_rad))

    @property
    def front_unit_xy(self) -> Point:
        """Unit vector the front faces, map frame: (0, 1) rotated by the orientation."""
        return (-math.sin(self.orientation_rad), math.cos(self.orientation_rad))

    @property
    def right_unit_xy(self) -> Point:
        """The object's own right when facing front: the front rotated by -90 degrees."""
        return (math.cos(self.orientation_rad), math.sin(self.orientation_rad))

    def footprint_polygon_xy(self) -> tuple[Point, ...]:
        """The oriented rectangle, 4 vertices counter-clockwise."""
        return geo.oriented_box(self.centroid_xy, self.size_xy, self.orientation_rad)

    def face_halfplanes(self) -> tuple[FloatArray, FloatArray]:
        """Unit outward normals ``(4, 2)`` and offsets ``(4,)`` of the faces, in the order
        (front, right, behind, left); inside where every ``n.x + o < 0``."""
        f = np.array(self.front_unit_xy)
        r = np.array(self.right_unit_xy)
        c = np.array(self.centroid_xy)
        half_x, half_y = self.size_xy[0] / 2.0, self.size_xy[1] / 2.0
        normals = np.stack([f, r, -f, -r])
        half = np.array([half_y, half_x, half_y, half_x])
        return normals, -(normals @ c) - half


@dataclass(frozen=True, slots=True)
class Camera:
    """A fixed security camera watching ``room``."""

    name: str
    room: str
    position_xy: tuple[float, float]
    heading_rad: float
    fov_rad: float
    range_m: float
    height_m: float

    def __post_init__(self) -> None:
        _set(self, "position_xy", _pt(self.position_xy))
        for f in ("heading_rad", "fov_rad", "range_m", "height_m"):
            _set(self, f, float(getattr(self, f)))


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A planar pose: position [m] and heading [rad] counter-clockwise from +x."""

    x_m: float
    y_m: float
    heading_rad: float

    def __post_init__(self) -> None:
        for f in ("x_m", "y_m", "heading_rad"):
            _set(self, f, float(getattr(self, f)))


@dataclass(frozen=True, slots=True)
class Map:
    """A validated building map. ``digest`` is :func:`content_digest` of the rest."""

    name: str
    bounds: Bounds
    rooms: tuple[Room, ...]
    doors: tuple[Door, ...]
    objects: tuple[MapObject, ...]
    cameras: tuple[Camera, ...]
    cop_start: Pose2D
    digest: str

    def __post_init__(self) -> None:
        b = self.bounds
        _set(self, "bounds", (float(b[0]), float(b[1]), float(b[2]), float(b[3])))
        for f in ("rooms", "doors", "objects", "cameras"):
            _set(self, f, tuple(getattr(self, f)))

    def room(self, name: str) -> Room:
        for r in self.rooms:
            if r.name == name:
                return r
        raise KeyError(f"no room {name!r} in map {self.name!r}; rooms: {self.room_names()}")

    def object(self, name: str) -> MapObject:
        for o in self.objects:
            if o.name == name:
                return o
        names = [o.name for o in self.objects]
        raise KeyError(f"no object {name!r} in map {self.name!r}; objects: {names}")

    def room_names(self) -> tuple[str, ...]:
        return tuple(r.name for r in self.rooms)

    def room_at(self, x: float, y: float) -> str | None:
        """The room containing the point (the first listed, on a shared wall), else None."""
        for r in self.rooms:
            if r.contains(x, y):
                return r.name
        return None

    def adjacency(self) -> dict[str, tuple[str, ...]]:
        """Room graph from the doors: each room's neighbours, in map order."""
        linked: dict[str, set[str]] = {r.name: set() for r in self.rooms}
        for d in self.doors:
            a, b = d.rooms
            linked.setdefault(a, set()).add(b)
            linked.setdefault(b, set()).add(a)
        order = {name: i for i, name in enumerate(self.room_names())}
        return {
            room: tuple(sorted(nbrs, key=lambda n: order.get(n, len(order))))
            for room, nbrs in linked.items()
        }

    def doors_between(self, a: str, b: str) -> tuple[Door, ...]:
        return tuple(d for d in self.doors if set(d.rooms) == {a, b})

    def wall_segments(self) -> tuple[Segment, ...]:
        """Room boundaries minus door openings; a wall shared by two rooms appears once."""
        openings = [(d.a_xy, d.b_xy) for d in self.doors]
        return tuple(geo.boundary_walls([r.polygon_xy for r in self.rooms], openings, TOL_M))

    @property
    def area_m2(self) -> float:
        return sum(r.area_m2 for r in self.rooms)


def _num(x: float) -> float:
    return float(x) + 0.0  # folds -0.0 into 0.0 so it cannot change the digest


def canonical_content(m: Map) -> dict[str, Any]:
    """Everything a solved policy depends on, in a fixed order (entities sorted by name).

    The map's ``name`` is left out: renaming a map does not invalidate a policy.
    """

    def pts(ps: tuple[Point, ...]) -> list[list[float]]:
        return [[_num(x), _num(y)] for x, y in ps]

    return {
        "bounds": [_num(v) for v in m.bounds],
        "rooms": sorted([r.name, pts(r.polygon_xy)] for r in m.rooms),
        "doors": sorted([d.name, list(d.rooms), pts((d.a_xy, d.b_xy))] for d in m.doors),
        "objects": sorted(
            [o.name, o.room, pts((o.centroid_xy, o.size_xy)), _num(o.orientation_rad),
             o.shape, o.color]
            for o in m.objects
        ),
        "cameras": sorted(
            [c.name, c.room, pts((c.position_xy,)),
             [_num(c.heading_rad), _num(c.fov_rad), _num(c.range_m), _num(c.height_m)]]
            for c in m.cameras
        ),
        "cop_start": [_num(m.cop_start.x_m), _num(m.cop_start.y_m),
                      _num(m.cop_start.heading_rad)],
    }


def content_digest(m: Map) -> str:
    """sha256 hex of :func:`canonical_content` (ignores ``m.digest`` itself)."""
    text = json.dumps(canonical_content(m), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()
