"""Replay a logged experiment through the fusion and score it against the true track."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from statistics import median
from typing import Any

import numpy as np

from cnr.replay_log import ReplayLog
from maps.model import Map
from policies.belief.codebook import Codebook, CodebookError, Statement, parse_statement
from policies.belief.filter_step import StepInput, fusion_step, initial_belief
from policies.belief.params import FusionParams
from policies.belief.room_probability import exact_mass, hard_assignment, total_variation
from policies.belief.scoring import Score, score, summarize
from policies.mixtures.gaussian import GaussianMixture, moments


@dataclass(frozen=True, slots=True)
class StepRecord:
    """What one replayed step produced, for tables and plots."""

    index: int
    truth_xy: tuple[float, float] | None
    mean_xy: tuple[float, float]
    cov: tuple[tuple[float, float], tuple[float, float]]
    authors_mean_xy: tuple[float, float] | None
    statements: tuple[Statement, ...]
    step_ms: float


@dataclass
class ReplayResult:
    log: ReplayLog
    ours: list[Score] = field(default_factory=list)
    authors: list[Score] = field(default_factory=list)
    records: list[StepRecord] = field(default_factory=list)
    step_ms: list[float] = field(default_factory=list)
    room_tv: list[float] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    belief: GaussianMixture | None = None

    def as_dict(self) -> dict[str, Any]:
        ours = summarize(self.ours)
        theirs = summarize(self.authors)
        out: dict[str, Any] = {
            "log": self.log.path,
            "condition": self.log.condition,
            "mean_error_m": ours.mean_error_m,
            "coverage_2sigma": ours.coverage_2sigma,
            "mean_log_density": ours.mean_log_density,
            "step_ms_median": median(self.step_ms) if self.step_ms else float("nan"),
            "steps_scored": ours.steps,
            "steps_total": len(self.log.steps),
            "statements_fused": sum(len(r.statements) for r in self.records),
            "statements_skipped": len(self.skipped),
            "room_prob_tv_hard_vs_exact": (
                float(np.mean(self.room_tv)) if self.room_tv else float("nan")
            ),
            "authors": {
                "mean_error_m": theirs.mean_error_m,
                "coverage_2sigma": theirs.coverage_2sigma,
                "mean_log_density": theirs.mean_log_density,
            },
        }
        return out


def step_inputs(log: ReplayLog, world: Map) -> tuple[list[StepInput], list[str]]:
    """The fusion inputs of every step, and the statements that could not be parsed.

    The viewcone reports no detection, except on the last step: a run ends with the capture,
    which is a detection the human confirmed.
    """
    inputs: list[StepInput] = []
    skipped: list[str] = []
    last = len(log.steps) - 1
    for i, step in enumerate(log.steps):
        statements: list[Statement] = []
        for text in step.observations:
            try:
                statements.append(parse_statement(text, world))
            except CodebookError as err:
                skipped.append(f"step {step.index}: {err}")
        inputs.append(StepInput(step.cop_pose, statements, step.detected or i == last))
    return inputs, skipped


def replay(log: ReplayLog, world: Map, params: FusionParams | None = None) -> ReplayResult:
    """Run the fusion over every step of ``log``.

    Each step: predict with the robber's random walk, apply the viewcone from the logged cop
    pose (see :func:`step_inputs`), fuse the step's statements, reduce. A step whose cop pose
    is missing skips the viewcone and cop-relative statements (their pose is unknown). Only
    steps with both a true pose and a logged authors' belief are scored, for both beliefs.
    """
    params = params or FusionParams()
    codebook = Codebook(world, params)
    belief = initial_belief(world, params.initial_mixands)
    result = ReplayResult(log)
    inputs, result.skipped = step_inputs(log, world)
    for step, step_in in zip(log.steps, inputs, strict=True):
        t0 = time.perf_counter()
        out = fusion_step(belief, step_in, codebook)
        step_ms = (time.perf_counter() - t0) * 1e3
        belief = out.belief
        result.skipped.extend(f"step {step.index}: {s}" for s in out.skipped)
        result.step_ms.append(step_ms)
        mean, cov = moments(belief)
        truth = step.robber_pose
        authors_mean = None
        if step.authors_belief is not None:
            am, _ = moments(step.authors_belief)
            authors_mean = (float(am[0]), float(am[1]))
        if truth is not None and step.authors_belief is not None:
            result.ours.append(score(belief, truth[:2]))
            result.authors.append(score(step.authors_belief, truth[:2]))
        hard, exact = hard_assignment(belief, world), exact_mass(belief, world)
        result.room_tv.append(total_variation(hard, exact))
        result.records.append(
            StepRecord(
                index=step.index,
                truth_xy=None if truth is None else (truth[0], truth[1]),
                mean_xy=(float(mean[0]), float(mean[1])),
                cov=((float(cov[0, 0]), float(cov[0, 1])), (float(cov[1, 0]), float(cov[1, 1]))),
                authors_mean_xy=authors_mean,
                statements=tuple(step_in.statements),
                step_ms=step_ms,
            )
        )
    result.belief = belief
    return result


def aggregate(results: list[ReplayResult]) -> dict[str, Any]:
    """Averages over several logs (each log weighs the same, as in the issue's goals)."""
    per = [r.as_dict() for r in results]

    def mean_of(key: str, sub: str | None = None) -> float:
        vals = [(p[sub][key] if sub else p[key]) for p in per]
        return float(np.nanmean(vals))

    return {
        "logs": len(per),
        "mean_error_m": mean_of("mean_error_m"),
        "coverage_2sigma": mean_of("coverage_2sigma"),
        "mean_log_density": mean_of("mean_log_density"),
        "step_ms_median": float(median(ms for r in results for ms in r.step_ms)),
        "room_prob_tv_hard_vs_exact": mean_of("room_prob_tv_hard_vs_exact"),
        "authors": {
            "mean_error_m": mean_of("mean_error_m", "authors"),
            "coverage_2sigma": mean_of("coverage_2sigma", "authors"),
            "mean_log_density": mean_of("mean_log_density", "authors"),
        },
        "per_log": per,
    }
