"""An authenticating reverse proxy (ASGI) in front of a loopback viser server.

viser has no authentication and serves its page and its WebSocket on one port
(docs/libraries.md, "viser"). The service keeps viser on 127.0.0.1 and mounts
:class:`ViserProxy` at ``/viser``: every HTTP GET and every WebSocket is forwarded only with a
credential: a one-time ``?ticket=`` (``POST /api/scene-ticket``), which ``redeem_ticket``
exchanges for a scene cookie, or that ``cnr_scene`` cookie, which ``check_cookie`` accepts.
No bearer token ever rides in the URL or the cookie (URLs end up in access logs). Requests
forwarded upstream carry ``upstream_headers`` (the scene's secret key, which viser's raw
port demands: :mod:`server.scene`).

Why a cookie: the viser page derives its WebSocket address from the page address with the
query dropped (``/viser/?ticket=T`` connects to ``ws://host/viser``), so the ticket cannot ride
on the WebSocket URL. A GET that presents a ticket therefore sets an HttpOnly,
SameSite=Strict cookie scoped to the prefix, which the browser sends with the handshake.
Because that address has no trailing slash, :func:`mount_viser_proxy` also routes the bare
prefix for WebSockets.
"""

from __future__ import annotations

import asyncio
import contextlib
import re
from collections.abc import Awaitable, Callable, MutableMapping
from http.cookies import SimpleCookie
from typing import Any
from urllib.parse import parse_qsl, urlencode, urlsplit

import httpx
import websockets
from websockets.asyncio.client import connect as ws_connect
from websockets.typing import Subprotocol

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]

SCENE_COOKIE = "cnr_scene"
TICKET_QUERY = "ticket"
#: Upstream response headers worth passing on; hop-by-hop ones must not be.
_PASS_HEADERS = ("content-type", "content-encoding", "content-length", "etag",
                 "last-modified", "cache-control")
#: viser sends whole scenes (and images) in one message; its own server allows 50 MB.
_WS_MAX_BYTES = 50 * 1024 * 1024
#: Cookie values put in verbatim must not need quoting (no ; , space or quotes).
_COOKIE_SAFE = re.compile(r"[A-Za-z0-9._~+/=-]+")


def _header(scope: Scope, name: str) -> str | None:
    key = name.lower().encode("latin-1")
    for k, v in scope.get("headers", []):
        if k.lower() == key:
            return bytes(v).decode("latin-1")
    return None


def credentials(scope: Scope) -> tuple[str | None, str | None]:
    """The request's ``?ticket=`` and its scene cookie (either may be None)."""
    query = bytes(scope.get("query_string", b"")).decode("latin-1")
    ticket = next((v for k, v in parse_qsl(query, keep_blank_values=True)
                   if k == TICKET_QUERY), None)
    cookie: str | None = None
    cookie_header = _header(scope, "cookie")
    if cookie_header:
        jar = SimpleCookie()
        with contextlib.suppress(Exception):  # a malformed cookie header means "no cookie"
            jar.load(cookie_header)
        if SCENE_COOKIE in jar:
            cookie = jar[SCENE_COOKIE].value
    return ticket, cookie


