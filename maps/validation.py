"""Cross-entity checks of a parsed map, and building the final immutable :class:`Map`.

Parsers (our format, the original testbed format) read each entry into a :class:`Draft`,
remembering where in the file it came from; :func:`build_map` then checks geometry and
references, and raises one :class:`MapError` with every problem, or returns the map.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Generic, TypeVar

from maps import geometry as geo
from maps.fields import Fields, MapError, join
from maps.model import (
    TOL_M,
    Bounds,
    Camera,
    Door,
    Map,
    MapObject,
    Pose2D,
    Room,
    content_digest,
)

T = TypeVar("T")

#: Reference names the human interface already uses for something else.
RESERVED_NAMES = ("cop",)


@dataclass(frozen=True)
class Located(Generic[T]):
    """A parsed entity and the field path of its entry, for problem reports."""

    path: str
    item: T
    #: Our field name -> the file's own field path, when they differ (e.g. a room's
    #: ``polygon`` given as ``box``, or the original format's ``centroid_x``).
    renames: Mapping[str, str] = field(default_factory=dict)

    def at(self, name: str, index: int | None = None) -> str:
        if name in self.renames:
            return self.renames[name]
        f = join(self.path, name)
        return f if index is None else f"{f}[{index}]"


@dataclass
class Draft:
    """Everything a parser could read; entries that failed to parse are left out."""

    name: str | None = None
    bounds: Bounds | None = None
    bounds_path: str = "bounds"
    rooms: list[Located[Room]] = field(default_factory=list)
    doors: list[Located[Door]] = field(default_factory=list)
    objects: list[Located[MapObject]] = field(default_factory=list)
    cameras: list[Located[Camera]] = field(default_factory=list)
    cop_start: Located[Pose2D] | None = None
    #: Rooms declared but unreadable: references to them are not "unknown", and checks that
    #: need their geometry are skipped (so one defect is not reported five times).
    broken_rooms: set[str] = field(default_factory=set)
    #: Some room or door entry was unreadable (even its name): reachability is not judged.
    incomplete: bool = False
    #: False if some room's name could not be read: then no reference is called "unknown".
    rooms_known: bool = True


def build_map(draft: Draft, f: Fields) -> Map:
    """Validate ``draft``; raise :class:`MapError` listing every problem in ``f``, or build."""
    validate(draft, f)
    if f.problems or draft.name is None or draft.bounds is None or draft.cop_start is None:
        raise MapError(f.problems)
    m = Map(
        name=draft.name,
        bounds=draft.bounds,
        rooms=tuple(r.item for r in draft.rooms),
        doors=tuple(d.item for d in draft.doors),
        objects=tuple(o.item for o in draft.objects),
        cameras=tuple(c.item for c in draft.cameras),
        cop_start=draft.cop_start.item,
        digest="",
    )
    return replace(m, digest=content_digest(m))


def validate(d: Draft, f: Fields) -> None:
    """Record every cross-entity problem of ``d`` in ``f``."""
    _check_unique("room", [(e, e.item.name) for e in d.rooms], f)
    _check_unique("door", [(e, e.item.name) for e in d.doors], f)
    _check_unique("object", [(e, e.item.name) for e in d.objects], f)
    _check_unique("camera", [(e, e.item.name) for e in d.cameras], f)
    rooms = _check_rooms(d, f)
    _check_names(d, f)
    doors_ok = _check_doors(d, rooms, f)
    if doors_ok and not d.incomplete:
        _check_reachable(d, f)
    _check_objects(d, rooms, f)
    _check_cameras(d, rooms, f)
    # With an unreadable room the start may well be inside it.
    if d.cop_start is not None and rooms and d.rooms_known and not d.broken_rooms:
        p = d.cop_start.item
        if not any(r.contains(p.x_m, p.y_m) for r in rooms.values()):
            f.add(d.cop_start.path, f"start {_xy(p.x_m, p.y_m)} lies outside every room")


def _xy(x: float, y: float) -> str:
    return f"({x:g}, {y:g})"


def _check_unique(kind: str, entries: list[tuple[Located[T], str]], f: Fields) -> None:
    seen: dict[str, str] = {}
    for e, name in entries:
        if name in seen:
            f.add(e.at("name"), f"duplicate {kind} name {name!r} (also {seen[name]})")
        else:
            seen[name] = e.path


def _check_names(d: Draft, f: Fields) -> None:
    room_names = {r.item.name for r in d.rooms} | d.broken_rooms
    named = [(r, r.item.name) for r in d.rooms] + [(o, o.item.name) for o in d.objects]
    for e, name in named:
        if name in RESERVED_NAMES:
            f.add(e.at("name"), f"{name!r} is reserved (it refers to the robot)")
    for o in d.objects:
        if o.item.name in room_names:
            f.add(o.at("name"), f"{o.item.name!r} is also a room name; references would be "
                                "ambiguous")


def _check_rooms(d: Draft, f: Fields) -> dict[str, Room]:
    """Check each room's polygon, bounds and overlaps; return the usable rooms by name.

    Rooms with a bad polygon, or overlapping an earlier room, join ``d.broken_rooms``;
    a duplicate name is reported elsewhere and its entry ignored.
    """
    good: dict[str, Room] = {}
    seen: set[str] = set()
    for e in d.rooms:
        room = e.item
        if room.name in seen:
            continue
        seen.add(room.name)
        defects = geo.convexity_defects(room.polygon_xy, TOL_M)
        for index, reason in defects:
            f.add(e.at("polygon", index), reason)
        if defects:
            d.broken_rooms.add(room.name)
            continue
        if d.bounds is not None:
            lo_x, lo_y, hi_x, hi_y = d.bounds
            for i, (x, y) in enumerate(room.polygon_xy):
                if not (lo_x - TOL_M <= x <= hi_x + TOL_M and lo_y - TOL_M <= y <= hi_y + TOL_M):
                    f.add(e.at("polygon", i), f"vertex {_xy(x, y)} lies outside the map bounds "
                                              f"[{lo_x:g}, {lo_y:g}, {hi_x:g}, {hi_y:g}]")
        overlapped = False
        for other in good.values():
            area, thickness = geo.overlap_thickness(room.polygon_xy, other.polygon_xy)
            if thickness > TOL_M:
                f.add(e.at("polygon"), f"overlaps room {other.name!r} ({area:.3g} m² in common)")
                overlapped = True
        if overlapped:
            d.broken_rooms.add(room.name)
        else:
            good[room.name] = room
    return good


def _known(name: str, rooms: Mapping[str, Room], d: Draft) -> bool:
    return not d.rooms_known or name in rooms or name in d.broken_rooms


def _unknown(name: str, rooms: Mapping[str, Room], d: Draft) -> str:
    listed = ", ".join(repr(n) for n in [*rooms, *sorted(d.broken_rooms)])
    return f"unknown room {name!r} (rooms: {listed})"


def _check_doors(d: Draft, rooms: Mapping[str, Room], f: Fields) -> bool:
    """Check door references and placement; False if some door's rooms are not usable for
    judging reachability (an unknown room, or the same room twice)."""
    all_known = True
    for e in d.doors:
        door = e.item
        a, b = door.rooms
        missing = [r for r in door.rooms if not _known(r, rooms, d)]
        for r in missing:
            f.add(e.at("rooms"), _unknown(r, rooms, d))
            all_known = False
        if a == b:
            f.add(e.at("rooms"), f"a door joins two different rooms, got {a!r} twice")
            all_known = False
        if missing or a == b or a not in rooms or b not in rooms:
            continue
        shared = geo.shared_boundary(rooms[a].polygon_xy, rooms[b].polygon_xy, TOL_M)
        if not shared:
            f.add(e.at("segment"), f"rooms {a!r} and {b!r} share no boundary")
            continue
        on_it = any(
            geo.point_segment_distance(door.a_xy, *s) <= TOL_M
            and geo.point_segment_distance(door.b_xy, *s) <= TOL_M
            for s in shared
        )
        if not on_it:
            where = "; ".join(f"{_xy(*s[0])}-{_xy(*s[1])}" for s in shared)
            f.add(e.at("segment"), f"does not lie on the shared boundary of {a!r} and {b!r} "
                                   f"({where})")
    return all_known


def _check_reachable(d: Draft, f: Fields) -> None:
    if not d.rooms:
        return
    names = [r.item.name for r in d.rooms]
    links: dict[str, set[str]] = {n: set() for n in [*names, *d.broken_rooms]}
    for e in d.doors:
        a, b = e.item.rooms
        if a in links and b in links:
            links[a].add(b)
            links[b].add(a)
    start = names[0]
    reached, frontier = {start}, [start]
    while frontier:
        for n in links[frontier.pop()]:
            if n not in reached:
                reached.add(n)
                frontier.append(n)
    for r in d.rooms:
        if r.item.name not in reached:
            f.add(r.path, f"not reachable from {start!r} through any door")


def _check_objects(d: Draft, rooms: Mapping[str, Room], f: Fields) -> None:
    for e in d.objects:
        o = e.item
        if not _known(o.room, rooms, d):
            f.add(e.at("room"), _unknown(o.room, rooms, d))
            continue
        if o.room not in rooms or rooms[o.room].contains(*o.centroid_xy):
            continue
        where = _xy(*o.centroid_xy)
        inside = [r.name for r in rooms.values() if r.contains(*o.centroid_xy)]
        if inside:
            f.add(e.at("centroid"), f"centroid {where} lies in room {inside[0]!r}, not in its "
                                    f"declared room {o.room!r}")
        else:
            f.add(e.at("centroid"), f"centroid {where} lies outside every room")


def _check_cameras(d: Draft, rooms: Mapping[str, Room], f: Fields) -> None:
    for e in d.cameras:
        c = e.item
        if not _known(c.room, rooms, d):
            f.add(e.at("room"), _unknown(c.room, rooms, d))
        elif c.room in rooms and not rooms[c.room].contains(*c.position_xy):
            f.add(e.at("position"), f"position {_xy(*c.position_xy)} is not inside its room "
                                    f"{c.room!r}")
        if not 0 < c.fov_rad <= 2 * math.pi:
            f.add(e.at("fov_rad"), f"must be in (0, 2π], got {c.fov_rad:g}")
