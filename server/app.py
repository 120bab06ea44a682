"""The FastAPI app factory. Nothing is opened at import: the lifespan opens the SQLite store,
the Zenoh session, when enabled the two viser scenes, and the session manager (which rebuilds
unfinished sessions from their events); and closes them in reverse order.

The scenes listen on loopback only, their raw ports demand a per-process key
(:mod:`server.scene_key`; viser has no authentication), and browsers reach them through
:class:`server.scene_proxy.ViserProxy`: ``/viser/`` for any valid token's ticket (operators
and experimenters), ``/viser-exp/`` for experimenters' only, the latter drawing the robber's
truth. Tickets: :mod:`server.routers.tickets`.
"""

from __future__ import annotations

import functools
import logging
import shlex
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.types import ASGIApp, Receive, Scope, Send

from server import scene_key
from server.auth import Grants, Principal
from server.checkpoints import CheckpointStore, checkpoint_path
from server.manager import SessionManager
from server.map_library import load_library
from server.odom_gate import OdomLimits
from server.planner import load_hierarchical
from server.scene_proxy import ViserProxy, mount_viser_proxy
from server.sessions import InputRefused
from server.settings import Settings
from server.solve_jobs import SolveJobs
from server.solve_progress import SolveProgress, SolvingFallback
from server.store import EventStore
from server.store_schema import UnknownSession
from server.tickets import TICKET_TTL_S, Tickets
from server.zenoh_bridge import ZenohBridge

log = logging.getLogger(__name__)


