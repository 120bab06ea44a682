"""Planar geometry of maps and likelihood regions: convex polygons, clipping, shared walls.

Polygons are ``(x, y)`` vertices in metres, map frame: tuples of points in the map model
(immutable, hashable), ``(V, 2)`` arrays in the likelihood models; every function takes
either. "Convex" functions expect counter-clockwise vertices. Pure functions, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

Point = tuple[float, float]
Segment = tuple[Point, Point]
Interval = tuple[float, float]
FloatArray = NDArray[np.float64]

_EPS = 1e-12


def rotation(angle_rad: float) -> FloatArray:
    """2-D rotation matrix ``R(theta)``, counter-clockwise."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


def box_polygon(min_x: float, min_y: float, max_x: float, max_y: float) -> tuple[Point, ...]:
    """Axis-aligned box as a counter-clockwise polygon starting at its min corner."""
    return ((min_x, min_y), (max_x, min_y), (max_x, max_y), (min_x, max_y))


def oriented_box(
    centroid_xy: Point, size_xy: Point, orientation_rad: float
) -> tuple[Point, ...]:
    """Rectangle of ``size_xy`` in its own frame, rotated about its centroid; CCW vertices."""
    c, s = math.cos(orientation_rad), math.sin(orientation_rad)
    hx, hy = size_xy[0] / 2.0, size_xy[1] / 2.0
    cx, cy = centroid_xy
    corners = ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))
    return tuple((cx + c * u - s * v, cy + s * u + c * v) for u, v in corners)


def polygon_area(poly: ArrayLike) -> float:
    """Signed area by the shoelace formula (positive when counter-clockwise; 0 below 3
    vertices)."""
    v = np.asarray(poly, dtype=float)
    if len(v) < 3:
        return 0.0
    x, y = v[:, 0], v[:, 1]
    return float(0.5 * (x @ np.roll(y, -1) - y @ np.roll(x, -1)))


def perimeter(poly: Sequence[Point]) -> float:
    n = len(poly)
    return sum(math.dist(poly[i], poly[(i + 1) % n]) for i in range(n))


def centroid(poly: Sequence[Point]) -> Point:
    """Area centroid (vertex mean for degenerate polygons)."""
    n = len(poly)
    cx = cy = twice_area = 0.0
    for i in range(n):
        (x0, y0), (x1, y1) = poly[i], poly[(i + 1) % n]
        cross = x0 * y1 - x1 * y0
        twice_area += cross
        cx += (x0 + x1) * cross
        cy += (y0 + y1) * cross
    a = 0.5 * twice_area
    if abs(a) < 1e-15:
        return (sum(p[0] for p in poly) / n, sum(p[1] for p in poly) / n)
    return (cx / (6.0 * a), cy / (6.0 * a))


