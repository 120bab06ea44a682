"""A POMCP baseline (Silver & Veness 2010) planned with the pomdp-py library's ``POMCP``.

The generative model is the same search at room level, with the rates the hierarchy's upper
POMDP uses (``policies.planning.room_graph_pomdp.UpperParams``):

- State ``(cop room, robber room, captured)``; ``captured`` is absorbing (the episode is over).
- Action ``(target, ask)``: ``target`` is the cop's room (stay and search it) or a neighbour
  in the room graph of the doors (move there); ``ask`` a room to ask "is the robber inside
  <room>?" about, or no question. Every target is combined with every ask.
- Transition: the cop reaches the target deterministically within one decision, which
  lasts ``k`` policy steps: 1 to stay; for a move the travel time between the two rooms'
  centroids through the door midpoints at ``metres_per_step`` (at least 1). The robber makes
  ``k`` steps of its walk (stay with ``p_stay``, else a uniform neighbour: the upper POMDP's
  ``room_transition``, to the power ``k``). Then, with cop and robber in the same room, the
  cop sees the robber with ``p_detect`` (searching, or on arriving from a move;
  ``p_detect_by_room`` overrides per room): that is the capture.
- Observation ``(detected, answer)``: detected iff captured (no false detections: the human
  rejects a false alarm); answer ``None`` (no question, or unanswered with ``p_no_answer``),
  else "yes"/"no", right with ``1 - human_error`` about the robber's room at the end of the
  decision. A captured state observes ``(True, None)``: nothing is learnt after the end.
- Reward: -1 per policy step, discounted per step (``PomcpParams.discount``): a decision of
  ``k`` steps earns ``-(1 - g^k) / (1 - g)`` and discounts what follows by ``g^k``; 0 once
  captured. The decisions are a semi-Markov process: pomdp-py's ``POUCT`` takes a decision's
  step count from a ``BlackboxModel`` returning ``(s', o, r, k)`` (it discounts by
  ``g ** k`` and counts ``max_depth`` in steps), so the blackbox samples ``s'``, ``o`` and
  ``r`` from the Transition-, Observation- and RewardModel and adds ``k``. Per step, not per
  decision: a 20-step move and 20 steps of search then cost the same, and a decision
  horizon would make a far room look cheaper or dearer than it is.
- Rollout (``PomcpParams.rollout``): "search" stays and searches the cop's room without
  asking until the depth is used up; its expected return from ``(cop, robber)`` is computed
  exactly once per model (a Markov chain with absorption), and the rollout policy returns it
  as one macro step, so a rollout costs one call instead of a hundred. "random" samples
  uniform actions step by step (pomdp-py's RandomRollout).
- Prior (POMCP's n_init / V_init, Silver & Veness 2010; pomdp-py's ``num_visits_init`` and
  ``value_init``): each new action starts as one visit worth the search rollout from the
  root's particles. Without it a new node first tries each of its actions once (42 in map
  A's hallway), one such forced try ends nearly every simulation, and UCT's mean returns
  drown in them: a move into the hallway scored -72 after 5 000 simulations (discount
  0.995) where moving and then searching is worth -35, so the cop never left the study.
- Discount 0.99 per step (horizon ~100 steps, past a 26-step trip plus a search). At the
  upper POMDP's 0.9, which has no travel time, a trip costs as much as never finding the
  robber. A question costs nothing.

Simplifications against the episode: answers arrive at once (the episode delays them), one
question per decision, no detection on the way through a room, the travel time is centroid to
centroid whatever the cop's place in its room.

Each decision builds a particle belief (cop room from the pose, robber rooms sampled from
the fused belief's exact room mass), runs a fixed number of simulations (not wall time: the
runs are reproducible bit for bit) from a fresh tree, and drives: staying sweeps the room as
``GreedyRoom`` does, a move drives to the neighbour's centroid through the door. pomdp-py
draws from Python's ``random`` module: it is seeded from the agent's seed and its decision
counter before each plan, and its previous state is restored afterwards.
"""

from __future__ import annotations

