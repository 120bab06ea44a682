"""The upper level of the hierarchy: a discrete POMDP over rooms (paper, sec. III-B).

State: the room holding the robber. The robber stays with probability ``p_stay``, else moves
to a neighbour (room graph from the doors) chosen uniformly. Action: (room to search) x (room
to ask about), index ``search * R + ask``, named ``"search:kitchen|ask:study"``. Observation:
viewcone {det, none} x answer {yes, no, none}, index ``det * 3 + answer``, named
``"det|yes"``; the two factors are independent given the robber's room:

    O[a, s', (d, y)] = P(d | s', search(a)) * P(y | s', ask(a))
    P(det | s', r)   = p_detect(r) if s' == r else p_false_detect
    P(none-answer)   = p_no_answer
    P(yes | s', q)   = (1 - p_no_answer) * ((1 - human_error) if s' == q else human_error)

Reward: ``R[s, a] = reward_found`` when ``search(a) == s``, else ``-search_cost``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np

from maps.model import Map
from policies.planning.discrete_pomdp import DiscretePOMDP

DETECTIONS = ("det", "none")
ANSWERS = ("yes", "no", "none")
Answer = Literal["yes", "no"] | None


@dataclass(frozen=True, slots=True)
class UpperParams:
    """Parameters of the room POMDP; probabilities in [0, 1], rewards finite.

    ``p_detect_by_room`` overrides ``p_detect`` for named rooms (a big or cluttered room is
    harder to search); give a mapping or pairs, stored as sorted pairs so the value is frozen.
    """

    # Per policy step, as the hierarchy is asked at every step; both measured on the mapA logs
    # (cnr bench sim-calibration): the robber changed rooms 36 times in 526 steps, and the
    # 12 runs ended in capture after 125 steps with cop and robber in the same room.
    p_stay: float = 0.93
    p_detect: float = 0.1
    p_false_detect: float = 0.01
    human_error: float = 0.15  # FusionParams.human_error: the fusion's own answer model
    p_no_answer: float = 0.3
    reward_found: float = 10.0
    search_cost: float = 1.0
    discount: float = 0.9
    p_detect_by_room: tuple[tuple[str, float], ...] | Mapping[str, float] = ()

    def __post_init__(self) -> None:
        for name in ("p_stay", "p_detect", "p_false_detect", "human_error", "p_no_answer"):
            _probability(name, getattr(self, name))
        for name in ("reward_found", "search_cost"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0.0:
                raise ValueError(f"UpperParams.{name} = {v!r} must be finite and >= 0")
            object.__setattr__(self, name, v)
        if not 0.0 < float(self.discount) < 1.0:
            raise ValueError(f"UpperParams.discount = {self.discount!r} must lie in (0, 1)")
        raw = self.p_detect_by_room
        pairs = raw.items() if isinstance(raw, Mapping) else raw
        clean = tuple(sorted((str(k), float(v)) for k, v in pairs))
        for room, p in clean:
            _probability(f"p_detect_by_room[{room!r}]", p)
        if len({k for k, _ in clean}) != len(clean):
            raise ValueError(f"UpperParams.p_detect_by_room repeats a room: {clean}")
        object.__setattr__(self, "p_detect_by_room", clean)
        object.__setattr__(self, "discount", float(self.discount))


def _probability(name: str, value: float) -> None:
    v = float(value)
    if not 0.0 <= v <= 1.0:  # also refuses NaN
        raise ValueError(f"UpperParams.{name} = {value!r} must be a probability in [0, 1]")


def action_name(search: str, ask: str) -> str:
    return f"search:{search}|ask:{ask}"


def action_index(rooms: tuple[str, ...], search: str, ask: str) -> int:
    """Index of the factored action (search room, ask room) over ``rooms``."""
    return _room_index(rooms, search, "search") * len(rooms) + _room_index(rooms, ask, "ask")


def decode_action(rooms: tuple[str, ...], index: int) -> tuple[str, str]:
    """``(search room, ask room)`` of action ``index``."""
    n = len(rooms)
    if not 0 <= index < n * n:
        raise ValueError(f"action index {index} out of range [0, {n * n})")
    return rooms[index // n], rooms[index % n]


def observation_index(detected: bool, answer: Answer) -> int:
    """Index of the observation (viewcone detection?, answer yes/no/None for no answer)."""
    if answer not in ("yes", "no", None):
        raise ValueError(f"answer = {answer!r} must be 'yes', 'no' or None")
    return (0 if detected else 1) * 3 + ANSWERS.index(answer or "none")


def _room_index(rooms: tuple[str, ...], room: str, field: str) -> int:
    try:
        return rooms.index(room)
    except ValueError:
        raise ValueError(f"unknown {field} room {room!r}; rooms: {list(rooms)}") from None


def room_transition(world: Map, p_stay: float) -> np.ndarray:
    """``P[s, s']``: stay with ``p_stay``, else a uniform neighbour; a room with no door keeps
    the robber (probability 1)."""
    rooms = world.room_names()
    adj = world.adjacency()
    p = np.zeros((len(rooms), len(rooms)))
    for i, r in enumerate(rooms):
        nbrs = [_room_index(rooms, n, f"adjacency[{r!r}]") for n in adj.get(r, ()) if n != r]
        if not nbrs:
            p[i, i] = 1.0
            continue
        p[i, i] = p_stay
        p[i, nbrs] += (1.0 - p_stay) / len(nbrs)
    return p


def build_upper_pomdp(world: Map, params: UpperParams | None = None) -> DiscretePOMDP:
    """The room-level POMDP of ``world`` (module docstring); states in map room order."""
    params = params or UpperParams()
    rooms = world.room_names()
    n = len(rooms)
    overrides = dict(params.p_detect_by_room)
    for room in overrides:
        _room_index(rooms, room, "p_detect_by_room")
    p_det = np.array([overrides.get(r, params.p_detect) for r in rooms])

    trans = room_transition(world, params.p_stay)
    t = np.broadcast_to(trans, (n * n, n, n))  # the robber ignores the cop's action

    eye = np.eye(n)
    # det[r, s'] = P(detection | robber in s', searching r).
    det = np.where(eye > 0, p_det[:, None], params.p_false_detect)
    answered = 1.0 - params.p_no_answer
    yes = answered * np.where(eye > 0, 1.0 - params.human_error, params.human_error)  # [q, s']
    ans = np.stack([yes, answered - yes, np.full((n, n), params.p_no_answer)], axis=-1)
    det_f = np.stack([det, 1.0 - det], axis=-1)  # [r, s', d]
    # O[(r, q), s', (d, y)] = det_f[r, s', d] * ans[q, s', y]
    o = np.einsum("rsd,qsy->rqsdy", det_f, ans).reshape(n * n, n, 6)

    search_of = np.repeat(np.arange(n), n)  # action -> search room
    r = np.where(search_of[None, :] == np.arange(n)[:, None],
                 params.reward_found, -params.search_cost)
    return DiscretePOMDP(
        T=t, O=o, R=r, discount=params.discount,
        state_names=rooms,
        action_names=tuple(action_name(a, b) for a in rooms for b in rooms),
        observation_names=tuple(f"{d}|{y}" for d in DETECTIONS for y in ANSWERS),
    )
