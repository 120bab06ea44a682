"""Slow-client chaos measurement against a running server (for ``cnr bench chaos``).

:func:`slow_clients` opens ``n`` TCP connections that each send half a request (a request
line and one header, never the blank line that ends the headers) and then stall. With all of
them held, it times one authenticated ``GET /api/health`` on a fresh connection
(``slow_clients_health_s``), then counts how many of the stalled connections the server closed
within ``close_within_s`` of their opening (``slow_clients_closed``).

The caller's process needs a file descriptor per connection: :func:`raise_fd_limit` lifts the
soft ``RLIMIT_NOFILE`` to the hard one.
"""

from __future__ import annotations

import asyncio
import resource
import socket
import time
from typing import Any
from urllib.parse import urlsplit

HALF_REQUEST = b"GET /api/health HTTP/1.1\r\nHost: chaos\r\n"  # no final CRLF: headers never end


def raise_fd_limit() -> int:
    """Set the soft open-files limit to the hard one; return the new soft limit."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < hard:
        resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    return resource.getrlimit(resource.RLIMIT_NOFILE)[0]


def _host_port(url: str) -> tuple[str, int]:
    parts = urlsplit(url)
    if parts.scheme != "http" or not parts.hostname:
        raise ValueError(f"url: expected http://host:port, got {url!r}")
    return parts.hostname, parts.port or 80


def _health(host: str, port: int, token: str | None, timeout_s: float) -> tuple[float, int | None]:
    """Seconds one GET /api/health took (connect included) and its status (None: no answer).

    Blocking, on its own thread: the slow clients' event loop must not delay the timing."""
    auth = f"Authorization: Bearer {token}\r\n" if token else ""
    req = (f"GET /api/health HTTP/1.1\r\nHost: {host}\r\n{auth}"
           "Connection: close\r\n\r\n").encode()
    t0 = time.perf_counter()
    status: int | None = None
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as sock:
            sock.sendall(req)
            data = b""
            while chunk := sock.recv(65536):  # the whole answer, up to the server's close
                data += chunk
                if time.perf_counter() - t0 > timeout_s:
                    raise TimeoutError
        if data.startswith(b"HTTP/"):
            status = int(data.split(b" ", 2)[1])
    except (TimeoutError, OSError, ValueError, IndexError):
        pass
    return time.perf_counter() - t0, status


async def _slow_client(host: str, port: int, opened: asyncio.Event, hold: asyncio.Event,
                       close_within_s: float, result: dict[str, int]) -> None:
    try:
        reader, writer = await asyncio.open_connection(host, port)
        writer.write(HALF_REQUEST)
        await writer.drain()
    except OSError:
        result["refused"] += 1
        opened.set()
        return
    result["connected"] += 1
    t0 = time.monotonic()
    opened.set()
    try:
        # Closed by the server = EOF or a reset before the deadline; a 503/408 answer first
        # still ends in EOF.
        async with asyncio.timeout(close_within_s):
            while await reader.read(4096):
                pass
        result["closed"] += 1
    except TimeoutError:
        pass
    except OSError:
        result["closed"] += 1
    finally:
        if time.monotonic() - t0 < close_within_s:
            await hold.wait()  # keep the socket until the health request is done
        writer.close()


async def _measure(url: str, n: int, token: str | None, close_within_s: float,
                   health_timeout_s: float, connect_parallel: int) -> dict[str, Any]:
    host, port = _host_port(url)
    result = {"connected": 0, "refused": 0, "closed": 0}
    hold = asyncio.Event()
    gate = asyncio.Semaphore(connect_parallel)  # not n SYNs at once: the listen backlog is finite
    tasks: list[asyncio.Task[None]] = []

    async def one() -> None:
        opened = asyncio.Event()
        async with gate:
            task = asyncio.create_task(_slow_client(host, port, opened, hold,
                                                    close_within_s, result))
            tasks.append(task)
            await opened.wait()

    t_open = time.perf_counter()
    await asyncio.gather(*(one() for _ in range(n)))
    open_s = time.perf_counter() - t_open
    health_s, status = await asyncio.to_thread(_health, host, port, token, health_timeout_s)
    hold.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    return {"n": n, "connected": result["connected"], "refused": result["refused"],
            "open_s": round(open_s, 3), "slow_clients_health_s": round(health_s, 4),
            "health_status": status, "slow_clients_closed": result["closed"],
            "close_within_s": close_within_s}


def slow_clients(url: str, n: int, *, token: str | None = None, close_within_s: float = 30.0,
                 health_timeout_s: float = 30.0, connect_parallel: int = 256) -> dict[str, Any]:
    """Run the measurement against the server at ``url`` (``http://host:port``).

    Returns ``slow_clients_health_s`` (the health request's seconds; ``health_status`` None
    means it got no answer within ``health_timeout_s``), ``slow_clients_closed`` (stalled
    connections the server closed within ``close_within_s``), and ``connected``/``refused``
    (slow connections opened, and refused at connect).
    """
    if n < 0:
        raise ValueError(f"n: expected a count >= 0, got {n!r}")
    raise_fd_limit()
    return asyncio.run(_measure(url, n, token, close_within_s, health_timeout_s,
                                connect_parallel))
