"""The POMCP baseline agent: pomdp-py's ``POMCP`` planning on the room-level search model
(:mod:`cnr.experiment.pomcp_model`, whose docstring describes the model and its departures
from the episode), and the calibration of its simulation budget against the hierarchy's
decision time.
"""

from __future__ import annotations

import math
import random
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pomdp_py

from cnr.experiment.agents import AgentDecision, _PointFollower
from cnr.experiment.pomcp_model import (
    POMCP_AGENT,
    PRIOR_VISITS,
    PomcpParams,
    RoomAction,
    RoomObservation,
    RoomSearchModel,
    RoomState,
    StayRollout,
)
from maps.model import Map, Pose2D
from policies.belief.codebook import Statement, StatementSource, make_statement
from policies.belief.room_probability import exact_mass
from policies.mixtures.gaussian import GaussianMixture
from policies.planning.room_sweep import room_goals

__all__ = ["FrozenParticles", "PomcpAgent", "PomcpPlan", "RoomObservationModel", "RoomPolicyModel",
           "RoomRewardModel", "RoomSearchBlackbox", "RoomTransitionModel",
           "calibrate_num_sims"]


class FrozenParticles(pomdp_py.Particles):
    """pomdp-py's ``Particles``, not copied: POMCP deep-copies the agent's belief into every
    new root, which took longer than the planning at the calibrated budget. The copy only
    matters to ``POMCP.update`` (tree reuse), which this agent never calls: the root belief is
    rebuilt from the fused belief at every decision and no one changes it."""

    def __deepcopy__(self, memo: dict[int, Any]) -> FrozenParticles:
        return self


class RoomTransitionModel(pomdp_py.TransitionModel):
    def __init__(self, model: RoomSearchModel) -> None:
        self.model = model

    def probability(self, next_state: RoomState, state: RoomState, action: RoomAction) -> float:
        return self.model.transition_probability(next_state, state, action)

    def sample(self, state: RoomState, action: RoomAction) -> RoomState:
        return self.model.sample_next(state, action)

    def get_all_states(self) -> list[RoomState]:
        return self.model.all_states()


class RoomObservationModel(pomdp_py.ObservationModel):
    def __init__(self, model: RoomSearchModel) -> None:
        self.model = model

    def probability(self, observation: RoomObservation, next_state: RoomState,
                    action: RoomAction) -> float:
        return self.model.observation_probability(observation, next_state, action)

    def sample(self, next_state: RoomState, action: RoomAction) -> RoomObservation:
        return self.model.sample_observation(next_state, action)

    def get_all_observations(self) -> list[RoomObservation]:
        return list(self.model.observations.values())


class RoomRewardModel(pomdp_py.RewardModel):
    def __init__(self, model: RoomSearchModel) -> None:
        self.model = model

    def sample(self, state: RoomState, action: RoomAction, next_state: RoomState) -> float:
        return self.model.reward(state, action)


class RoomSearchBlackbox(pomdp_py.BlackboxModel):
    """``(s', o, r, k)``: the three models' draws and the decision's steps ``k``, for
    ``POUCT``'s semi-Markov discounting. A captured state reports ``max_depth + 1`` steps:
    nothing follows it, and the search below it stops at once. ``StayRollout`` returns the
    search rollout's exact expected return over its steps."""

    def __init__(self, model: RoomSearchModel) -> None:
        self.model = model
        self.t, self.o, self.r = (RoomTransitionModel(model), RoomObservationModel(model),
                                  RoomRewardModel(model))
        self._end = model.params.max_depth + 1

    def sample(self, state: RoomState, action: pomdp_py.Action) -> tuple[Any, ...]:
        m = self.model
        if state.captured:
            return state, m.observations[(True, None)], 0.0, self._end
        if isinstance(action, StayRollout):
            value = m.stay_values[action.steps][state.cop][state.robber]
            return state, m.observations[(False, None)], value, action.steps
        nxt = self.t.sample(state, action)
        return (nxt, self.o.sample(nxt, action), self.r.sample(state, action, nxt),
                m.steps[state.cop][action.target])


class RoomPolicyModel(pomdp_py.RolloutPolicy):
    """The cop's actions from its room (the cop's room is known at every tree node: the
    moves are deterministic), and the rollout policy (``PomcpParams.rollout``)."""

    def __init__(self, model: RoomSearchModel) -> None:
        self.model = model
        self.random_rollout = model.params.rollout == "random"
        self.root_cop = 0  # the cop's room at the root: set before each plan

    def get_all_actions(self, state: RoomState | None = None,
                        history: tuple[Any, ...] | None = None) -> tuple[RoomAction, ...]:
        if state is None:
            raise ValueError("the cop's actions depend on its room: pass the state")
        return self.model.actions[state.cop]

    def sample(self, state: RoomState) -> RoomAction:
        return random.choice(self.model.actions[state.cop])

    def rollout(self, state: RoomState, history: tuple[Any, ...] = ()) -> pomdp_py.Action:
        m = self.model
        if self.random_rollout:
            return random.choice(m.actions[state.cop])
        # POUCT acts at every depth <= max_depth: its horizon is max_depth + 1 steps, the
        # rollout (called at depths < max_depth) covers what is left of it.
        left = m.params.max_depth + 1 - m.history_steps(self.root_cop, history)
        return m.rollouts[min(max(left, 1), m.params.max_depth + 1)]


