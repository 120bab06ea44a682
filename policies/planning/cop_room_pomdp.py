"""A cop-aware upper POMDP: the room graph with the cop's room in the state.

The room POMDP of :mod:`policies.planning.room_graph_pomdp` does not know where the cop is,
so driving to a far room costs it nothing. This model does:

State: ``(cop room c, robber room r)``, index ``c * R + r``, named ``"cop:c|robber:r"``, plus
a last absorbing ``"captured"`` state (reward 0 forever).

Action: ``(target t, ask room q)``, index ``t * R + q``, named ``"go:t|ask:q"``. ``t == c``
searches the cop's room for one step; ``t`` a door-graph neighbour of ``c`` is one hop to it;
any other ``t`` is undefined in that state and acts as the search (:func:`effective_target`).

One decision lasts ``k = k_out + k_in`` policy steps: ``k_out = ceil(d(centroid c, door) /
step_m)`` steps in ``c``, then ``k_in = ceil(d(door, centroid t) / step_m)`` in ``t`` (the door
of the shortest such route); a search lasts one step. At each step the robber walks (stay with
``p_stay``, else a uniform neighbour, as :func:`room_transition`), then is caught with
probability ``p_search`` (searching) or ``p_pass`` (driving through: the rooms the cop passes
are searched on the way) if it shares the cop's room. This gives, exactly for the step model,

    alive_k(r' | r)  = robber in r' and not caught after the k steps (from robber room r)
    T[a, (c,r), (t,r')] = g^(k-1) alive_k(r' | r),   T[a, (c,r), captured] = the rest
    R[(c,r), a]     = -sum_{i<k} g^i P(not caught before step i)

with ``g`` the per-step discount: the semi-Markov discount ``g^k`` is folded into the
transition (``discount = g`` for the model, mass ``1 - g^(k-1)`` moved to the zero-value
absorbing state), so ``-V`` is the expected discounted number of steps to capture.

Observation: detection {det, none} x answer {yes, no, none}, index ``det * 3 + answer``,
named ``"det|yes"`` (as the room POMDP): ``det`` exactly in the captured state (its answer
``none``); otherwise ``P(yes | r', q) = (1 - p_no_answer) ((1 - human_error) if r' == q else
human_error)``, ``P(none) = p_no_answer``.

Pure numpy (no file or clock access).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from maps.model import Map
from policies.planning.discrete_pomdp import DiscretePOMDP, FloatArray
from policies.planning.pbvi import AlphaPolicy, Progress, blind_policy_bound, solve_pbvi
from policies.planning.room_graph_pomdp import ANSWERS, DETECTIONS, room_transition

__all__ = ["CAPTURED", "CopUpperParams", "action_name", "build_cop_pomdp", "cop_beliefs",
           "cop_room_belief", "decode_action", "effective_target", "hop_steps", "hop_steps_from",
           "lookahead_from_pose", "solve_cop", "state_index"]

CAPTURED = "captured"


@dataclass(frozen=True, slots=True)
class CopUpperParams:
    """Parameters of the cop-aware room POMDP (probabilities per policy step)."""

    p_stay: float = 0.93  # UpperParams.p_stay: measured on the mapA logs
    p_search: float = 0.1  # UpperParams.p_detect: one step of the room policy's search
    p_pass: float = 0.1  # a step driving through a room the robber is in
    human_error: float = 0.15  # FusionParams.human_error
    p_no_answer: float = 0.12  # the experiment's measured no-answer rate (0.09-0.14)
    step_m: float = 0.275  # cop travel per policy step (0.3 m/s top speed, turns)
    step_discount: float = 0.98  # per policy step

    def __post_init__(self) -> None:
        for name in ("p_stay", "p_search", "p_pass", "human_error", "p_no_answer"):
            v = float(getattr(self, name))
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"CopUpperParams.{name} = {v!r} must be a probability")
            object.__setattr__(self, name, v)
        if not float(self.step_m) > 0.0:
            raise ValueError(f"CopUpperParams.step_m = {self.step_m!r} must be > 0")
        if not 0.0 < float(self.step_discount) < 1.0:
            raise ValueError(f"CopUpperParams.step_discount = {self.step_discount!r} must lie "
                             "in (0, 1)")
        object.__setattr__(self, "step_m", float(self.step_m))
        object.__setattr__(self, "step_discount", float(self.step_discount))


def action_name(target: str, ask: str) -> str:
    return f"go:{target}|ask:{ask}"


def decode_action(rooms: tuple[str, ...], index: int) -> tuple[str, str]:
    """``(target room, ask room)`` of action ``index``."""
    n = len(rooms)
    if not 0 <= index < n * n:
        raise ValueError(f"action index {index} out of range [0, {n * n})")
    return rooms[index // n], rooms[index % n]


def state_index(rooms: tuple[str, ...], cop: str, robber: str) -> int:
    return rooms.index(cop) * len(rooms) + rooms.index(robber)


def effective_target(world: Map, cop: str, target: str) -> str:
    """The room the action ``target`` leads to from ``cop``: ``target`` if it is ``cop`` or a
    neighbour, else ``cop`` (an undefined hop is the search)."""
    return target if target == cop or target in world.adjacency().get(cop, ()) else cop


def hop_steps(world: Map, a: str, b: str, step_m: float) -> tuple[int, int]:
    """``(k_out, k_in)``: steps from ``a``'s centroid to the door and from the door to ``b``'s
    centroid, for the door between them minimising the total (at least one step each)."""
    doors = world.doors_between(a, b)
    if not doors:
        raise ValueError(f"rooms {a!r} and {b!r} share no door")
    ca, cb = world.room(a).centroid_xy, world.room(b).centroid_xy
    best = min(doors, key=lambda d: math.dist(ca, d.midpoint_xy) + math.dist(d.midpoint_xy, cb))
    d_out = math.dist(ca, best.midpoint_xy)
    d_in = math.dist(best.midpoint_xy, cb)
    return max(1, math.ceil(d_out / step_m - 1e-9)), max(1, math.ceil(d_in / step_m - 1e-9))


def _walk(p: FloatArray, rooms_per_step: list[int], q_per_step: list[float]) -> tuple[
        FloatArray, FloatArray]:
    """Robber walk with detection: ``alive[r, r']`` after the steps, and ``cost[r] = sum_i g^i
    P(alive before step i)`` without the discount (returned per step as ``surv[i, r]``)."""
    n = p.shape[0]
    cur = np.eye(n)
    surv = []
    for room, q in zip(rooms_per_step, q_per_step, strict=True):
        surv.append(cur.sum(axis=1))
        cur = cur @ p
        cur[:, room] *= 1.0 - q
    return cur, np.asarray(surv)


def hop_steps_from(world: Map, xy: tuple[float, float], a: str, b: str,
                   step_m: float) -> tuple[int, int]:
    """:func:`hop_steps` from the point ``xy`` in room ``a`` instead of ``a``'s centroid."""
    doors = world.doors_between(a, b)
    if not doors:
        raise ValueError(f"rooms {a!r} and {b!r} share no door")
    cb = world.room(b).centroid_xy
    best = min(doors, key=lambda d: math.dist(xy, d.midpoint_xy) + math.dist(d.midpoint_xy, cb))
    d_out = math.dist(xy, best.midpoint_xy)
    d_in = math.dist(best.midpoint_xy, cb)
    return max(1, math.ceil(d_out / step_m - 1e-9)), max(1, math.ceil(d_in / step_m - 1e-9))


def _cop_rows(world: Map, params: CopUpperParams, p: FloatArray, cop: str,
              cop_xy: tuple[float, float] | None) -> tuple[FloatArray, FloatArray]:
    """``T[a, (cop, r), :]`` as ``(A, R, S)`` and ``R[(cop, r), a]`` as ``(R, A)``, the hop
    timed from ``cop_xy`` (``None``: the cop room's centroid, the model's convention)."""
    rooms = world.room_names()
    n = len(rooms)
    g = params.step_discount
    cap = n * n
    ci = rooms.index(cop)
    t = np.zeros((n * n, n, n * n + 1))
    r = np.zeros((n, n * n))
    for ti, tgt in enumerate(rooms):
        eff = effective_target(world, cop, tgt)
        ei = rooms.index(eff)
        if eff == cop:
            seq, qs = [ci], [params.p_search]
        else:
            if cop_xy is None:
                k_out, k_in = hop_steps(world, cop, eff, params.step_m)
            else:
                k_out, k_in = hop_steps_from(world, cop_xy, cop, eff, params.step_m)
            seq = [ci] * k_out + [ei] * k_in
            qs = [params.p_pass] * (k_out + k_in)
        alive, surv = _walk(p, seq, qs)
        k = len(seq)
        cost = (g ** np.arange(k)) @ surv  # (n,) expected discounted steps
        block = g ** (k - 1) * alive  # (robber r, robber r')
        a = ti * n + np.arange(n)  # every ask room
        t[a, :, ei * n:(ei + 1) * n] = block[None]
        t[a, :, cap] = np.clip(1.0 - block.sum(axis=1), 0.0, 1.0)[None]
        r[:, a] = -cost[:, None]
    return t, r


def lookahead_from_pose(
    world: Map, params: CopUpperParams, model: DiscretePOMDP, policy: AlphaPolicy, cop: str,
    cop_xy: tuple[float, float], room_belief: FloatArray,
) -> FloatArray:
    """``Q(b, a)`` for every action as :func:`policies.planning.pbvi.lookahead_q` at
    ``cop_room_belief(cop, room_belief)``, but with the first hop timed from where the cop is
    (``cop_xy``) rather than from its room's centroid; later decisions use the model."""
    p = room_transition(world, params.p_stay)
    t_rows, r_rows = _cop_rows(world, params, p, cop, cop_xy)
    b = np.asarray(room_belief, dtype=float)
    pred = np.einsum("r,ars->as", b, t_rows)  # (A, S')
    joint = pred[:, :, None] * model.O  # (A, S', O)
    future = (np.swapaxes(joint, 1, 2) @ policy.alphas.T).max(axis=2).sum(axis=1)
    return np.asarray(b @ r_rows + model.discount * future)


def build_cop_pomdp(world: Map, params: CopUpperParams | None = None) -> DiscretePOMDP:
    """The cop-aware room POMDP of ``world`` (module docstring)."""
    params = params or CopUpperParams()
    rooms = world.room_names()
    n = len(rooms)
    g = params.step_discount
    p = room_transition(world, params.p_stay)
    n_s, n_a = n * n + 1, n * n
    cap = n * n
    t = np.zeros((n_a, n_s, n_s))
    r = np.zeros((n_s, n_a))
    t[:, cap, cap] = 1.0
    # Per (cop room, target): the walk from every robber room.
    for ci, c in enumerate(rooms):
        rows = ci * n + np.arange(n)
        t_rows, r_rows = _cop_rows(world, params, p, c, None)
        t[:, rows, :] = t_rows
        r[rows, :] = r_rows
    # Round-off: the captured column absorbs it so rows sum to 1 exactly enough.
    t[:, :, cap] = np.clip(t[:, :, cap], 0.0, 1.0)
    answered = 1.0 - params.p_no_answer
    o = np.zeros((n_a, n_s, 6))
    robber_of = np.tile(np.arange(n), n)  # live state -> robber room
    for qi in range(n):
        here = robber_of == qi
        yes = answered * np.where(here, 1.0 - params.human_error, params.human_error)
        for ti in range(n):  # every target with this ask room
            a = ti * n + qi
            o[a, :cap, 3] = yes  # none|yes
            o[a, :cap, 4] = answered - yes  # none|no
            o[a, :cap, 5] = params.p_no_answer  # none|none
    o[:, cap, 2] = 1.0  # det|none: caught
    return DiscretePOMDP(
        T=t, O=o, R=r, discount=g,
        state_names=(*(f"cop:{a}|robber:{b}" for a in rooms for b in rooms), CAPTURED),
        action_names=tuple(action_name(a, b) for a in rooms for b in rooms),
        observation_names=tuple(f"{d}|{y}" for d in DETECTIONS for y in ANSWERS),
    )


def cop_room_belief(rooms: tuple[str, ...], cop: str, room_belief: FloatArray) -> FloatArray:
    """The model belief: a point mass on ``cop`` times the robber's room belief."""
    n = len(rooms)
    b = np.zeros(n * n + 1)
    ci = rooms.index(cop)
    b[ci * n:(ci + 1) * n] = np.asarray(room_belief, dtype=float)
    return b


def cop_beliefs(n_rooms: int, per_room: int, rng: np.random.Generator) -> FloatArray:
    """Initial PBVI belief points, all with the cop's room known: for each cop room the
    uniform robber belief, each robber room certain, and ``per_room`` Dirichlet(0.5) draws;
    plus the captured corner."""
    n = n_rooms
    pts = []
    for c in range(n):
        robber = [np.full(n, 1.0 / n), *np.eye(n), *rng.dirichlet(np.full(n, 0.5), per_room)]
        for rb in robber:
            b = np.zeros(n * n + 1)
            b[c * n:(c + 1) * n] = rb
            pts.append(b)
    cap = np.zeros(n * n + 1)
    cap[-1] = 1.0
    pts.append(cap)
    return np.asarray(pts)


def solve_cop(
    model: DiscretePOMDP, n_rooms: int, rng: np.random.Generator, *, n_beliefs: int = 400,
    max_iterations: int = 300, tol: float = 1e-3, per_room: int = 8,
    progress: Progress | None = None,
) -> AlphaPolicy:
    """PBVI on ``model`` from :func:`cop_beliefs` (every point knows the cop's room, as every
    belief the hierarchy asks about does; expansion keeps it known, as the cop's move is
    deterministic), starting from the blind-policy bound (a cop searching one room forever
    has a finite value; the constant blind bound would take hundreds of 0.98 backups)."""
    init = cop_beliefs(n_rooms, per_room, rng)
    return solve_pbvi(model, n_beliefs=max(n_beliefs, len(init)), max_iterations=max_iterations,
                      tol=tol, rng=rng, progress=progress, initial_beliefs=init,
                      initial_policy=blind_policy_bound(model))
