"""``cnr experiment``: the simulated experiment from the command line.

Register it with ``register(app)`` on the ``cnr`` Typer app.
"""

from __future__ import annotations

import itertools
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from cnr.experiment.names import AGENTS, BASELINES, CONDITIONS, HIERARCHY
from cnr.progress import progress_bar
from cnr.tables import results_table

# The experiment itself (numpy, numba, the policies, the simulation) is imported when a command
# runs, not when `cnr --help` defines them.
if TYPE_CHECKING:
    from maps.model import Map
    from robot_agent.human_params import HumanParams

#: Default number of robber start rooms on a map the paper did not run (it used three on A).
N_START_ROOMS = 3
#: The robber start rooms of the paper's experiments (Section IV: "the Library, the Study,
#: and the Kitchen" on map A; "the Billiard Room and the Study" on map C), which are also
#: where the robber starts in the bundled mapA logs.
PAPER_START_ROOMS: dict[str, tuple[str, ...]] = {
    "mapA": ("library", "study", "kitchen"),
    "mapC": ("billiard room", "study"),
}


def default_start_rooms(world: Map) -> list[str]:
    """The paper's start rooms on the paper's maps (when the map still has those rooms),
    else the :data:`N_START_ROOMS` rooms farthest from the cop (:func:`far_rooms`)."""
    paper = PAPER_START_ROOMS.get(world.name, ())
    if paper and all(r in world.room_names() for r in paper):
        return list(paper)
    return far_rooms(world)