import bisect
import itertools
import math
import random
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import pomdp_py

from cnr.experiment.agents import Point
from maps.model import Map
from policies.planning.discrete_pomdp import DiscretePOMDP
from policies.planning.room_graph_pomdp import UpperParams, room_transition
from policies.planning.room_paths import waypoints

__all__ = ["BUDGET_100X_SIMS", "DEFAULT_NUM_SIMS", "POMCP_AGENT", "POMCP_AGENT_100X",
           "PRIOR_VISITS", "PomcpParams", "RoomAction", "RoomObservation", "RoomSearchModel",
           "RoomState", "StayRollout"]

#: Agent names: the POMCP baseline at the calibrated budget, and at 100 times that budget.
POMCP_AGENT = "pomcp"
POMCP_AGENT_100X = "pomcp_100x"

#: Simulations per decision that take as long as the hierarchy's decision
#: (``calibrate_num_sims(n_samples=300)``, map A): the median ``HierarchicalPolicy.decide``
#: of the solved policy file (cnr-data/policies/mapA.policy.json.gz) took 3.49, 3.69 and
#: 3.63 ms in three runs, interleaved with ``PomcpAgent.decide`` at 1/4/8/16/32/64/128
#: simulations, whose medians were (second run) 1.47, 1.47, 1.48, 2.14, 3.44, 6.98 and
#: 18.1 ms (the belief's room masses, ~1 ms, are in both; the cost per simulation grows
#: with the tree's depth). Interpolated: 39, 34 and 32 simulations, and 33 and 34 in two
#: earlier runs under heavier load: the median, 34. Python 3.11, pomdp-py 1.3.5.1, on the
#: shared 2-core development machine (load average 3-5 while measuring). Re-measure with
#: ``python -c "from cnr.experiment.pomcp_agent import calibrate_num_sims as c;
#: print(c(n_samples=300))"``.
DEFAULT_NUM_SIMS = 34
#: The 100x budget option (``make_agent("pomcp_100x", ...)``).
BUDGET_100X_SIMS = 100 * DEFAULT_NUM_SIMS

Rollout = Literal["search", "random"]
#: Visits the prior value of a new action counts for (``POMCP(num_visits_init=...)``).
PRIOR_VISITS = 1


@dataclass(frozen=True, slots=True)
class PomcpParams:
    """The generative model's rates (``upper``: the upper POMDP's p_stay, p_detect,
    p_detect_by_room, human_error and p_no_answer) and the planner's settings."""

    upper: UpperParams = field(default_factory=UpperParams)
    # Per policy step. The experiment counts steps to capture, undiscounted; 0.99 keeps a
    # horizon of ~100 steps (1 / (1 - g)), past a 16-26 step trip out of map A's hallway
    # plus the 10 steps a search takes to see a robber that is there (p_detect 0.1).
    discount: float = 0.99
    # Cop travel per policy step [m]: the mapA logs' median cop move per step (0.25 m, see
    # EpisodeParams.dt_s); sets a move's duration in steps.
    metres_per_step: float = 0.25
    num_sims: int = DEFAULT_NUM_SIMS
    # Policy steps deep (tree plus rollout; pomdp-py adds each decision's k): 0.99^300 = 0.05.
    max_depth: int = 300
    # UCB1's constant: a tenth of the returns' range (-1 / (1 - g) = -100 ... 0).
    exploration_const: float = 10.0
    n_particles: int = 200
    # "search": stay and search the cop's room without asking (a state-blind greedy default),
    # its expected return exact; "random": uniform over the cop's actions, sampled.
    rollout: Rollout = "search"

    def __post_init__(self) -> None:
        for name in ("num_sims", "max_depth", "n_particles"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"PomcpParams.{name} must be an integer >= 1, got {v!r}")
        for name in ("metres_per_step", "exploration_const"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"PomcpParams.{name} must be finite and > 0, got {v!r}")
        if not 0.0 < float(self.discount) < 1.0:
            raise ValueError(f"PomcpParams.discount must lie in (0, 1), got {self.discount!r}")
        if self.rollout not in ("search", "random"):
            raise ValueError(f"PomcpParams.rollout must be 'search' or 'random', "
                             f"got {self.rollout!r}")


