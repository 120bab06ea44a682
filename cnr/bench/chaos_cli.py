"""``cnr bench chaos [--kills N] [--steps N] [--json]``."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console


def chaos(
    kills: Annotated[int, typer.Option(min=1, help="SIGKILLs of cnr serve.")] = 100,
    steps: Annotated[int, typer.Option(min=1, help="Policy steps of the restart session.")] = (
        20_000),
    slow: Annotated[int, typer.Option(min=1, help="Stalled HTTP clients held open at once.")] = (
        5000),
    detections: Annotated[int, typer.Option(min=1, help="Robot kills and freezes timed.")] = 5,
    work: Annotated[Path | None, typer.Option(help="Scratch folder (default: a temp dir).")] = (
        None),
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Kill, freeze, flood and spoof the service; print what survived, against the goals."""
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

    from cnr.bench.chaos import GOALS, run_chaos, verdicts
    from cnr.progress import by_label, progress_bar
    from cnr.tables import results_table

    console = Console(stderr=True)
    with progress_bar(TextColumn("{task.description:>20}"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), console=console, transient=as_json) as bar:
        progress = by_label(bar)
        figures = run_chaos(kills, steps, work, progress, slow=slow, detections=detections)
    if as_json:
        typer.echo(json.dumps(figures, indent=2, default=str))
        return
    ok = verdicts(figures)
    table = results_table("cnr bench chaos", ("figure", "value", "goal", "met"))
    for key, value in figures.items():
        if key == "details":
            continue
        goal = GOALS.get(key, ("", None))[0]
        table.add_row(key, f"{value:.3f}" if isinstance(value, float) else str(value), goal,
                      "" if key not in ok else ("yes" if ok[key] else "NO"))
    Console(width=None if sys.stdout.isatty() else 120).print(table)


def register(app: typer.Typer) -> None:
    app.command("chaos")(chaos)
