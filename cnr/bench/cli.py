"""``cnr bench ...``: the benchmarks, each with a ``--json`` form."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console
from rich.progress import Progress

from cnr.progress import progress_bar
from cnr.tables import results_table

T = TypeVar("T")
ProgressFn = Callable[[int, int], None]

bench_app = typer.Typer(help="Benchmarks (figures for the closing notes).", no_args_is_help=True)


@bench_app.command("fusion")
def bench_fusion(
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Fusion step time on the real logs, reduction speed, accuracy against a fine grid."""
    from cnr.bench.fusion import run_bench
    from maps import bundled_map_path
    from maps.loader import load_map

    world = load_map(bundled_map_path("mapA"))
    logs = _map_a_logs()
    figures = _with_progress("fusion vs grid over the mapA logs", as_json,
                             lambda progress: run_bench(logs, world, progress=progress))
    _emit("cnr bench fusion", figures, as_json)


def _with_progress(label: str, as_json: bool, run: Callable[[ProgressFn], T]) -> T:
    """``run(progress)`` under a progress bar on stderr (gone when done with ``--json``)."""
    with progress_bar(*Progress.get_default_columns(), console=Console(stderr=True),
                      transient=as_json) as bar:
        task = bar.add_task(label, total=None)
        return run(lambda done, total: bar.update(task, completed=done, total=total))


def _wide_console() -> Console:
    """stdout at the terminal's width, or 140 columns when piped (wide result tables)."""
    return Console(width=None if sys.stdout.isatty() else 140)


def _map_a_logs() -> list[Any]:
    """The bundled real mapA runs, loaded."""
    from cnr.replay_log import bundled_logs, load_log

    return [load_log(p) for p in bundled_logs()]


def _emit(title: str, figures: Mapping[str, Any], as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps(figures, indent=2, default=str))
        return
    table = results_table(title, ("figure", "value"), label_left=True)
    for key, value in _flat(figures):
        table.add_row(key, _fmt(value))
    Console().print(table)


def _flat(figures: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """Nested figures as rows, their keys joined with dots (``base.wall_seconds``): the JSON's
    own paths."""
    rows: list[tuple[str, Any]] = []
    for key, value in figures.items():
        if isinstance(value, Mapping) and value:
            rows.extend(_flat(value, f"{prefix}{key}."))
        else:
            rows.append((f"{prefix}{key}", value))
    return rows


JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object.")]
PoliciesOpt = Annotated[
    Path | None, typer.Option(help="Policy file (default: the `cnr solve` cache for map A).")
]


@bench_app.command("hierarchy")
def bench_hierarchy_cmd(
    policies: PoliciesOpt = None,
    samples: Annotated[int, typer.Option(min=1)] = 400,
    as_json: JsonOpt = False,
) -> None:
    """Decision time of the hierarchical policy on map A (fusion excluded)."""
    from cnr.bench.hierarchy import bench_hierarchy

    world, policy_set = _map_a_policies(policies)
    figures = bench_hierarchy(world, policy_set, n_samples=samples)
    _emit("cnr bench hierarchy", figures, as_json)


def _map_a_loader(policies: Path | None) -> tuple[Any, Any]:
    """Map A and a loader of its policy file for the experiment's workers; exit 2 as
    :func:`_map_a_policies` does on a missing or stale file."""
    from cnr.experiment.agents import PolicyFileLoader
    from server.policy_file import default_policy_path

    world, _ = _map_a_policies(policies)
    return world, PolicyFileLoader(str(policies or default_policy_path(world)))


def _map_a_policies(policies: Path | None) -> tuple[Any, Any]:
    """Map A and its solved policy set (``policies`` or the `cnr solve` cache); exit 2 with
    the reason when the file is missing, stale or malformed."""
    from maps import bundled_map_path
    from maps.loader import load_map
    from policies.planning.room_policy import StalePolicyError
    from server.policy_file import PolicyFileError, default_policy_path, load_policy_set

    world = load_map(bundled_map_path("mapA"))
    path = policies or default_policy_path(world)
    if not path.exists():
        typer.echo(f"error: no policy file at {path}; run `cnr solve maps/mapA.yaml`", err=True)
        raise typer.Exit(2)
    try:
        return world, load_policy_set(path, world)
    except (StalePolicyError, PolicyFileError) as e:  # the message names file and cause
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2) from None


