"""How fast robot pull can get: pull-only runs with better questions and a better operator,
against push-only runs of the same seeds (``cnr bench pull-ceiling``).

The paper found robot pull faster than human push; with the operator calibrated to the mapA
logs (``cnr bench sim-calibration``) our pull-only runs are not. This separates the two things
that could be short: the robot's questions and the operator's answers.

- ``oracle_questions``: "is it in <the robber's true room>?" goes first whenever a question
  slot is free, with no cooldown (``EpisodeParams.oracle_room_question``): the best question,
  with as many answers as the agent's own questions get;
- ``perfect_operator``: an operator who never slips (``p_correct = 1``, ``p_push_wrong = 0``),
  for push only as well, to compare like with like. They still report what the cameras show:
  a robber in a corner no camera sees is "not there", and what no camera can tell is guessed;
- ``fast_answers``: answers come twice as fast (``answer_delay_s`` halved);
- ``ceiling``: all three at once.

A variant's ``accuracy`` sets the operator's reliability in answers and pushes alike
(``cnr bench pull-accuracy``, :mod:`cnr.experiment.accuracy_sweep`).

Every variant runs the same (start room, seed) grid with the same random streams, so the
differences in ``paired`` (:data:`PAIRS`) are paired ones.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from cnr.experiment.episode import EpisodeParams, EpisodeResult
from cnr.experiment.names import HIERARCHY
from cnr.experiment.runner import (
    BOOTSTRAP_SEED,
    cell_figures,
    paired_difference,
    run_experiment,
)
from maps.model import Map


@dataclass(frozen=True, slots=True)
class Variant:
    name: str
    condition: str
    oracle_questions: bool = False
    perfect_operator: bool = False
    fast_answers: bool = False
    # The operator right this often in answers and in pushes alike (perfect_operator: 1).
    accuracy: float | None = None

    def params(self, base: EpisodeParams) -> EpisodeParams:
        human = base.human
        accuracy = 1.0 if self.perfect_operator else self.accuracy
        if accuracy is not None:
            human = replace(human, p_correct=accuracy, p_push_wrong=1.0 - accuracy)
        if self.fast_answers:
            human = replace(human, answer_delay_s=human.answer_delay_s / 2.0)
        return replace(base, human=human, oracle_room_question=self.oracle_questions)


VARIANTS: tuple[Variant, ...] = (
    Variant("push_only", "push_only"),
    Variant("push_only_perfect_operator", "push_only", perfect_operator=True),
    Variant("pull_only", "pull_only"),
    Variant("pull_only_oracle_questions", "pull_only", oracle_questions=True),
    Variant("pull_only_perfect_operator", "pull_only", perfect_operator=True),
    Variant("pull_only_fast_answers", "pull_only", fast_answers=True),
    Variant("pull_only_ceiling", "pull_only", oracle_questions=True, perfect_operator=True,
            fast_answers=True),
)


#: (variant, reference): each pull variant against push only with the logs' operator, and the
#: perfect operator's pull against the same operator's push.
PAIRS: tuple[tuple[str, str], ...] = (
    *((v.name, "push_only") for v in VARIANTS if v.condition == "pull_only"),
    ("pull_only_perfect_operator", "push_only_perfect_operator"),
    ("pull_only_ceiling", "push_only_perfect_operator"),
)


def _figures(runs: Sequence[EpisodeResult], rng: np.random.Generator) -> dict[str, Any]:
    """The experiment's figures of a cell, and the answers the operator gave per step."""
    total = sum(r.steps for r in runs)
    return {**cell_figures(runs, rng),
            "answers_per_step": sum(r.answers for r in runs) / total if total else None}


def run_pull_ceiling(world: Map, start_rooms: Sequence[str], seeds: int,
                     policy_loader: Callable[[Map], Any] | None, workers: int = 2,
                     progress: Callable[[int, int], None] | None = None,
                     base: EpisodeParams | None = None, policy: str = HIERARCHY,
                     variants: Sequence[Variant] = VARIANTS) -> dict[str, Any]:
    """Each variant's steps to capture, and the paired differences of :data:`PAIRS` that
    ``variants`` allow (negative: the first is faster)."""
    base = base if base is not None else EpisodeParams()
    base = replace(base, record_trace=False)
    per_variant = seeds * len(start_rooms)
    total = per_variant * len(variants)
    results: dict[str, tuple[EpisodeResult, ...]] = {}
    for k, v in enumerate(variants):
        def step(done: int, _total: int, offset: int = k * per_variant) -> None:
            if progress is not None:
                progress(offset + done, total)

        results[v.name] = run_experiment(
            world, seeds, start_rooms, [v.condition], [], workers, None, step,
            params=v.params(base), policy_loader=policy_loader, condition_policy=policy,
            plots=False, real_logs=False).runs
    def rng(label: str) -> np.random.Generator:
        # One stream per figure: an interval does not depend on which others were computed.
        return np.random.default_rng([BOOTSTRAP_SEED, *label.encode()])

    return {"map": world.name, "start_rooms": list(start_rooms), "seeds": seeds,
            "policy": policy,
            "variants": {name: _figures(runs, rng(name)) for name, runs in results.items()},
            "paired": {f"{a} - {b}": paired_difference(results[a], results[b], rng(f"{a}-{b}"))
                       for a, b in PAIRS if a in results and b in results}}


__all__ = ["PAIRS", "VARIANTS", "Variant", "run_pull_ceiling"]
