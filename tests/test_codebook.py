"""The semantic codebook: parsing every logged string, validation errors, model binding."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from maps.model import Map
from policies.belief.codebook import (
    Codebook,
    CodebookError,
    ReferenceKind,
    StatementSource,
    make_statement,
    parse_statement,
)
from policies.belief.observation_models import Relation
from policies.belief.params import FusionParams


def _all_strings(paths: list[Path]) -> list[str]:
    out = []
    for p in paths:
        for step in json.loads(p.read_text())["steps"]:
            out.extend(step["observations"])
    return out


def test_parses_every_string_in_the_map_a_logs(map_a: Map, log_paths: list[Path]) -> None:
    strings = _all_strings(log_paths)
    assert len(strings) == 85  # 9+9+8 + 9+6+8 + 7+19+10 statements in the 12 logs
    for text in strings:
        st = parse_statement(text, map_a)
        if text.startswith("Is "):
            assert st.source is StatementSource.PULL
            assert st.positive == text.endswith("True")
        else:
            assert st.source is StatementSource.PUSH
            assert st.positive == (" not " not in text)
        assert st.reference in text


@pytest.mark.parametrize(
    ("text", "positive", "relation", "reference", "kind"),
    [
        ("I know Roy is not inside the kitchen", False, Relation.INSIDE, "kitchen",
         ReferenceKind.ROOM),
        ("Is Zhora right of the desk?True", True, Relation.RIGHT_OF, "desk", ReferenceKind.OBJECT),
        ("Is Zhora behind the filing cabinet?False", False, Relation.BEHIND, "filing cabinet",
         ReferenceKind.OBJECT),
        ("I know Roy is in front of the cop", True, Relation.IN_FRONT_OF, "cop", ReferenceKind.COP),
        ("I know Roy is inside the billiard room", True, Relation.INSIDE, "billiard room",
         ReferenceKind.ROOM),
    ],
)
def test_parse_fields(
    map_a: Map, text: str, positive: bool, relation: Relation, reference: str,
    kind: ReferenceKind,
) -> None:
    st = parse_statement(text, map_a)
    assert (st.positive, st.relation, st.reference, st.kind) == (
        positive, relation, reference, kind)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("I know Roy is inside the garage", "unknown reference 'garage'"),
        ("I know Roy is under the desk", "cannot parse"),
        ("I know Pris is inside the kitchen", "unknown target 'Pris'"),
        ("I know Roy is in front of the kitchen", "rooms take only 'inside'"),
        ("Is Zhora inside the desk?True", "'inside' needs a room"),
        ("Is Zhora inside the kitchen?Maybe", "cannot parse"),
    ],
)
def test_parse_errors_name_the_problem(map_a: Map, text: str, message: str) -> None:
    with pytest.raises(CodebookError, match=message):
        parse_statement(text, map_a)


def test_unknown_relation_in_structured_statement(map_a: Map) -> None:
    with pytest.raises(CodebookError, match="unknown relation 'near'"):
        make_statement(map_a, True, "near", "desk")


def test_models_bind_by_name_and_point_the_right_way(map_a: Map) -> None:
    book = Codebook(map_a, FusionParams())
    kitchen = map_a.room("kitchen")
    centre = np.array([kitchen.centroid_xy])
    inside = book.likelihood(make_statement(map_a, True, "inside", "kitchen"))
    outside = book.likelihood(make_statement(map_a, False, "inside", "kitchen"))
    far = np.array([map_a.room("library").centroid_xy])
    assert inside(centre)[0] > 0.9 and inside(far)[0] < 0.2
    # "not inside" is the complement of "inside" up to the shared error floor.
    pts = np.array([[x, y] for x in np.linspace(-5, 5, 7) for y in np.linspace(-2.5, 2.5, 5)])
    f = book.human_floor
    np.testing.assert_allclose(
        (inside(pts) - f) / (1 - f) + (outside(pts) - f) / (1 - f), 1.0, atol=1e-12)


def test_object_front_is_the_side_it_faces(map_a: Map) -> None:
    book = Codebook(map_a, FusionParams())
    desk = map_a.object("desk")
    front = np.asarray(desk.front_unit_xy)
    c = np.asarray(desk.centroid_xy)
    ahead = c + (desk.size_xy[1] / 2 + 0.8) * front
    behind_pt = c - (desk.size_xy[1] / 2 + 0.8) * front
    lik = book.likelihood(make_statement(map_a, True, "in front of", "desk"))
    assert lik(ahead[None])[0] > 0.6
    assert lik(behind_pt[None])[0] < 0.3


def test_cop_relations_follow_the_cop_heading(map_a: Map) -> None:
    book = Codebook(map_a, FusionParams())
    pose = (0.0, 0.25, np.pi)  # in the hallway, facing west (-x)
    front = book.likelihood(make_statement(map_a, True, "in front of", "cop"), pose)
    left = book.likelihood(make_statement(map_a, True, "left of", "cop"), pose)
    assert front(np.array([[-1.5, 0.25]]))[0] > 0.6
    assert front(np.array([[1.5, 0.25]]))[0] < 0.3
    # Facing west, the cop's left is south (-y).
    assert left(np.array([[0.0, -1.2]]))[0] > left(np.array([[0.0, 1.5]]))[0]
    with pytest.raises(CodebookError, match="needs the cop's pose"):
        book.likelihood(make_statement(map_a, True, "behind", "cop"), None)
