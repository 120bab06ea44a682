"""The semantic codebook: structured statements, their parser, and their likelihood models.

A statement is (target, positive/negative, relation, reference) where the reference is a room,
an object or the cop. Statements are bound to softmax models and classes by name (the map's
room and object names, the model's class names), never by index offsets.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import ArrayLike

from maps.geometry import box_polygon
from maps.model import Map
from policies.belief.observation_models import (
    SIDE_RELATIONS,
    Likelihood,
    Relation,
    clipped,
    label_likelihood,
    side_region,
)
from policies.belief.params import FusionParams

# The testbed called the robber Roy in push statements and Zhora in questions.
DEFAULT_TARGET_ALIASES = frozenset({"robber", "the robber", "roy", "zhora", "target"})
COP = "cop"


class ReferenceKind(StrEnum):
    ROOM = "room"
    OBJECT = "object"
    COP = "cop"


class StatementSource(StrEnum):
    PUSH = "push"  # volunteered by the human
    PULL = "pull"  # an answer to the robot's question


class CodebookError(ValueError):
    """A statement that cannot be understood or does not fit the map."""


@dataclass(frozen=True, slots=True)
class Statement:
    """"The robber is [not] <relation> <reference>"."""

    positive: bool
    relation: Relation
    reference: str
    kind: ReferenceKind
    source: StatementSource = StatementSource.PUSH
    target: str = "robber"

    def text(self) -> str:
        neg = "" if self.positive else "not "
        return f"the {self.target} is {neg}{self.relation.value} the {self.reference}"


_RELATIONS = "|".join(re.escape(r.value) for r in Relation)
_PUSH = re.compile(
    rf"^\s*I know (?P<target>.+?) is (?P<neg>not )?(?P<rel>{_RELATIONS}) (?:the )?(?P<ref>.+?)\s*$",
    re.IGNORECASE,
)
_PULL = re.compile(
    rf"^\s*Is (?P<target>.+?) (?P<rel>{_RELATIONS}) (?:the )?(?P<ref>.+?)\s*\?"
    r"\s*(?P<ans>True|False|yes|no)\s*$",
    re.IGNORECASE,
)


def make_statement(
    world: Map,
    positive: bool,
    relation: str | Relation,
    reference: str,
    source: StatementSource = StatementSource.PUSH,
    target: str = "robber",
) -> Statement:
    """Validate a structured statement against the map; errors say what is wrong."""
    try:
        rel = Relation(relation.lower() if isinstance(relation, str) else relation)
    except ValueError:
        known = ", ".join(r.value for r in Relation)
        raise CodebookError(f"unknown relation {relation!r}; known: {known}") from None
    ref = reference.strip().lower()
    rooms = {r.name for r in world.rooms}
    objects = {o.name for o in world.objects}
    if ref == COP:
        kind = ReferenceKind.COP
    elif ref in rooms:
        kind = ReferenceKind.ROOM
    elif ref in objects:
        kind = ReferenceKind.OBJECT
    else:
        raise CodebookError(
            f"unknown reference {reference!r} on map {world.name!r}; rooms: "
            f"{', '.join(sorted(rooms))}; objects: {', '.join(sorted(objects))}; or 'cop'"
        )
    if kind is ReferenceKind.ROOM and rel is not Relation.INSIDE:
        raise CodebookError(f"rooms take only 'inside', not {rel.value!r} ({ref!r})")
    if kind is not ReferenceKind.ROOM and rel is Relation.INSIDE:
        raise CodebookError(f"'inside' needs a room; {ref!r} is a {kind.value}")
    return Statement(positive, rel, ref, kind, source, target)


def parse_statement(
    text: str, world: Map, target_aliases: frozenset[str] = DEFAULT_TARGET_ALIASES
) -> Statement:
    """Parse the interface's strings: ``I know Roy is not inside the kitchen`` (push) and
    ``Is Zhora right of the desk?True`` (a pull answer)."""
    push, pull = _PUSH.match(text), _PULL.match(text)
    if push is not None:
        m, positive, source = push, push.group("neg") is None, StatementSource.PUSH
    elif pull is not None:
        m, source = pull, StatementSource.PULL
        positive = pull.group("ans").lower() in ("true", "yes")
    else:
        raise CodebookError(
            f"cannot parse statement {text!r}: expected 'I know <target> is [not] <relation> "
            f"the <reference>' or 'Is <target> <relation> the <reference>?True|False'"
        )
    target = m.group("target").strip()
    if target.lower() not in target_aliases:
        raise CodebookError(f"unknown target {target!r} in {text!r}")
    return make_statement(world, positive, m.group("rel"), m.group("ref"), source, "robber")


@dataclass(frozen=True, slots=True)
class Codebook:
    """Binds statements on one map to likelihood models."""

    world: Map
    params: FusionParams

    @property
    def human_floor(self) -> float:
        """Symmetric error ``e``: ``P(say R | x) = e + (1-2e) P(R|x)``, which is proportional
        to ``floor + (1-floor) P(R|x)`` with ``floor = e / (1 - e)``."""
        e = self.params.human_error
        return e / (1.0 - e)

    def region(self, statement: Statement, cop_pose: ArrayLike | None) -> np.ndarray:
        """The convex region the statement's relation names, in the map frame."""
        p = self.params
        if statement.kind is ReferenceKind.ROOM:
            return np.asarray(self.world.room(statement.reference).polygon_xy, dtype=float)
        if statement.kind is ReferenceKind.OBJECT:
            obj = self.world.object(statement.reference)
            half = np.asarray(obj.size_xy, dtype=float) / 2.0
            wedge = side_region(
                obj.centroid_xy, obj.front_unit_xy, half[1], half[0], statement.relation,
                p.relation_depth_m,
            )
            room = np.asarray(self.world.room(obj.room).polygon_xy, dtype=float)
            return clipped(wedge, room)
        if cop_pose is None:
            raise CodebookError(f"{statement.text()!r} needs the cop's pose, which is unknown")
        pose = np.asarray(cop_pose, dtype=float)
        heading = np.array([np.cos(pose[2]), np.sin(pose[2])])
        wedge = side_region(
            pose[:2], heading, p.cop_size_m / 2, p.cop_size_m / 2, statement.relation,
            p.cop_relation_depth_m,
        )
        return clipped(wedge, np.asarray(box_polygon(*self.world.bounds)))

    def likelihood(self, statement: Statement, cop_pose: ArrayLike | None = None) -> Likelihood:
        """``P(statement | robber at x)`` with the human error floor."""
        poly = self.region(statement, cop_pose)
        if len(poly) == 0:
            raise CodebookError(f"{statement.text()!r} names an empty region on this map")
        k = (
            self.params.room_steepness_per_m
            if statement.kind is ReferenceKind.ROOM
            else self.params.relation_steepness_per_m
        )
        return label_likelihood(poly, k, statement.positive, self.human_floor, statement.text())


__all__ = [
    "COP",
    "SIDE_RELATIONS",
    "Codebook",
    "CodebookError",
    "ReferenceKind",
    "Statement",
    "StatementSource",
    "make_statement",
    "parse_statement",
]