class BodyLimit:
    """Refuse request bodies over ``max_bytes`` (413) and bodies of unknown length (411)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["method"] in ("POST", "PUT", "PATCH"):
            headers = dict(scope["headers"])
            length = headers.get(b"content-length")
            problem = None
            if length is None and b"chunked" in headers.get(b"transfer-encoding", b""):
                problem = (411, "a Content-Length header is required")
            elif length is not None and (not length.isdigit() or int(length) > self.max_bytes):
                problem = (413, f"request body over {self.max_bytes} bytes")
            if problem is not None:
                resp = JSONResponse({"detail": problem[1]}, status_code=problem[0])
                await resp(scope, receive, send)
                return
        await self.app(scope, receive, send)


def _clean_errors(errors: list[Any]) -> list[dict[str, Any]]:
    # Never echo the offending input: NaN or 1e999 would break the JSON response (500).
    return [{"loc": [str(p) for p in e.get("loc", ())], "msg": str(e.get("msg", "")),
             "type": str(e.get("type", ""))} for e in errors]


#: How long a scene cookie (got for a one-time ticket) lets a browser reload the 3-D scene.
SCENE_COOKIE_S = 12 * 3600.0

#: Where the scenes are served (advertised by /api/health) and the app.state attribute of each.
SCENE_PATHS = {"operator": "/viser/", "experimenter": "/viser-exp/"}
_SCENE_STATE = {"operator": "scene", "experimenter": "scene_exp"}


def _open_scenes(settings: Settings, worlds: dict[str, Any]) -> dict[str, Any]:
    """The operator's scene (never any truth) and the experimenter's (``show_truth``)."""
    from server.scene import SceneServer  # viser loads only when the scenes are wanted

    world = worlds.get(settings.viser_map)
    if world is None:
        raise ValueError(f"viser_map: unknown map {settings.viser_map!r}; known: "
                         f"{', '.join(sorted(worlds))}")
    scenes: dict[str, Any] = {}
    try:
        for role, port, truth in (("operator", settings.viser_port, False),
                                  ("experimenter", settings.viser_exp_port, True)):
            scenes[role] = SceneServer(world, host=settings.viser_host, port=port,
                                       show_truth=truth).start()
    except BaseException:
        for sc in scenes.values():
            sc.stop()
        raise
    return scenes


def _mount_scenes(app: FastAPI) -> None:
    """Proxies for both scenes; the upstream port is read per request (bound in the lifespan;
    port 0 before that, which fails as 502)."""

    def port_of(role: str) -> int:
        scene = getattr(app.state, _SCENE_STATE[role], None)
        return 0 if scene is None else int(scene.port)

    def redeem(scene: str, ticket: str) -> str | None:
        # A one-time ticket for this scene becomes a cookie good for SCENE_COOKIE_S.
        held = app.state.scene_tickets.redeem(ticket)
        if held is None or held[1] != scene:
            return None
        cookie: str = app.state.scene_cookies.issue(held)
        return cookie

    def cookie_ok(scene: str, cookie: str) -> bool:
        held = app.state.scene_cookies.peek(cookie)
        return held is not None and held[1] == scene

    for role, path in SCENE_PATHS.items():
        mount_viser_proxy(app, ViserProxy(
            functools.partial(port_of, role), functools.partial(cookie_ok, role),
            functools.partial(redeem, role), prefix=path.rstrip("/"),
            upstream_headers=scene_key.upstream_headers()))


def create_app(settings: Settings | None = None) -> FastAPI:
    """The server for ``settings`` (default: from the ``CNR_*`` environment)."""
    cfg = settings if settings is not None else Settings()
    zenoh_settings = cfg.zenoh()  # fail now, with the field named, on a bad endpoint

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        cfg.database_path.parent.mkdir(parents=True, exist_ok=True)
        store = EventStore(cfg.database_path)
        checkpoints = CheckpointStore(checkpoint_path(cfg.database_path),
                                      every_steps=cfg.checkpoint_steps)
        bridge = ZenohBridge(zenoh_settings, cfg.site,
                             OdomLimits(max_speed_mps=cfg.robot_max_speed_mps),
                             max_agents=cfg.max_agents, max_frame_bytes=cfg.max_frame_bytes)
        scenes: dict[str, Any] = {}
        manager: SessionManager | None = None
        solve_jobs: SolveJobs | None = None
        try:
            bridge.start()
            library = load_library(cfg.maps_folder)
            worlds = library.worlds
            if cfg.viser_enabled:
                scenes = _open_scenes(cfg, worlds)
            for role, attr in _SCENE_STATE.items():
                setattr(app.state, attr, scenes.get(role))
            app.state.scene_paths = dict(SCENE_PATHS) if scenes else None
            manager = SessionManager(
                store, bridge, worlds, rate_hz=cfg.policy_rate_hz,
                question_refresh_s=cfg.question_refresh_s,
                default_robot_id=cfg.default_robot_id,
                policy_dir=cfg.policy_dir or cfg.data_dir, scenes=list(scenes.values()),
                robot_grace_s=cfg.robot_grace_s, odom_stale_s=cfg.odom_stale_s,
                checkpoints=checkpoints)
            app.state.store, app.state.bridge = store, bridge
            app.state.manager = manager
            app.state.maps = library
            policy_dir = cfg.policy_dir or cfg.data_dir

            def on_solved(world: Any) -> None:
                planner = load_hierarchical(world, policy_dir)
                if planner is None:
                    raise RuntimeError(f"no usable policy for {world.name} in {policy_dir}")
                manager.set_planner(world, planner)

            def on_start(world: Any, progress: SolveProgress) -> None:
                manager.set_planner(world, SolvingFallback(world, progress))

            app.state.solve_jobs = solve_jobs = SolveJobs(
                policy_dir, on_solved, tuple(shlex.split(cfg.solve_args)), on_start)
            app.state.grants = Grants(store)
            restored = manager.restore()
            log.info("cnr server: %d session(s) restored from %s", restored, cfg.database_path)
            yield
        finally:
            if solve_jobs is not None:
                solve_jobs.stop_all()
            if manager is not None:
                manager.close()
            for attr in _SCENE_STATE.values():
                setattr(app.state, attr, None)
            app.state.scene_paths = None
            for sc in scenes.values():
                sc.stop()
            bridge.close()
            checkpoints.close()
            store.close()

    app = FastAPI(title="cnr: collaborative human-robot search", version="1",
                  lifespan=lifespan)
    app.state.settings = cfg
    app.state.tokens = cfg.tokens()
    # (Principal, session id or scene name); tickets work once, within TICKET_TTL_S.
    app.state.ws_tickets = Tickets[tuple[Principal, str]](TICKET_TTL_S)
    app.state.scene_tickets = Tickets[tuple[Principal, str]](TICKET_TTL_S)
    app.state.scene_cookies = Tickets[tuple[Principal, str]](SCENE_COOKIE_S)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": _clean_errors(list(exc.errors()))}, status_code=422)

    @app.exception_handler(InputRefused)
    async def _refused(_: Request, exc: InputRefused) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=exc.status)

    @app.exception_handler(UnknownSession)
    async def _unknown(_: Request, exc: UnknownSession) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(ValueError)
    async def _value(_: Request, exc: ValueError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=422)

    from server.routers import health, inputs, maps_admin, sessions, tickets, ws

    # maps_admin first: its /maps/problems must not be taken for a map named "problems".
    for module in (maps_admin, health, sessions, inputs, tickets, ws):
        app.include_router(module.router, prefix="/api")
    app.add_middleware(BodyLimit, max_bytes=cfg.max_body_bytes)
    if cfg.viser_enabled:
        _mount_scenes(app)  # before the panel's catch-all "/" mount
    if (cfg.web_dir / "index.html").is_file():
        from fastapi.staticfiles import StaticFiles

        app.mount("/", StaticFiles(directory=cfg.web_dir, html=True), name="web")
    return app
