"""``cnr trace``: one simulated run, step by step (what was asked and heard, where the cop went).

Light at import (``cnr --help`` loads this); the simulation is imported when it runs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from cnr.experiment.names import AGENTS, CONDITIONS, HIERARCHY
from cnr.tables import results_table


def trace(
    map_path: Annotated[Path, typer.Option("--map", help="Map file (or a bundled name: mapA).")],
    start_room: Annotated[str, typer.Option(help="The robber's start room.")],
    seed: Annotated[int, typer.Option(help="The run's seed (as in `cnr experiment`).")] = 0,
    condition: Annotated[str, typer.Option(
        help=f"Input condition: {', '.join(CONDITIONS)}.")] = "both",
    policy: Annotated[str, typer.Option(help=f"Agent: {', '.join(AGENTS)}.")] = HIERARCHY,
    policies: Annotated[Path | None, typer.Option(
        help="Solved policy file (default ./cnr-data/policies/<map>.policy.json.gz).")] = None,
    max_steps: Annotated[int, typer.Option(help="Steps before the run counts as a miss.")] = 300,
    out: Annotated[Path | None, typer.Option(help="Write the rows as JSON here.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Run one episode and print each step: the rooms of cop and robber, the search room, the
    questions the agent would ask, and what was fused (answers and pushes)."""
    from cnr.experiment.agents import PolicyFileLoader, make_agent
    from cnr.experiment.episode import EpisodeParams
    from cnr.experiment.trace import switches, trace_run
    from maps import resolve_map_path
    from maps.loader import MapError, load_map
    from server.policy_file import default_policy_path

    err = Console(stderr=True)
    try:
        world = load_map(resolve_map_path(map_path))
    except (MapError, OSError, ValueError) as e:
        err.print(f"[red]error:[/red] --map {map_path}: {e}")
        raise typer.Exit(2) from None
    if start_room not in world.room_names():
        raise typer.BadParameter(f"{start_room!r} is not a room of {world.name}; rooms: "
                                 f"{', '.join(world.room_names())}", param_hint="--start-room")
    if condition not in CONDITIONS:
        raise typer.BadParameter(f"{condition!r}; known: {', '.join(CONDITIONS)}",
                                 param_hint="--condition")
    hierarchy = None
    if policy in (HIERARCHY, "never_ask"):
        try:
            hierarchy = PolicyFileLoader(str(policies or default_policy_path(world)))(world)
        except ValueError as e:
            err.print(f"[red]error:[/red] {e}")
            raise typer.Exit(2) from None
    try:
        agent = make_agent(policy, world, hierarchy, seed)
        result, rows = trace_run(world, agent, condition, start_room, seed,
                                 EpisodeParams(max_steps=max_steps))
    except ValueError as e:
        err.print(f"[red]error:[/red] {e}")
        raise typer.Exit(2) from None
    figures: dict[str, Any] = {"map": world.name, "policy": policy, "condition": condition,
                               "start_room": start_room, "seed": seed, "steps": result.steps,
                               "captured": result.captured, **switches(rows), "rows": rows}
    if out is not None:
        out.write_text(json.dumps(figures, indent=2) + "\n")
    if as_json:
        typer.echo(json.dumps(figures, indent=2))
        return
    table = results_table(
        f"{world.name}, {policy} under {condition}, robber from the {start_room}, seed {seed}: "
        f"{'captured' if result.captured else 'not captured'} in {result.steps} steps",
        ("step", "cop in", "robber in", "searching", "fused", "would ask"))
    for r in rows:
        d = r.get("decision") or {}
        table.add_row(str(r["step"]), r.get("cop_room") or "", r.get("robber_room") or "",
                      d.get("search_room") or "", "; ".join(r.get("fused", [])),
                      " | ".join(d.get("questions", [])[:2]))
    Console(width=None if sys.stdout.isatty() else 160).print(table)
    err.print(f"search room switches: {figures['search_room_switches']} "
              f"({figures['switches_on_an_answer']} in a step that fused an answer)")


def register(app: typer.Typer) -> None:
    """Add the ``trace`` command to ``app``."""
    app.command("trace")(trace)
