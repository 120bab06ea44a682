"""How closely the simulated world and operator resemble the testbed, measured on the mapA logs.

The same figures for the real runs (the logs) and for simulated runs of the hierarchical policy:

- ``cop_step_m_median``, ``robber_step_m_median``: distance moved per policy step;
- ``robber_room_changes_per_100_steps``: how often the robber enters another room;
- ``pushes_per_step`` (push-only runs) and ``answers_per_step`` (pull-only runs);
- ``push_gain_nats``, ``answer_gain_nats``: the mean information one statement gives about the
  robber's true room, ``log P(true room | step with it) - log P(true room | step without it)``,
  each statement fused alone into the belief the run had before that step (our fusion for both
  sources, so the two are measured with the same ruler);
- ``pushes_negative``: the share of pushes that say where the robber is not;
- ``pushes_true``, ``answers_true``: the share of statements that hold for the true position
  (``robot_agent.statement_truth``, crisp regions);
- ``answers_true_near_edge``, ``answers_true_far_from_edge``: ``answers_true`` for answers
  given with the robber within ``NEAR_EDGE_M`` of where the answer's truth flips, and further
  (``robot_agent.statement_truth.flip_distance_m``): whether the operator errs where a camera's
  view is ambiguous or anywhere; ``yes_answers_true``: the share of "yes" answers that hold;
- ``robber_room_stay_per_step``, ``capture_per_same_room_step``: the chance per step that the
  robber stays in its room, and the captures per step spent in the robber's room (a run's
  capture over its steps with cop and robber in the same room; every logged run ended in a
  capture): the per-step rates of the upper POMDP's ``p_stay`` and ``p_detect``;
- ``first_positive_push_step_mean`` (push-only runs), ``first_answer_step_mean`` (pull-only
  runs): the policy step of a run's first positive push ("it is in / in front of ...") and of
  its first answer, over the runs that have one: how soon the human first places the robber
  unasked, and how soon they first answer.

A figure with nothing to average is None.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any

import numpy as np

from cnr.experiment.agents import make_agent
from cnr.experiment.episode import Episode, EpisodeParams, EpisodeSeeds
from cnr.experiment.names import HIERARCHY
from cnr.replay import step_inputs
from cnr.replay_log import ReplayLog
from maps.model import Map
from policies.belief.codebook import Codebook, Statement, StatementSource
from policies.belief.filter_step import StepInput, fusion_step, initial_belief
from policies.belief.params import FusionParams
from policies.belief.room_probability import exact_mass
from policies.mixtures.gaussian import GaussianMixture
from robot_agent.statement_truth import flip_distance_m, statement_holds

#: Below this a room's probability counts as this (a log of zero would be -inf).
_MASS_FLOOR = 1e-9
#: An answer counts as given near the edge of its region within this distance [m].
NEAR_EDGE_M = 1.0


def room_gain_nats(belief: GaussianMixture, step: StepInput, statement: Statement,
                   truth_xy: tuple[float, float], world: Map, codebook: Codebook,
                   without: GaussianMixture | None = None) -> float | None:
    """``log P(r* | step + statement) - log P(r* | step)``, r* the room holding ``truth_xy``;
    None when the truth is in no room (a doorway's wall thickness). ``without``: the belief
    after ``step`` without its statements, when the caller has it already."""
    room = world.room_at(float(truth_xy[0]), float(truth_xy[1]))
    if room is None:
        return None
    with_s = fusion_step(belief, StepInput(step.cop_pose, [statement], step.detected), codebook)
    if without is None:
        without = _without_statements(belief, step, codebook)
    p_with = exact_mass(with_s.belief, world)[room]
    p_without = exact_mass(without, world)[room]
    return math.log(max(p_with, _MASS_FLOOR)) - math.log(max(p_without, _MASS_FLOOR))


def _without_statements(belief: GaussianMixture, step: StepInput,
                        codebook: Codebook) -> GaussianMixture:
    return fusion_step(belief, StepInput(step.cop_pose, [], step.detected), codebook).belief


@dataclass
class _Tally:
    """What one source (the logs, or the simulation) produced."""

    cop_steps_m: list[float] = field(default_factory=list)
    robber_steps_m: list[float] = field(default_factory=list)
    room_changes: list[int] = field(default_factory=lambda: [0, 0])  # [changes, steps]
    gains: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    truths: dict[str, list[bool]] = field(default_factory=lambda: defaultdict(list))
    # condition -> [statements of its source, policy steps]
    rates: dict[str, list[int]] = field(default_factory=lambda: defaultdict(lambda: [0, 0]))
    first_steps: dict[str, list[int]] = field(default_factory=lambda: defaultdict(list))
    push_polarity: list[bool] = field(default_factory=list)  # positive?
    same_room: list[int] = field(default_factory=lambda: [0, 0])  # [captures, steps]
    # Each answer: (true?, near the edge of its region?, a "yes"?).
    answer_truths: list[tuple[bool, bool, bool]] = field(default_factory=list)

    def first(self, condition: str, steps: Sequence[tuple[int, str, bool]]) -> None:
        """``steps``: (policy step, source, positive) of a run's statements, in order."""
        if condition == "push_only":
            hit = [k for k, src, pos in steps if src == StatementSource.PUSH.value and pos]
            key = "push"
        elif condition == "pull_only":
            hit = [k for k, src, _ in steps if src == StatementSource.PULL.value]
            key = "answer"
        else:
            return
        if hit:
            self.first_steps[key].append(hit[0])

    def track(self, world: Map, cop_xy: Sequence[tuple[float, float]],
              robber_xy: Sequence[tuple[float, float]]) -> None:
        # A point in no room (a doorway's wall thickness) keeps the last room.
        rooms = [r for r in (world.room_at(float(x), float(y)) for x, y in robber_xy) if r]
        self.room_changes[0] += sum(a != b for a, b in pairwise(rooms))
        self.room_changes[1] += max(len(robber_xy) - 1, 0)
        for pts, out in ((cop_xy, self.cop_steps_m), (robber_xy, self.robber_steps_m)):
            if len(pts) > 1:
                out.extend(np.linalg.norm(np.diff(np.asarray(pts, float), axis=0), axis=1))

    def co_location(self, world: Map,
                    pairs: Sequence[tuple[tuple[float, float], tuple[float, float]]],
                    captured: bool) -> None:
        """``pairs``: (cop xy, robber xy) of a run's steps with both known."""
        self.same_room[0] += int(captured)
        for cop, robber in pairs:
            room = world.room_at(float(robber[0]), float(robber[1]))
            self.same_room[1] += room is not None and room == world.room_at(
                float(cop[0]), float(cop[1]))

    def statements(self, world: Map, codebook: Codebook, belief: GaussianMixture,
                   step: StepInput, truth_xy: tuple[float, float], params: FusionParams) -> None:
        """Value and judge each statement of ``step``, fused alone into ``belief``."""
        if not step.statements:
            return
        without = _without_statements(belief, step, codebook)
        for s in step.statements:
            gain = room_gain_nats(belief, step, s, truth_xy, world, codebook, without)
            if gain is not None:
                self.gains[s.source.value].append(gain)
            if s.source is StatementSource.PUSH:
                self.push_polarity.append(s.positive)
            holds = statement_holds(world, s, truth_xy, step.cop_pose, params)
            self.truths[s.source.value].append(holds)
            if s.source is StatementSource.PULL:
                d = flip_distance_m(world, s, truth_xy, step.cop_pose, params)
                # A fused answer is the question, negated by a "no": "yes" iff positive.
                self.answer_truths.append((holds, d < NEAR_EDGE_M, s.positive))

    def figures(self) -> dict[str, Any]:
        def mean(v: Sequence[float | bool]) -> float | None:
            return float(np.mean(v)) if len(v) else None

        def median(v: Sequence[float]) -> float | None:
            return float(np.median(v)) if len(v) else None

        def rate(condition: str) -> float | None:
            n, steps = self.rates.get(condition, (0, 0))
            return n / steps if steps else None

        push, pull = StatementSource.PUSH.value, StatementSource.PULL.value
        n_changes, n_steps = self.room_changes
        change = n_changes / n_steps if n_steps else None  # the robber's room, per step
        return {
            "cop_step_m_median": median(self.cop_steps_m),
            "robber_step_m_median": median(self.robber_steps_m),
            "robber_room_changes_per_100_steps": None if change is None else 100.0 * change,
            "robber_room_stay_per_step": None if change is None else 1.0 - change,
            "capture_per_same_room_step": (
                self.same_room[0] / self.same_room[1] if self.same_room[1] else None),
            "pushes_per_step": rate("push_only"),
            "answers_per_step": rate("pull_only"),
            "push_gain_nats": mean(self.gains[push]),
            "answer_gain_nats": mean(self.gains[pull]),
            "pushes_negative": (1.0 - float(np.mean(self.push_polarity))
                                if self.push_polarity else None),
            "pushes_true": mean(self.truths[push]),
            "answers_true": mean(self.truths[pull]),
            "answers_true_near_edge": mean([t for t, near, _ in self.answer_truths if near]),
            "answers_true_far_from_edge": mean(
                [t for t, near, _ in self.answer_truths if not near]),
            "yes_answers_true": mean([t for t, _, yes in self.answer_truths if yes]),
            "first_positive_push_step_mean": mean(self.first_steps["push"]),
            "first_answer_step_mean": mean(self.first_steps["answer"]),
            "pushes": len(self.truths[push]),
            "answers": len(self.truths[pull]),
        }


_SOURCE_OF = {"push_only": StatementSource.PUSH, "pull_only": StatementSource.PULL}


def log_figures(logs: Sequence[ReplayLog], world: Map,
                params: FusionParams | None = None) -> dict[str, Any]:
    """The calibration figures of real runs (see the module docstring)."""
    params = params or FusionParams()
    codebook = Codebook(world, params)
    tally = _Tally()
    for log in logs:
        inputs, _ = step_inputs(log, world)
        belief = initial_belief(world, params.initial_mixands)
        tally.track(world, [s.cop_pose[:2] for s in log.steps if s.cop_pose is not None],
                    [s.robber_pose[:2] for s in log.steps if s.robber_pose is not None])
        tally.co_location(world, [(s.cop_pose[:2], s.robber_pose[:2]) for s in log.steps
                                  if s.cop_pose is not None and s.robber_pose is not None], True)
        source = _SOURCE_OF.get(log.condition)
        if source is not None:
            tally.rates[log.condition][1] += len(log.steps)
        said: list[tuple[int, str, bool]] = []
        for k, (step, step_in) in enumerate(zip(log.steps, inputs, strict=True), start=1):
            for s in step_in.statements:
                said.append((k, s.source.value, s.positive))
                if s.source == source:
                    tally.rates[log.condition][0] += 1
            if step.robber_pose is not None and step_in.cop_pose is not None:
                truth = (step.robber_pose[0], step.robber_pose[1])
                tally.statements(world, codebook, belief, step_in, truth, params)
            belief = fusion_step(belief, step_in, codebook).belief
        tally.first(log.condition, said)
    return tally.figures()


class _MeasuredEpisode(Episode):
    """An episode that values each statement it fuses, against the true robber position."""

    tally: _Tally

    def _fuse(self, step: StepInput) -> GaussianMixture:
        self.tally.statements(self.world, self.codebook, self.belief, step,
                              (self.robber.x_m, self.robber.y_m), self.params.fusion)
        return super()._fuse(step)


def sim_figures(world: Map, hierarchy: Any, start_rooms: Sequence[str], seeds: int,
                params: EpisodeParams | None = None, entropy: int = 0,
                progress: Callable[[int, int], None] | None = None,
                policy: str = HIERARCHY) -> dict[str, Any]:
    """The calibration figures of simulated push-only and pull-only runs of ``policy`` (the
    hierarchy, built from ``hierarchy``), ``seeds`` per start room, seeded as ``cnr
    experiment`` seeds them."""
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"seeds must be an integer >= 1, got {seeds!r}")
    params = params or EpisodeParams()
    tally = _Tally()
    total, done = 2 * seeds * len(start_rooms), 0
    for condition, source in _SOURCE_OF.items():
        for i, room in enumerate(start_rooms):
            for seed in range(seeds):
                agent = make_agent(policy, world, hierarchy)
                ep = _MeasuredEpisode(world, agent, condition, room,
                                      EpisodeSeeds.derive(entropy, seed, i), params, seed)
                ep.tally = tally
                result = ep.run()
                tally.track(world, [r.cop_pose[:2] for r in result.trace],
                            [r.robber_xy for r in result.trace])
                tally.co_location(world, [(r.cop_pose[:2], r.robber_xy) for r in result.trace],
                                  result.captured)
                tally.first(condition, [(r.step, r.source, r.positive)
                                        for r in result.statements])
                counted = result.pushes if source == StatementSource.PUSH else result.answers
                tally.rates[condition][0] += counted
                tally.rates[condition][1] += result.steps
                done += 1
                if progress is not None:
                    progress(done, total)
    return tally.figures()
