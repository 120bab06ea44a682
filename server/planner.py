"""What the policy loop asks of a planner, the fallback planner, and the hierarchical adapter.

The fallback drives the cop to the room holding the most probability mass (exact Gaussian
mass over the room polygons) through the door waypoints, and asks "Is the robber inside
<room>?" about the rooms whose mass is most uncertain (largest ``p (1 - p)``). When
``policies.hierarchy`` exists and a solved policy file is found, :func:`make_planner` returns
the hierarchical POMDP policy instead.
"""

from __future__ import annotations

import importlib.util
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from policies.codebook import ReferenceKind
from policies.gaussian_mixture import GaussianMixture
from policies.map_model import Map
from policies.observation_models import Relation
from policies.room_paths import waypoints
from policies.room_probability import exact_mass

log = logging.getLogger(__name__)
Point = tuple[float, float]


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


class Planner(Protocol):
    name: str

    def decide(self, belief: GaussianMixture, cop_pose: tuple[float, float, float] | None,
               n_questions: int = 3) -> Plan: ...


def room_question(room: str, value: float | None = None) -> QuestionSpec:
    return QuestionSpec(Relation.INSIDE, room, ReferenceKind.ROOM,
                        f"Is the robber inside the {room}?", value)


class FallbackPlanner:
    """Greedy: go to the most likely room; ask about the most uncertain rooms."""

    name = "fallback"

    def __init__(self, world: Map) -> None:
        self.world = world

    def decide(self, belief: GaussianMixture, cop_pose: tuple[float, float, float] | None,
               n_questions: int = 3) -> Plan:
        mass = exact_mass(belief, self.world)
        room = max(mass, key=lambda r: mass[r])
        goal = self.world.room(room).centroid_xy
        path: tuple[Point, ...] = ()
        if cop_pose is not None:
            try:
                pts = waypoints(self.world, (cop_pose[0], cop_pose[1]), goal)
                path = tuple(pts[1:-1])  # drop the start (the cop) and the goal
            except ValueError:  # cop outside every room (in a doorway): drive straight
                path = ()
        ranked = sorted(mass, key=lambda r: -mass[r] * (1.0 - mass[r]))
        questions = tuple(room_question(r, mass[r] * (1.0 - mass[r]))
                          for r in ranked[:n_questions])
        return Plan(room, goal, path, questions)


class HierarchicalPlanner:
    """Adapter from ``policies.hierarchy.HierarchicalPolicy`` to :class:`Planner`."""

    name = "hierarchical"

    def __init__(self, policy: Any) -> None:
        self.policy = policy

    def decide(self, belief: GaussianMixture, cop_pose: tuple[float, float, float] | None,
               n_questions: int = 3) -> Plan:
        d = self.policy.decide(belief, cop_pose, n_questions=n_questions)
        qs = tuple(
            QuestionSpec(q.statement.relation, q.statement.reference, q.statement.kind,
                         str(q.text), float(q.value))
            for q in d.questions
        )
        goal = (float(d.waypoint_xy[0]), float(d.waypoint_xy[1]))
        path = tuple((float(x), float(y)) for x, y in d.path_xy)
        if path and path[-1] == goal:
            path = path[:-1]
        if path and cop_pose is not None and path[0] == (cop_pose[0], cop_pose[1]):
            path = path[1:]
        return Plan(str(d.search_room), goal, path, qs)


def _hierarchical(world: Map, policy_dir: Path | None) -> Planner | None:
    if importlib.util.find_spec("policies.hierarchy") is None:
        return None
    if importlib.util.find_spec("cnr.solve_cli") is None:
        return None
    try:
        from cnr import solve_cli

        policy_set = solve_cli.load_policy_set(world, policy_dir)  # type: ignore[attr-defined]
        from policies import hierarchy

        policy = hierarchy.HierarchicalPolicy(world, policy_set)  # type: ignore[attr-defined]
    except Exception as err:  # no solved policy on disk, or an API that moved: fall back
        log.warning("hierarchical policy unavailable for %s (%s); using the fallback planner",
                    world.name, err)
        return None
    return HierarchicalPlanner(policy)


def make_planner(world: Map, policy_dir: Path | None = None) -> Planner:
    """The hierarchical policy if it and a solved policy for ``world`` are available, else the
    fallback planner."""
    return _hierarchical(world, policy_dir) or FallbackPlanner(world)
