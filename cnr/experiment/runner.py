"""Run the experiment's grid (policy x condition x start room x seed) in a process pool and
write ``runs.csv`` and ``summary.json``.

Every run's random streams come from ``np.random.SeedSequence(entropy, spawn_key=(seed,
start_index, k))``: the same robber start and walk for a (seed, start room) under every
condition and policy (common random numbers, so the comparisons are paired), and results do
not depend on the number of workers or the order runs finish in.
"""

from __future__ import annotations

import csv
import json
import multiprocessing as mp
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from cnr.experiment.agents import DESCRIPTIONS, make_agent
from cnr.experiment.episode import CONDITION_PAIRS, EpisodeParams, EpisodeResult, run_episode
from cnr.experiment.log_contrast import bundled_contrast
from cnr.experiment.names import BASELINES, CONDITIONS, HIERARCHY
from maps.model import Map

Progress = Callable[[int, int], None]
#: Bootstrap resamples for the 95% intervals, and the fixed seed that makes them reproducible.
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 20_170_601
CI_METHOD = (f"percentile bootstrap of the mean, {BOOTSTRAP_RESAMPLES} resamples; uncaptured "
             "runs count as max_steps (so means are lower bounds when capture_rate < 1)")
#: Runs whose per-step trace (truth, belief moments) is kept for the plots' example runs.
TRACE_SEEDS = tuple(range(5))
CSV_FIELDS = ("map", "policy", "condition", "start_room", "seed", "steps", "captured",
              "questions_asked", "answers", "pushes", "statements")


@dataclass(frozen=True, slots=True)
class RunSpec:
    index: int
    policy: str
    condition: str
    start_room: str
    start_index: int
    seed: int


@dataclass(frozen=True, slots=True)
class ExperimentResult:
    runs: tuple[EpisodeResult, ...]
    summary: dict[str, Any]
    out_dir: Path | None


def plan_runs(world: Map, seeds: int, start_rooms: Sequence[str], conditions: Sequence[str],
              baselines: Sequence[str], condition_policy: str = HIERARCHY,
              baseline_condition: str = "both") -> list[RunSpec]:
    """The grid: ``condition_policy`` under each condition, each baseline under
    ``baseline_condition``; checks every parameter and says which one is wrong."""
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds <= 0:
        raise ValueError(f"seeds must be a positive integer, got {seeds!r}")
    rooms = world.room_names()
    if not start_rooms:
        raise ValueError("start_rooms must name at least one room")
    for r in start_rooms:
        if r not in rooms:
            raise ValueError(f"unknown start room {r!r} on map {world.name!r}; rooms: "
                             f"{', '.join(rooms)}")
    for c in (*conditions, baseline_condition):
        if c not in CONDITIONS:
            raise ValueError(f"unknown condition {c!r}; known: {', '.join(CONDITIONS)}")
    for b in baselines:
        if b not in BASELINES:
            raise ValueError(f"unknown baseline {b!r}; known: {', '.join(BASELINES)}")
    if not conditions and not baselines:
        raise ValueError("nothing to run: no conditions and no baselines")
    cells = [(condition_policy, c) for c in conditions] + [(b, baseline_condition)
                                                           for b in baselines]
    specs: list[RunSpec] = []
    for policy, condition in cells:
        for i, room in enumerate(start_rooms):
            for seed in range(seeds):
                specs.append(RunSpec(len(specs), policy, condition, room, i, seed))
    return specs


# ---------------------------------------------------------------------------- workers

_WORKER: dict[str, Any] = {}


def _init_worker(world: Map, params: EpisodeParams, entropy: int,
                 policy_loader: Callable[[Map], Any] | None) -> None:
    _WORKER.update(world=world, params=params, entropy=entropy, loader=policy_loader,
                   hierarchy=None)


def _hierarchy() -> Any:
    if _WORKER["hierarchy"] is None and _WORKER["loader"] is not None:
        _WORKER["hierarchy"] = _WORKER["loader"](_WORKER["world"])
    return _WORKER["hierarchy"]


def _run_one(spec: RunSpec) -> tuple[int, EpisodeResult]:
    world, params = _WORKER["world"], _WORKER["params"]
    needs = spec.policy in (HIERARCHY, "never_ask")
    agent = make_agent(spec.policy, world, _hierarchy() if needs else None, spec.seed)
    if spec.seed not in TRACE_SEEDS:
        params = _replace_trace(params)
    result = run_episode(world, agent, spec.condition, spec.start_room, spec.seed, params,
                         _WORKER["entropy"], spec.start_index)
    return spec.index, result


