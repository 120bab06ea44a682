"""The true answer of a structured statement, with crisp geometry.

The fusion (policies.belief.codebook) turns a statement into a convex region and a soft softmax
likelihood around it. The simulator's truth must mean the same thing, so it uses the very same
region (``Codebook.region``: room polygons for "inside"; the object's side wedge of depth
``FusionParams.relation_depth_m`` cut to the object's room; the cop's side wedge from its pose)
and asks the crisp question: is the robber inside that region? Pure: no I/O, clocks or randomness.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from maps.geometry import halfplanes, point_segment_distance, points_in_convex
from maps.model import Map, Pose2D
from policies.belief.codebook import Codebook, Statement
from policies.belief.params import FusionParams

__all__ = [
    "as_pose_array", "as_xy", "flip_distance_m", "statement_holds", "statement_holds_at",
    "statement_region",
]

#: An edge whose midpoint, moved this far outward, lies in no room is an outer wall [m].
_OUTSIDE_PROBE_M = 0.02


def as_xy(robber_xy: ArrayLike, field: str = "robber_xy") -> np.ndarray:
    """A finite 2-vector [m], or a ValueError naming ``field``."""
    xy = np.asarray(robber_xy, dtype=float).reshape(-1)
    if xy.shape != (2,) or not np.all(np.isfinite(xy)):
        raise ValueError(f"{field} must be a finite (x_m, y_m) pair, got {robber_xy!r}")
    return xy


def as_pose_array(cop_pose: Pose2D | ArrayLike | None) -> np.ndarray | None:
    """``(x_m, y_m, heading_rad)`` from a Pose2D or a 3-sequence; None stays None."""
    if cop_pose is None:
        return None
    if isinstance(cop_pose, Pose2D):
        return np.array([cop_pose.x_m, cop_pose.y_m, cop_pose.heading_rad])
    pose = np.asarray(cop_pose, dtype=float).reshape(-1)
    if pose.shape != (3,) or not np.all(np.isfinite(pose)):
        raise ValueError(f"cop_pose must be finite (x_m, y_m, heading_rad), got {cop_pose!r}")
    return pose


def statement_region(
    world: Map,
    statement: Statement,
    cop_pose: Pose2D | ArrayLike | None,
    params: FusionParams | None = None,
) -> np.ndarray:
    """The convex region ``R`` the statement's relation names (possibly empty, shape (0, 2)).

    Delegates to ``Codebook.region`` so that truth and fusion share one geometry.
    Raises ``CodebookError`` for a cop-relative statement without a cop pose.
    """
    book = Codebook(world, params if params is not None else FusionParams())
    return book.region(statement, as_pose_array(cop_pose))


def statement_holds(
    world: Map,
    statement: Statement,
    robber_xy: ArrayLike,
    cop_pose: Pose2D | ArrayLike | None,
    params: FusionParams | None = None,
) -> bool:
    """Truth of "the robber is [not] <relation> <reference>": ``holds = (x in R) == positive``.

    ``R`` is the statement's crisp region (:func:`statement_region`); a point on its boundary
    counts as inside (``points_in_convex`` tolerance 1e-9 m). A relation whose region is empty on
    this map (e.g. behind a poster on an outer wall) never holds, so its negation always does.
    Consistency with the soft model (Sweet & Ahmed 2016), ``n`` faces, logits ``z_i`` against
    "inside": outside ``R`` some ``z_i > 0`` so ``P(inside | x) < 1/2``; inside all ``z_i <= 0``
    so ``P(inside | x) >= 1/(1+n)``. Hence ``P(inside) > 1/2`` implies the positive statement
    and ``P(not inside) > n/(1+n)`` the negative one.
    """
    xy = as_xy(robber_xy)
    return bool(statement_holds_at(world, statement, xy[None, :], cop_pose, params)[0])


def statement_holds_at(
    world: Map,
    statement: Statement,
    pts_xy: ArrayLike,
    cop_pose: Pose2D | ArrayLike | None,
    params: FusionParams | None = None,
) -> np.ndarray:
    """:func:`statement_holds` at many robber positions ``(N, 2)``: a boolean ``(N,)`` mask."""
    pts = np.asarray(pts_xy, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
        raise ValueError(f"pts_xy must be finite points (N, 2), got shape {pts.shape}")
    region = statement_region(world, statement, cop_pose, params)
    if len(region) < 3:
        inside = np.zeros(len(pts), dtype=bool)
    else:
        inside = points_in_convex(region, pts)
    return inside if statement.positive else ~inside


def flip_distance_m(
    world: Map,
    statement: Statement,
    robber_xy: ArrayLike,
    cop_pose: Pose2D | ArrayLike | None,
    params: FusionParams | None = None,
) -> float:
    """How far the robber is from where the statement's truth flips [m].

    Outside the region ``R``: the distance to ``R``. Inside: the distance to ``R``'s nearest
    edge that the robber could cross, that is not an outer wall of the building (an edge
    whose midpoint, just outside ``R``, lies in no room): a robber by the outside wall of the
    study is not near leaving it. ``inf`` when ``R`` is empty (the truth never flips) or has
    no crossable edge.
    """
    xy = as_xy(robber_xy)
    region = statement_region(world, statement, cop_pose, params)
    if len(region) < 3:
        return float("inf")
    ends = list(zip(region, np.roll(region, -1, axis=0), strict=True))
    p = (float(xy[0]), float(xy[1]))
    dist = np.array([point_segment_distance(p, tuple(a), tuple(b)) for a, b in ends])
    if not points_in_convex(region, xy[None, :])[0]:
        return float(dist.min())
    normals, _ = halfplanes(region)  # edge i runs from vertex i to i + 1
    probe = [(a + b) / 2 + _OUTSIDE_PROBE_M * n for (a, b), n in zip(ends, normals, strict=True)]
    crossable = np.array([world.room_at(float(x), float(y)) is not None for x, y in probe])
    return float(dist[crossable].min()) if crossable.any() else float("inf")
