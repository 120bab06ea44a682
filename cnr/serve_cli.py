"""``cnr serve``, ``cnr demo`` and ``cnr export``; ``cnr/cli.py`` calls :func:`register`."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated, Any

import typer

HostOpt = Annotated[str, typer.Option(help="HTTP host to bind.")]
PortOpt = Annotated[int, typer.Option(help="HTTP port.")]
DataOpt = Annotated[Path | None, typer.Option(
    "--data-dir", help="Folder of the SQLite file and cached policies (CNR_DATA_DIR).")]
ListenOpt = Annotated[str | None, typer.Option(
    "--zenoh-listen", help="Comma-separated Zenoh listen endpoints (CNR_ZENOH_LISTEN).")]
ConnectOpt = Annotated[str | None, typer.Option(
    "--zenoh-connect", help="Comma-separated Zenoh router endpoints (CNR_ZENOH_CONNECT).")]
DEMO_RATE_HZ = 5.0
RateOpt = Annotated[float | None, typer.Option(
    "--rate", help="Policy loop rate [Hz] (CNR_POLICY_RATE_HZ).")]


def _settings(host: str, port: int, data_dir: Path | None, listen: str | None,
              connect: str | None, rate: float | None, **extra: Any) -> Any:
    from pydantic import ValidationError

    from server.settings import Settings

    over: dict[str, Any] = {"host": host, "port": port, **extra}
    for key, value in (("data_dir", data_dir), ("zenoh_listen", listen),
                       ("zenoh_connect", connect), ("policy_rate_hz", rate)):
        if value is not None:
            over[key] = value
    try:
        return Settings(**over)
    except ValidationError as err:
        raise typer.BadParameter(str(err)) from None


def _log_to_stderr() -> None:
    from robot_agent.cli import log_to_stderr

    log_to_stderr()
    # Each 3-D scene's websockets server logs "server listening on" its raw port, which
    # browsers cannot use (they reach the scene through the app): not worth an INFO line.
    logging.getLogger("websockets.server").setLevel(logging.WARNING)


def serve(host: HostOpt = "127.0.0.1", port: PortOpt = 8000, data_dir: DataOpt = None,
          zenoh_listen: ListenOpt = None, zenoh_connect: ConnectOpt = None,
          rate: RateOpt = None) -> None:
    """Run the server (settings from CNR_* variables; options override them)."""
    import uvicorn

    from server.app import create_app
    from server.http_guard import uvicorn_config

    _log_to_stderr()
    settings = _settings(host, port, data_dir, zenoh_listen, zenoh_connect, rate)
    if not settings.tokens():
        typer.echo("warning: no CNR_OPERATOR_TOKENS / CNR_EXPERIMENTER_TOKENS set: the API "
                   "will refuse every request", err=True)
    # The guarded protocol: request read deadline and connection cap (server/http_guard.py).
    uvicorn.Server(uvicorn_config(create_app(settings), settings, log_level="info")).run()


def demo(host: HostOpt = "127.0.0.1", port: PortOpt = 8000, data_dir: DataOpt = None,
         zenoh_listen: ListenOpt = None, zenoh_connect: ConnectOpt = None,
         rate: RateOpt = None,
         solve: Annotated[bool, typer.Option(help="Solve and cache the policies if missing.")]
         = True,
         map_file: Annotated[Path | None, typer.Option(
             "--map", help="Run on this map file (checked, kept in the maps folder) instead "
                           "of map A.")] = None) -> None:
    """Server + simulated cop, robber and cameras on map A (or --map FILE), one session
    running; prints the URL."""
    from maps.fields import MapError
    from server.demo import run_demo

    _log_to_stderr()
    # One session: the loop can run at 5 Hz (the heatmap and cop refresh live in the
    # browser); `cnr serve` keeps the testbed's 2 Hz, which holds for ten sessions.
    try:
        run_demo(_settings(host, port, data_dir or Path("cnr-data"), zenoh_listen,
                           zenoh_connect, rate if rate is not None else DEMO_RATE_HZ),
                 solve=solve, map_file=map_file)
    except MapError as e:
        for problem in e.problems:
            typer.echo(str(problem), err=True)
        raise typer.Exit(2) from None


def export(
    session_id: Annotated[str, typer.Argument(
        help="Session id, or the start of one that no other session shares (e.g. the 8 "
             "characters the panel shows).")],
    fmt: Annotated[str, typer.Option("--format", help="jsonl, csv or parquet.")] = "jsonl",
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("export"),
    db: Annotated[Path | None, typer.Option(help="SQLite file (default CNR_DATA_DIR's).")]
    = None,
) -> None:
    """Export a session's events (session.json + events.<format>) for analysis or replay."""
    from server.export import FORMATS, export_session
    from server.settings import Settings
    from server.store import EventStore, StoreError, UnknownSession

    if fmt not in FORMATS:
        raise typer.BadParameter(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    path = db or Settings().database_path
    if not path.is_file():
        raise typer.BadParameter(f"no database file {path}")
    try:
        with EventStore(path) as store:
            sid = store.resolve_session_id(session_id)
            paths = export_session(store, sid, fmt, out)  # type: ignore[arg-type]
    except (UnknownSession, StoreError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    for p in paths:
        typer.echo(str(p))


def register(app: typer.Typer) -> None:
    app.command("serve")(serve)
    app.command("demo")(demo)
    app.command("export")(export)
