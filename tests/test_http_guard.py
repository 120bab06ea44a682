"""The HTTP server's guard (request read deadline, connection cap), the slow-client
measurement, and an access log without credentials: real uvicorn on loopback, real sockets."""

from __future__ import annotations

import asyncio
import logging
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import uvicorn
from starlette.applications import Starlette
from starlette.responses import PlainTextResponse
from starlette.routing import Route, WebSocketRoute
from starlette.websockets import WebSocket
from test_server_support import EX_H, OP, OP_H, OP_ID, free_port, settings, wait_for
from websockets.asyncio.client import connect as ws_connect

from server.app import create_app
from server.chaos_http import HALF_REQUEST, slow_clients
from server.http_guard import guarded_protocol, redact, uvicorn_config


async def _ok(_: Any) -> PlainTextResponse:
    return PlainTextResponse("ok")


async def _body(request: Any) -> PlainTextResponse:
    return PlainTextResponse(f"{len(await request.body())} bytes")


async def _echo(ws: WebSocket) -> None:
    await ws.accept()
    try:
        while True:
            await ws.send_text(await ws.receive_text())
    except Exception:
        return


TINY = Starlette(routes=[Route("/api/health", _ok), Route("/body", _body, methods=["POST"]),
                         WebSocketRoute("/ws", _echo)])


def _serve(app: Any, config: uvicorn.Config) -> Iterator[int]:
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    wait_for(lambda: server.started, what="uvicorn to start")
    try:
        yield int(sock.getsockname()[1])
    finally:
        server.should_exit = True
        thread.join(timeout=10.0)
        sock.close()


@pytest.fixture
def guarded() -> Iterator[int]:
    config = uvicorn.Config(TINY, log_level="warning", lifespan="off",
                            http=guarded_protocol(1.0, 8))
    yield from _serve(TINY, config)


def _closed_within(sock: socket.socket, timeout_s: float) -> tuple[bool, bytes]:
    """Whether the server closed ``sock`` within ``timeout_s``, and what it sent first."""
    sock.settimeout(timeout_s)
    data = b""
    try:
        while chunk := sock.recv(4096):
            data += chunk
        return True, data
    except TimeoutError:
        return False, data
    except OSError:
        return True, data


def test_half_headers_and_half_bodies_are_closed_with_408(guarded: int) -> None:
    half_body = (b"POST /body HTTP/1.1\r\nHost: x\r\nContent-Length: 100\r\n\r\n"
                 + b"x" * 10)
    for payload in (HALF_REQUEST, half_body):
        with socket.create_connection(("127.0.0.1", guarded)) as s:
            s.sendall(payload)
            t0 = time.monotonic()
            closed, data = _closed_within(s, 5.0)
            assert closed and 0.8 < time.monotonic() - t0 < 4.0, payload
            assert data.startswith(b"HTTP/1.1 408"), data
    # A whole request on a kept-alive connection is answered, and the next one gets its own
    # deadline: a stall after the first response is closed too.
    with socket.create_connection(("127.0.0.1", guarded)) as s:
        s.sendall(b"GET /api/health HTTP/1.1\r\nHost: x\r\n\r\n")
        s.settimeout(5.0)
        assert s.recv(4096).startswith(b"HTTP/1.1 200")
        s.sendall(b"GET /api/health HTTP/1.1\r\n")
        assert _closed_within(s, 5.0)[0]


def test_the_cap_evicts_stalled_clients_then_answers_503(guarded: int) -> None:
    stalled = [socket.create_connection(("127.0.0.1", guarded)) for _ in range(8)]
    for s in stalled:
        s.sendall(HALF_REQUEST)
    try:
        # At the cap, a new client still gets through: the oldest stalled one makes room.
        r = httpx.get(f"http://127.0.0.1:{guarded}/api/health", timeout=5.0)
        assert r.status_code == 200
        assert _closed_within(stalled[0], 0.5)[0]

        async def busy_then_new() -> bytes:
            sockets = [await ws_connect(f"ws://127.0.0.1:{guarded}/ws") for _ in range(8)]
            try:  # 8 WebSockets: every connection busy, none to evict
                reader, writer = await asyncio.open_connection("127.0.0.1", guarded)
                writer.write(b"GET /api/health HTTP/1.1\r\nHost: x\r\n\r\n")
                data = await asyncio.wait_for(reader.read(), 5.0)
                writer.close()
                return data
            finally:
                for w in sockets:
                    await w.close()

        t0 = time.monotonic()
        assert asyncio.run(busy_then_new()).startswith(b"HTTP/1.1 503")
        assert time.monotonic() - t0 < 5.0
    finally:
        for s in stalled:
            s.close()


def test_slow_clients_measurement(guarded: int) -> None:
    out = slow_clients(f"http://127.0.0.1:{guarded}", 20, close_within_s=5.0)
    assert out["connected"] == 20 and out["health_status"] == 200
    assert out["slow_clients_closed"] == 20 and out["slow_clients_health_s"] < 5.0
    with pytest.raises(ValueError, match="url"):
        slow_clients("ftp://x", 1)


def test_plain_uvicorn_keeps_stalled_clients_the_measurement_sees_it() -> None:
    config = uvicorn.Config(TINY, log_level="warning", lifespan="off")
    for port in _serve(TINY, config):
        out = slow_clients(f"http://127.0.0.1:{port}", 5, close_within_s=2.0)
        assert out["slow_clients_closed"] == 0 and out["health_status"] == 200


def test_redact() -> None:
    assert redact("/a/ws?ticket=abc&x=1") == "/a/ws?ticket=<redacted>&x=1"
    assert redact("/?TOKEN=abc") == "/?TOKEN=<redacted>"
    assert redact("/api/maps?map=x") == "/api/maps?map=x"


def test_no_credential_in_the_access_log(tmp_path: Path) -> None:
    cfg = settings(tmp_path, free_port(), port=free_port(), policy_rate_hz=0.2)
    app = create_app(cfg)
    lines: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            lines.append(record.getMessage())

    handler = Keep()
    config = uvicorn_config(app, cfg, log_level="info")
    access = logging.getLogger("uvicorn.access")
    access.addHandler(handler)
    try:
        for port in _serve(app, config):
            base = f"http://127.0.0.1:{port}"
            with httpx.Client(base_url=base, timeout=10.0) as c:
                sid = c.post("/api/sessions", json={"map": "mapA", "condition": "both",
                                                    "operators": [OP_ID]},
                             headers=EX_H).json()["id"]
                c.get(f"/?token={OP}")  # an old-style link
                ticket = c.post(f"/api/sessions/{sid}/ws-ticket", headers=OP_H).json()["ticket"]
                scene_ticket = c.post("/api/scene-ticket", headers=OP_H).json()["ticket"]
                c.get(f"/viser/?ticket={scene_ticket}")

            async def ws(url: str) -> str:
                async with ws_connect(url) as w:
                    return str(await asyncio.wait_for(w.recv(), 10.0))

            url = f"ws://127.0.0.1:{port}/api/sessions/{sid}/ws?ticket={ticket}"
            assert '"status"' in asyncio.run(ws(url))
            wait_for(lambda: any("ws-ticket" in line for line in lines), what="access log")
    finally:
        access.removeHandler(handler)
    text = "\n".join(lines)
    assert "/api/sessions" in text and "ticket=<redacted>" in text
    for secret in (OP, ticket, scene_ticket, "ex-token-1"):
        assert secret not in text, secret
