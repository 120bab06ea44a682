"""Likelihood models synthesised from map geometry: rooms, object sides, the cop, the viewcone.

Every model is a softmax over the robber's position built from a convex region
(policies.belief.softmax):
class ``"inside"`` is the region, the other classes are its faces. A statement "the robber is in
R" observes the label {inside}; "is not in R" observes the label of all face classes (a
multimodal softmax label). Sensors and people err, so each likelihood carries a floor:
``P(o | x) = floor + (1 - floor) P(label | x)``.

Object sides ("in front of the desk") are the wedge where that face of the object's oriented box
is the nearest face (the face classes of Sweet & Ahmed's box model), cut to a depth and to the
object's room: the box model's face classes alone run through walls to the map's edge, which is
not what a person watching a camera means.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import ArrayLike

from maps.geometry import clip_convex, halfplanes, polygon_area
from policies.belief.softmax import Softmax, from_halfplanes
from policies.mixtures.gaussian import FloatArray


class Relation(StrEnum):
    """Spatial relations of the codebook, spelled as the interface writes them."""

    INSIDE = "inside"
    IN_FRONT_OF = "in front of"
    BEHIND = "behind"
    LEFT_OF = "left of"
    RIGHT_OF = "right of"


SIDE_RELATIONS = (Relation.IN_FRONT_OF, Relation.RIGHT_OF, Relation.BEHIND, Relation.LEFT_OF)


@dataclass(frozen=True, slots=True)
class Likelihood:
    """``P(o | x) = floor + (1 - floor) * sum_{c in classes} P(D=c | x)`` over robber ``x``."""

    model: Softmax
    classes: tuple[int, ...]
    floor: float
    description: str

    def __post_init__(self) -> None:
        if not 0.0 <= self.floor < 1.0:
            raise ValueError(f"likelihood floor must be in [0, 1), got {self.floor}")

    def __call__(self, pts: ArrayLike) -> FloatArray:
        """Evaluate at points ``(N, 2)``."""
        return self.floor + (1.0 - self.floor) * self.model.label_prob(pts, self.classes)


def region_model(polygon_xy: ArrayLike, steepness_per_m: float) -> Softmax:
    """Softmax of a convex counter-clockwise polygon: class ``inside`` plus one per edge."""
    poly = np.asarray(polygon_xy, dtype=float)
    if len(poly) < 3 or polygon_area(poly) <= 0:
        raise ValueError("a likelihood region must be a non-empty counter-clockwise polygon")
    normals, offsets = halfplanes(poly)
    names = tuple(f"outside edge {i}" for i in range(len(poly)))
    return from_halfplanes(normals, offsets, steepness_per_m, names, inside_name="inside")


def label_likelihood(
    polygon_xy: ArrayLike, steepness_per_m: float, positive: bool, floor: float, text: str
) -> Likelihood:
    """Likelihood of "inside the region" (positive) or "not inside" (negative), by class name."""
    model = region_model(polygon_xy, steepness_per_m)
    inside = model.class_index("inside")
    classes = (inside,) if positive else tuple(i for i in range(model.n_classes) if i != inside)
    return Likelihood(model, classes, floor, text)


def side_region(
    center_xy: ArrayLike,
    front_xy: ArrayLike,
    half_front_m: float,
    half_side_m: float,
    relation: Relation,
    depth_m: float,
) -> FloatArray:
    """Wedge beyond one face of an oriented box where that face is the nearest one.

    The box has centre ``c``, unit front ``f`` (the side it faces), half-length ``half_front_m``
    along ``f`` and ``half_side_m`` across. Right is ``f`` turned by -90 degrees. In the face's
    own axes (``u`` outward, ``t`` along the face) the wedge is ``u >= h_u`` and
    ``u - |t| >= h_u - h_t`` (the face's class beats its neighbours' across the box's corner
    diagonals), cut at ``u <= h_u + depth``. Returns a counter-clockwise quadrilateral.
    """
    c = np.asarray(center_xy, dtype=float)
    f = np.asarray(front_xy, dtype=float)
    f = f / np.linalg.norm(f)
    right = np.array([f[1], -f[0]])
    axes = {
        Relation.IN_FRONT_OF: (f, half_front_m, half_side_m),
        Relation.BEHIND: (-f, half_front_m, half_side_m),
        Relation.RIGHT_OF: (right, half_side_m, half_front_m),
        Relation.LEFT_OF: (-right, half_side_m, half_front_m),
    }
    if relation not in axes:
        raise ValueError(f"{relation!r} is not a side relation")
    u, h_u, h_t = axes[relation]
    t = np.array([-u[1], u[0]])  # u turned +90 degrees: (t, u) is a right-handed pair
    corners_tu = [
        (h_t + depth_m, h_u + depth_m),
        (-h_t - depth_m, h_u + depth_m),
        (-h_t, h_u),
        (h_t, h_u),
    ]
    poly = np.array([c + a * t + b * u for a, b in corners_tu])
    return poly if polygon_area(poly) > 0 else poly[::-1]


def viewcone_polygon(
    pose_xyh: ArrayLike, range_m: float, half_fov_rad: float, arc_points: int = 4
) -> FloatArray:
    """The camera's field of view: apex at the cop, an arc of ``arc_points`` at ``range_m``."""
    x, y, heading = (float(v) for v in np.asarray(pose_xyh, dtype=float)[:3])
    angles = heading + np.linspace(-half_fov_rad, half_fov_rad, arc_points)
    arc = np.column_stack([x + range_m * np.cos(angles), y + range_m * np.sin(angles)])
    return np.vstack([[x, y], arc])


def clipped(poly: FloatArray, clip: FloatArray | None) -> FloatArray:
    """``poly`` cut to the convex ``clip`` polygon (if any); may come back empty."""
    return poly if clip is None else clip_convex(poly, clip)
