"""Search agents: the hierarchical POMDP policy and the baselines it is compared with
(``BASELINES``, each described in ``DESCRIPTIONS``).

An agent sees only what the cop knows (its belief and its own pose) and answers where to
drive (a waypoint path through doors) and which yes/no questions it would ask, best first.
Agents keep state between steps (a sweep's progress), so each episode builds its own.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from cnr.experiment.names import AGENTS, GREEDY_ASK, GREEDY_INFO, HIERARCHY, POMCP_100X
from maps.model import Map, Pose2D
from policies.belief.codebook import Statement
from policies.belief.room_probability import exact_mass
from policies.mixtures.gaussian import GaussianMixture
from policies.planning.room_paths import room_path, trim_passed, waypoints
from policies.planning.room_sweep import REACHED_M, next_goal, room_goals, sweep_points

Point = tuple[float, float]

#: What each agent is, as summaries and figures print it (an agent missing here is shown by
#: name alone).
DESCRIPTIONS = {
    HIERARCHY: "the hierarchical POMDP policy: room search and questions",
    "never_ask": "the hierarchy without questions (= push only under 'both')",
    "greedy_room": "go to the likeliest room (exact belief mass) and sweep it; no questions",
    "fixed_sweep": "sweep every room in a fixed tour; ignores the belief",
    GREEDY_INFO: "greedy room search asking the questions of largest expected information "
                 "gain about the robber's room",
    GREEDY_ASK: "greedy room search asking whether the robber is in the next likeliest rooms",
    "pomcp": "POMCP (pomdp-py) on a room-level model, as many simulations as the hierarchy's "
             "decision time allows",
    POMCP_100X: "POMCP (pomdp-py) with 100 times the pomcp agent's simulations",
}
@dataclass(frozen=True, slots=True)
class AgentDecision:
    """Where to drive (``path_xy``, the last point is the goal) and the questions, best first."""

    path_xy: tuple[Point, ...]
    questions: tuple[Statement, ...] = ()
    search_room: str | None = None


class Agent(Protocol):
    name: str

    def decide(self, belief: GaussianMixture, cop_pose: Pose2D) -> AgentDecision: ...


class _PointFollower:
    """Drives through a list of goals: advances when one is reached or has taken too long."""

    def __init__(self) -> None:
        self.goals: tuple[Point, ...] = ()
        self.index = 0
        self.waited = 0

    def reset(self, goals: Sequence[Point], start: int = 0) -> None:
        self.goals, self.index, self.waited = tuple(goals), start, 0

    def path(self, world: Map, here: Point) -> tuple[Point, ...]:
        self.index, self.waited = next_goal(self.goals, self.index, self.waited, here)
        route = tuple(waypoints(world, here, self.goals[self.index]))
        return trim_passed(route[1:] or route, here, 2 * REACHED_M)  # route[0] is ``here`` itself


class GreedyRoom:
    """Drive to the centroid of the room of largest exact belief mass, then sweep it (loop);
    the target room is re-chosen at every step. With ``ask_rooms > 0`` it also asks "is the
    robber inside <room>?" about the likeliest rooms other than the one being searched."""

    def __init__(self, world: Map, ask_rooms: int = 0) -> None:
        self.world = world
        self.ask_rooms = ask_rooms
        self.name = GREEDY_ASK if ask_rooms else "greedy_room"
        self._room: str | None = None
        self._follow = _PointFollower()
        self._sweeps = {r: room_goals(world, r) for r in world.room_names()}

    def decide(self, belief: GaussianMixture, cop_pose: Pose2D) -> AgentDecision:
        mass = exact_mass(belief, self.world)
        ranked = sorted(self.world.room_names(), key=lambda r: -mass[r])  # stable on ties
        if ranked[0] != self._room:
            self._room = ranked[0]
            self._follow.reset(self._sweeps[ranked[0]])
        path = self._follow.path(self.world, (cop_pose.x_m, cop_pose.y_m))
        questions: tuple[Statement, ...] = ()
        if self.ask_rooms:
            from policies.belief.codebook import StatementSource, make_statement

            questions = tuple(
                make_statement(self.world, True, "inside", r, StatementSource.PULL)
                for r in ranked[1 : 1 + self.ask_rooms]
            )
        return AgentDecision(path, questions, self._room)


def room_tour(world: Map, start_room: str) -> tuple[str, ...]:
    """Every room once, nearest next room first (fewest doors, then map order), from
    ``start_room``: a fixed visiting order that does not look at the belief."""
    order, left = [start_room], [r for r in world.room_names() if r != start_room]
    while left:
        here = order[-1]
        nxt = min(left, key=lambda r: len(room_path(world, here, r)))
        order.append(nxt)
        left.remove(nxt)
    return tuple(order)


