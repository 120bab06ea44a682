"""Small planar geometry for building likelihood regions: convex polygons as vertex arrays.

Polygons are ``(V, 2)`` arrays of counter-clockwise vertices in metres, map frame.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from policies import map_geometry as geo
from policies.gaussian_mixture import FloatArray

_EPS = 1e-12


def rotation(angle_rad: float) -> FloatArray:
    """2-D rotation matrix ``R(theta)``, counter-clockwise."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


def box_polygon(min_x: float, min_y: float, max_x: float, max_y: float) -> FloatArray:
    """Axis-aligned box as a counter-clockwise ``(4, 2)`` array (policies.map_geometry)."""
    return np.array(geo.box_polygon(min_x, min_y, max_x, max_y), dtype=float)


def polygon_halfplanes(vertices_xy: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Unit outward normals and offsets of a convex CCW polygon (policies.map_geometry)."""
    return geo.halfplanes(np.asarray(vertices_xy, dtype=float))  # type: ignore[arg-type]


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


def clip_convex(poly: FloatArray, clip: FloatArray) -> FloatArray:
    """Intersection of two convex counter-clockwise polygons; empty ``(0, 2)`` if degenerate."""
    pts = [(float(x), float(y)) for x, y in np.asarray(poly, dtype=float)]
    out = clip_polygon_points(pts, polygon_halfplanes(clip))
    if len(out) < 3:
        return np.empty((0, 2))
    return _dedupe(np.array(out))


def polygon_area(poly: FloatArray) -> float:
    """Signed area by the shoelace formula (positive when counter-clockwise)."""
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return float(0.5 * (x @ np.roll(y, -1) - y @ np.roll(x, -1)))


def points_in_convex(poly: FloatArray, pts: ArrayLike) -> np.ndarray:
    """Boolean mask of points inside (or on) a convex counter-clockwise polygon."""
    p = np.atleast_2d(np.asarray(pts, dtype=float))
    normals, offsets = polygon_halfplanes(poly)
    return np.all(p @ normals.T + offsets <= 1e-9, axis=1)


def _dedupe(poly: FloatArray) -> FloatArray:
    """Drop consecutive duplicate vertices (clipping through a vertex creates them)."""
    keep = np.linalg.norm(poly - np.roll(poly, -1, axis=0), axis=1) > 1e-9
    out = poly[keep]
    if len(out) < 3 or abs(polygon_area(out)) < _EPS:
        return np.empty((0, 2))
    return out
