"""``cnr robot`` and ``cnr camera``: run simulated agents until Ctrl-C.

``cnr/cli.py`` calls :func:`register` to add the commands to its Typer app.
"""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Callable
from contextlib import AbstractContextManager
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    from maps.model import Map
    from robot_agent.zenoh_config import ZenohSettings

STATUS_EVERY_S = 5.0
#: ``robot_agent.zenoh_config.DEFAULT_ENDPOINT``, written out for the ``--connect`` help so that
#: defining the commands (``cnr --help``) imports neither zenoh nor numpy; the commands import
#: them when they run. tests/test_cli_startup.py checks that the two agree.
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class Role(StrEnum):
    cop = "cop"
    robber = "robber"


class Walk(StrEnum):
    random = "random"
    goal = "goal"


class ZMode(StrEnum):
    peer = "peer"
    client = "client"


MapOpt = Annotated[str, typer.Option("--map", help="Bundled map name or a map file path.")]
SiteOpt = Annotated[str, typer.Option(help="Site name: the second chunk of every key.")]
ConnectOpt = Annotated[list[str] | None, typer.Option(
    "--connect", help=f"Endpoint(s) to connect to (default {DEFAULT_ENDPOINT}).")]
ListenOpt = Annotated[list[str] | None, typer.Option(
    "--listen", help="Endpoint(s) to listen on (default: an ephemeral loopback port).")]
ZModeOpt = Annotated[ZMode, typer.Option("--zenoh-mode", help="peer, or client of a router.")]
UserOpt = Annotated[str | None, typer.Option(help="Zenoh usrpwd user.", envvar="CNR_ZENOH_USER")]
PassOpt = Annotated[str | None, typer.Option(help="Zenoh usrpwd password.",
                                             envvar="CNR_ZENOH_PASSWORD")]
CaOpt = Annotated[Path | None, typer.Option(help="TLS root CA certificate (PEM).")]
CertOpt = Annotated[Path | None, typer.Option(help="TLS certificate (PEM), for mutual TLS.")]
KeyOpt = Annotated[Path | None, typer.Option(help="TLS private key (PEM), for mutual TLS.")]


def _load_world(name_or_path: str) -> Map:
    from maps import BUNDLED, resolve_map_path
    from maps.loader import load_map

    path = resolve_map_path(name_or_path)
    if not path.exists():
        raise typer.BadParameter(f"no map file {path} (bundled maps: {', '.join(BUNDLED)})")
    return load_map(path)


def _settings(connect: list[str] | None, listen: list[str] | None, zmode: ZMode,
              user: str | None, password: str | None, tls_root_ca: Path | None,
              tls_cert: Path | None, tls_key: Path | None) -> ZenohSettings:
    from robot_agent.zenoh_config import ZenohSettings

    try:
        return ZenohSettings(
            mode=zmode.value, connect=tuple(connect or [DEFAULT_ENDPOINT]),
            listen=tuple(listen or ()), username=user, password=password,
            tls_root_ca=tls_root_ca, tls_cert=tls_cert, tls_key=tls_key,
            tls_mtls=tls_cert is not None,
        )
    except ValueError as err:
        raise typer.BadParameter(str(err)) from None


def _run_until_interrupted(node: AbstractContextManager[object],
                           describe: Callable[[], str]) -> None:
    # A process started in the background by a non-interactive shell inherits SIGINT ignored,
    # and Python then keeps it ignored: Ctrl-C and `kill -INT` must still stop an agent.
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
    stop = threading.Event()
    with node:
        try:
            while not stop.wait(STATUS_EVERY_S):
                typer.echo(describe())
        except KeyboardInterrupt:
            typer.echo("stopping")