# ---------------------------------------------------------------------------- model


class RoomState(pomdp_py.State):
    """``(cop, robber, captured)``, room indices in map order. Interned by the model."""

    def __init__(self, cop: int, robber: int, captured: bool) -> None:
        self.cop, self.robber, self.captured = cop, robber, captured
        self._key = (cop, robber, captured)
        self._hash = hash(self._key)

    def __hash__(self) -> int:
        return self._hash

    def __eq__(self, other: object) -> bool:
        return self is other or (isinstance(other, RoomState) and self._key == other._key)

    def __deepcopy__(self, memo: dict[int, Any]) -> RoomState:  # immutable: POMCP copies beliefs
        return self

    def __repr__(self) -> str:
        return f"RoomState{self._key}"


class RoomAction(pomdp_py.Action):
    """Go to (or stay in) room ``target`` and ask about room ``ask`` (-1: no question)."""

    def __init__(self, target: int, ask: int, name: str) -> None:
        self.target, self.ask, self.name = target, ask, name
        self._hash = hash((target, ask))

    def __hash__(self) -> int:
        return self._hash

    def __eq__(self, other: object) -> bool:
        return self is other or (isinstance(other, RoomAction)
                                 and (self.target, self.ask) == (other.target, other.ask))

    def __repr__(self) -> str:
        return f"RoomAction({self.name})"


class RoomObservation(pomdp_py.Observation):
    """``(detected, answer)``, answer "yes", "no" or None (no question or no answer)."""

    def __init__(self, detected: bool, answer: str | None) -> None:
        self.detected, self.answer = detected, answer
        self._key = (detected, answer)
        self._hash = hash(self._key)

    def __hash__(self) -> int:
        return self._hash

    def __eq__(self, other: object) -> bool:
        return self is other or (isinstance(other, RoomObservation) and self._key == other._key)

    def __repr__(self) -> str:
        return f"RoomObservation{self._key}"


class StayRollout(pomdp_py.Action):
    """The "search" rollout as one macro step: stay and search for ``steps`` steps, no
    question (only the rollout policy returns it; the tree never holds it)."""

    def __init__(self, steps: int) -> None:
        self.steps, self.name = steps, f"rollout-stay:{steps}"

    def __hash__(self) -> int:
        return hash(("rollout", self.steps))

    def __eq__(self, other: object) -> bool:
        return self is other or (isinstance(other, StayRollout) and self.steps == other.steps)


ANSWERS: tuple[str | None, ...] = ("yes", "no", None)


def _path_length(path: Sequence[Point]) -> float:
    return sum(math.dist(a, b) for a, b in itertools.pairwise(path))