def far_rooms(world: Map, n: int = N_START_ROOMS) -> list[str]:
    """The ``n`` rooms whose centroids are farthest from the cop's start along the door-to-door
    route (ties in map order); the cop's own room is never among them."""
    from cnr.experiment.agents import room_tour
    from policies.planning.room_paths import waypoints

    start = (world.cop_start.x_m, world.cop_start.y_m)
    here = world.room_at(*start)

    def route_m(room: str) -> float:
        pts = waypoints(world, start, world.room(room).centroid_xy)
        return sum(((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2) ** 0.5
                   for a, b in itertools.pairwise(pts))

    rooms = [r for r in room_tour(world, here or world.room_names()[0]) if r != here]
    order = sorted(rooms, key=lambda r: (-route_m(r), world.room_names().index(r)))
    return sorted(order[:n], key=world.room_names().index)


def human_params(world: Map, assignments: list[str]) -> HumanParams:
    """The default simulated operator with ``--human KEY=VALUE`` settings applied; watched
    cameras are checked against ``world`` here, not in every worker."""
    from cnr.experiment.overrides import apply_overrides
    from robot_agent.human_params import HumanParams, watched_cameras

    params = apply_overrides(HumanParams(), assignments, "--human")
    try:
        watched_cameras(world, params)
    except ValueError as e:
        raise ValueError(f"--human: {e}") from None
    return params


def _split(value: str | None) -> list[str] | None:
    return None if value is None else [v.strip() for v in value.split(",") if v.strip()]


def _fail(console: Console, message: str) -> None:
    console.print(f"[red]error:[/red] {message}", soft_wrap=True)
    raise typer.Exit(2)


def _solve(world: Map, path: Path, workers: int, console: Console) -> None:
    """Solve the map's policies into ``path`` with the solver's per-room progress."""
    from policies.planning.solve_map import UPPER_TASK, solve_policies
    from server.policy_file import write_policy_set

    console.print(f"no policy file at {path}: solving the policies of {world.name!r}")
    with progress_bar(TextColumn("{task.description:>16}"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), console=console) as bar:
        tasks = {UPPER_TASK: bar.add_task("upper", total=None)}
        for r in world.room_names():
            tasks[r] = bar.add_task(r, total=None)

        def progress(task: str, done: int, total: int) -> None:
            bar.update(tasks[task], completed=done, total=total)  # stale reports are dropped

        policy_set, _ = solve_policies(world, workers=workers, progress=progress)
    write_policy_set(path, policy_set)
    console.print(f"wrote {path}")


def experiment(
    map_path: Annotated[Path, typer.Option("--map", help="Map file (or a bundled name: mapA).")],
    out: Annotated[Path, typer.Option(help="Output folder (runs.csv, summary.json, PNGs).")],
    seeds: Annotated[int, typer.Option(help="Seeds per (condition, start room).")] = 50,
    workers: Annotated[int, typer.Option(help="Worker processes.")] = 2,
    start_rooms: Annotated[str | None, typer.Option(
        help="Comma-separated robber start rooms (default: the paper's on its maps, else the "
             "3 farthest from the cop).")
    ] = None,
    max_steps: Annotated[int, typer.Option(help="Steps before a run counts as a miss.")] = 300,
    policies: Annotated[Path | None, typer.Option(
        help="Solved policy file; solved and cached there if missing "
             "(default ./cnr-data/policies/<map>.policy.json.gz).")] = None,
    conditions: Annotated[str, typer.Option(help="Comma-separated input conditions.")] = (
        ",".join(CONDITIONS)),
    baselines: Annotated[str, typer.Option(help="Comma-separated baselines ('' for none).")] = (
        ",".join(BASELINES)),
    policy: Annotated[str, typer.Option(
        help=f"Agent under the conditions: {', '.join(AGENTS)}.")] = HIERARCHY,
    robber_mode: Annotated[str, typer.Option(
        help="Robber motion: goal (wanders between objects, like the testbed's) or random.",
    )] = "goal",
    seed: Annotated[int, typer.Option(help="Entropy of every run's seed sequence.")] = 0,
    human: Annotated[list[str] | None, typer.Option(
        help="Simulated operator setting KEY=VALUE (a HumanParams field, e.g. p_correct=1 or "
             "answer_delay_s=3); repeat for several.")] = None,
    oracle_questions: Annotated[bool, typer.Option(
        help="Diagnostic ceiling: each step first asks about the robber's true room.")] = False,
) -> None:
    """Run the paper's four input conditions and the baselines on simulated worlds."""
    from cnr.experiment.agents import PolicyFileLoader
    from cnr.experiment.episode import EpisodeParams
    from cnr.experiment.runner import run_experiment
    from maps import resolve_map_path
    from maps.loader import MapError, load_map
    from server.policy_file import default_policy_path

    console = Console(stderr=True, width=None if sys.stderr.isatty() else 120)
    try:
        world = load_map(resolve_map_path(map_path))
    except (MapError, OSError, ValueError) as e:
        _fail(console, f"--map {map_path}: {e}")
        raise
    rooms = _split(start_rooms) or default_start_rooms(world)
    conds = _split(conditions) or []
    bases = _split(baselines) or []
    try:
        params = EpisodeParams(max_steps=max_steps, robber_mode=robber_mode,
                               oracle_room_question=oracle_questions,
                               human=human_params(world, human or []))
    except ValueError as e:
        _fail(console, str(e))
        raise
    loader = None
    if policy == HIERARCHY or "never_ask" in bases:
        path = policies or default_policy_path(world)
        if not path.exists():
            _solve(world, path, workers, console)
        loader = PolicyFileLoader(str(path))
        try:
            loader(world)  # fail here, not in every worker, on a stale or broken file
        except ValueError as e:
            _fail(console, str(e))
    console.print(f"map {world.name}: start rooms {rooms}, {seeds} seeds, conditions {conds}, "
                  f"baselines {bases}, {workers} worker(s)")
    if human or oracle_questions:
        console.print(f"operator: {', '.join(human or []) or 'default'}"
                      + ("; oracle questions (a diagnostic ceiling)" if oracle_questions else ""))
    t0 = time.perf_counter()
    with progress_bar(TextColumn("runs"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), TimeRemainingColumn(), console=console) as bar:
        task = bar.add_task("runs", total=None)
        try:
            result = run_experiment(
                world, seeds, rooms, conds, bases, workers, out,
                lambda done, total: bar.update(task, completed=done, total=total),
                params=params, policy_loader=loader, condition_policy=policy, entropy=seed)
        except ValueError as e:
            _fail(console, str(e))
            raise
    elapsed = time.perf_counter() - t0
    table = results_table(f"{world.name}: steps to capture ({result.summary['ci_method']})",
                         ("cell", "mean steps", "95% CI", "capture rate", "runs"))
    for group in ("conditions", "baselines"):
        for name, s in result.summary[group].items():
            lo, hi = s["ci95"]
            table.add_row(name if group == "conditions" else f"baseline {name}",
                          f"{s['mean_steps']:.1f}", f"[{lo:.1f}, {hi:.1f}]",
                          f"{s['capture_rate']:.2f}", str(s["runs"]))
    out_console = Console(width=None if sys.stdout.isatty() else 120)
    out_console.print(table)
    for t in real_logs_tables(result.summary.get("real_logs")):
        out_console.print(t)
    console.print(f"wrote {out}/runs.csv, summary.json and plots in {elapsed:.0f} s")


def real_logs_tables(real: dict[str, Any] | None) -> list[Table]:
    """The real runs against draws of the simulation in their design (``summary.json``'s
    ``real_logs``, :mod:`cnr.experiment.log_contrast`); none when there are no logs."""
    if not real:
        return []
    if "error" in real:
        t = Table(title="real logs: not compared")
        t.add_column("reason")
        t.add_row(real["error"])
        return [t]
    conds = results_table("real logs (one run per start room) against the simulation's runs "
                         "drawn in the same design",
                         ("condition", "logs mean", "sim mean", "sim 3-run 95% range",
                          "sim 3-run means <= logs"))
    for name, c in real["conditions"].items():
        lo, hi = c["sim_design_range95"]
        conds.add_row(name, f"{c['logs_mean']:.1f}", f"{c['sim_mean']:.1f}",
                      f"[{lo:.1f}, {hi:.1f}]", f"{c['logs_mean_quantile']:.2f}")
    if real["skipped"]:
        conds.caption = ("not compared (no simulated run from each logged start room): "
                         + ", ".join(real["skipped"]))
    pairs = results_table("differences: the logs' own evidence, and how often the simulation "
                         "gives a gap as large",
                         ("pair", "logs diff", "logs permutation p", "sim 3v3 diff",
                          "sim gaps as large"))
    for name, p in real["pairs"].items():
        pairs.add_row(name, f"{p['logs_diff']:+.1f}", f"{p['logs_permutation_p']:.2f}",
                      f"{p['sim_design_diff_mean']:+.1f}", f"{p['sim_p_as_extreme']:.2f}")
    return [conds, pairs]


def register(app: typer.Typer) -> None:
    """Add the ``experiment`` command to ``app``."""
    app.command("experiment")(experiment)


def main() -> None:  # pragma: no cover - until cnr.cli registers the command
    app = typer.Typer(add_completion=False)
    register(app)
    app()
