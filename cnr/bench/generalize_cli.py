"""``cnr bench generalize [--quick] [--json]``: the planner on a family of buildings.

Light at import (``cnr --help`` loads this): the maps, solver and experiment are imported
when the command runs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from cnr.tables import results_table

#: ``--quick``: three small family maps (no cycle, one, two), 10 seeds, 2 start rooms.
QUICK_MAPS = ("gen-5a", "gen-6a", "gen-7a")
QUICK_SEEDS, QUICK_START_ROOMS = 10, 2
FULL_SEEDS, FULL_START_ROOMS = 30, 3
#: The pairs the summary table shows (all are in the JSON).
SHOWN = ("both - push_only", "both - pull_only", "pull_only - no_human")


def _worlds(names: list[str] | None, quick: bool) -> list[Any]:
    from maps import BUNDLED, bundled_map_path
    from maps.generate import FAMILY, family_map
    from maps.loader import load_map

    family = {m.name: m for m in FAMILY}
    wanted = names or (list(QUICK_MAPS) if quick else [*BUNDLED, *family])
    unknown = [n for n in wanted if n not in family and n not in BUNDLED]
    if unknown:
        raise typer.BadParameter(f"unknown map(s) {unknown}; known: {[*BUNDLED, *family]}",
                                 param_hint="--map")
    return [load_map(bundled_map_path(n)) if n in BUNDLED else family_map(family[n])
            for n in wanted]


def generalize(
    quick: Annotated[bool, typer.Option(
        "--quick", help=f"Maps {', '.join(QUICK_MAPS)}, {QUICK_SEEDS} seeds, "
                        f"{QUICK_START_ROOMS} start rooms (about 20 minutes).")] = False,
    maps: Annotated[list[str] | None, typer.Option(
        "--map", help="A map to run (repeat; default: mapA, mapC and the family).")] = None,
    seeds: Annotated[int | None, typer.Option(
        min=1, help=f"Seeds per start room (default {FULL_SEEDS}; --quick {QUICK_SEEDS}).")
    ] = None,
    workers: Annotated[int, typer.Option(min=1, help="Worker processes.")] = 2,
    out: Annotated[Path | None, typer.Option(
        help="Results folder (default cnr-data/generalize, or cnr-data/generalize-quick).")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Solve each map of the benchmark family (cached, resumable), run the four conditions
    and every baseline, and report per map and pooled: steps, capture rate, paired
    differences, top-room reliability; writes generalize.json and forest.png."""
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

    from cnr.bench.generalize import GeneralizeSettings, plot_forest, run_generalize
    from cnr.progress import by_label, progress_bar
    from server.policy_file import DATA_DIR

    worlds = _worlds(maps, quick)
    settings = GeneralizeSettings(
        seeds=seeds or (QUICK_SEEDS if quick else FULL_SEEDS),
        max_start_rooms=QUICK_START_ROOMS if quick else FULL_START_ROOMS, workers=workers)
    folder = out or DATA_DIR / ("generalize-quick" if quick else "generalize")
    console = Console(stderr=True)
    with progress_bar(TextColumn("{task.description:>18}"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), console=console, transient=as_json) as bar:
        progress = by_label(bar)
        figures = run_generalize(worlds, settings, folder, DATA_DIR, progress)
    png = plot_forest(figures, folder / "forest.png")
    if as_json:
        typer.echo(json.dumps(figures, indent=2))
        return
    _print(figures, settings.baselines, png)


def _ci(p: dict[str, Any]) -> str:
    return "{:+.1f} [{:+.1f}, {:+.1f}]".format(p["mean_diff_steps"], *p["ci95"])


def _print(figures: dict[str, Any], baselines: tuple[str, ...], png: Path) -> None:
    console = Console(width=None if sys.stdout.isatty() else 200)
    cols = ["map", "rooms", "cycles", "solve s", "both", "push", "pull", "none",
            *(f"hier - {b}" for b in baselines), *SHOWN]
    table = results_table("cnr bench generalize: mean steps; paired differences [95% CI] "
                          "(negative: the first is faster)", cols, label_left=True)
    for name, m in figures["maps"].items():
        c = m["conditions"]
        table.add_row(name, str(m["rooms"]), str(m["cycles"]), f"{m['solve_seconds']:.0f}",
                      *(f"{c[k]['mean_steps']:.1f}" if k in c else "" for k in
                        ("both", "push_only", "pull_only", "no_human")),
                      *(_ci(m["paired"][f"hierarchy:both - {b}"]) for b in baselines),
                      *(_ci(m["paired"][k]) for k in SHOWN))
    pooled = figures["pooled"]["paired"]
    table.add_row("pooled", "", "", "", "", "", "", "",
                  *(_ci(pooled[f"hierarchy:both - {b}"]) for b in baselines),
                  *(_ci(pooled[k]) for k in SHOWN), style="bold")
    console.print(table)
    rel = results_table("top-room reliability: stated probability, how often right, largest "
                        "gap over bins", ("map", "cell", "stated", "right", "max gap"),
                        label_left=True)
    for name, m in figures["maps"].items():
        for cell, r in m["reliability"].items():
            gap = "" if r["max_bin_gap"] is None else f"{r['max_bin_gap']:.3f}"
            rel.add_row(name, cell, f"{r['mean_stated']:.3f}", f"{r['hit_rate']:.3f}", gap)
    console.print(rel)
    console.print(f"forest plot: {png}")


def register(app: typer.Typer) -> None:
    """Add ``generalize`` to the bench app."""
    app.command("generalize")(generalize)
