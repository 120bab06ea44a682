"""The robot's questions, best first: room questions of the upper policy and object questions
of the room policy, merged on one scale (paper, Algorithm 1's question list)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from policies.belief.codebook import Statement

__all__ = ["Kind", "RankedQuestion", "merge_questions"]

Kind = Literal["room", "object"]


@dataclass(frozen=True, slots=True)
class RankedQuestion:
    """A question to show the human; ``value`` is the merged score (see merge_questions),
    ``raw_value`` the value its own policy gave it."""

    statement: Statement  # positive, source PULL: what a "yes" would mean
    text: str
    value: float
    kind: Kind
    raw_value: float


def merge_questions(
    room: list[tuple[Statement, str, float]], obj: list[tuple[Statement, str, float]], n: int,
    object_room_prob: float = 1.0,
) -> tuple[RankedQuestion, ...]:
    """Top ``n`` distinct questions of two lists valued on different scales.

    Upper Q values (discounted room-search rewards) and room-alpha values (discounted
    co-location rewards) share neither unit nor offset, and each is only meaningful relative
    to its own alternatives. Each list is therefore mapped to its normalised advantage
    ``u = (v - v_best) / (v_best - v_worst)`` in [-1, 0] (0 when all are equal): invariant to
    either policy's scale and offset, 0 for each list's best, -1 for its worst.

    The room policy values its questions as if the robber were in its room. It is there with
    probability ``p = object_room_prob`` (the room belief of the search room); otherwise every
    answer to an object question is just "no". So the object questions' advantages are
    lowered by ``1 - p``. Questions are then sorted by ``u``, and ties go to room questions
    (the upper level decides first). At ``p = 1`` the two bests come first, as the paper asks
    one room and one object question per step. With the robber's room in doubt, the room
    questions go first.
    """
    if not 0.0 <= object_room_prob <= 1.0:
        raise ValueError(f"object_room_prob must be in [0, 1], got {object_room_prob!r}")
    ranked: list[RankedQuestion] = []
    lists: tuple[tuple[list[tuple[Statement, str, float]], Kind], ...] = (
        (room, "room"), (obj, "object"))
    for items, kind in lists:
        if not items:
            continue
        vals = np.array([v for _, _, v in items])
        best, spread = float(vals.max()), float(vals.max() - vals.min())
        shift = 0.0 if kind == "room" else 1.0 - object_room_prob
        for st, text, v in items:
            u = ((v - best) / spread if spread > 0 else 0.0) - shift
            ranked.append(RankedQuestion(st, text, float(u), kind, float(v)))
    order = sorted(range(len(ranked)), key=lambda i: -ranked[i].value)  # stable: rooms first
    out: list[RankedQuestion] = []
    seen: set[Statement] = set()
    for i in order:
        if len(out) >= n:
            break
        if ranked[i].statement not in seen:
            seen.add(ranked[i].statement)
            out.append(ranked[i])
    return tuple(out)
