"""A secret key that viser's raw loopback port demands, so that only our proxy reaches it.

viser has no authentication (docs/libraries.md, "viser"), and a loopback port is open to every
local user and process: the experimenter's scene there served the robber's truth to anyone.
viser serves HTTP and its WebSocket through ``websockets.asyncio.server.serve`` with a
``process_request`` hook; :func:`install` wraps that call, for viser's servers only, with a
check of the ``X-Cnr-Scene-Key`` header (403 without it). :class:`server.scene_proxy.ViserProxy`
sends the header on every request it forwards (:func:`upstream_headers`).

This reaches into how viser starts its server; ``tests/test_server_viser.py`` fails loudly
if a viser release stops calling ``serve`` this way (the raw port would answer again).
"""

from __future__ import annotations

import hmac
import http
import inspect
import secrets
import sys
import threading
from typing import Any

import websockets.asyncio.server

HEADER = "X-Cnr-Scene-Key"
_key: str | None = None
_lock = threading.Lock()


def key() -> str:
    """This process's scene key (made on first use; never logged, never sent to browsers)."""
    global _key
    with _lock:
        if _key is None:
            _key = secrets.token_urlsafe(32)
        return _key


def upstream_headers() -> dict[str, str]:
    return {HEADER: key()}


def _checked(inner: Any) -> Any:
    secret = key().encode()

    def refuse(connection: Any, request: Any) -> Any:
        given = str(request.headers.get(HEADER, "")).encode()
        if hmac.compare_digest(given, secret):
            return None
        return connection.respond(http.HTTPStatus.FORBIDDEN, "scene key required\n")

    if inner is not None and inspect.iscoroutinefunction(inner):
        async def check_async(connection: Any, request: Any) -> Any:
            return refuse(connection, request) or await inner(connection, request)
        return check_async

    def check(connection: Any, request: Any) -> Any:
        denied = refuse(connection, request)
        if denied is not None or inner is None:
            return denied
        return inner(connection, request)
    return check


def install() -> None:
    """Make every viser server started from now on demand the key (idempotent)."""
    with _lock:
        original = websockets.asyncio.server.serve
        if getattr(original, "_cnr_scene_key", False):
            return

        def serve(*args: Any, **kwargs: Any) -> Any:
            caller = sys._getframe(1).f_globals.get("__name__", "")
            if str(caller).startswith("viser"):
                kwargs["process_request"] = _checked(kwargs.get("process_request"))
            return original(*args, **kwargs)

        serve._cnr_scene_key = True  # type: ignore[attr-defined]
        websockets.asyncio.server.serve = serve  # type: ignore[misc, assignment]