class RoomSearchModel:
    """The room-level search of ``world`` (module docstring): interned states, actions and
    observations, the step counts, the robber's k-step transition rows, and the exact
    probabilities the pomdp-py models sample from."""

    def __init__(self, world: Map, params: PomcpParams | None = None) -> None:
        self.world = world
        self.params = p = params or PomcpParams()
        up = p.upper
        self.rooms = rooms = world.room_names()
        n = len(rooms)
        adj = world.adjacency()
        self.neighbours: tuple[tuple[int, ...], ...] = tuple(
            tuple(rooms.index(m) for m in adj.get(r, ()) if m != r) for r in rooms)
        overrides = dict(up.p_detect_by_room)
        self.p_detect = tuple(overrides.get(r, up.p_detect) for r in rooms)
        # steps[c][t]: policy steps from room c's centroid to room t's (1 to stay).
        self.steps = [[1] * n for _ in range(n)]
        for c in range(n):
            for t in self.neighbours[c]:
                length = _path_length(waypoints(world, world.room(rooms[c]).centroid_xy,
                                                world.room(rooms[t]).centroid_xy))
                self.steps[c][t] = max(1, math.ceil(length / p.metres_per_step - 1e-9))
        self.robber_step = room_transition(world, up.p_stay)
        ks = sorted({k for row in self.steps for k in row})
        self.robber_k = {k: np.linalg.matrix_power(self.robber_step, k) for k in ks}
        # Cumulative rows as Python lists: bisect on them is the fastest draw per call.
        self._cdf = {k: [list(np.cumsum(m[i])) for i in range(n)]
                     for k, m in self.robber_k.items()}
        g = p.discount
        self._cost = {k: -(1.0 - g**k) / (1.0 - g) for k in ks}
        self.stay_values = self._stay_values()
        self.rollouts = [StayRollout(m) for m in range(p.max_depth + 2)]
        self.states = [[[RoomState(c, r, cap) for cap in (False, True)] for r in range(n)]
                       for c in range(n)]
        self.observations = {(d, a): RoomObservation(d, a) for d in (True, False)
                             for a in ANSWERS}
        self.actions: tuple[tuple[RoomAction, ...], ...] = tuple(
            tuple(RoomAction(t, q, self.action_name(c, t, q))
                  for t in (c, *self.neighbours[c]) for q in (-1, *range(n)))
            for c in range(n))
        self.stay = tuple(acts[0] for acts in self.actions)  # stay, no question

    def _stay_values(self) -> list[list[list[float]]]:
        """``V[m][c][r]``: expected discounted return of ``m`` steps of searching room ``c``
        with the robber in ``r`` (``V_0 = 0``; ``V_m = -1 + g P (keep_c * V_{m-1})``, where
        ``keep_c`` is 1 - p_detect in ``c`` and 1 elsewhere: capture ends the sum)."""
        n, g = len(self.rooms), self.params.discount
        keep = np.ones((n, n))
        keep[np.arange(n), np.arange(n)] -= np.asarray(self.p_detect)
        v = np.zeros((n, n))  # [c, r]
        out = [v.tolist()]
        for _ in range(self.params.max_depth + 1):
            v = -1.0 + g * (keep * v) @ self.robber_step.T
            out.append(v.tolist())
        return out

    def action_name(self, cop: int, target: int, ask: int) -> str:
        verb = "stay" if target == cop else "move"
        return f"{verb}:{self.rooms[target]}|ask:{self.rooms[ask] if ask >= 0 else '-'}"

    def state(self, cop: int, robber: int, captured: bool = False) -> RoomState:
        return self.states[cop][robber][int(captured)]

    def all_states(self) -> list[RoomState]:
        return [s for by_r in self.states for pair in by_r for s in pair]

    def stay_forever(self, states: Sequence[RoomState]) -> float:
        """Mean return of searching the cop's room for the horizon (``max_depth + 1``
        steps) from ``states``: the prior value of a new action in the tree."""
        v = self.stay_values[self.params.max_depth + 1]
        return float(np.mean([0.0 if s.captured else v[s.cop][s.robber] for s in states]))

    def decision_steps(self, s: RoomState, a: RoomAction) -> int:
        """Policy steps the decision takes (1 to stay)."""
        return self.steps[s.cop][a.target]

    def history_steps(self, cop: int, history: tuple[Any, ...]) -> int:
        """Policy steps taken by the decisions of ``history`` from room ``cop``."""
        total = 0
        for a, _ in history:
            total += self.steps[cop][a.target]
            cop = a.target
        return total

    # -- exact probabilities (the sampling below draws from exactly these) -----------------
    def transition_probability(self, nxt: RoomState, s: RoomState, a: RoomAction) -> float:
        if s.captured:
            return 1.0 if nxt is s else 0.0
        if nxt.cop != a.target:
            return 0.0
        k = self.steps[s.cop][a.target]
        p_r = float(self.robber_k[k][s.robber, nxt.robber])
        if nxt.robber != a.target:
            return 0.0 if nxt.captured else p_r
        pd = self.p_detect[a.target]
        return p_r * (pd if nxt.captured else 1.0 - pd)

    def observation_probability(self, o: RoomObservation, nxt: RoomState,
                                a: RoomAction) -> float:
        if o.detected != nxt.captured:
            return 0.0
        if nxt.captured or a.ask < 0:
            return 1.0 if o.answer is None else 0.0
        up = self.params.upper
        if o.answer is None:
            return up.p_no_answer
        truth = nxt.robber == a.ask
        p_yes = (1.0 - up.p_no_answer) * ((1.0 - up.human_error) if truth else up.human_error)
        return p_yes if o.answer == "yes" else (1.0 - up.p_no_answer) - p_yes

    def reward(self, s: RoomState, a: RoomAction) -> float:
        """The decision's discounted cost, ``-(1 - g^k) / (1 - g)``; 0 once captured."""
        return 0.0 if s.captured else self._cost[self.steps[s.cop][a.target]]

    # -- sampling ---------------------------------------------------------------------------
    def sample_next(self, s: RoomState, a: RoomAction) -> RoomState:
        if s.captured:
            return s
        t = a.target
        cdf = self._cdf[self.steps[s.cop][t]][s.robber]
        r = min(bisect.bisect_right(cdf, random.random()), len(cdf) - 1)
        captured = r == t and random.random() < self.p_detect[t]
        return self.states[t][r][1 if captured else 0]

    def sample_observation(self, nxt: RoomState, a: RoomAction) -> RoomObservation:
        if nxt.captured or a.ask < 0:
            return self.observations[(nxt.captured, None)]
        up = self.params.upper
        if random.random() < up.p_no_answer:
            return self.observations[(False, None)]
        right = random.random() >= up.human_error
        yes = (nxt.robber == a.ask) == right
        return self.observations[(False, "yes" if yes else "no")]

    # -- the same model as arrays (exact value iteration in the tests) --------------------
    def as_discrete_pomdp(self) -> DiscretePOMDP:
        """The model as a ``DiscretePOMDP`` over ``all_states()``, its per-step discount
        ``g`` made constant per decision: a ``k``-step decision goes on with probability
        ``g^(k-1)`` and otherwise ends (in the absorbing, zero-reward captured state), which
        has the same values whenever all the belief's states share the cop's room (they do:
        the cop's moves are deterministic). Needs every room to see every other (a 2-room
        map): the array model has one action set for all states."""
        n, g = len(self.rooms), self.params.discount
        if any(len(nb) != n - 1 for nb in self.neighbours):
            raise ValueError("as_discrete_pomdp needs a complete room graph")
        states = self.all_states()
        index = {s: i for i, s in enumerate(states)}
        acts = [(t, q) for t in range(n) for q in (-1, *range(n))]
        obs = list(self.observations.values())
        t_arr = np.zeros((len(acts), len(states), len(states)))
        o_arr = np.zeros((len(acts), len(states), len(obs)))
        r_arr = np.zeros((len(states), len(acts)))
        for ai, (t, q) in enumerate(acts):
            for si, s in enumerate(states):
                a = self._action(s.cop, t, q)
                r_arr[si, ai] = self.reward(s, a)
                go_on = 1.0 if s.captured else g ** (self.decision_steps(s, a) - 1)
                for sj, nxt in enumerate(states):
                    t_arr[ai, si, sj] = go_on * self.transition_probability(nxt, s, a)
                    for oi, o in enumerate(obs):
                        o_arr[ai, sj, oi] = self.observation_probability(o, nxt, a)
                t_arr[ai, si, index[self.state(t, s.robber, True)]] += 1.0 - go_on
        return DiscretePOMDP(
            T=t_arr, O=o_arr, R=r_arr, discount=g,
            state_names=tuple(repr(s) for s in states),
            action_names=tuple(f"to:{self.rooms[t]}|ask:{q}" for t, q in acts),
            observation_names=tuple(repr(o) for o in obs))

    def _action(self, cop: int, target: int, ask: int) -> RoomAction:
        for a in self.actions[cop]:
            if a.target == target and a.ask == ask:
                return a
        raise ValueError(f"no action to {target} asking {ask} from room {cop}")
