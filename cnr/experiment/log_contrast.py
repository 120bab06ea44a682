"""The real runs against the simulated ones: would the simulation, run as often as the testbed
was (one run per robber start room), give the logs' condition means and their differences?

The testbed ran each input condition on map A once per start room (library, study, kitchen),
so each of its condition means rests on three runs. For every condition, and every pair of
conditions the experiment compares, this module puts the logs' figure beside the distribution of the
same figure over draws of the simulation's runs that copy the logs' design: for each logged
run, one simulated run of the same condition from the same start room.

- ``logs_mean_quantile``: the share of simulated 3-run means at or below the logs' mean (near
  0 or 1: the simulation rarely gives what the testbed did);
- ``logs_permutation_p``: the exact one-sided permutation p-value of the logs' difference in
  means, in the direction the logs show (the logs' own evidence; with three runs against three
  the smallest possible value is 1/20);
- ``sim_p_as_extreme``: the share of simulated 3-against-3 differences at least as far as the
  logs' in the logs' direction (small: the simulation seldom produces the logs' gap).

Steps to capture are counted as the simulation counts them: the index of the logged step that
ended in the capture (a log's length minus one: its first entry is the start, before any step).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

from cnr.experiment.episode import CONDITION_PAIRS, EpisodeResult
from cnr.replay_log import ReplayLog
from maps.model import Map

#: Monte Carlo draws of the logs' design from the simulated runs: the shares above then have
#: a standard error of at most 0.5 / sqrt(DRAWS) = 0.0035.
DRAWS = 20_000
DRAW_SEED = 20_180_521


@dataclass(frozen=True, slots=True)
class LogRun:
    """One real run: its condition, the robber's start room and its steps to capture."""

    log: str
    condition: str
    start_room: str
    steps: int


def log_runs(logs: Sequence[ReplayLog], world: Map) -> list[LogRun]:
    """The logs as runs; the start room is where the robber's first logged pose lies."""
    runs = []
    for log in logs:
        first = next((s.robber_pose for s in log.steps if s.robber_pose is not None), None)
        room = None if first is None else world.room_at(first[0], first[1])
        if room is None:
            raise ValueError(f"{log.path}: the robber's first pose is in no room of map "
                             f"{world.name!r}")
        runs.append(LogRun(log.path, log.condition, room, len(log.steps) - 1))
    return runs


def design_means(sim: Sequence[EpisodeResult], design: Sequence[str], draws: int,
                 rng: np.random.Generator) -> np.ndarray:
    """Means of ``draws`` draws of one simulated run per start room in ``design`` (with
    replacement within each room: the simulated runs stand for the simulation's distribution)."""
    total = np.zeros(draws)
    for room in design:
        pool = np.array([r.steps for r in sim if r.start_room == room], dtype=float)
        total += pool[rng.integers(0, len(pool), size=draws)]
    return total / len(design)


def permutation_p(a: Sequence[float], b: Sequence[float]) -> float:
    """Exact one-sided permutation p-value of ``mean(a) - mean(b)`` in its observed direction:
    the share of the relabellings of the pooled runs whose difference is at least as far."""
    alternative = "less" if np.mean(a) <= np.mean(b) else "greater"
    res = stats.permutation_test((np.asarray(a, float), np.asarray(b, float)),
                                 lambda x, y, axis: np.mean(x, axis=axis) - np.mean(y, axis=axis),
                                 permutation_type="independent", vectorized=True,
                                 n_resamples=np.inf, alternative=alternative)
    return float(res.pvalue)


def contrast(logs: Sequence[LogRun], sim: Sequence[EpisodeResult], draws: int = DRAWS,
             seed: int = DRAW_SEED) -> dict[str, Any]:
    """The logs' condition means and paired-order differences against the simulation's
    distribution of the same figures under the logs' design (see the module docstring).

    Conditions of ``logs`` that ``sim`` lacks a start room of are left out and named under
    ``skipped``."""
    rng = np.random.default_rng(seed)
    have = {(r.condition, r.start_room) for r in sim}
    by_cond: dict[str, list[LogRun]] = {}
    for r in logs:
        by_cond.setdefault(r.condition, []).append(r)
    skipped = sorted(c for c, rs in by_cond.items()
                     if any((c, r.start_room) not in have for r in rs))
    means: dict[str, np.ndarray] = {}
    conditions: dict[str, Any] = {}
    for cond, rs in by_cond.items():
        if cond in skipped:
            continue
        sims = [r for r in sim if r.condition == cond]
        m = design_means(sims, [r.start_room for r in rs], draws, rng)
        means[cond] = m
        logs_mean = float(np.mean([r.steps for r in rs]))
        lo, hi = np.quantile(m, [0.025, 0.975])
        conditions[cond] = {
            "logs_steps": [r.steps for r in rs],
            "logs_start_rooms": [r.start_room for r in rs],
            "logs_mean": logs_mean,
            "sim_mean": float(np.mean([r.steps for r in sims])),
            "sim_design_range95": [float(lo), float(hi)],
            "logs_mean_quantile": float(np.mean(m <= logs_mean)),
        }
    pairs: dict[str, Any] = {}
    for a, b in CONDITION_PAIRS:
        if a not in means or b not in means:
            continue
        diff = conditions[a]["logs_mean"] - conditions[b]["logs_mean"]
        d = means[a] - means[b]
        pairs[f"{a} - {b}"] = {
            "logs_diff": diff,
            "logs_permutation_p": permutation_p(conditions[a]["logs_steps"],
                                                conditions[b]["logs_steps"]),
            "sim_design_diff_mean": float(np.mean(d)),
            "sim_p_as_extreme": float(np.mean(d <= diff) if diff <= 0 else np.mean(d >= diff)),
        }
    return {"draws": draws, "conditions": conditions, "pairs": pairs, "skipped": skipped}


def bundled_contrast(world: Map, sim: Sequence[EpisodeResult]) -> dict[str, Any] | None:
    """:func:`contrast` against the real runs bundled for ``world`` (None: the testbed did not
    log this map). Logs that do not fit the map are reported under ``error``, not raised: the
    experiment's own results stand without them."""
    from cnr.replay_log import bundled_logs, load_log

    paths = bundled_logs(world.name)
    if not paths:
        return None
    try:
        runs = log_runs([load_log(p) for p in paths], world)
    except (OSError, ValueError) as e:  # ValueError: a LogError, or a pose in no room
        return {"error": str(e)}
    return contrast(runs, sim)
