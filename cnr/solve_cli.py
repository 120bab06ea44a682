"""``cnr solve MAP``: solve all room policies and the upper policy of a map into one file.

The file (``server.policy_file``) is gzip JSON with the map digest, the parameters and a
digest of the solver's code; a file solved for another map, other parameters or other code
is refused, and ``cnr solve MAP --check`` does that check from the command line (exit 2).
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

__all__ = ["register", "solve"]

#: The original deployed policies (paper's testbed): per room 37-55 alphas of 12-29 mixands.
ORIGINAL_SIZE = "37-55 alphas x 12-29 mixands"
#: ``RoomPOMDPParams().step_m``, the ``--step-m`` default, written out so that the command's
#: definition (and ``cnr --help``) does not import the policies, numpy and numba; the maps,
#: the policies and the server are imported when the command runs. tests/test_cli_startup.py
#: checks that the two agree.
DEFAULT_STEP_M = 0.5


def _fail(console: Console, message: str) -> None:
    console.print(f"[red]error:[/red] {message}", soft_wrap=True)
    raise typer.Exit(2)


def _table(stats: dict[str, Any]) -> Table:
    t = Table(title=f"policy sizes (original deployed policies: {ORIGINAL_SIZE} per room)")
    for col in ("room", "seconds", "iterations", "alphas", "mixands/alpha min-mean-max"):
        t.add_column(col, justify="right")
    for room, r in stats["rooms"].items():
        lo, mean, hi = r["mixands_per_alpha"]
        t.add_row(room, f"{r['seconds']:.1f}", f"{r['iterations']}"
                  + ("" if r["converged"] else " (cap)"), str(r["alphas"]),
                  f"{lo}-{mean:.1f}-{hi}")
    t.add_row("upper (PBVI)", f"{stats['upper_seconds']:.1f}", "", str(stats["upper_alphas"]),
              "", style="dim")
    return t


def solve(
    map_path: Annotated[Path, typer.Argument(help="Map file (or a bundled name: mapA).")],
    out: Annotated[Path | None, typer.Option(
        help="Policy file (default ./cnr-data/policies/<map>.policy.json.gz).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the belief sampling.")] = 0,
    n_beliefs: Annotated[int, typer.Option("--beliefs", help="Belief points per room.")] = 80,
    iterations: Annotated[int, typer.Option(help="Max Perseus iterations per room.")] = 30,
    tol: Annotated[float, typer.Option(help="Stop when values change less [reward].")] = 0.05,
    workers: Annotated[int, typer.Option(help="Processes solving rooms in parallel.")] = 2,
    upper_beliefs: Annotated[int, typer.Option(help="PBVI belief points (upper).")] = 200,
    upper_iterations: Annotated[int, typer.Option(help="PBVI iterations (upper).")] = 300,
    step_m: Annotated[float, typer.Option(help="Cop move per room-policy step [m].")] = (
        DEFAULT_STEP_M),
    cop_upper: Annotated[bool, typer.Option(
        "--cop-upper", help="Also solve the cop-aware upper POMDP (for HierarchyParams("
                            "upper='cop'), an experimental mode no better than the default).")
    ] = False,
    check: Annotated[bool, typer.Option(
        "--check", help="Only check that the file is current for this map (exit 2 if not).")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    progress_json: Annotated[bool, typer.Option(
        "--progress-json", help="Progress as JSON lines on stderr ({task, done, total}), for "
                                "programs that run the solve.")] = False,
) -> None:
    """Solve every room policy and the upper policy of a map, and write them to one file."""
    from rich.progress import BarColumn, TaskID, TextColumn, TimeElapsedColumn

    from cnr.progress import progress_bar
    from maps import resolve_map_path
    from maps.loader import MapError, load_map
    from policies.planning.policy_store import StalePolicyError
    from policies.planning.room_pomdp import RoomPOMDPParams
    from policies.planning.solve_map import UPPER_TASK, solve_policies
    from server.policy_file import (
        PolicyFileError,
        default_policy_path,
        load_policy_set,
        write_policy_set,
    )
    from server.solve_progress import progress_line

    console = Console(stderr=True, width=None if sys.stderr.isatty() else 120)
    try:
        world = load_map(resolve_map_path(map_path))
        room_params = replace(RoomPOMDPParams(), step_m=step_m)
    except MapError as e:
        _fail(console, "\n".join(str(p) for p in e.problems))
        raise  # unreachable: _fail exits
    except ValueError as e:
        _fail(console, str(e))
        raise
    path = out or default_policy_path(world)
    if check:
        try:
            ps = load_policy_set(path, world, None, room_params)
        except (StalePolicyError, PolicyFileError) as e:
            _fail(console, str(e))
            raise
        summary = {"path": str(path), "map": world.name, "current": True, "sizes": ps.sizes()}
        if as_json:
            typer.echo(json.dumps(summary, indent=2))
        else:
            console.print(f"{path}: current for map {world.name!r} ({len(ps.room_policies)} "
                          "rooms)")
        return

    with progress_bar(TextColumn("{task.description:>16}"), BarColumn(),
                      TextColumn("{task.completed}/{task.total} it"), TimeElapsedColumn(),
                      console=console, transient=as_json) as bar:
        tasks: dict[str, TaskID] = {UPPER_TASK: bar.add_task("upper", total=upper_iterations)}
        for r in world.room_names():
            tasks[r] = bar.add_task(r, total=iterations)

        def progress(task: str, done: int, total: int) -> None:
            if progress_json:
                sys.stderr.write(progress_line(task, done, total))
                sys.stderr.flush()
                return
            bar.update(tasks[task], completed=done, total=total)

        try:
            policy_set, stats = solve_policies(
                world, None, room_params, None, seed=seed, n_beliefs=n_beliefs,
                max_iterations=iterations, tol=tol, workers=workers,
                upper_n_beliefs=upper_beliefs, upper_max_iterations=upper_iterations,
                progress=progress, cop_upper=cop_upper)
        except ValueError as e:
            _fail(console, str(e))
            raise
    size = write_policy_set(path, policy_set)
    stats.update({"path": str(path), "bytes": size, "map": world.name,
                  "original_size": ORIGINAL_SIZE})
    if as_json:
        typer.echo(json.dumps(stats, indent=2))
        return
    out_console = Console(width=None if sys.stdout.isatty() else 120)
    out_console.print(_table(stats))
    out_console.print(f"wrote {path} ({size / 1e3:.0f} kB) in {stats['wall_seconds']:.1f} s "
                      f"with {workers} worker(s)")


def register(app: typer.Typer) -> None:
    """Add the ``solve`` command to ``app``."""
    app.command("solve")(solve)
