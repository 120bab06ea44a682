"""Likelihood regions from geometry: orientation conventions and frame independence."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from maps.geometry import box_polygon, rotation
from policies.belief.observation_models import Relation, region_model, side_region, viewcone_polygon


def test_side_regions_of_a_box_facing_north() -> None:
    # A 1 m (x) by 0.5 m (y) box at the origin facing +y: front is north, right is east.
    cases = {
        Relation.IN_FRONT_OF: (0.0, 1.0),
        Relation.BEHIND: (0.0, -1.0),
        Relation.RIGHT_OF: (1.5, 0.0),
        Relation.LEFT_OF: (-1.5, 0.0),
    }
    for relation, point in cases.items():
        poly = side_region((0, 0), (0, 1), 0.25, 0.5, relation, 2.0)
        model = region_model(poly, 10.0)
        p_in = model.label_prob(np.array([point]), (model.class_index("inside"),))[0]
        p_opp = model.label_prob(-np.array([point]), (model.class_index("inside"),))[0]
        assert p_in > 0.9, (relation, p_in)
        assert p_opp < 1e-3, (relation, p_opp)


@settings(max_examples=40, deadline=None)
@given(
    angle=st.floats(-np.pi, np.pi),
    shift=st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
    scale=st.floats(0.5, 20),
    k=st.floats(0.5, 10),
)
def test_steepness_does_not_depend_on_frame_or_size(
    angle: float, shift: tuple[float, float], scale: float, k: float
) -> None:
    # A point 0.3 m outside the right face of boxes of any size, anywhere, any rotation:
    # its log-odds of "outside that face" vs "inside" is k * 0.3 exactly.
    box = np.asarray(box_polygon(-scale, -scale, scale, scale))
    r = rotation(angle)
    poly = box @ r.T + np.asarray(shift)
    model = region_model(poly, k)
    point = np.array([scale + 0.3, 0.0]) @ r.T + np.asarray(shift)
    logp = model.log_probs(point[None])[0]
    assert np.isclose(logp.max() - logp[0], k * 0.3, atol=1e-9)


def test_viewcone_polygon_points_along_heading() -> None:
    cone = viewcone_polygon((1.0, 2.0, np.pi / 2), 1.5, np.radians(30))
    assert np.allclose(cone[0], [1.0, 2.0])
    assert np.all(cone[1:, 1] > 2.0 + 1.5 * np.cos(np.radians(30)) - 1e-9)
