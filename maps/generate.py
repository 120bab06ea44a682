"""Generated buildings: valid maps of 4 to 16 rooms with corridors, hubs and cycles.

A building is a rectangle cut into rooms by guillotine splits (each cut divides one
rectangle in two), so rooms are convex, tile the floor and never overlap:

1. With ``corridor`` (the default from 6 rooms up), the first cut lays a corridor 1.6-2.2 m
   wide across the long side of the building, so that it touches many rooms: a hub.
2. Then, until there are ``rooms`` rooms, the largest splittable room is cut across its
   longer side at 35-65 % of its length. Rooms keep at least ``MIN_SIDE_M`` a side, so their
   sizes and aspect ratios vary (about 1:1 to 1:3).
3. Doors: rooms that share at least ``MIN_SHARED_M`` of wall are neighbours. A random
   spanning tree of that graph, grown breadth-first from the corridor (or the largest room),
   gives every room a way in; then ``cycles`` further neighbour pairs get a door each, so the
   room graph has exactly ``cycles`` independent cycles. Each door is ``DOOR_M`` wide, in the
   middle of a random stretch of the shared wall.
4. Each room gets one camera in a corner, looking at the room's far corner, and one to three
   objects against its walls, clear of its doors, each facing into the room; the cop starts
   in the corridor (or the room with the most doors).

The result goes through the map loader's validation (:func:`maps.loader.parse_map`), so it
is a map like any other. Everything comes from ``numpy.random.default_rng(seed)``: the same
arguments give the same map.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from maps.loader import FORMAT_ID, FRAME, UNITS, parse_map
from maps.model import Map

__all__ = ["FAMILY", "MAX_ROOMS", "MIN_ROOMS", "FamilyMember", "family_map", "generate_map",
           "max_cycles"]

MIN_ROOMS, MAX_ROOMS = 4, 16
#: Shortest room side [m]: a Turtlebot (0.35 m) turns with room to spare, a camera sees it.
MIN_SIDE_M = 2.2
#: Floor area per room [m^2]: mapA's six rooms hold 8 m^2 each, mapC's 9 m^2.
AREA_PER_ROOM_M2 = 10.0
#: Door width [m] (the testbed's doors are 0.75-2 m wide) and the least shared wall for one.
DOOR_M = 0.9
MIN_SHARED_M = 1.4
#: Objects keep this far from any door's middle [m], so they never block a way in.
DOOR_CLEAR_M = 1.0
_LAYOUT_TRIES = 200

_ROOM_NAMES = ("kitchen", "study", "library", "office", "lab", "lounge", "storage", "workshop",
               "archive", "break room", "meeting room", "server room", "reception", "gym",
               "mail room", "print room", "studio", "den")
_OBJECTS = (("desk", (1.2, 0.6), "rectangle", "sandybrown"),
            ("bookcase", (0.9, 0.3), "rectangle", "saddlebrown"),
            ("plant", (0.4, 0.4), "oval", "green"),
            ("sofa", (1.6, 0.7), "rectangle", "slateblue"),
            ("filing cabinet", (0.5, 0.5), "rectangle", "gray"),
            ("table", (1.0, 0.8), "oval", "peru"),
            ("fridge", (0.7, 0.6), "rectangle", "white"),
            ("whiteboard", (1.2, 0.1), "rectangle", "lightgray"),
            ("printer", (0.6, 0.5), "rectangle", "dimgray"),
            ("cabinet", (0.8, 0.4), "rectangle", "tan"))

_SMALL = 2  # the plant
Box = tuple[float, float, float, float]  # min_x, min_y, max_x, max_y


@dataclass(frozen=True, slots=True)
class FamilyMember:
    """One map of the benchmark family: its generator arguments."""

    name: str
    rooms: int
    seed: int
    cycles: int


#: The fixed benchmark family (``cnr bench generalize``): 12 buildings of 5 to 12 rooms, 8
#: with cycles in the room graph. Maps A and C are measured beside them.
FAMILY = (
    FamilyMember("gen-5a", 5, 11, 0), FamilyMember("gen-5b", 5, 12, 1),
    FamilyMember("gen-6a", 6, 13, 1), FamilyMember("gen-6b", 6, 14, 0),
    FamilyMember("gen-7a", 7, 15, 2), FamilyMember("gen-7b", 7, 16, 1),
    FamilyMember("gen-8a", 8, 17, 0), FamilyMember("gen-8b", 8, 18, 2),
    FamilyMember("gen-9", 9, 19, 1), FamilyMember("gen-10", 10, 20, 3),
    FamilyMember("gen-11", 11, 21, 0), FamilyMember("gen-12", 12, 22, 2),
)


def family_map(member: FamilyMember) -> Map:
    """The family member's map."""
    return generate_map(member.rooms, member.seed, member.cycles, name=member.name)


