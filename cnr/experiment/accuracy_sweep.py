"""Robot pull against human push as the operator gets more reliable (``cnr bench
pull-accuracy``).

At each accuracy ``a`` the simulated operator is right with probability ``a`` in answers
(``p_correct``) and in pushes (``1 - p_push_wrong``) alike, and push-only and pull-only runs of
the same (start room, seed) grid give the paired difference ``pull_only - push_only``. The
robot's fusion keeps its own model of the operator (``FusionParams.human_error``), as a
deployed robot would. The real operators' accuracy comes with an exact (Clopper-Pearson) 95 %
interval from the mapA logs (``cnr.experiment.calibration.log_figures``), so the figure shows
which accuracies the logs allow.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from scipy.stats import binomtest

from cnr.experiment.episode import EpisodeParams
from cnr.experiment.names import HIERARCHY
from cnr.experiment.pull_ceiling import Variant, run_pull_ceiling
from maps.model import Map

DEFAULT_ACCURACIES: tuple[float, ...] = (0.75, 0.85, 0.9, 0.95, 1.0)
PAIR = "pull_only - push_only"


def check_accuracies(accuracies: Sequence[float]) -> tuple[float, ...]:
    """Sorted accuracies; ``ValueError`` naming a value outside [0.5, 1] (below a coin flip
    the operator would be a liar, not a sensor) or a repeated one."""
    values = [float(a) for a in accuracies]
    if not values:
        raise ValueError("accuracies: give at least one")
    for a in values:
        if not (math.isfinite(a) and 0.5 <= a <= 1.0):
            raise ValueError(f"accuracy {a!r} must lie in [0.5, 1]")
    if len(set(values)) != len(values):
        raise ValueError(f"accuracies repeat a value: {values}")
    return tuple(sorted(values))


def exact_ci(successes: int, trials: int) -> list[float]:
    """Clopper-Pearson 95 % interval of a binomial proportion (scipy's ``binomtest``)."""
    ci = binomtest(successes, trials).proportion_ci(confidence_level=0.95, method="exact")
    return [float(ci.low), float(ci.high)]


def logs_accuracy(figures: dict[str, Any]) -> dict[str, Any]:
    """The real operators' share of true answers and pushes, with exact intervals, from
    ``log_figures``' ``answers_true``/``answers`` and ``pushes_true``/``pushes``."""
    out: dict[str, Any] = {}
    for kind in ("answers", "pushes"):
        n = int(figures[kind])
        k = round(float(figures[f"{kind}_true"]) * n)
        out[kind] = {"true": k, "total": n, "share": k / n, "ci95": exact_ci(k, n)}
    return out


def crossover(accuracies: Sequence[float], diffs: Sequence[float]) -> float | None:
    """The accuracy where ``diffs`` (pull - push, by increasing accuracy) first turns from
    >= 0 to < 0, by linear interpolation; None when it never does."""
    for (a0, d0), (a1, d1) in zip(zip(accuracies, diffs, strict=True),
                                  zip(accuracies[1:], diffs[1:], strict=True), strict=False):
        if d0 >= 0.0 > d1:
            return float(a0 + (a1 - a0) * d0 / (d0 - d1))
    return None


def run_accuracy_sweep(world: Map, start_rooms: Sequence[str], seeds: int,
                       policy_loader: Callable[[Map], Any] | None, workers: int = 2,
                       accuracies: Sequence[float] = DEFAULT_ACCURACIES,
                       progress: Callable[[int, int], None] | None = None,
                       base: EpisodeParams | None = None,
                       policy: str = HIERARCHY) -> dict[str, Any]:
    """Per accuracy: push only's and pull only's figures and their paired difference."""
    accs = check_accuracies(accuracies)
    per_point = 2 * seeds * len(start_rooms)
    points: dict[str, Any] = {}
    for k, a in enumerate(accs):
        def step(done: int, _total: int, offset: int = k * per_point) -> None:
            if progress is not None:
                progress(offset + done, per_point * len(accs))

        variants = (Variant("push_only", "push_only", accuracy=a),
                    Variant("pull_only", "pull_only", accuracy=a))
        out = run_pull_ceiling(world, start_rooms, seeds, policy_loader, workers, step,
                               base, policy, variants)
        points[f"{a:g}"] = {"accuracy": a, **out["variants"], PAIR: out["paired"][PAIR]}
    diffs = [p[PAIR]["mean_diff_steps"] for p in points.values()]
    return {"map": world.name, "start_rooms": list(start_rooms), "seeds": seeds,
            "policy": policy, "accuracies": list(accs), "points": points,
            "crossover_accuracy": crossover(accs, diffs),
            # Where the paired interval lies wholly below zero: pull shown faster.
            "pull_ahead_at": [p["accuracy"] for p in points.values() if p[PAIR]["ci95"][1] < 0]}


def plot_accuracy_sweep(sweep: dict[str, Any], logs: dict[str, Any] | None,
                        path: Path) -> Path:
    """Steps to capture of push only and pull only against the operator's accuracy (left),
    and their paired difference (right), each with its 95 % interval; the logs' answer
    accuracy interval shaded."""
    from cnr.experiment.plots import plt, save_figure

    pts = list(sweep["points"].values())
    acc = [p["accuracy"] for p in pts]
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    for name, color in (("push_only", "tab:orange"), ("pull_only", "tab:blue")):
        mean = [p[name]["mean_steps"] for p in pts]
        err = [[m - p[name]["ci95"][0] for m, p in zip(mean, pts, strict=True)],
               [p[name]["ci95"][1] - m for m, p in zip(mean, pts, strict=True)]]
        left.errorbar(acc, mean, yerr=err, marker="o", capsize=3, color=color,
                      label=name.replace("_", " "))
    d = [p[PAIR]["mean_diff_steps"] for p in pts]
    derr = [[m - p[PAIR]["ci95"][0] for m, p in zip(d, pts, strict=True)],
            [p[PAIR]["ci95"][1] - m for m, p in zip(d, pts, strict=True)]]
    right.errorbar(acc, d, yerr=derr, marker="o", capsize=3, color="k")
    right.axhline(0.0, color="0.5", lw=1)
    for ax in (left, right):
        if logs is not None:
            lo, hi = logs["answers"]["ci95"]
            ax.axvspan(lo, min(hi, 1.0), color="tab:green", alpha=0.12,
                       label="real answers' accuracy, 95 % CI")
        ax.set_xlabel("operator accuracy (answers and pushes)")
    left.set_ylabel("mean steps to capture")
    right.set_ylabel("paired difference [steps]")
    right.set_title("pull only - push only (negative: pull faster)", fontsize=10)
    left.legend(fontsize=8)
    fig.suptitle(f"{sweep['map']}: {sweep['seeds']} seeds x {len(sweep['start_rooms'])} "
                 "start rooms per point, paired")
    fig.tight_layout()
    return save_figure(fig, path)


__all__ = ["DEFAULT_ACCURACIES", "PAIR", "check_accuracies", "crossover", "exact_ci",
           "logs_accuracy", "plot_accuracy_sweep", "run_accuracy_sweep"]
