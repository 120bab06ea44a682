"""What the policy loop asks of a planner, the fallback planner, and the hierarchical adapter.

The fallback drives the cop to the room holding the most probability mass (exact Gaussian
mass over the room polygons) through the door waypoints, searches it (its centroid, then
sweep lanes, in a loop: ``policies.planning.room_sweep``, as the ``greedy_room`` baseline
does), and asks "Is the robber inside <room>?" about the rooms whose mass is most uncertain
(largest ``p (1 - p)``). When
``policies.planning.hierarchy`` exists and a solved policy file is found, :func:`make_planner`
returns
the hierarchical POMDP policy instead.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from maps.model import Map
from policies.belief.codebook import ReferenceKind
from policies.belief.observation_models import Relation
from policies.belief.room_probability import exact_mass
from policies.mixtures.gaussian import GaussianMixture
from policies.planning.room_paths import waypoints
from policies.planning.room_sweep import next_goal, room_goals
from server.policy_file import default_policy_path, load_policy_set

log = logging.getLogger(__name__)
Point = tuple[float, float]
#: The fallback leaves the room it searches only for one this much more likely (probability).
#: Without it, rooms at 0.29/0.28/0.28 turned the cop every second or two (a 4-room generated
#: map: 319 room changes in 1533 steps over 40 runs; 0.03: 76 in 1884). Over those runs and
#: 40 on map A, 0.03 took the fewest steps in all (3762; 0: 4022, 0.05: 4265, 0.1: 4281).
SWITCH_MARGIN = 0.03


@dataclass(frozen=True, slots=True)
class QuestionSpec:
    relation: Relation
    reference: str
    kind: ReferenceKind
    text: str
    value: float | None = None


@dataclass(frozen=True, slots=True)
class Plan:
    search_room: str
    goal_xy: Point
    path_xy: tuple[Point, ...]  # points before the goal (door passages)
    questions: tuple[QuestionSpec, ...]
    # The fallback's place in its room search: which of ``room_goals`` it drives, and for how
    # many decisions (planners are shared by a map's sessions, so this state rides the plan).
    sweep_index: int = -1
    sweep_steps: int = 0


class Planner(Protocol):
    name: str

    def decide(self, belief: GaussianMixture, cop_pose: tuple[float, float, float] | None,
               n_questions: int = 3, previous: Plan | None = None) -> Plan: ...


def room_question(room: str, value: float | None = None) -> QuestionSpec:
    return QuestionSpec(Relation.INSIDE, room, ReferenceKind.ROOM,
                        f"Is the robber inside the {room}?", value)


class FallbackPlanner:
    """Greedy: search the most likely room; ask about the most uncertain rooms."""

    name = "fallback"

    def __init__(self, world: Map) -> None:
        self.world = world
        self.goals = {r: room_goals(world, r) for r in world.room_names()}  # ~2 ms on map A

    def decide(self, belief: GaussianMixture, cop_pose: tuple[float, float, float] | None,
               n_questions: int = 3, previous: Plan | None = None) -> Plan:
        mass = exact_mass(belief, self.world)
        room = max(mass, key=lambda r: mass[r])
        kept = previous.search_room if previous is not None else None
        if kept is not None and kept in mass and mass[room] - mass[kept] < SWITCH_MARGIN:
            room = kept  # near-equal rooms: keep searching instead of turning every step
        goals = self.goals[room]
        index, steps = 0, 0
        if previous is not None and previous.search_room == room and previous.sweep_index >= 0:
            index, steps = previous.sweep_index, previous.sweep_steps
        path: tuple[Point, ...] = ()
        if cop_pose is not None:
            here = (cop_pose[0], cop_pose[1])
            index, steps = next_goal(goals, index, steps, here)
            try:
                pts = waypoints(self.world, here, goals[index])
                path = tuple(pts[1:-1])  # drop the start (the cop) and the goal
            except ValueError:  # cop outside every room (in a doorway): drive straight
                path = ()
        ranked = sorted(mass, key=lambda r: -mass[r] * (1.0 - mass[r]))
        questions = tuple(room_question(r, mass[r] * (1.0 - mass[r]))
                          for r in ranked[:n_questions])
        return Plan(room, goals[index], path, questions, index, steps)


class HierarchicalPlanner:
    """Adapter from ``policies.planning.hierarchy.HierarchicalPolicy`` to :class:`Planner`; falls
    back
    to the greedy planner for a step it cannot decide (cop pose unknown or in a doorway)."""

    name = "hierarchical"

    def __init__(self, world: Map, policy: Any) -> None:
        self.policy = policy
        self.fallback = FallbackPlanner(world)

    def decide(self, belief: GaussianMixture, cop_pose: tuple[float, float, float] | None,
               n_questions: int = 3, previous: Plan | None = None) -> Plan:
        if cop_pose is None:
            return self.fallback.decide(belief, cop_pose, n_questions, previous)
        try:
            d = self.policy.decide(belief, cop_pose, n_questions=n_questions,
                                   keep_search=previous.search_room if previous else None)
        except ValueError as err:
            log.debug("hierarchical policy cannot decide (%s): greedy step", err)
            return self.fallback.decide(belief, cop_pose, n_questions, previous)
        qs = tuple(
            QuestionSpec(q.statement.relation, q.statement.reference, q.statement.kind,
                         str(q.text), float(q.value))
            for q in d.questions
        )
        pts = [(float(x), float(y)) for x, y in d.path_xy]
        return Plan(str(d.search_room), pts[-1], tuple(pts[:-1]), qs)


def load_hierarchical(world: Map, data_dir: Path | None) -> Planner | None:
    """The hierarchical planner from ``data_dir``'s cached policy file, or None (logged)."""
    if data_dir is None:
        return None
    path = default_policy_path(world, data_dir)
    if not path.is_file():
        return None
    try:
        policy = load_policy_set(path, world).hierarchy(world)
    except Exception as err:  # stale or unreadable policy file: fall back, and say so
        log.warning("hierarchical policy unavailable for %s (%s); using the fallback planner",
                    world.name, err)
        return None
    return HierarchicalPlanner(world, policy)


def make_planner(world: Map, data_dir: Path | None = None) -> Planner:
    """The hierarchical policy if it and a solved policy for ``world`` are available, else the
    fallback planner."""
    return load_hierarchical(world, data_dir) or FallbackPlanner(world)