def _split(box: Box, axis: int, at: float) -> tuple[Box, Box]:
    x0, y0, x1, y1 = box
    if axis == 0:
        return (x0, y0, at, y1), (at, y0, x1, y1)
    return (x0, y0, x1, at), (x0, at, x1, y1)


def _size(box: Box) -> tuple[float, float]:
    return box[2] - box[0], box[3] - box[1]


def _layout(n_rooms: int, rng: np.random.Generator, corridor: bool) -> tuple[Box, list[Box], int]:
    """The building's bounds, its room boxes and the index of the hub (corridor or largest);
    drawn again (from the same generator) until the rooms fit."""
    for _ in range(_LAYOUT_TRIES):
        bounds, boxes, hub = _draw_layout(n_rooms, rng, corridor)
        if boxes:
            return bounds, boxes, hub
    raise ValueError(f"rooms: no layout of {n_rooms} rooms found in {_LAYOUT_TRIES} draws")


def _draw_layout(n_rooms: int, rng: np.random.Generator,
                 corridor: bool) -> tuple[Box, list[Box], int]:
    area = n_rooms * AREA_PER_ROOM_M2 * rng.uniform(0.9, 1.2)
    aspect = rng.uniform(1.3, 1.9)
    width = math.sqrt(area * aspect)
    height = area / width
    bounds = (0.0, 0.0, round(width, 2), round(height, 2))
    boxes: list[Box] = [bounds]
    hub = 0
    if corridor:
        w = round(float(rng.uniform(1.6, 2.2)), 2)
        y = round(float(rng.uniform(0.35, 0.65)) * (height - w), 2)
        below, rest = _split(bounds, 1, y)
        mid, above = _split(rest, 1, y + w)
        boxes = [mid, below, above]
    while len(boxes) < n_rooms:
        # the largest room that can be cut across its longer side
        order = sorted(range(len(boxes)), key=lambda i: -_size(boxes[i])[0] * _size(boxes[i])[1])
        for i in order:
            if corridor and i == hub:
                continue  # the corridor stays one long room
            sx, sy = _size(boxes[i])
            axis = 0 if sx >= sy else 1
            length = (sx, sy)[axis]
            if length >= 2 * MIN_SIDE_M:
                lo = max(0.35, MIN_SIDE_M / length)
                at = (boxes[i][axis] + round(float(rng.uniform(lo, 1 - lo)) * length, 2))
                a, b = _split(boxes[i], axis, at)
                boxes[i:i + 1] = [a, b]
                if corridor and i < hub:
                    hub += 1
                break
        else:
            return bounds, [], hub  # no room left to split: the caller draws again
    if not corridor:
        hub = max(range(len(boxes)), key=lambda i: _size(boxes[i])[0] * _size(boxes[i])[1])
    return bounds, boxes, hub


def _shared_wall(a: Box, b: Box) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """The segment two boxes share (``None`` if shorter than ``MIN_SHARED_M``)."""
    for axis in (0, 1):
        lo_a, hi_a = a[axis], a[axis + 2]
        lo_b, hi_b = b[axis], b[axis + 2]
        if math.isclose(hi_a, lo_b, abs_tol=1e-9) or math.isclose(hi_b, lo_a, abs_tol=1e-9):
            at = hi_a if math.isclose(hi_a, lo_b, abs_tol=1e-9) else lo_a
            other = 1 - axis
            s0 = max(a[other], b[other])
            s1 = min(a[other + 2], b[other + 2])
            if s1 - s0 >= MIN_SHARED_M:
                if axis == 0:
                    return (at, s0), (at, s1)
                return (s0, at), (s1, at)
    return None


