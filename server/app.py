"""The FastAPI app factory. Nothing is opened at import: the lifespan opens the SQLite store,
the Zenoh session, the session manager (which rebuilds unfinished sessions from their events)
and, when enabled and available, the viser scene; and closes them in reverse order."""

from __future__ import annotations

import importlib.util
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.types import ASGIApp, Receive, Scope, Send

from server.manager import SessionManager, load_worlds
from server.sessions import InputRefused
from server.settings import Settings
from server.store import EventStore
from server.store_schema import UnknownSession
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


def _open_scene(settings: Settings, worlds: dict[str, Any]) -> Any:
    if not settings.viser_enabled or importlib.util.find_spec("server.scene") is None:
        return None
    from server import scene as scene_mod

    world = worlds["mapA"]
    scene = scene_mod.SceneServer(world, host=settings.host, port=settings.viser_port)
    scene.start()
    return scene


def create_app(settings: Settings | None = None) -> FastAPI:
    """The server for ``settings`` (default: from the ``CNR_*`` environment)."""
    cfg = settings if settings is not None else Settings()
    zenoh_settings = cfg.zenoh()  # fail now, with the field named, on a bad endpoint

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        cfg.database_path.parent.mkdir(parents=True, exist_ok=True)
        store = EventStore(cfg.database_path)
        bridge = ZenohBridge(zenoh_settings, cfg.site)
        scene = None
        manager: SessionManager | None = None
        try:
            bridge.start()
            worlds = load_worlds()
            scene = _open_scene(cfg, worlds)
            manager = SessionManager(
                store, bridge, worlds, rate_hz=cfg.policy_rate_hz,
                question_refresh_s=cfg.question_refresh_s,
                default_robot_id=cfg.default_robot_id,
                policy_dir=cfg.policy_dir or cfg.data_dir, scene=scene)
            app.state.store, app.state.bridge, app.state.scene = store, bridge, scene
            app.state.manager = manager
            restored = manager.restore()
            log.info("cnr server: %d session(s) restored from %s", restored, cfg.database_path)
            yield
        finally:
            if manager is not None:
                manager.close()
            if scene is not None:
                scene.stop()
            bridge.close()
            store.close()

    app = FastAPI(title="cnr: collaborative human-robot search", version="1",
                  lifespan=lifespan)
    app.state.settings = cfg
    app.state.tokens = cfg.tokens()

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

    from server.routers import health, inputs, sessions, ws

    for module in (health, sessions, inputs, ws):
        app.include_router(module.router, prefix="/api")
    app.add_middleware(BodyLimit, max_bytes=cfg.max_body_bytes)
    if (cfg.web_dir / "index.html").is_file():
        from fastapi.staticfiles import StaticFiles

        app.mount("/", StaticFiles(directory=cfg.web_dir, html=True), name="web")
    return app