# ---------------------------------------------------------------------------- the agent


def _seed_int(seed: int, step: int) -> int:
    """A 128-bit seed for ``random.seed`` keyed by (agent seed, decision index)."""
    words = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(step)]).generate_state(4)
    return int.from_bytes(words.astype("<u4").tobytes(), "little")


@dataclass(frozen=True, slots=True)
class PomcpPlan:
    """One plan's outcome: the chosen action and the root's (action, visits, Q) statistics."""

    action: RoomAction
    root: tuple[tuple[RoomAction, int, float], ...]


class PomcpAgent:
    """POMCP over the room model, replanned from the fused belief at every decision."""

    def __init__(self, world: Map, num_sims: int | None = None, seed: int = 0,
                 params: PomcpParams | None = None, name: str = POMCP_AGENT) -> None:
        p = params or PomcpParams()
        if num_sims is not None:
            p = replace(p, num_sims=num_sims)
        self.world, self.params, self.seed, self.name = world, p, int(seed), name
        self.model = RoomSearchModel(world, p)
        self._blackbox = RoomSearchBlackbox(self.model)
        self._policy = RoomPolicyModel(self.model)
        self.step = 0
        self.last_plan: PomcpPlan | None = None
        self.decide_seconds: list[float] = []  # wall time of each decide() [s]
        self._cop_room = world.room_at(world.cop_start.x_m, world.cop_start.y_m)
        self._mode: tuple[str, str] | None = None
        self._follow = _PointFollower()
        self._sweeps = {r: room_goals(world, r) for r in world.room_names()}

    # -- planning -----------------------------------------------------------------------------
    def cop_room(self, cop_pose: Pose2D) -> str:
        room = self.world.room_at(cop_pose.x_m, cop_pose.y_m)
        if room is None:  # on a wall's thickness: the last room the cop was seen in
            room = self._cop_room or min(
                self.world.room_names(),
                key=lambda r: math.dist(self.world.room(r).centroid_xy,
                                        (cop_pose.x_m, cop_pose.y_m)))
        self._cop_room = room
        return room

    def particles(self, mass: dict[str, float], cop: int) -> list[RoomState]:
        """``n_particles`` states: the cop in ``cop``, robber rooms drawn from ``mass`` by
        systematic resampling (one uniform from ``random``; uniform when the mass is 0)."""
        w = np.array([max(mass.get(r, 0.0), 0.0) for r in self.model.rooms])
        w = w / w.sum() if w.sum() > 0 else np.full(len(w), 1.0 / len(w))
        cdf = np.cumsum(w)
        n = self.params.n_particles
        u = (random.random() + np.arange(n)) / n
        rooms = np.minimum(np.searchsorted(cdf, u, side="right"), len(w) - 1)
        return [self.model.state(cop, int(r)) for r in rooms]

    def plan(self, mass: dict[str, float], cop_room: str) -> PomcpPlan:
        """POMCP for ``num_sims`` simulations from the room belief ``mass``, with
        ``random`` seeded from (seed, decision index) and restored afterwards."""
        p = self.params
        saved = random.getstate()
        random.seed(_seed_int(self.seed, self.step))
        try:
            cop = self.model.rooms.index(cop_room)
            belief = FrozenParticles(self.particles(mass, cop))
            self._policy.root_cop = cop
            # No transition model: POUCT then draws (s', o, r, k) from the blackbox.
            agent = pomdp_py.Agent(belief, self._policy, blackbox_model=self._blackbox)
            # POMCP's prior knowledge (n_init, V_init; Silver & Veness 2010): every new action
            # starts as one visit worth staying put forever, so a new node does not first try
            # each action once (those forced tries would dominate UCT's mean returns).
            v0 = self.model.stay_forever(belief.particles)
            planner = pomdp_py.POMCP(
                max_depth=p.max_depth, discount_factor=p.discount, num_sims=p.num_sims,
                exploration_const=p.exploration_const, rollout_policy=self._policy,
                num_visits_init=PRIOR_VISITS, value_init=v0)
            planner.plan(agent)
            root = tuple((a, int(node.num_visits), float(node.value))
                         for a, node in agent.tree.children.items())
        finally:
            random.setstate(saved)
        # The best action simulated at least once (pomdp-py's argmax would also rank the
        # prior's untried ones), ties to the first (the tree's action order). With one
        # simulation (it only creates the root) nothing is: stay, no question.
        visited = [x for x in root if x[1] > PRIOR_VISITS]
        best = max(visited, key=lambda x: x[2])[0] if visited else self.model.stay[cop]
        return PomcpPlan(best, root)

    # -- the Agent protocol ---------------------------------------------------------------------
    def decide(self, belief: GaussianMixture, cop_pose: Pose2D) -> AgentDecision:
        t0 = time.perf_counter()
        here = (cop_pose.x_m, cop_pose.y_m)
        room = self.cop_room(cop_pose)
        plan = self.plan(exact_mass(belief, self.world), room)
        self.step += 1
        self.last_plan = plan
        a = plan.action
        target = self.model.rooms[a.target]
        mode = ("search" if target == room else "move", target)
        if mode != self._mode:
            self._mode = mode
            if mode[0] == "search":
                sweep = self._sweeps[target]
                nearest = min(range(len(sweep)), key=lambda i: math.dist(here, sweep[i]))
                self._follow.reset(sweep, nearest)
            else:
                self._follow.reset([self.world.room(target).centroid_xy])
        path = self._follow.path(self.world, here)
        decision = AgentDecision(path, self._questions(plan), target)
        self.decide_seconds.append(time.perf_counter() - t0)
        return decision

    def _questions(self, plan: PomcpPlan) -> tuple[Statement, ...]:
        """Rooms asked about by the visited root actions with the chosen target, best Q
        first (the chosen action's question leads when it asks one)."""
        chosen = plan.action
        ranked = sorted(
            (x for x in plan.root if x[1] > PRIOR_VISITS and x[0].target == chosen.target),
            key=lambda x: (x[0] is not chosen, -x[2]))
        asks = dict.fromkeys(x[0].ask for x in ranked if x[0].ask >= 0)
        return tuple(make_statement(self.world, True, "inside", self.model.rooms[q],
                                    StatementSource.PULL) for q in asks)


