"""The server's fallback planner searches the likeliest room instead of parking in it.

Issue #16: on the fallback planner the cop drove to the likeliest room's centroid and stood
there facing one way (1.5 minutes in the demo) while the robber was in the same room behind
it. The fallback now drives the room's sweep lanes after the centroid, in a loop, carrying its
place in the plan (planners are shared by a map's sessions).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from cnr.experiment.agents import AgentDecision
from cnr.experiment.episode import EpisodeParams, run_episode
from maps.generate import generate_map
from maps.model import Map, Pose2D
from policies.mixtures.gaussian import GaussianMixture, from_weights, gaussian
from policies.planning.room_sweep import REACHED_M, room_goals
from server.planner import SWITCH_MARGIN, FallbackPlanner, Plan


class ServerFallback:
    """The server's planner as an experiment agent: the previous plan goes back in, as
    ``LiveSession.tick`` passes ``self.plan``."""

    name = "server_fallback"

    def __init__(self, world: Map) -> None:
        self.planner = FallbackPlanner(world)
        self.previous: Plan | None = None

    def decide(self, belief: GaussianMixture, cop_pose: Pose2D) -> AgentDecision:
        plan = self.planner.decide(belief, (cop_pose.x_m, cop_pose.y_m, cop_pose.heading_rad),
                                   3, self.previous)
        self.previous = plan
        return AgentDecision((*plan.path_xy, plan.goal_xy), (), plan.search_room)


def _longest_standstill(trace) -> int:
    longest = run = 0
    for a, b in itertools.pairwise(trace):
        run = run + 1 if math.dist(a.cop_pose[:2], b.cop_pose[:2]) < 0.01 else 0
        longest = max(longest, run)
    return longest


def test_the_fallback_cop_keeps_searching_until_capture(map_a):
    rooms = map_a.room_names()
    results = [run_episode(map_a, ServerFallback(map_a), "no_human", rooms[s % len(rooms)], s,
                           EpisodeParams(max_steps=300)) for s in range(20)]
    # Turning in place at a goal takes under 3 steps (pi / 1.5 rad/s, 1 s steps); the old
    # planner stood still up to 285 steps on these seeds (13 of 40 runs over 40 steps).
    stills = [_longest_standstill(r.trace) for r in results]
    assert max(stills) <= 5, stills
    # Measured 39 of 40 captured (mean 60 steps) against 38 of 40 (mean 87) before.
    assert sum(r.captured for r in results) >= 18


def test_a_reached_goal_gives_the_next_sweep_point_of_the_same_room(map_a):
    room = "study" if "study" in map_a.room_names() else map_a.room_names()[0]
    goals = room_goals(map_a, room)
    assert len(goals) >= 3
    corner = goals[-1]
    belief = gaussian(np.array(corner), np.eye(2) * 0.05)  # all its mass in ``room``
    planner = FallbackPlanner(map_a)
    far = planner.decide(belief, None)
    assert (far.search_room, far.goal_xy, far.sweep_index) == (room, goals[0], 0)
    at_centre = planner.decide(belief, (*goals[0], 0.0), previous=far)
    assert at_centre.goal_xy == goals[1] and at_centre.sweep_steps == 1
    # On its way, the goal holds; reached (within REACHED_M), the next one; after the last,
    # the centroid again.
    on_way = planner.decide(belief, (*goals[0], 0.0), previous=at_centre)
    assert on_way.goal_xy == goals[1] and on_way.sweep_steps == 2
    near = (goals[1][0] + 0.5 * REACHED_M, goals[1][1])
    assert planner.decide(belief, (*near, 0.0), previous=on_way).goal_xy == goals[2]
    last = Plan(room, goals[-1], (), (), len(goals) - 1, 7)
    assert planner.decide(belief, (*goals[-1], 0.0), previous=last).goal_xy == goals[0]


@pytest.mark.parametrize("index", [0, 2])
def test_another_room_restarts_the_search_at_its_centroid(map_a, index):
    rooms = map_a.room_names()
    there = room_goals(map_a, rooms[1])
    belief = gaussian(np.array(there[0]), np.eye(2) * 0.05)
    previous = Plan(rooms[0], room_goals(map_a, rooms[0])[index], (), (), index, 4)
    plan = FallbackPlanner(map_a).decide(belief, (*there[-1], 0.0), previous=previous)
    assert plan.search_room == rooms[1]
    assert plan.goal_xy == there[0] and plan.sweep_index == 0 and plan.sweep_steps == 1


def _two_rooms(world: Map, a: str, wa: float, b: str, wb: float) -> GaussianMixture:
    return from_weights([wa, wb], [world.room(a).centroid_xy, world.room(b).centroid_xy],
                        [np.eye(2) * 0.02] * 2)


def test_near_equal_rooms_do_not_turn_the_search_every_step(map_a):
    # Issue #16 (seen on a generated map): rooms at 29/28/28 % made the fallback head for
    # another room every second or two. A room is left for one SWITCH_MARGIN more likely.
    a, b = map_a.room_names()[:2]
    planner = FallbackPlanner(map_a)
    searching_a = Plan(a, map_a.room(a).centroid_xy, (), ())
    slightly_b = _two_rooms(map_a, a, 0.5 - SWITCH_MARGIN / 4, b, 0.5 + SWITCH_MARGIN / 4)
    assert planner.decide(slightly_b, None, previous=searching_a).search_room == a
    assert planner.decide(slightly_b, None).search_room == b  # no room searched yet
    clearly_b = _two_rooms(map_a, a, 0.5 - SWITCH_MARGIN, b, 0.5 + SWITCH_MARGIN)
    assert planner.decide(clearly_b, None, previous=searching_a).search_room == b


def test_the_fallback_changes_rooms_rarely_in_a_whole_run():
    # The generated 4-room map the thrashing was seen on (near-equal rooms round a hub).
    world = generate_map(4, seed=1, cycles=0)
    rooms = world.room_names()
    worst = 0.0
    for seed in range(20):
        agent = ServerFallback(world)
        searched: list[str] = []
        decide = agent.decide

        def recording(belief, pose, decide=decide, searched=searched):
            d = decide(belief, pose)
            searched.append(d.search_room)
            return d

        agent.decide = recording  # type: ignore[method-assign]
        run_episode(world, agent, "no_human", rooms[seed % 4], seed,
                    EpisodeParams(max_steps=300))
        changes = sum(1 for x, y in itertools.pairwise(searched) if x != y)
        worst = max(worst, changes / len(searched))
    # Measured on these runs: 0.34 room changes per step at worst without the margin (50 in
    # 147 steps), 0.07 with it; a change takes the cop through a door, several steps.
    assert worst <= 0.1, worst