def _replace_trace(params: EpisodeParams) -> EpisodeParams:
    from dataclasses import replace

    return replace(params, record_trace=False)


def execute(world: Map, specs: Sequence[RunSpec], params: EpisodeParams, entropy: int,
            workers: int, policy_loader: Callable[[Map], Any] | None = None,
            progress: Progress | None = None) -> list[EpisodeResult]:
    """Run the specs, ``workers`` processes (1: in this process); results in spec order."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    out: list[EpisodeResult | None] = [None] * len(specs)
    done = 0
    if workers == 1:
        _init_worker(world, params, entropy, policy_loader)
        for spec in specs:
            i, r = _run_one(spec)
            out[i - specs[0].index] = r
            done += 1
            if progress:
                progress(done, len(specs))
    else:
        # spawn: a clean interpreter per worker (the caller may run threads, e.g. rich's).
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(workers, ctx, _init_worker,
                                 (world, params, entropy, policy_loader)) as pool:
            futures = [pool.submit(_run_one, s) for s in specs]
            for fut in as_completed(futures):
                i, r = fut.result()
                out[i - specs[0].index] = r
                done += 1
                if progress:
                    progress(done, len(specs))
    return [r for r in out if r is not None]


# ---------------------------------------------------------------------------- statistics


def bootstrap_ci(values: Sequence[float], rng: np.random.Generator,
                 n: int = BOOTSTRAP_RESAMPLES) -> list[float]:
    """Percentile bootstrap (Efron 1979) of the mean, ``scipy.stats.bootstrap``: ``n``
    resamples with replacement drawn from ``rng``, the 2.5% and 97.5% quantiles of their means.

    It replaced a hand-written one (``x[rng.integers(0, len(x), (n, len(x)))].mean(axis=1)``
    and ``np.quantile``), measured on the experiment's own data (the 14 intervals of map A's
    ``summary.json`` at ``--seeds 50`` and ``--seeds 200``: 150 and 600 runs or pairs, 10 000
    resamples): scipy draws the same resamples from the same generator, so the intervals agree
    to the last bit or two (summary.json's endpoints moved by at most 2e-16 of their value,
    runs.csv not at all: it does not depend on the bootstrap) and their Monte Carlo
    spread over seeds is the same (endpoint sd 0.25 and 0.11 steps); it is 3 ms (150) to 11 ms
    (600) slower an interval (~10 against ~8 ms and ~100 against ~90 ms), under 0.2 s of an
    experiment's minutes.
    """
    x = np.asarray(values, dtype=float)
    if len(x) < 2:  # scipy needs two values; one is its own interval, none has none
        v = float(x[0]) if len(x) else float("nan")
        return [v, v]
    ci = stats.bootstrap((x,), np.mean, n_resamples=n, confidence_level=0.95,
                         method="percentile", vectorized=True, rng=rng).confidence_interval
    return [float(ci.low), float(ci.high)]


def cell_figures(results: Sequence[EpisodeResult], rng: np.random.Generator) -> dict[str, Any]:
    steps = [r.steps for r in results]
    return {
        "mean_steps": float(np.mean(steps)) if steps else float("nan"),
        "ci95": bootstrap_ci(steps, rng),
        "capture_rate": float(np.mean([r.captured for r in results])) if results else 0.0,
        "runs": len(results),
        "median_steps": float(np.median(steps)) if steps else float("nan"),
        "questions_asked": float(np.mean([r.questions_asked for r in results])),
        "statements": float(np.mean([len(r.statements) for r in results])),
        "by_start_room": {room: float(np.mean([r.steps for r in results
                                               if r.start_room == room]))
                          for room in dict.fromkeys(r.start_room for r in results)},
    }


def paired_difference(a: Sequence[EpisodeResult], b: Sequence[EpisodeResult],
                      rng: np.random.Generator) -> dict[str, Any]:
    """Mean of ``steps(a) - steps(b)`` over runs sharing (start room, seed), with its CI."""
    kb = {(r.start_room, r.seed): r.steps for r in b}
    d = [r.steps - kb[(r.start_room, r.seed)] for r in a if (r.start_room, r.seed) in kb]
    return {"mean_diff_steps": float(np.mean(d)) if d else float("nan"),
            "ci95": bootstrap_ci(d, rng), "pairs": len(d)}


def summarize(world: Map, results: Sequence[EpisodeResult], condition_policy: str,
              baseline_condition: str, max_steps: int) -> dict[str, Any]:
    """``summary.json``: per condition and per baseline, plus paired differences."""
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    conds = {c: [r for r in results if r.policy == condition_policy and r.condition == c]
             for c in CONDITIONS}
    conds = {c: rs for c, rs in conds.items() if rs}
    bases = {b: [r for r in results if r.policy == b] for b in BASELINES}
    bases = {b: rs for b, rs in bases.items() if rs}
    summary: dict[str, Any] = {
        "map": world.name,
        "policy": condition_policy,
        "baseline_condition": baseline_condition,
        "max_steps": max_steps,
        "ci_method": CI_METHOD,
        "conditions": {c: cell_figures(rs, rng) for c, rs in conds.items()},
        "baselines": {b: cell_figures(rs, rng) for b, rs in bases.items()},
        # What the agents run are (never_ask under "both" is push only by construction).
        "descriptions": {a: DESCRIPTIONS[a] for a in (condition_policy, *bases)
                         if a in DESCRIPTIONS},
    }
    pairs: dict[str, Any] = {}
    for a, b in CONDITION_PAIRS:
        if a in conds and b in conds:
            pairs[f"{a} - {b}"] = paired_difference(conds[a], conds[b], rng)
    ref = conds.get(baseline_condition)
    for b, rs in bases.items():
        if ref is not None:
            key = f"{condition_policy}:{baseline_condition} - {b}"
            pairs[key] = paired_difference(ref, rs, rng)
    summary["paired"] = pairs
    return summary


# ---------------------------------------------------------------------------- output


def write_runs_csv(path: Path, map_name: str, results: Sequence[EpisodeResult]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(CSV_FIELDS)
        for r in results:
            w.writerow([map_name, r.policy, r.condition, r.start_room, r.seed, r.steps,
                        int(r.captured), r.questions_asked, r.answers, r.pushes,
                        len(r.statements)])


def run_experiment(world: Map, seeds: int, start_rooms: Sequence[str],
                   conditions: Sequence[str] = CONDITIONS,
                   baselines: Sequence[str] = BASELINES, workers: int = 2,
                   out_dir: Path | None = None, progress: Progress | None = None, *,
                   params: EpisodeParams | None = None,
                   policy_loader: Callable[[Map], Any] | None = None,
                   condition_policy: str = HIERARCHY, baseline_condition: str = "both",
                   entropy: int = 0, plots: bool = True,
                   real_logs: bool = True) -> ExperimentResult:
    """Run the grid and (with ``out_dir``) write runs.csv, summary.json and the plots.

    ``policy_loader(world)`` builds the HierarchicalPolicy inside each worker (it is needed by
    the ``hierarchy`` and ``never_ask`` agents); ``condition_policy`` is the agent run under
    the conditions (another agent name stands in while no hierarchy is solved).
    ``real_logs``: compare with the real runs bundled for the map (``summary["real_logs"]``,
    :mod:`cnr.experiment.log_contrast`).
    """
    params = params if params is not None else EpisodeParams()
    specs = plan_runs(world, seeds, start_rooms, conditions, baselines, condition_policy,
                      baseline_condition)
    needs = {s.policy for s in specs} & {HIERARCHY, "never_ask"}
    if needs and policy_loader is None:
        raise ValueError(f"agents {sorted(needs)} need a solved hierarchical policy: "
                         "pass policy_loader (the CLI's --policies)")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    results = execute(world, specs, params, entropy, workers, policy_loader, progress)
    summary = summarize(world, results, condition_policy, baseline_condition, params.max_steps)
    # What the runs were made with: the simulated operator, and the diagnostic question oracle.
    summary["human"] = asdict(params.human)
    summary["oracle_room_question"] = params.oracle_room_question
    real = (bundled_contrast(world, [r for r in results if r.policy == condition_policy])
            if real_logs else None)
    if real is not None:
        summary["real_logs"] = real
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        write_runs_csv(out_dir / "runs.csv", world.name, results)
        if plots:
            from cnr.experiment.plots import write_plots

            summary["plots"] = [p.name for p in write_plots(world, results, summary, out_dir)]
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return ExperimentResult(tuple(results), summary, out_dir)