# ---------------------------------------------------------------------------- calibration


def _timing_hierarchy(world: Map, policy_file: Path | None) -> Any:
    """The solved hierarchy for ``world``; a file solved by older solver code (stale for
    ``cnr solve``, which refuses it) still serves to time ``decide``, whose code is today's:
    the map and parameter checks of ``PolicySet.from_dict`` still apply."""
    from policies.planning.policy_store import PolicySet
    from policies.planning.room_policy import StalePolicyError
    from server.policy_file import default_policy_path, load_policy_set, read_policy_file

    path = policy_file or default_policy_path(world)
    try:
        return load_policy_set(path, world).hierarchy(world)
    except StalePolicyError:
        return PolicySet.from_dict(read_policy_file(path), world).hierarchy(world)


def calibrate_num_sims(world: Map | None = None, target_ms: float | None = None,
                       policy_file: Path | None = None,
                       grid: Sequence[int] = (1, 4, 8, 16, 32, 64, 128),
                       n_samples: int = 100, seed: int = 0) -> dict[str, Any]:
    """The simulations per decision whose median ``PomcpAgent.decide`` wall time equals the
    median ``HierarchicalPolicy.decide`` time on this machine.

    The samples are ``cnr.bench.hierarchy.bench_hierarchy``'s: 20-mixand robber beliefs
    (``sample_belief``) and a cop pose (``sample_pose``) in the belief's likeliest room on
    even samples, a random room on odd ones. Each sample is decided by the hierarchy (the
    solved ``policy_file``, default the ``cnr solve`` cache; skipped when ``target_ms`` gives
    its median instead) and by a POMCP agent at every budget of ``grid``, interleaved, so a
    change of the machine's load hits both alike. POMCP's medians (made non-decreasing) are
    interpolated linearly in the budget; beyond the grid the answer is its first or last
    point. Both times include the belief's room masses."""
    from cnr.bench.hierarchy import sample_belief, sample_pose
    from maps import bundled_map_path
    from maps.loader import load_map

    world = world or load_map(bundled_map_path("mapA"))
    rooms = world.room_names()
    policy: Any = None
    if target_ms is None:
        policy = _timing_hierarchy(world, policy_file)
    sims = sorted(int(n) for n in grid)
    agents = [PomcpAgent(world, num_sims=n, seed=seed) for n in sims]
    rng = np.random.default_rng(seed)
    h_times: list[float] = []
    p_times: list[list[float]] = [[] for _ in sims]
    for i in range(n_samples):
        b = sample_belief(world, 20, rng)
        if i % 2 == 0:
            room = rooms[int(np.argmax(list(exact_mass(b, world).values())))]
        else:
            room = rooms[int(rng.integers(len(rooms)))]
        pose = sample_pose(world, room, rng)
        if policy is not None:
            t0 = time.perf_counter()
            policy.decide(b, pose, 3)
            h_times.append(time.perf_counter() - t0)
        for agent, ts in zip(agents, p_times, strict=True):
            t0 = time.perf_counter()
            agent.decide(b, Pose2D(*pose))
            ts.append(time.perf_counter() - t0)
    target = float(target_ms) if target_ms is not None else 1e3 * statistics.median(h_times)
    medians = np.maximum.accumulate([1e3 * statistics.median(ts) for ts in p_times])
    n_sims = max(1, round(float(np.interp(target, medians, np.asarray(sims, float)))))
    return {"hierarchy_median_ms": target, "grid": sims,
            "pomcp_median_ms": [round(float(m), 4) for m in medians], "num_sims": n_sims,
            "num_sims_100x": 100 * n_sims, "n_samples": n_samples}
