"""The experiment's PNG figures (matplotlib, Agg backend: no display needed).

- ``steps_to_capture.png``: steps to capture per condition and baseline (the paper's run-time
  figure), each run a dot, the mean with its 95% interval; on a map with real logs, each
  condition's logged mean (a star) beside the simulation's 95% range for a mean of three runs.
- ``belief_track.png``: belief mean +- 2 sigma in x and y against the true robber track for one
  typical start room and seed (see ``_example``) under each condition; statements as
  vertical lines (green positive, red negative), as in the paper's belief summaries.
- ``statement_heatmap.png``: how often each statement was fused, by reference and relation.
- ``paths.png``: cop and robber paths for the same start and seed, without and with the human.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from cnr.experiment.episode import EpisodeResult
from cnr.experiment.names import CONDITIONS
from maps.model import Map

_DPI = 100


def save_figure(fig: Any, path: Path) -> Path:
    """Write ``fig`` as a PNG at the experiment's resolution, and free it."""
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def _example(results: Sequence[EpisodeResult], policy: str) -> dict[str, EpisodeResult]:
    """Per condition, the traced runs of one (start room, seed): the one whose run without
    the human (or under the first condition, without a no-human run) took the median number
    of steps among the traced ones, so the example is typical rather than a lucky early
    capture."""
    traced = [r for r in results if r.policy == policy and r.trace]
    if not traced:
        return {}
    conditions = [r.condition for r in traced]
    pick = "no_human" if "no_human" in conditions else conditions[0]
    ref = sorted((r for r in traced if r.condition == pick),
                 key=lambda r: (r.steps, r.start_room, r.seed))
    key = (ref[len(ref) // 2].start_room, ref[len(ref) // 2].seed)
    return {r.condition: r for r in traced if (r.start_room, r.seed) == key}


def plot_steps(results: Sequence[EpisodeResult], summary: dict[str, Any], path: Path) -> Path:
    policy = summary["policy"]
    cells: list[tuple[str, str, list[int], dict[str, Any]]] = []
    for c, s in summary["conditions"].items():
        cells.append((c, policy, [r.steps for r in results
                                  if r.policy == policy and r.condition == c], s))
    for b, s in summary["baselines"].items():
        cells.append((b, b, [r.steps for r in results if r.policy == b], s))
    # What each baseline is, under the axis: never_ask under "both" is push only, for one.
    known = summary.get("descriptions", {})
    notes = [f"{b}: {known[b]}" for b in summary["baselines"] if b in known]
    height = 4.5 + 0.2 * len(notes)
    fig, ax = plt.subplots(figsize=(1.6 * max(3, len(cells)) + 1, height))
    rng = np.random.default_rng(0)  # jitter only: fixed so the figure is reproducible
    for i, (_label, pol, steps, s) in enumerate(cells):
        colour = "tab:blue" if pol == policy else "tab:gray"
        x = i + rng.uniform(-0.18, 0.18, len(steps))
        ax.scatter(x, steps, s=10, alpha=0.45, color=colour)
        lo, hi = s["ci95"]
        ax.errorbar([i], [s["mean_steps"]], yerr=[[s["mean_steps"] - lo], [hi - s["mean_steps"]]],
                    fmt="D", color="black", capsize=6, markersize=6)
    real = (summary.get("real_logs") or {}).get("conditions", {})
    marked = [(i, real[label]) for i, (label, pol, _steps, _s) in enumerate(cells)
              if pol == policy and label in real]
    for k, (i, r) in enumerate(marked):
        lo, hi = r["sim_design_range95"]
        ax.vlines(i + 0.32, lo, hi, color="tab:orange", lw=3, alpha=0.5,
                  label="_nolegend_" if k else "sim: 95% range of a 3-run mean")
        ax.plot([i + 0.32], [r["logs_mean"]], "*", color="tab:orange", markeredgecolor="black",
                markersize=13, label="_nolegend_" if k else "real logs: mean of 3 runs")
    ax.set_xticks(range(len(cells)), [c[0] for c in cells], rotation=20)
    ax.axhline(summary["max_steps"], color="tab:red", lw=0.8, ls=":", label="max steps")
    ax.set_ylabel("policy steps to capture")
    ax.set_title(f"{summary['map']}: steps to capture (mean and 95% CI; blue: {policy})")
    ax.legend(loc="upper center")
    if notes:
        fig.text(0.01, 0.01, "\n".join(notes), fontsize=8, va="bottom", ha="left")
    fig.tight_layout(rect=(0.0, (0.2 * len(notes) + 0.1) / height if notes else 0.0, 1.0, 1.0))
    return save_figure(fig, path)


def plot_belief(results: Sequence[EpisodeResult], policy: str, path: Path) -> Path:
    runs = _example(results, policy)
    conds = [c for c in CONDITIONS if c in runs] or ["none"]
    fig, axes = plt.subplots(len(conds), 2, figsize=(11, 2.4 * len(conds) + 0.6),
                             squeeze=False, sharex=True)
    for row, c in enumerate(conds):
        r = runs.get(c)
        for col, axis in enumerate("xy"):
            ax = axes[row][col]
            if r is None:
                ax.text(0.5, 0.5, "no traced run", ha="center", transform=ax.transAxes)
                continue
            t = np.array([s.t_s for s in r.trace])
            truth = np.array([s.robber_xy[col] for s in r.trace])
            mean = np.array([s.mean_xy[col] for s in r.trace])
            var = np.array([s.cov[0 if col == 0 else 2] for s in r.trace])
            sd2 = 2 * np.sqrt(np.maximum(var, 0.0))
            ax.fill_between(t, mean - sd2, mean + sd2, color="tab:blue", alpha=0.25,
                            label="belief ±2σ")
            ax.plot(t, mean, color="tab:blue", label="belief mean")
            ax.plot(t, truth, "k--", label="robber (truth)")
            dt = t[1] - t[0] if len(t) > 1 else 0.5
            for st in r.statements:
                ax.axvline(st.step * dt, color="tab:green" if st.positive else "tab:red",
                           lw=0.8, alpha=0.7)
            ax.set_ylabel(f"{axis} [m]")
            ax.set_title(f"{c} ({r.start_room}, seed {r.seed}): "
                         f"{'captured' if r.captured else 'not captured'} at step {r.steps}",
                         fontsize=9)
    axes[0][0].legend(loc="upper right", fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_heatmap(results: Sequence[EpisodeResult], path: Path) -> Path:
    counts = Counter((s.reference, ("" if s.positive else "not ") + s.relation)
                     for r in results for s in r.statements)
    refs = sorted({k[0] for k in counts}) or ["(none)"]
    rels = sorted({k[1] for k in counts}) or ["(none)"]
    grid = np.array([[counts.get((a, b), 0) for b in rels] for a in refs], dtype=float)
    fig, ax = plt.subplots(figsize=(1.1 * len(rels) + 3, 0.45 * len(refs) + 2))
    im = ax.imshow(grid, cmap="viridis", aspect="auto")
    ax.set_xticks(range(len(rels)), rels, rotation=30, ha="right")
    ax.set_yticks(range(len(refs)), refs)
    for i in range(len(refs)):
        for j in range(len(rels)):
            if grid[i, j]:
                ax.text(j, i, str(int(grid[i, j])), ha="center", va="center", color="w", fontsize=7)
    fig.colorbar(im, ax=ax, label="statements fused")
    ax.set_title("statement frequency by reference (all runs)")
    fig.tight_layout()
    return save_figure(fig, path)


def _draw_map(ax: Any, world: Map) -> None:
    for a, b in world.wall_segments():
        ax.plot([a[0], b[0]], [a[1], b[1]], color="black", lw=1.5)
    for room in world.rooms:
        cx, cy = room.centroid_xy
        ax.text(cx, cy, room.name, ha="center", va="center", fontsize=7, color="gray")
    ax.set_aspect("equal")


def plot_paths(world: Map, results: Sequence[EpisodeResult], policy: str, path: Path) -> Path:
    runs = _example(results, policy)
    pair = [c for c in ("no_human", "both") if c in runs] or list(runs)[:2]
    fig, axes = plt.subplots(1, max(1, len(pair)), figsize=(6.5 * max(1, len(pair)), 4),
                             squeeze=False)
    for ax, c in zip(axes[0], pair or ["none"], strict=False):
        _draw_map(ax, world)
        r = runs.get(c)
        if r is None:
            continue
        cop = np.array([s.cop_pose[:2] for s in r.trace])
        rob = np.array([s.robber_xy for s in r.trace])
        ax.plot(cop[:, 0], cop[:, 1], color="tab:blue", label="cop")
        ax.plot(rob[:, 0], rob[:, 1], color="tab:red", label="robber")
        ax.plot(*cop[0], "o", color="tab:blue")
        ax.plot(*rob[0], "o", color="tab:red")
        ax.plot(*rob[-1], "x" if r.captured else "s", color="tab:red", markersize=9)
        ax.set_title(f"{c}: {'captured' if r.captured else 'not captured'} at step {r.steps}")
        ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def write_plots(world: Map, results: Sequence[EpisodeResult], summary: dict[str, Any],
                out_dir: Path) -> list[Path]:
    """All four figures into ``out_dir``; returns their paths."""
    policy = summary["policy"]
    return [
        plot_steps(results, summary, out_dir / "steps_to_capture.png"),
        plot_belief(results, policy, out_dir / "belief_track.png"),
        plot_heatmap(results, out_dir / "statement_heatmap.png"),
        plot_paths(world, results, policy, out_dir / "paths.png"),
    ]
