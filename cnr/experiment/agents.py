"""Search agents: the hierarchical POMDP policy and the baselines it is compared with
(``BASELINES``, each described in ``DESCRIPTIONS``).

An agent sees only what the cop knows (its belief and its own pose) and answers where to
drive (a waypoint path through doors) and which yes/no questions it would ask, best first.
Agents keep state between steps (a sweep's progress), so each episode builds its own.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from cnr.experiment.names import AGENTS, GREEDY_ASK, GREEDY_INFO, HIERARCHY, POMCP_100X
from maps.model import Map, Pose2D
from policies.belief.codebook import Statement
from policies.belief.room_probability import exact_mass
from policies.mixtures.gaussian import GaussianMixture
from policies.planning.room_paths import room_path, trim_passed, waypoints
from robot_agent.sim_world import clearance_m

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
#: Sweep lanes this far apart [m]: about the viewcone's diameter at its 1.5 m range
#: (2 * 1.5 * sin 30 deg = 1.5 m), so neighbouring lanes' cones just meet.
LANE_SPACING_M = 1.5
#: Sweep points stay this far inside a room's walls [m] (Turtlebot radius plus a margin).
SWEEP_INSET_M = 0.45
#: A sweep point counts as reached within this distance [m] (CopSim stops at 0.1 m).
REACHED_M = 0.3
#: Give up on a sweep point not reached in this many decisions (blocked or unreachable).
PATIENCE_STEPS = 120


@dataclass(frozen=True, slots=True)
class AgentDecision:
    """Where to drive (``path_xy``, the last point is the goal) and the questions, best first."""

    path_xy: tuple[Point, ...]
    questions: tuple[Statement, ...] = ()
    search_room: str | None = None


class Agent(Protocol):
    name: str

    def decide(self, belief: GaussianMixture, cop_pose: Pose2D) -> AgentDecision: ...


def sweep_points(world: Map, room: str) -> tuple[Point, ...]:
    """Boustrophedon lanes along the room's long axis, ``LANE_SPACING_M`` apart, each lane's
    two ends ``SWEEP_INSET_M`` inside the room's bounding box; ends that fall outside a
    (convex, non-box) room or near a wall are pulled toward the centroid until they fit."""
    r = world.room(room)
    x0, y0, x1, y1 = r.bounds
    cx, cy = r.centroid_xy
    along_x = (x1 - x0) >= (y1 - y0)
    short_lo, short_hi = (y0, y1) if along_x else (x0, x1)
    long_lo, long_hi = (x0, x1) if along_x else (y0, y1)
    n_lanes = max(1, round((short_hi - short_lo) / LANE_SPACING_M))
    width = (short_hi - short_lo) / n_lanes
    a = min(long_lo + SWEEP_INSET_M, (long_lo + long_hi) / 2)
    b = max(long_hi - SWEEP_INSET_M, (long_lo + long_hi) / 2)
    pts: list[Point] = []
    for i in range(n_lanes):
        s = short_lo + (i + 0.5) * width
        ends = [(a, s), (b, s)] if i % 2 == 0 else [(b, s), (a, s)]
        for u, v in ends:
            p = (u, v) if along_x else (v, u)
            pts.append(_pull_inside(world, room, p, (cx, cy)))
    return tuple(dict.fromkeys(pts))  # a one-lane point room repeats its centre


def _pull_inside(world: Map, room: str, p: Point, centre: Point) -> Point:
    r = world.room(room)
    for k in range(11):
        t = k / 10
        q = (p[0] + t * (centre[0] - p[0]), p[1] + t * (centre[1] - p[1]))
        if r.contains(*q, tol=0.0) and clearance_m(world, q) >= 0.25:
            return q
    return centre


class _PointFollower:
    """Drives through a list of goals: advances when one is reached or has taken too long."""

    def __init__(self) -> None:
        self.goals: tuple[Point, ...] = ()
        self.index = 0
        self.waited = 0

    def reset(self, goals: Sequence[Point], start: int = 0) -> None:
        self.goals, self.index, self.waited = tuple(goals), start, 0

    def path(self, world: Map, here: Point) -> tuple[Point, ...]:
        for _ in range(len(self.goals)):
            goal = self.goals[self.index]
            if math.dist(here, goal) >= REACHED_M and self.waited < PATIENCE_STEPS:
                break
            self.index = (self.index + 1) % len(self.goals)
            self.waited = 0
        self.waited += 1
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
        self._sweeps = {r: (world.room(r).centroid_xy, *sweep_points(world, r))
                        for r in world.room_names()}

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
