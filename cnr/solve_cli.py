"""``cnr solve MAP``: solve all room policies and the upper policy of a map into one file.

The file is gzip JSON (``policies.policy_store`` format, with map digest, parameters and
solver versions), written atomically (temp file + rename) so a reader never sees half a
file. ``load_policy_set`` refuses a file solved for another map, other parameters or another
solver version; ``cnr solve MAP --check`` does that check from the command line (exit 2).
"""

from __future__ import annotations

import gzip
import json
import os
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TaskID, TextColumn, TimeElapsedColumn
from rich.table import Table

from maps import resolve_map_path
from policies.fusion_params import FusionParams
from policies.map_loader import MapError, load_map
from policies.map_model import Map
from policies.policy_store import PolicySet, StalePolicyError
from policies.room_pomdp import RoomPOMDPParams
from policies.room_pomdp_upper import UpperParams

__all__ = ["DATA_DIR", "default_policy_path", "load_policy_set", "read_policy_file",
           "register", "write_policy_set"]

DATA_DIR = Path("cnr-data")
#: The original deployed policies (paper's testbed): per room 37-55 alphas of 12-29 mixands.
ORIGINAL_SIZE = "37-55 alphas x 12-29 mixands"


class PolicyFileError(ValueError):
    """A policy file that cannot be read at all (missing, not gzip, not JSON)."""


def default_policy_path(world: Map, data_dir: Path = DATA_DIR) -> Path:
    return data_dir / "policies" / f"{world.name}.policy.json.gz"


def write_policy_set(path: Path, policy_set: PolicySet) -> int:
    """Write gzip JSON atomically; returns the file size in bytes."""
    path.parent.mkdir(parents=True, exist_ok=True)
    data = json.dumps(policy_set.to_dict(), separators=(",", ":")).encode("utf-8")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o644)  # mkstemp's 0600 would survive the rename
        with os.fdopen(fd, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as gz:
            gz.write(data)
            gz.flush()
            raw.flush()
            os.fsync(raw.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path.stat().st_size


def read_policy_file(path: Path) -> dict[str, Any]:
    try:
        with gzip.open(path, "rt", encoding="utf-8") as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise PolicyFileError(f"{path}: no policy file; solve it with `cnr solve`") from None
    except (OSError, EOFError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise PolicyFileError(f"{path}: not a gzip JSON policy file ({e})") from None
    if not isinstance(data, dict):
        raise PolicyFileError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def load_policy_set(
    path: Path, world: Map, upper_params: UpperParams | None = None,
    room_params: RoomPOMDPParams | None = None, fusion_params: FusionParams | None = None,
) -> PolicySet:
    """The policy set in ``path`` for ``world`` and the live parameters; raises
    ``StalePolicyError`` (naming what differs) or ``PolicyFileError``."""
    data = read_policy_file(path)
    try:
        return PolicySet.from_dict(data, world, upper_params, room_params, fusion_params)
    except StalePolicyError as e:
        raise StalePolicyError(f"{path}: {e}") from None
    except (KeyError, TypeError, ValueError) as e:
        raise PolicyFileError(f"{path}: malformed policy file ({type(e).__name__}: {e})") from None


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
        RoomPOMDPParams().step_m),
    check: Annotated[bool, typer.Option(
        "--check", help="Only check that the file is current for this map (exit 2 if not).")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Solve every room policy and the upper policy of a map, and write them to one file."""
    from policies.solve_all import UPPER_TASK, solve_policies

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

    with Progress(TextColumn("{task.description:>16}"), BarColumn(),
                  TextColumn("{task.completed}/{task.total} it"), TimeElapsedColumn(),
                  console=console, transient=as_json) as bar:
        tasks: dict[str, TaskID] = {UPPER_TASK: bar.add_task("upper", total=upper_iterations)}
        for r in world.room_names():
            tasks[r] = bar.add_task(r, total=iterations)

        def progress(task: str, done: int, total: int) -> None:
            bar.update(tasks[task], completed=done, total=total)

        try:
            policy_set, stats = solve_policies(
                world, None, room_params, None, seed=seed, n_beliefs=n_beliefs,
                max_iterations=iterations, tol=tol, workers=workers,
                upper_n_beliefs=upper_beliefs, upper_max_iterations=upper_iterations,
                progress=progress)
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