class ViserProxy:
    """ASGI app relaying HTTP GET/HEAD and WebSockets to ``127.0.0.1:<port>`` after auth.

    ``upstream_port`` may be a callable, read per request, so the app can be built before
    the viser server has bound its (ephemeral) port. ``prefix`` is where it is mounted; it is
    stripped from the path before forwarding.
    """

    def __init__(self, upstream_port: int | Callable[[], int],
                 check_cookie: Callable[[str], bool],
                 redeem_ticket: Callable[[str], str | None], *, prefix: str = "/viser",
                 upstream_host: str = "127.0.0.1", check_origin: bool = True,
                 timeout_s: float = 10.0,
                 upstream_headers: dict[str, str] | None = None) -> None:
        if prefix and (not prefix.startswith("/") or prefix.endswith("/")):
            raise ValueError(f"prefix must start with '/' and not end with one, got {prefix!r}")
        self._port = upstream_port
        self._check_cookie, self._redeem = check_cookie, redeem_ticket
        self._up_headers = dict(upstream_headers or {})
        self.prefix = prefix
        self._host = upstream_host
        self._check_origin = check_origin
        self._timeout_s = timeout_s

    def upstream_port(self) -> int:
        return self._port() if callable(self._port) else int(self._port)

    def _upstream_target(self, scope: Scope) -> str:
        """Path and query for viser: mount prefix and our token stripped."""
        path = str(scope.get("path", "/"))
        root = str(scope.get("root_path", ""))
        if root and path.startswith(root):
            path = path[len(root):]  # Starlette's Mount keeps the full path, sets root_path
        if self.prefix and (path == self.prefix or path.startswith(self.prefix + "/")):
            path = path[len(self.prefix):]
        query = bytes(scope.get("query_string", b"")).decode("latin-1")
        kept = [(k, v) for k, v in parse_qsl(query, keep_blank_values=True) if k != TICKET_QUERY]
        return (path or "/") + (f"?{urlencode(kept)}" if kept else "")

    def _auth_status(self, scope: Scope, redeem: bool) -> tuple[int, str | None]:
        """200 if allowed (and a new cookie value to set, when a ticket was redeemed), 401
        without any credential, 403 with a bad one. WebSockets never redeem tickets."""
        ticket, cookie = credentials(scope)
        try:  # a failing checker must fail closed, not open
            if ticket and redeem and (fresh := self._redeem(ticket)) is not None:
                return 200, fresh
            if cookie and self._check_cookie(cookie):
                return 200, None
        except Exception:
            return 403, None
        return (403, None) if ticket or cookie else (401, None)

    def _origin_ok(self, scope: Scope) -> bool:
        # Cross-site WebSocket hijacking: browsers send Origin; it must name this host.
        origin = _header(scope, "origin")
        if not self._check_origin or origin is None:
            return True
        return urlsplit(origin).netloc.lower() == (_header(scope, "host") or "").lower()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            await self._http(scope, send)
        elif scope["type"] == "websocket":
            await self._websocket(scope, receive, send)
        else:
            raise ValueError(f"ViserProxy handles http and websocket, not {scope['type']!r}")

    # ---- HTTP --------------------------------------------------------------------------------

    async def _http(self, scope: Scope, send: Send) -> None:
        method = scope.get("method", "GET")
        if method not in ("GET", "HEAD"):
            await _plain(send, 405, "viser proxy: only GET and HEAD", [(b"allow", b"GET, HEAD")])
            return
        status, new_cookie = self._auth_status(scope, redeem=True)
        if status != 200:
            await _plain(send, status, "missing ticket" if status == 401 else
                         "invalid, used or expired ticket", [])
            return
        url = f"http://{self._host}:{self.upstream_port()}{self._upstream_target(scope)}"
        fwd = {k: v for k in ("accept", "accept-encoding") if (v := _header(scope, k))}
        fwd.update(self._up_headers)
        headers: list[tuple[bytes, bytes]] = []
        if new_cookie is not None and _COOKIE_SAFE.fullmatch(new_cookie):
            secure = "; Secure" if scope.get("scheme") == "https" else ""
            cookie = (f"{SCENE_COOKIE}={new_cookie}; Path={self.prefix or '/'}; HttpOnly; "
                      f"SameSite=Strict{secure}")
            headers.append((b"set-cookie", cookie.encode("latin-1")))
        try:
            async with httpx.AsyncClient(timeout=self._timeout_s) as client, \
                    client.stream(method, url, headers=fwd) as resp:
                headers += [(k.encode(), v.encode("latin-1")) for k in _PASS_HEADERS
                            if (v := resp.headers.get(k)) is not None]
                await send({"type": "http.response.start", "status": resp.status_code,
                            "headers": headers})
                async for chunk in resp.aiter_raw():  # still gzip-encoded if viser encoded it
                    await send({"type": "http.response.body", "body": chunk, "more_body": True})
                await send({"type": "http.response.body", "body": b"", "more_body": False})
        except httpx.TransportError:
            await _plain(send, 502, "viser scene is not reachable")

    # ---- WebSocket ---------------------------------------------------------------------------

    async def _websocket(self, scope: Scope, receive: Receive, send: Send) -> None:
        first = await receive()
        if first["type"] != "websocket.connect":
            return
        status, _ = self._auth_status(scope, redeem=False)
        if status == 200 and not self._origin_ok(scope):
            status = 403
        if status != 200:
            await _deny(scope, send, status)
            return
        url = f"ws://{self._host}:{self.upstream_port()}{self._upstream_target(scope)}"
        protocols = [Subprotocol(p) for p in scope.get("subprotocols", [])]
        try:
            upstream = await ws_connect(url, subprotocols=protocols or None,
                                        max_size=_WS_MAX_BYTES, compression=None,
                                        open_timeout=self._timeout_s,
                                        additional_headers=self._up_headers or None)
        except (OSError, websockets.exceptions.WebSocketException, TimeoutError):
            await _deny(scope, send, 502)
            return
        async with upstream:
            await send({"type": "websocket.accept", "subprotocol": upstream.subprotocol})
            await _relay(upstream, receive, send)


async def _relay(upstream: Any, receive: Receive, send: Send) -> None:
    """Pump frames both ways until either side closes, then close the other side."""

    async def to_upstream() -> None:
        while True:
            msg = await receive()
            if msg["type"] == "websocket.disconnect":
                await upstream.close()
                return
            if msg.get("bytes") is not None:
                await upstream.send(msg["bytes"])
            elif msg.get("text") is not None:
                await upstream.send(msg["text"])

    async def to_client() -> None:
        try:
            async for data in upstream:
                key = "bytes" if isinstance(data, bytes) else "text"
                await send({"type": "websocket.send", key: data})
        except websockets.exceptions.ConnectionClosed:
            pass
        code = upstream.close_code or 1000
        with contextlib.suppress(Exception):  # the client may already be gone
            await send({"type": "websocket.close", "code": code if code != 1006 else 1011})

    tasks = [asyncio.ensure_future(to_upstream()), asyncio.ensure_future(to_client())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


async def _plain(send: Send, status: int, text: str,
                 extra: list[tuple[bytes, bytes]] | None = None) -> None:
    body = text.encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"text/plain; charset=utf-8"),
                            (b"content-length", str(len(body)).encode()), *(extra or [])]})
    await send({"type": "http.response.body", "body": body})


async def _deny(scope: Scope, send: Send, status: int) -> None:
    """Refuse a handshake with an HTTP status where the server supports it (else 403)."""
    if "websocket.http.response" in scope.get("extensions", {}):
        body = f"viser proxy: refused ({status})".encode()
        await send({"type": "websocket.http.response.start", "status": status,
                    "headers": [(b"content-type", b"text/plain; charset=utf-8"),
                                (b"content-length", str(len(body)).encode())]})
        await send({"type": "websocket.http.response.body", "body": body})
    else:
        await send({"type": "websocket.close", "code": 1008})


def mount_viser_proxy(app: Any, proxy: ViserProxy) -> None:
    """Mount ``proxy`` at its prefix on a Starlette/FastAPI app, plus the bare prefix for the
    WebSocket (the viser page connects to ``/viser`` without the slash)."""
    app.router.add_websocket_route(proxy.prefix, proxy)
    app.mount(proxy.prefix, proxy)
