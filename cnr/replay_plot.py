"""The replay picture: belief mean +/- 2 sigma against the true track, statements marked."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on servers and CI

import matplotlib.pyplot as plt
import numpy as np

from cnr.replay import ReplayResult
from cnr.replay_export import ExportSeries


def plot_replay(result: ReplayResult, out: Path) -> Path:
    """Two panels (x and y over steps) as in the paper's belief-summary figures: our mean
    with its 2-sigma band, the authors' mean dashed, the truth in black, vertical lines at
    statements (green positive, red negative)."""
    recs = result.records
    steps = np.array([r.index for r in recs])
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True, constrained_layout=True)
    for axis, ax in enumerate(axes):
        mean = np.array([r.mean_xy[axis] for r in recs])
        sd = np.sqrt(np.array([r.cov[axis][axis] for r in recs]))
        ax.fill_between(steps, mean - 2 * sd, mean + 2 * sd, color="tab:blue", alpha=0.2,
                        label="ours ±2σ")
        ax.plot(steps, mean, color="tab:blue", lw=1.8, label="ours (mean)")
        authors = [(r.index, r.authors_mean_xy[axis]) for r in recs if r.authors_mean_xy]
        if authors:
            a = np.array(authors)
            ax.plot(a[:, 0], a[:, 1], color="tab:orange", ls="--", lw=1.2, label="authors (mean)")
        truth = [(r.index, r.truth_xy[axis]) for r in recs if r.truth_xy]
        if truth:
            t = np.array(truth)
            ax.plot(t[:, 0], t[:, 1], color="black", ls=":", lw=1.8, label="robber (truth)")
        for r in recs:
            for s in r.statements:
                ax.axvline(r.index, color="tab:green" if s.positive else "tab:red", lw=0.8,
                           alpha=0.7)
        ax.set_ylabel(f"robber {'xy'[axis]} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=2)
    axes[1].set_xlabel("policy step")
    log = result.log
    axes[0].set_title(
        f"{Path(log.path).name}: {log.condition} (green: positive statement, red: negative)"
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_export_replay(series: ExportSeries, title: str, out: Path) -> Path:
    """An exported live session replayed: per axis, the replayed belief mean with its 2-sigma
    band, the server's logged mean dashed (they should coincide), the cop's position dotted,
    vertical lines at statements (green positive, red negative). No truth: a live session
    has none."""
    steps = np.arange(len(series.mean))
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True, constrained_layout=True)
    for axis, ax in enumerate(axes):
        mean = np.array([m[axis] for m in series.mean])
        sd = np.array([s[axis] for s in series.sd])
        ax.fill_between(steps, mean - 2 * sd, mean + 2 * sd, color="tab:blue", alpha=0.2,
                        label="replayed ±2σ")
        ax.plot(steps, mean, color="tab:blue", lw=1.8, label="replayed (mean)")
        if series.logged:
            logged = np.array([m[axis] for m in series.logged])
            ax.plot(np.arange(len(logged)), logged, color="tab:orange", ls="--", lw=1.2,
                    label="logged live (mean)")
        cop = [(i, c[axis]) for i, c in enumerate(series.cop) if c is not None]
        if cop:
            c = np.array(cop)
            ax.plot(c[:, 0], c[:, 1], color="black", ls=":", lw=1.4, label="cop")
        for i, signs in enumerate(series.statements):
            for positive in signs:
                ax.axvline(i, color="tab:green" if positive else "tab:red", lw=0.8, alpha=0.7)
        ax.set_ylabel(f"{'xy'[axis]} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8, ncol=2)
    axes[1].set_xlabel("policy step")
    axes[0].set_title(f"{title} (green: positive statement, red: negative)")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