@bench_app.command("sim-calibration")
def bench_sim_calibration_cmd(
    policies: PoliciesOpt = None,
    seeds: Annotated[int, typer.Option(min=1, help="Simulated runs per condition and room.")] = 10,
    as_json: JsonOpt = False,
) -> None:
    """The simulated world and operator against the real mapA logs, figure by figure."""
    from cnr.experiment.calibration import log_figures, sim_figures
    from cnr.experiment.cli import default_start_rooms

    world, policy_set = _map_a_policies(policies)
    hierarchy = policy_set.hierarchy(world)
    real = log_figures(_map_a_logs(), world)
    sim = _with_progress(
        "simulated push-only and pull-only runs", as_json,
        lambda progress: sim_figures(world, hierarchy, default_start_rooms(world), seeds,
                                     progress=progress))
    if as_json:
        _emit("cnr bench sim-calibration", {"logs": real, "sim": sim}, True)
        return
    table = results_table("cnr bench sim-calibration (mapA)", ("figure", "logs", "sim"),
                          label_left=True)
    for key in real:
        table.add_row(key, *(_fmt(v) for v in (real[key], sim[key])))
    Console().print(table)


@bench_app.command("pull-ceiling")
def bench_pull_ceiling_cmd(
    policies: PoliciesOpt = None,
    seeds: Annotated[int, typer.Option(min=1, help="Runs per variant and start room.")] = 30,
    workers: Annotated[int, typer.Option(min=1, help="Worker processes.")] = 2,
    as_json: JsonOpt = False,
) -> None:
    """Robot pull with oracle questions, a perfect operator and faster answers, against push."""
    from cnr.experiment.cli import default_start_rooms
    from cnr.experiment.pull_ceiling import run_pull_ceiling

    world, loader = _map_a_loader(policies)
    figures = _with_progress(
        "pull-ceiling runs", as_json,
        lambda progress: run_pull_ceiling(world, default_start_rooms(world), seeds, loader,
                                          workers, progress=progress))
    if as_json:
        _emit("cnr bench pull-ceiling", figures, True)
        return
    console = _wide_console()
    table = results_table(
        f"cnr bench pull-ceiling ({world.name}, {seeds} seeds per start room)",
        ("variant", "mean steps", "95% CI", "capture rate", "answers/step"), label_left=True)
    for name, f in figures["variants"].items():
        table.add_row(name, f"{f['mean_steps']:.1f}", "[{:.1f}, {:.1f}]".format(*f["ci95"]),
                      f"{f['capture_rate']:.3f}", _fmt(f["answers_per_step"]))
    console.print(table)
    table = results_table("paired differences in steps (negative: the first is faster)",
                          ("pair", "mean", "95% CI", "pairs"), label_left=True)
    for name, d in figures["paired"].items():
        table.add_row(name, f"{d['mean_diff_steps']:+.1f}",
                      "[{:+.1f}, {:+.1f}]".format(*d["ci95"]), str(d["pairs"]))
    console.print(table)


@bench_app.command("pull-accuracy")
def bench_pull_accuracy_cmd(
    policies: PoliciesOpt = None,
    seeds: Annotated[int, typer.Option(min=1, help="Runs per condition, accuracy and start "
                                                   "room.")] = 30,
    accuracy: Annotated[list[float] | None, typer.Option(
        help="Operator accuracy to run (repeat the option); default 0.75 0.85 0.9 0.95 1.")
    ] = None,
    workers: Annotated[int, typer.Option(min=1, help="Worker processes.")] = 2,
    out: Annotated[Path | None, typer.Option(
        help="Folder for pull_accuracy.png and pull_accuracy.json.")] = None,
    as_json: JsonOpt = False,
) -> None:
    """Robot pull against human push as the operator's answers and pushes get more reliable."""
    from cnr.experiment.accuracy_sweep import (
        DEFAULT_ACCURACIES,
        PAIR,
        check_accuracies,
        logs_accuracy,
        plot_accuracy_sweep,
        run_accuracy_sweep,
    )
    from cnr.experiment.calibration import log_figures
    from cnr.experiment.cli import default_start_rooms

    try:
        accs = check_accuracies(accuracy or DEFAULT_ACCURACIES)
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--accuracy") from None
    world, loader = _map_a_loader(policies)
    logs = logs_accuracy(log_figures(_map_a_logs(), world))
    sweep = _with_progress(
        "pull-accuracy runs", as_json,
        lambda progress: run_accuracy_sweep(world, default_start_rooms(world), seeds, loader,
                                            workers, accs, progress))
    figures = {**sweep, "logs": logs}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "pull_accuracy.json").write_text(json.dumps(figures, indent=2) + "\n")
        plot_accuracy_sweep(sweep, logs, out / "pull_accuracy.png")
    if as_json:
        _emit("cnr bench pull-accuracy", figures, True)
        return
    console = _wide_console()
    table = results_table(
        f"cnr bench pull-accuracy ({world.name}, {seeds} seeds per start room)",
        ("accuracy", "push only", "pull only", "pull - push [95% CI]"))
    for key, p in sweep["points"].items():
        d = p[PAIR]
        table.add_row(key, f"{p['push_only']['mean_steps']:.1f}",
                      f"{p['pull_only']['mean_steps']:.1f}",
                      "{:+.1f} [{:+.1f}, {:+.1f}]".format(d["mean_diff_steps"], *d["ci95"]))
    console.print(table)
    cross = sweep["crossover_accuracy"]
    diffs = [p[PAIR]["mean_diff_steps"] for p in sweep["points"].values()]
    lines = [f"pull overtakes push at accuracy {cross:.3f}" if cross is not None
             else "pull is ahead of push at every accuracy run" if max(diffs) < 0
             else "pull does not overtake push over these accuracies",
             f"pull shown faster (interval below 0) at: {sweep['pull_ahead_at'] or 'none'}"]
    for kind in ("answers", "pushes"):
        f = logs[kind]
        lines.append("real {}: {} of {} true ({:.2f}, exact 95% CI [{:.2f}, {:.2f}])".format(
            kind, f["true"], f["total"], f["share"], *f["ci95"]))
    if out is not None:
        lines.append(f"wrote {out / 'pull_accuracy.png'} and {out / 'pull_accuracy.json'}")
    console.print("\n".join(lines))


