"""``cnr bench generalize``: the hierarchy and its baselines on a family of buildings.

Per map: solve its policies (cached in the ``cnr solve`` cache, so a second run resumes;
refused and solved again when the map, parameters or solver code changed), run the four
input conditions with the hierarchy and every baseline under "both" (the experiment's grid,
paired by (start room, seed)), and keep ``runs.csv``, ``summary.json`` and the belief's
top-room reliability in ``OUT/<map>/``; a map whose folder holds results for the same
settings and policy is not run again. Then pool the paired differences over maps (every map
contributes the same number of pairs) and draw a forest plot of them.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cnr.experiment.agents import PolicyFileLoader
from cnr.experiment.episode import EpisodeResult
from cnr.experiment.names import BASELINES, CONDITIONS, HIERARCHY
from cnr.experiment.runner import BOOTSTRAP_SEED, bootstrap_ci, run_experiment
from maps.model import Map
from server.policy_file import (
    default_policy_path,
    load_policy_set,
    module_digests,
    write_policy_set,
)

#: The pooled comparisons the issue names, besides "hierarchy:both - <baseline>" for each one.
CONDITION_PAIRS = (("both", "push_only"), ("both", "pull_only"), ("pull_only", "no_human"),
                   ("pull_only", "push_only"), ("push_only", "no_human"))
#: Stated-probability bins of the reliability table, and the least samples a bin needs to
#: count toward the largest gap.
RELIABILITY_BINS = np.linspace(0.0, 1.0, 11)
MIN_BIN_SAMPLES = 100
#: The entry points of one experiment run, for :func:`experiment_code_digest`.
EXPERIMENT_ROOTS = ("cnr.experiment.runner", "cnr.experiment.agents")

Progress = Callable[[str, int, int], None]


@dataclass(frozen=True, slots=True)
class SolveSettings:
    """The room and upper solves' settings (defaults: ``cnr solve``'s)."""

    n_beliefs: int = 80
    max_iterations: int = 30
    tol: float = 0.05
    upper_n_beliefs: int = 200
    upper_max_iterations: int = 300
    seed: int = 0


@dataclass(frozen=True, slots=True)
class GeneralizeSettings:
    seeds: int = 30
    max_start_rooms: int = 3
    baselines: tuple[str, ...] = BASELINES
    conditions: tuple[str, ...] = CONDITIONS
    max_steps: int = 300
    workers: int = 2
    solve: SolveSettings = field(default_factory=SolveSettings)


def ensure_policies(world: Map, cache_dir: Path, solve: SolveSettings, workers: int,
                    progress: Progress | None = None) -> tuple[Path, dict[str, Any]]:
    """The map's current policy file (solved now if missing or stale) and its solve record:
    wall seconds, seconds, iterations and the last value change (residual) per room."""
    from policies.planning.policy_store import StalePolicyError
    from policies.planning.solve_map import solve_policies
    from server.policy_file import PolicyFileError

    path = default_policy_path(world, cache_dir)
    record_path = path.with_name(f"{world.name}.solve.json")
    try:
        policy = load_policy_set(path, world)
        record = json.loads(record_path.read_text()) if record_path.is_file() else {}
        # SolveSettings' fields are the keys solve_policies records in the set's info.
        if record and all(policy.info.get(k) == v for k, v in asdict(solve).items()):
            return path, record
    except (StalePolicyError, PolicyFileError):
        pass
    report = None if progress is None else (lambda task, d, t: progress(world.name, d, t))
    policy, stats = solve_policies(
        world, seed=solve.seed, n_beliefs=solve.n_beliefs, max_iterations=solve.max_iterations,
        tol=solve.tol, workers=workers, upper_n_beliefs=solve.upper_n_beliefs,
        upper_max_iterations=solve.upper_max_iterations, progress=report)
    write_policy_set(path, policy)
    record = {
        "wall_seconds": stats["wall_seconds"], "upper_seconds": stats["upper_seconds"],
        "rooms": {r: {"seconds": s["seconds"], "iterations": s["iterations"],
                      "converged": s["converged"],
                      "residual": policy.room_policies[r].info.get("max_value_change")}
                  for r, s in stats["rooms"].items()},
    }
    record_path.write_text(json.dumps(record, indent=2) + "\n")
    return path, record


def reliability(samples: Sequence[tuple[float, bool]]) -> dict[str, Any]:
    """How often the belief's top room holds the robber, against its stated probability:
    per bin of stated probability, and the largest gap over bins with enough samples."""
    if not samples:
        return {"samples": 0, "mean_stated": None, "hit_rate": None, "max_bin_gap": None,
                "bins": []}
    p = np.array([s[0] for s in samples])
    hit = np.array([s[1] for s in samples], dtype=float)
    idx = np.clip(np.digitize(p, RELIABILITY_BINS) - 1, 0, len(RELIABILITY_BINS) - 2)
    bins, gaps = [], []
    for b in range(len(RELIABILITY_BINS) - 1):
        sel = idx == b
        if not sel.any():
            continue
        stated, rate = float(p[sel].mean()), float(hit[sel].mean())
        bins.append({"lo": float(RELIABILITY_BINS[b]), "hi": float(RELIABILITY_BINS[b + 1]),
                     "samples": int(sel.sum()), "mean_stated": stated, "hit_rate": rate})
        if sel.sum() >= MIN_BIN_SAMPLES:
            gaps.append(abs(rate - stated))
    return {"samples": len(samples), "mean_stated": float(p.mean()),
            "hit_rate": float(hit.mean()), "max_bin_gap": max(gaps) if gaps else None,
            "bins": bins}


def _read_runs(path: Path) -> dict[tuple[str, str], dict[tuple[str, int], int]]:
    """runs.csv as ``{(policy, condition): {(start room, seed): steps}}``."""
    out: dict[tuple[str, str], dict[tuple[str, int], int]] = {}
    with path.open(newline="") as fh:
        for row in csv.DictReader(fh):
            cell = out.setdefault((row["policy"], row["condition"]), {})
            cell[(row["start_room"], int(row["seed"]))] = int(row["steps"])
    return out


def _pair_keys(baselines: Sequence[str]) -> list[tuple[str, tuple[str, str], tuple[str, str]]]:
    """(label, cell a, cell b) of every paired difference ``steps(a) - steps(b)``."""
    keys = [(f"{a} - {b}", (HIERARCHY, a), (HIERARCHY, b)) for a, b in CONDITION_PAIRS]
    keys += [(f"{HIERARCHY}:both - {b}", (HIERARCHY, "both"), (b, "both")) for b in baselines]
    return keys


def _differences(runs: dict[tuple[str, str], dict[tuple[str, int], int]], a: tuple[str, str],
                 b: tuple[str, str]) -> list[int]:
    ra, rb = runs.get(a, {}), runs.get(b, {})
    return [ra[k] - rb[k] for k in sorted(ra) if k in rb]


def _paired(d: Sequence[int], rng: np.random.Generator) -> dict[str, Any]:
    return {"mean_diff_steps": float(np.mean(d)) if d else float("nan"),
            "ci95": bootstrap_ci(d, rng), "pairs": len(d)}


def experiment_code_digest() -> dict[str, str]:
    """Digests of every module a run executes (simulator, agents, hierarchy, fusion): a
    decision-code change makes a map's saved results stale even when its policy is not."""
    return module_digests(EXPERIMENT_ROOTS, packages=("cnr", "policies", "maps", "robot_agent"))