def log_to_stderr() -> None:
    """The agents' and the server's log: INFO and up on stderr, time and logger named."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")


def robot(
    role: Annotated[Role, typer.Option(help="cop or robber.")] = Role.cop,
    robot_id: Annotated[str, typer.Option("--id", help="Robot id (key chunk).")] = "cop1",
    site: SiteOpt = "lab",
    map_name: MapOpt = "mapA",
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    mode: Annotated[Walk, typer.Option(help="Robber walk: random or goal.")] = Walk.random,
    zenoh_mode: ZModeOpt = ZMode.peer,
    user: UserOpt = None,
    password: PassOpt = None,
    tls_root_ca: CaOpt = None,
    tls_cert: CertOpt = None,
    tls_key: KeyOpt = None,
) -> None:
    """Run a simulated cop (odometry, detections, camera) or robber (true pose)."""
    import numpy as np

    from robot_agent import wire
    from robot_agent.nodes import CopNode, RobberNode

    log_to_stderr()
    try:
        wire.validate_id(robot_id, "--id")
        wire.validate_id(site, "--site")
    except ValueError as err:
        raise typer.BadParameter(str(err)) from None
    world = _load_world(map_name)
    settings = _settings(connect, listen, zenoh_mode, user, password, tls_root_ca, tls_cert,
                         tls_key)
    rng = np.random.default_rng(seed)
    with settings.open() as session:
        if role is Role.cop:
            cop = CopNode(session, site, robot_id, world, rng)
            typer.echo(f"cop {robot_id} on {world.name}: odometry on "
                       f"{wire.odom_key(site, robot_id)}, waypoints on "
                       f"{wire.waypoint_key(site, robot_id)} (Ctrl-C to stop)")

            def cop_status() -> str:
                p = cop.sim.pose
                return (f"cop {robot_id}: ({p.x_m:.2f}, {p.y_m:.2f}) {p.heading_rad:+.2f} rad, "
                        f"{len(cop.sim.waypoints)} waypoint(s) left, {cop.detections} "
                        f"detection(s), rx {cop.stats.snapshot()}")

            _run_until_interrupted(cop, cop_status)
        else:
            robber = RobberNode(session, site, robot_id, world, rng, mode=mode.value)
            typer.echo(f"robber {robot_id} on {world.name} ({mode.value} walk): truth on "
                       f"{wire.truth_key(site, robot_id)} (Ctrl-C to stop)")

            def robber_status() -> str:
                p = robber.sim.pose
                room = world.room_at(p.x_m, p.y_m)
                return f"robber {robot_id}: ({p.x_m:.2f}, {p.y_m:.2f}) in {room}"

            _run_until_interrupted(robber, robber_status)


def camera(
    camera_id: Annotated[str, typer.Option(
        "--id", help="Camera id or name (e.g. study-camera), or 'all'.")] = "all",
    site: SiteOpt = "lab",
    map_name: MapOpt = "mapA",
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    rate_hz: Annotated[float, typer.Option("--rate", help="Frames per second per camera.")] = 2.0,
    zenoh_mode: ZModeOpt = ZMode.peer,
    user: UserOpt = None,
    password: PassOpt = None,
    tls_root_ca: CaOpt = None,
    tls_cert: CertOpt = None,
    tls_key: KeyOpt = None,
) -> None:
    """Run the map's simulated security cameras (JPEG frames, robber drawn when seen)."""
    from robot_agent import wire
    from robot_agent.nodes import CameraNode

    log_to_stderr()
    world = _load_world(map_name)
    settings = _settings(connect, listen, zenoh_mode, user, password, tls_root_ca, tls_cert,
                         tls_key)
    names = None if camera_id == "all" else [camera_id]
    with settings.open() as session:
        try:
            node = CameraNode(session, site, world, names, rate_hz=rate_hz)
        except ValueError as err:
            raise typer.BadParameter(str(err)) from None
        for cid, cam in node.cameras:
            typer.echo(f"camera {cam.name!r} -> {wire.camera_frame_key(site, cid)}")

        def status() -> str:
            return f"cameras: {node.frames_published} frame(s) published"

        _run_until_interrupted(node, status)


def register(app: typer.Typer) -> None:
    """Add the ``robot`` and ``camera`` commands to ``app``."""
    app.command("robot")(robot)
    app.command("camera")(camera)