def _fmt(value: Any) -> str:
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return f"{value:.4g}" if isinstance(value, float) else str(value)


@bench_app.command("solve-scaling")
def bench_solve_scaling_cmd(
    as_json: JsonOpt = False,
    deployed: Annotated[bool, typer.Option(
        "--deployed", help="Solve with `cnr solve`'s own settings (minutes, not seconds).",
    )] = False,
) -> None:
    """Solve time of map A against a generated map with twice the rooms (cheap settings,
    or --deployed)."""
    from cnr.bench.hierarchy import bench_solve_scaling, deployed_settings
    from maps import bundled_map_path
    from maps.loader import load_map

    world = load_map(bundled_map_path("mapA"))
    settings = deployed_settings() if deployed else {}
    with progress_bar(*Progress.get_default_columns(), console=Console(stderr=True),
                      transient=as_json) as bar:
        tasks: dict[str, Any] = {}

        def progress(name: str, done: int, total: int) -> None:
            if name not in tasks:
                tasks[name] = bar.add_task(f"solving {name}", total=total)
            bar.update(tasks[name], completed=done, total=total)

        figures = bench_solve_scaling(world, progress=progress, **settings)
    _emit("cnr bench solve-scaling", figures, as_json)


@bench_app.command("store")
def bench_store_cmd(as_json: JsonOpt = False) -> None:
    """SQLite event store: durable human inputs/s, batched odometry rows/s, reads/s."""
    import tempfile

    from cnr.bench.store import bench_store

    with tempfile.TemporaryDirectory() as tmp:
        figures = bench_store(tmp)
    _emit("cnr bench store", figures, as_json)


@bench_app.command("startup")
def bench_startup_cmd(
    runs: Annotated[int, typer.Option(min=1, help="Processes per help screen.")] = 5,
    as_json: JsonOpt = False,
) -> None:
    """Seconds until `cnr --help` and the main subcommands' help are printed."""
    from cnr.bench.startup import bench_startup

    figures = _with_progress("timing help screens", as_json,
                             lambda progress: bench_startup(runs, progress=progress))
    _emit("cnr bench startup", figures, as_json)


@bench_app.command("service")
def bench_service_cmd(
    sessions: Annotated[list[int] | None, typer.Option(help="Session counts to run.")] = None,
    seconds: Annotated[float, typer.Option(min=1.0)] = 20.0,
    as_json: JsonOpt = False,
) -> None:
    """Odometry in -> waypoint out through Zenoh and answer -> belief on the WebSocket."""
    from cnr.bench.service import run

    figures = {f"sessions_{n}": run(n, seconds) for n in (sessions or [1, 10])}
    _emit("cnr bench service", figures, as_json)


def _register_subcommands() -> None:
    from cnr.bench import chaos_cli, generalize_cli

    generalize_cli.register(bench_app)
    chaos_cli.register(bench_app)


_register_subcommands()