def run_map(world: Map, settings: GeneralizeSettings, out_dir: Path, cache_dir: Path,
            progress: Progress | None = None) -> dict[str, Any]:
    """Solve (or reuse) and run one map; its figures (also in ``out_dir/<map>/map.json``)."""
    from cnr.experiment.cli import default_start_rooms
    from cnr.experiment.episode import EpisodeParams

    t0 = time.perf_counter()
    policy_path, solve_record = ensure_policies(world, cache_dir, settings.solve,
                                                settings.workers, progress)
    # As JSON reads it back (tuples become lists), so an unchanged map compares equal;
    # workers are left out: results do not depend on them.
    same = {k: v for k, v in asdict(settings).items() if k != "workers"}
    key = json.loads(json.dumps({"settings": same, "map_digest": world.digest,
                                 "policy": solve_record.get("rooms", {}),
                                 "code": experiment_code_digest()}))
    folder = out_dir / world.name
    done = folder / "map.json"
    if done.is_file():
        old = json.loads(done.read_text())
        if old.get("key") == key:
            return dict(old["figures"])
    start_rooms = default_start_rooms(world)[: settings.max_start_rooms]
    n_runs = (len(settings.conditions) + len(settings.baselines)) * len(start_rooms) * \
        settings.seeds

    def step(d: int, total: int) -> None:
        if progress is not None:
            progress(f"{world.name} runs", d, total)

    result = run_experiment(
        world, settings.seeds, start_rooms, settings.conditions, settings.baselines,
        settings.workers, folder, step, params=EpisodeParams(max_steps=settings.max_steps,
                                                             record_trace=False),
        policy_loader=PolicyFileLoader(str(policy_path)), plots=False, real_logs=False)
    summary = result.summary
    figures = {
        "rooms": len(world.rooms),
        "cycles": len({frozenset(d.rooms) for d in world.doors}) - len(world.rooms) + 1,
        "start_rooms": start_rooms,
        "conditions": summary["conditions"],
        "baselines": summary["baselines"],
        "paired": map_paired(_read_runs(folder / "runs.csv"), settings.baselines),
        "reliability": _reliability_by_cell(result.runs),
        "solve_seconds": solve_record.get("wall_seconds"),
        "solve": solve_record,
        "runs": n_runs,
        "run_seconds": time.perf_counter() - t0,
    }
    done.write_text(json.dumps({"key": key, "figures": figures}, indent=2) + "\n")
    return figures


