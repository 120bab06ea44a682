"""``cnr bench ...``: the benchmarks, each with a ``--json`` form."""

from __future__ import annotations

import json
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

bench_app = typer.Typer(help="Benchmarks (figures for the closing notes).", no_args_is_help=True)


@bench_app.command("fusion")
def bench_fusion(
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Fusion step time on the real logs, reduction speed, accuracy against a fine grid."""
    from cnr.bench_fusion import bundled_logs, run_bench
    from cnr.replay_log import load_log
    from maps import bundled_map_path
    from policies.map_loader import load_map

    world = load_map(bundled_map_path("mapA"))
    logs = [load_log(p) for p in bundled_logs()]
    console = Console(stderr=True)
    with Progress(console=console, transient=as_json) as bar:
        task = bar.add_task("fusion vs grid over the mapA logs", total=None)
        figures = run_bench(
            logs, world, progress=lambda done, total: bar.update(task, completed=done, total=total)
        )
    if as_json:
        typer.echo(json.dumps(figures, indent=2))
        return
    table = Table(title="cnr bench fusion")
    table.add_column("figure")
    table.add_column("value", justify="right")
    for key, value in figures.items():
        if isinstance(value, dict):
            value = ", ".join(f"{k}: {v:.3g}" for k, v in value.items())
        elif isinstance(value, float):
            value = f"{value:.4g}"
        table.add_row(key, str(value))
    Console().print(table)