def _door(wall: tuple[tuple[float, float], tuple[float, float]],
          rng: np.random.Generator) -> list[list[float]]:
    (x0, y0), (x1, y1) = wall
    length = math.hypot(x1 - x0, y1 - y0)
    margin = 0.25  # keep the jambs off the corners
    c = rng.uniform(margin + DOOR_M / 2, length - margin - DOOR_M / 2) / length
    h = DOOR_M / 2 / length
    pa = (x0 + (c - h) * (x1 - x0), y0 + (c - h) * (y1 - y0))
    pb = (x0 + (c + h) * (x1 - x0), y0 + (c + h) * (y1 - y0))
    return [[round(pa[0], 3), round(pa[1], 3)], [round(pb[0], 3), round(pb[1], 3)]]


def neighbour_pairs(boxes: list[Box]) -> list[tuple[int, int]]:
    """Pairs of rooms sharing enough wall for a door, in index order."""
    return [(i, j) for i in range(len(boxes)) for j in range(i + 1, len(boxes))
            if _shared_wall(boxes[i], boxes[j]) is not None]


def max_cycles(n_rooms: int, seed: int, corridor: bool | None = None) -> int:
    """How many independent cycles the layout of ``(n_rooms, seed)`` can hold."""
    rng = np.random.default_rng(seed)
    _, boxes, _ = _layout(n_rooms, rng, n_rooms >= 6 if corridor is None else corridor)
    return len(neighbour_pairs(boxes)) - (n_rooms - 1)


def _objects(box: Box, room: str, doors: list[list[list[float]]], rng: np.random.Generator,
             used: dict[str, int]) -> list[dict[str, Any]]:
    """One to three objects against the walls of ``box``, facing into the room."""
    x0, y0, x1, y1 = box
    out: list[dict[str, Any]] = []
    mids = [((d[0][0] + d[1][0]) / 2, (d[0][1] + d[1][1]) / 2) for d in doors]
    placed: list[tuple[float, float, float]] = []
    for _ in range(int(rng.integers(1, 4))):
        for attempt in range(60):
            # A crowded room (a corridor lined with doors) still gets a small object.
            pick = int(rng.integers(len(_OBJECTS))) if attempt < 30 or out else _SMALL
            kind, (lx, ly), shape, color = _OBJECTS[pick]
            # Against wall k (0 south, 1 east, 2 north, 3 west), its front facing inward:
            # an object faces +y of its own frame, so facing north is orientation 0.
            k = int(rng.integers(4))
            theta = (0.0, math.pi / 2, math.pi, -math.pi / 2)[k]
            depth = ly / 2 + 0.05
            if k in (0, 2):
                lo, hi = x0 + lx / 2 + 0.2, x1 - lx / 2 - 0.2
                if hi <= lo:
                    continue
                cx = float(rng.uniform(lo, hi))
                cy = y0 + depth if k == 0 else y1 - depth
            else:
                lo, hi = y0 + lx / 2 + 0.2, y1 - lx / 2 - 0.2
                if hi <= lo:
                    continue
                cy = float(rng.uniform(lo, hi))
                cx = x1 - depth if k == 1 else x0 + depth
            r = math.hypot(lx, ly) / 2
            if any(math.hypot(cx - mx, cy - my) < DOOR_CLEAR_M + r for mx, my in mids):
                continue
            if any(math.hypot(cx - px, cy - py) < r + pr + 0.3 for px, py, pr in placed):
                continue
            used[kind] = used.get(kind, 0) + 1
            name = kind if used[kind] == 1 else f"{kind} {used[kind]}"
            out.append({"name": name, "room": room, "centroid": [round(cx, 3), round(cy, 3)],
                        "size": [lx, ly], "orientation_rad": theta, "shape": shape,
                        "color": color})
            placed.append((cx, cy, r))
            break
    return out


def _camera(box: Box, room: str, rng: np.random.Generator) -> dict[str, Any]:
    """A camera in a random corner, 0.2 m in, looking at the opposite corner."""
    x0, y0, x1, y1 = box
    corner = int(rng.integers(4))
    inset = 0.2
    px = x0 + inset if corner in (0, 3) else x1 - inset
    py = y0 + inset if corner in (0, 1) else y1 - inset
    qx = x1 if corner in (0, 3) else x0
    qy = y1 if corner in (0, 1) else y0
    return {"name": f"{room} camera", "room": room, "position": [round(px, 3), round(py, 3)],
            "heading_rad": round(math.atan2(qy - py, qx - px), 6), "fov_rad": 1.570796,
            "range_m": round(math.hypot(x1 - x0, y1 - y0) + 0.5, 2), "height_m": 2.0}


