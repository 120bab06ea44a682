"""The ``cnr`` command line: one entry point, one subcommand per job."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from cnr import serve_cli, solve_cli, zenoh_cli
from cnr.bench.cli import bench_app
from cnr.experiment import cli as experiment_cli
from cnr.experiment import trace_cli
from cnr.maps_cli import maps_app
from robot_agent import cli as robot_agent_cli
from robot_agent import ros2_cli

app = typer.Typer(
    rich_markup_mode=None,
    help="Collaborative human-robot target search (cops and robbers).",
    no_args_is_help=True,
    add_completion=False,
)
app.add_typer(maps_app, name="maps")
app.add_typer(bench_app, name="bench")
serve_cli.register(app)  # serve, demo, export
robot_agent_cli.register(app)  # robot, camera
ros2_cli.register(app)  # ros2
solve_cli.register(app)  # solve
experiment_cli.register(app)  # experiment
trace_cli.register(app)  # trace
zenoh_cli.register(app)  # zenoh-acl



def _expand(paths: list[Path]) -> list[Path]:
    out: list[Path] = []
    for p in paths:
        out.extend(sorted(p.glob("*.json")) if p.is_dir() else [p])
    return out


def _fmt(v: Any) -> str:
    return f"{v:.3f}" if isinstance(v, float) and math.isfinite(v) else str(v)


def _print_export_replays(results: list[dict[str, Any]]) -> None:
    from cnr.tables import results_table

    console = Console(width=None if sys.stdout.isatty() else 120)
    table = results_table("exported sessions replayed through the fusion",
                          ("session", "map", "condition", "steps", "statements",
                           "max gap to logged mean [m]", "top room (p)", "picture"))
    for r in results:
        room, p = max(r["final_room_probs"].items(), key=lambda kv: kv[1])
        table.add_row(str(r["session"])[:8], r["map"], str(r["condition"]), str(r["steps"]),
                      str(r["statements"]), _fmt(r["max_mean_gap_to_logged_m"]),
                      f"{room} ({p:.2f})", r.get("plot", ""))
    console.print(table)


@app.command()
def replay(
    logs: Annotated[
        list[Path] | None,
        typer.Argument(
            help="Log files or folders of them (default: the bundled mapA logs), or folders "
            "written by `cnr export` (the live session's inputs are fused again and checked "
            "against its logged beliefs)."
        ),
    ] = None,
    map_file: Annotated[
        Path | None, typer.Option("--map", help="Map file (default: the log's bundled map).")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    plot_dir: Annotated[
        Path, typer.Option(help="Where the PNG plots go (one per log).")
    ] = Path("replay-plots"),
) -> None:
    """Replay logged experiments through the fusion and score the belief against the truth."""
    from cnr.replay import aggregate
    from cnr.replay import replay as run_replay
    from cnr.replay_export import is_export, replay_export
    from cnr.replay_log import LogError, load_log
    from maps import bundled_map_path
    from maps.loader import MapError, load_map

    exports = [p for p in (logs or []) if is_export(p)]
    if exports:
        if len(exports) != len(logs or []):
            raise typer.BadParameter("give either exported sessions or experiment logs, not both")
        try:
            out = [replay_export(p, plot_dir) for p in exports]
        except (KeyError, ValueError, OSError) as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(2) from None
        if as_json:
            typer.echo(json.dumps(out if len(out) > 1 else out[0], indent=2, default=str))
            return
        _print_export_replays(out)
        return
    from cnr.replay_log import BUNDLED_LOGS

    paths = _expand(logs or [BUNDLED_LOGS / "mapA"])
    if not paths:
        raise typer.BadParameter("no log files found")
    console = Console(stderr=as_json, width=None if sys.stdout.isatty() else 120)
    results = []
    maps_cache: dict[str, Any] = {}
    for path in paths:
        try:
            log = load_log(path)
            if map_file is not None:
                key = str(map_file)
                world = maps_cache.get(key) or load_map(map_file)
            else:
                if not log.map_name:
                    raise typer.BadParameter(f"{path}: the log names no map; pass --map")
                key = log.map_name
                world = maps_cache.get(key) or load_map(bundled_map_path(log.map_name))
            maps_cache[key] = world
        except (LogError, MapError, KeyError, ValueError) as err:
            console.print(f"[red]error:[/red] {err}")
            raise typer.Exit(2) from None
        results.append(run_replay(log, world))
    summary = aggregate(results) if len(results) > 1 else results[0].as_dict()
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
        return
    from cnr.replay_plot import plot_replay

    table = Table(title="Replay: our belief vs the authors' logged belief")
    for col in ("log", "steps", "error m", "authors", "2σ cover", "authors", "log dens",
                "authors", "step ms"):
        table.add_column(col, justify="right")
    for r in results:
        d = r.as_dict()
        a = d["authors"]
        table.add_row(
            Path(d["log"]).name, str(d["steps_scored"]), _fmt(d["mean_error_m"]),
            _fmt(a["mean_error_m"]), _fmt(d["coverage_2sigma"]), _fmt(a["coverage_2sigma"]),
            _fmt(d["mean_log_density"]), _fmt(a["mean_log_density"]), _fmt(d["step_ms_median"]),
        )
        png = plot_replay(r, plot_dir / (Path(d["log"]).stem + ".png"))
        d["plot"] = str(png)
    if len(results) > 1:
        a = summary["authors"]
        table.add_row(
            "mean", "", _fmt(summary["mean_error_m"]), _fmt(a["mean_error_m"]),
            _fmt(summary["coverage_2sigma"]), _fmt(a["coverage_2sigma"]),
            _fmt(summary["mean_log_density"]), _fmt(a["mean_log_density"]),
            _fmt(summary["step_ms_median"]), style="bold",
        )
    console.print(table)
    skipped = [s for r in results for s in r.skipped]
    if skipped:
        console.print(f"[yellow]{len(skipped)} statement(s) not fused:[/yellow]")
        for s in skipped[:10]:
            console.print(f"  {s}")
    console.print(f"Plots written to {plot_dir}/")


def main() -> None:  # pragma: no cover - console-script shim
    # A process the demo started ends with the demo (CNR_PARENT_FD), even a SIGKILLed one.
    from robot_agent.parent_watch import watch_parent

    watch_parent()
    app()