def _reliability_by_cell(runs: Sequence[EpisodeResult]) -> dict[str, Any]:
    cells: dict[str, list[tuple[float, bool]]] = {}
    for r in runs:
        name = r.condition if r.policy == HIERARCHY else f"{r.policy}:{r.condition}"
        cells.setdefault(name, []).extend(r.top_room)
    return {c: reliability(s) for c, s in cells.items()}


def map_paired(runs: dict[tuple[str, str], dict[tuple[str, int], int]],
               baselines: Sequence[str]) -> dict[str, Any]:
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    return {label: _paired(_differences(runs, a, b), rng)
            for label, a, b in _pair_keys(baselines)}


def pooled(out_dir: Path, names: Sequence[str], baselines: Sequence[str]) -> dict[str, Any]:
    """Paired differences over all maps' pairs (each map gives the same number of pairs)."""
    rng = np.random.default_rng(BOOTSTRAP_SEED + 1)
    all_runs = [_read_runs(out_dir / n / "runs.csv") for n in names]
    paired = {}
    for label, a, b in _pair_keys(baselines):
        d = [x for runs in all_runs for x in _differences(runs, a, b)]
        paired[label] = _paired(d, rng)
    return {"paired": paired, "maps": list(names)}


def run_generalize(worlds: Sequence[Map], settings: GeneralizeSettings, out_dir: Path,
                   cache_dir: Path, progress: Progress | None = None) -> dict[str, Any]:
    """Every map, then the pooled figures; written to ``out_dir/generalize.json``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    maps = {w.name: run_map(w, settings, out_dir, cache_dir, progress) for w in worlds}
    figures = {
        "settings": asdict(settings),
        "maps": maps,
        "pooled": pooled(out_dir, list(maps), settings.baselines),
        "solve_seconds": {n: m["solve_seconds"] for n, m in maps.items()},
    }
    (out_dir / "generalize.json").write_text(json.dumps(figures, indent=2) + "\n")
    return figures


def plot_forest(figures: dict[str, Any], path: Path) -> Path:
    """Per-map and pooled paired differences with their 95 % intervals, one panel a pair."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cnr.experiment.plots import save_figure

    labels = list(figures["pooled"]["paired"])
    names = list(figures["maps"])
    ncols = min(5, len(labels))
    nrows = -(-len(labels) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.2 * ncols, nrows * (0.3 * len(names) + 1.8)),
                             sharey=True, squeeze=False)
    rows = [*names, "pooled"]
    for ax in axes.ravel()[len(labels):]:
        ax.set_visible(False)
    for ax, label in zip(axes.ravel(), labels, strict=False):
        for i, name in enumerate(rows):
            p = (figures["pooled"]["paired"] if name == "pooled"
                 else figures["maps"][name]["paired"])[label]
            lo, hi = p["ci95"]
            y = len(rows) - 1 - i
            colour = "black" if name == "pooled" else ("tab:green" if hi < 0 else
                                                        "tab:red" if lo > 0 else "tab:gray")
            ax.plot([lo, hi], [y, y], color=colour, lw=2 if name == "pooled" else 1)
            ax.plot(p["mean_diff_steps"], y, "D" if name == "pooled" else "o", color=colour)
        ax.axvline(0.0, color="k", lw=0.5, ls="--")
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("steps (a - b)")
    for row in axes:
        row[0].set_yticks(range(len(rows)), list(reversed(rows)))
    fig.suptitle("Paired differences in steps to capture, 95 % CI (green: a faster, red: b)")
    fig.tight_layout()
    return save_figure(fig, path)