def generate_map(rooms: int, seed: int, cycles: int = 0, *, corridor: bool | None = None,
                 name: str | None = None) -> Map:
    """A valid building of ``rooms`` rooms whose room graph has exactly ``cycles``
    independent cycles; ``ValueError`` (naming the argument) when that cannot be had."""
    if not MIN_ROOMS <= rooms <= MAX_ROOMS:
        raise ValueError(f"rooms: {rooms} is outside [{MIN_ROOMS}, {MAX_ROOMS}]")
    if cycles < 0:
        raise ValueError(f"cycles: {cycles} is negative")
    rng = np.random.default_rng(seed)
    with_corridor = rooms >= 6 if corridor is None else corridor
    bounds, boxes, hub = _layout(rooms, rng, with_corridor)
    pairs = neighbour_pairs(boxes)
    if cycles > len(pairs) - (rooms - 1):
        raise ValueError(f"cycles: this layout (rooms={rooms}, seed={seed}) holds at most "
                         f"{len(pairs) - (rooms - 1)} cycle(s), {cycles} asked")
    names = [("hallway" if with_corridor and i == hub else "") for i in range(rooms)]
    pool = list(_ROOM_NAMES)
    rng.shuffle(pool)
    k = 0
    for i in range(rooms):
        if not names[i]:
            names[i] = pool[k % len(pool)] + ("" if k < len(pool) else f" {k // len(pool) + 1}")
            k += 1
    # A spanning tree grown breadth-first from the hub, neighbours in random order.
    adjacent: dict[int, list[int]] = {i: [] for i in range(rooms)}
    for i, j in pairs:
        adjacent[i].append(j)
        adjacent[j].append(i)
    tree: set[tuple[int, int]] = set()
    seen, queue = {hub}, deque([hub])
    while queue:
        i = queue.popleft()
        for j in rng.permutation(adjacent[i]).tolist():
            if j not in seen:
                seen.add(j)
                tree.add((min(i, j), max(i, j)))
                queue.append(j)
    if len(seen) != rooms:
        raise ValueError(f"rooms: the layout (rooms={rooms}, seed={seed}) is not connected")
    extra = [p for p in pairs if p not in tree]
    chosen = sorted(tree) + sorted(extra[i] for i in rng.permutation(len(extra))[:cycles])
    doors: list[dict[str, Any]] = []
    room_doors: dict[int, list[list[list[float]]]] = {i: [] for i in range(rooms)}
    for i, j in chosen:
        wall = _shared_wall(boxes[i], boxes[j])
        assert wall is not None
        seg = _door(wall, rng)
        doors.append({"name": f"{names[i]}-{names[j]}", "rooms": [names[i], names[j]],
                      "segment": seg})
        room_doors[i].append(seg)
        room_doors[j].append(seg)
    used: dict[str, int] = {}
    objects = [o for i in range(rooms)
               for o in _objects(boxes[i], names[i], room_doors[i], rng, used)]
    cameras = [_camera(boxes[i], names[i], rng) for i in range(rooms)]
    degree = {i: len(room_doors[i]) for i in range(rooms)}
    start = hub if with_corridor else max(range(rooms), key=lambda i: (degree[i], -i))
    sx0, sy0, sx1, sy1 = boxes[start]
    data = {
        "format": FORMAT_ID, "name": name or f"gen-{rooms}r-s{seed}-c{cycles}", "units": UNITS,
        "frame": FRAME,
        "description": f"generated: rooms={rooms} seed={seed} cycles={cycles} "
                       f"corridor={with_corridor}",
        "bounds": list(bounds),
        "rooms": [{"name": names[i], "box": list(b)} for i, b in enumerate(boxes)],
        "doors": doors, "objects": objects, "cameras": cameras,
        "cop_start": {"x": round((sx0 + sx1) / 2, 3), "y": round((sy0 + sy1) / 2, 3),
                      "heading_rad": 0.0},
    }
    return parse_map(data, f"generate_map(rooms={rooms}, seed={seed}, cycles={cycles})")