def halfplanes(poly: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Unit outward normals ``(F, 2)`` and offsets ``(F,)`` of a CCW convex polygon.

    Edge ``i`` runs from vertex ``i`` to ``i + 1``; its line is ``n_i . x + o_i = 0`` and the
    interior is where every ``n_i . x + o_i < 0``.
    """
    v = np.asarray(poly, dtype=float)
    d = np.roll(v, -1, axis=0) - v
    normals = np.column_stack([d[:, 1], -d[:, 0]])
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    offsets = -np.einsum("ij,ij->i", normals, v)
    return normals, offsets


def convexity_defects(poly: Sequence[Point], tol: float) -> list[tuple[int | None, str]]:
    """Why ``poly`` is not a proper CCW convex polygon, as ``(vertex index or None, reason)``.

    An empty list means it is one. ``tol`` [m] decides repeated vertices and zero area.
    """
    n = len(poly)
    if n < 3:
        return [(None, f"needs at least 3 vertices, got {n}")]
    repeated: list[tuple[int | None, str]] = [
        (i, f"repeats the previous vertex {poly[i - 1]}")
        for i in range(n)
        if math.dist(poly[i], poly[i - 1]) <= tol
    ]
    if repeated:
        return repeated
    area = polygon_area(poly)
    if abs(area) <= tol * perimeter(poly):
        return [(None, "degenerate: the polygon has (almost) zero area")]
    if area < 0:
        return [(None, "vertices are clockwise; list them counter-clockwise")]
    defects: list[tuple[int | None, str]] = []
    turning = 0.0
    for i in range(n):
        ax, ay = poly[i][0] - poly[i - 1][0], poly[i][1] - poly[i - 1][1]
        bx, by = poly[(i + 1) % n][0] - poly[i][0], poly[(i + 1) % n][1] - poly[i][1]
        turn = math.atan2(ax * by - ay * bx, ax * bx + ay * by)
        turning += turn
        # sin(turn) * shorter edge = how far the vertex sticks out of its neighbours' line.
        bulge = math.sin(turn) * min(math.hypot(ax, ay), math.hypot(bx, by))
        if abs(bulge) <= tol:
            defects.append((i, "degenerate: vertex is collinear with its neighbours"))
        elif turn < 0:
            defects.append((i, "reflex vertex: the polygon is not convex"))
    if not defects and abs(turning - 2.0 * math.pi) > 1e-6:
        defects.append((None, "the polygon winds more than once (self-intersecting)"))
    return defects


def clip_halfplane(poly: FloatArray, normal: ArrayLike, offset: float) -> FloatArray:
    """Keep the part of convex ``poly`` where ``normal . x + offset <= 0`` (Sutherland-Hodgman).

    Returns a possibly empty ``(V', 2)`` array, still counter-clockwise.
    """
    n = np.asarray(normal, dtype=float)
    if len(poly) == 0:
        return poly
    side = poly @ n + offset
    out: list[FloatArray] = []
    count = len(poly)
    for i in range(count):
        p, q = poly[i], poly[(i + 1) % count]
        sp, sq = side[i], side[(i + 1) % count]
        if sp <= 0:
            out.append(p)
        if (sp < 0 < sq) or (sq < 0 < sp):
            t = sp / (sp - sq)
            out.append(p + t * (q - p))
    if len(out) < 3:
        return np.empty((0, 2))
    return _dedupe(np.array(out))


def clip_polygon_points(
    pts: list[tuple[float, float]], planes: tuple[FloatArray, FloatArray]
) -> list[tuple[float, float]]:
    """Sutherland-Hodgman: keep the part of convex ``pts`` where every ``n.x + o <= 0``.

    Plain Python floats: the polygons here have a handful of vertices, where per-element NumPy
    calls cost more than the arithmetic (this runs once per fusion step for the viewcone).
    """
    normals, offsets = planes
    for (nx, ny), o in zip(normals.tolist(), offsets.tolist(), strict=True):
        if not pts:
            break
        side = [nx * x + ny * y + o for x, y in pts]
        out: list[tuple[float, float]] = []
        count = len(pts)
        for i in range(count):
            j = (i + 1) % count
            sp, sq = side[i], side[j]
            if sp <= 0:
                out.append(pts[i])
            if (sp < 0 < sq) or (sq < 0 < sp):
                t = sp / (sp - sq)
                (px, py), (qx, qy) = pts[i], pts[j]
                out.append((px + t * (qx - px), py + t * (qy - py)))
        pts = out
    return pts


def clip_convex(poly: ArrayLike, clip: ArrayLike) -> FloatArray:
    """Intersection of two convex counter-clockwise polygons (Sutherland-Hodgman) as a
    ``(V, 2)`` array; empty ``(0, 2)`` when it has no area."""
    pts = [(float(x), float(y)) for x, y in np.asarray(poly, dtype=float)]
    out = clip_polygon_points(pts, halfplanes(clip))
    if len(out) < 3:
        return np.empty((0, 2))
    return _dedupe(np.array(out))


def points_in_convex(poly: FloatArray, pts: ArrayLike) -> np.ndarray:
    """Boolean mask of points inside (or on) a convex counter-clockwise polygon."""
    p = np.atleast_2d(np.asarray(pts, dtype=float))
    normals, offsets = halfplanes(poly)
    return np.all(p @ normals.T + offsets <= 1e-9, axis=1)


def _dedupe(poly: FloatArray) -> FloatArray:
    """Drop consecutive duplicate vertices (clipping through a vertex creates them)."""
    keep = np.linalg.norm(poly - np.roll(poly, -1, axis=0), axis=1) > 1e-9
    out = poly[keep]
    if len(out) < 3 or abs(polygon_area(out)) < _EPS:
        return np.empty((0, 2))
    return out


def overlap_thickness(a: Sequence[Point], b: Sequence[Point]) -> tuple[float, float]:
    """``(area, thickness)`` of the intersection of two CCW convex polygons.

    Thickness ``2 * area / perimeter`` is the width of a thin sliver, so comparing it with a
    length tolerance separates real overlaps from rounding noise along a shared wall.
    """
    inter = clip_convex(a, b)
    if len(inter) < 3:
        return 0.0, 0.0
    area = abs(polygon_area(inter))
    per = perimeter(inter.tolist())
    return area, (2.0 * area / per if per > 0 else 0.0)


def point_segment_distance(p: Point, a: Point, b: Point) -> float:
    ax, ay = b[0] - a[0], b[1] - a[1]
    length2 = ax * ax + ay * ay
    t = 0.0 if length2 == 0 else ((p[0] - a[0]) * ax + (p[1] - a[1]) * ay) / length2
    t = min(1.0, max(0.0, t))
    return math.dist(p, (a[0] + t * ax, a[1] + t * ay))


def _line_distance(p: Point, a: Point, unit: Point) -> float:
    return abs((p[0] - a[0]) * unit[1] - (p[1] - a[1]) * unit[0])


def _along(p: Point, a: Point, unit: Point) -> float:
    return (p[0] - a[0]) * unit[0] + (p[1] - a[1]) * unit[1]


def collinear_interval(edge: Segment, seg: Segment, tol: float) -> Interval | None:
    """Where ``seg`` lies on ``edge``'s line, as distances along ``edge`` from its start.

    ``None`` if ``seg`` is not on that line (within ``tol``). Not clipped to the edge.
    """
    (a, b), (p, q) = edge, seg
    length = math.dist(a, b)
    unit = ((b[0] - a[0]) / length, (b[1] - a[1]) / length)
    if _line_distance(p, a, unit) > tol or _line_distance(q, a, unit) > tol:
        return None
    s0, s1 = _along(p, a, unit), _along(q, a, unit)
    return (min(s0, s1), max(s0, s1))


def point_on_edge(edge: Segment, s: float) -> Point:
    (a, b) = edge
    t = s / math.dist(a, b)
    return (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))


def edges(poly: Sequence[Point]) -> list[Segment]:
    return [(poly[i], poly[(i + 1) % len(poly)]) for i in range(len(poly))]


def shared_boundary(a: Sequence[Point], b: Sequence[Point], tol: float) -> list[Segment]:
    """Segments (longer than ``tol``) where the boundaries of polygons ``a`` and ``b`` coincide.

    Endpoints are copied from the polygons' own vertices, so axis-aligned boxes give exact
    coordinates (no ``1.5000000000000002``).
    """
    shared: list[Segment] = []
    for edge in edges(a):
        length = math.dist(*edge)
        for other in edges(b):
            iv = collinear_interval(edge, other, tol)
            if iv is None:
                continue
            lo, hi = max(0.0, iv[0]), min(length, iv[1])
            if hi - lo <= tol:
                continue
            # Each end is either an end of ``edge`` or an end of ``other``.
            ends = [(0.0, edge[0]), (length, edge[1])]
            ends += [(_along(p, edge[0], _unit(edge)), p) for p in other]
            shared.append((_nearest_end(ends, lo), _nearest_end(ends, hi)))
    return shared


def _unit(seg: Segment) -> Point:
    (a, b) = seg
    length = math.dist(a, b)
    return ((b[0] - a[0]) / length, (b[1] - a[1]) / length)


def _nearest_end(ends: list[tuple[float, Point]], s: float) -> Point:
    return min(ends, key=lambda e: abs(e[0] - s))[1]


def segment_interval_in_convex(
    seg: Segment, normals: FloatArray, offsets: FloatArray
) -> Interval | None:
    """Part of ``seg`` inside a convex region, as distances from its start (Cyrus-Beck)."""
    p, q = np.asarray(seg[0], float), np.asarray(seg[1], float)
    d = q - p
    t0, t1 = 0.0, 1.0
    for n, o in zip(normals, offsets, strict=True):
        num, den = -float(n @ p + o), float(n @ d)
        if abs(den) < 1e-15:
            if num < 0:
                return None
            continue
        t = num / den
        if den > 0:
            t1 = min(t1, t)
        else:
            t0 = max(t0, t)
        if t0 > t1:
            return None
    length = float(np.hypot(*d))
    return (t0 * length, t1 * length)


def subtract_intervals(base: Interval, cuts: Sequence[Interval]) -> list[Interval]:
    """Parts of ``base`` not covered by any of ``cuts``, in order."""
    pieces: list[Interval] = []
    start = base[0]
    for lo, hi in sorted(cuts):
        if hi <= start:
            continue
        if lo > start:
            pieces.append((start, min(lo, base[1])))
        start = max(start, hi)
        if start >= base[1]:
            break
    if start < base[1]:
        pieces.append((start, base[1]))
    return [(lo, hi) for lo, hi in pieces if hi > lo]


def boundary_walls(
    polygons: Sequence[Sequence[Point]], openings: Sequence[Segment], tol: float
) -> list[Segment]:
    """Polygon boundaries minus ``openings``, each shared stretch of wall emitted once."""
    walls: list[Segment] = []
    for poly in polygons:
        for edge in edges(poly):
            length = math.dist(*edge)
            cuts = [
                iv for iv in (collinear_interval(edge, s, tol) for s in [*openings, *walls])
                if iv is not None
            ]
            for lo, hi in subtract_intervals((0.0, length), cuts):
                if hi - lo > tol:
                    walls.append((point_on_edge(edge, lo), point_on_edge(edge, hi)))
    return walls