class FixedSweep:
    """Visit the rooms in a fixed tour from the cop's start room, sweeping each, and loop."""

    name = "fixed_sweep"

    def __init__(self, world: Map) -> None:
        self.world = world
        start = world.room_at(world.cop_start.x_m, world.cop_start.y_m) or world.room_names()[0]
        self.tour = room_tour(world, start)
        self._follow = _PointFollower()
        self._follow.reset([p for r in self.tour for p in sweep_points(world, r)])

    def decide(self, belief: GaussianMixture, cop_pose: Pose2D) -> AgentDecision:
        path = self._follow.path(self.world, (cop_pose.x_m, cop_pose.y_m))
        room = self.world.room_at(*self._follow.goals[self._follow.index])
        return AgentDecision(path, (), room)


class HierarchyAgent:
    """The hierarchical POMDP policy (``policies.planning.hierarchy``); ``ask=False`` is the
    ``never_ask`` baseline: the hierarchy without questions, the same moves. Under "both" it
    hears only the operator's pushes, so it is the hierarchy under "push_only" by construction
    (the same moves and pushes, seed for seed), not a separate method.

    ``n_questions=None`` (default) returns every distinct question, best first: the episode
    asks the best ones that are not locked out (cooldown) until ``max_outstanding`` are
    pending. A fixed top 3 would leave the slots of locked-out questions empty instead of
    passing them to the next best (Algorithm 1's top-N, taken over what can be asked)."""

    def __init__(self, policy: Any, ask: bool = True, n_questions: int | None = None) -> None:
        self.policy = policy
        self.ask = ask
        self.n_questions = n_questions
        self.name = HIERARCHY if ask else "never_ask"
        self.search: str | None = None  # the previous decision's room (hysteresis)

    def decide(self, belief: GaussianMixture, cop_pose: Pose2D) -> AgentDecision:
        pose = (cop_pose.x_m, cop_pose.y_m, cop_pose.heading_rad)
        n = self.n_questions
        if n is None:  # rooms plus every object side: an upper bound on distinct questions
            n = len(self.policy.world.rooms) + 4 * len(self.policy.world.objects)
        d = self.policy.decide(belief, pose, n_questions=n if self.ask else 0,
                               keep_search=self.search)
        self.search = d.search_room
        path = tuple((float(x), float(y)) for x, y in d.path_xy) or (
            (float(d.waypoint_xy[0]), float(d.waypoint_xy[1])),
        )
        path = trim_passed(path, (cop_pose.x_m, cop_pose.y_m), 2 * REACHED_M)
        questions = tuple(q.statement for q in d.questions) if self.ask else ()
        return AgentDecision(path, questions, d.search_room)


@dataclass(frozen=True, slots=True)
class PolicyFileLoader:
    """Builds the HierarchicalPolicy from a solved policy file (``cnr solve``'s gzip JSON);
    picklable, so each worker process loads it once."""

    path: str

    def __call__(self, world: Map) -> Any:
        from pathlib import Path

        from server.policy_file import load_policy_set

        return load_policy_set(Path(self.path), world).hierarchy(world)


def make_agent(name: str, world: Map, hierarchy: Any = None, seed: int = 0) -> Agent:
    """A fresh agent by name; ``hierarchy`` (a HierarchicalPolicy) for the policy's agents;
    ``seed`` for the agents that draw random numbers (POMCP)."""
    if name in (HIERARCHY, "never_ask"):
        if hierarchy is None:
            raise ValueError(f"agent {name!r} needs a solved hierarchical policy (--policies)")
        return HierarchyAgent(hierarchy, ask=name == HIERARCHY)
    if name == "greedy_room":
        return GreedyRoom(world)
    if name == GREEDY_ASK:
        return GreedyRoom(world, ask_rooms=2)
    if name == "fixed_sweep":
        return FixedSweep(world)
    if name == GREEDY_INFO:
        from cnr.experiment.info_agent import GreedyInfo

        return GreedyInfo(world)
    if name in ("pomcp", POMCP_100X):  # imports pomdp-py only when asked for
        from cnr.experiment.pomcp_agent import PomcpAgent
        from cnr.experiment.pomcp_model import BUDGET_100X_SIMS

        return PomcpAgent(world, BUDGET_100X_SIMS if name == POMCP_100X else None, seed, name=name)
    raise ValueError(f"unknown agent {name!r}; known: {', '.join(AGENTS)}")
