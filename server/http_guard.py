"""uvicorn's HTTP/1.1 protocol with a request read deadline and a connection cap.

uvicorn has ``timeout_keep_alive`` (idle time *between* requests) and ``limit_concurrency``
(503 once a request's headers are complete) but no deadline for reading a request: a client
that sends half its headers is held for ever, and each one keeps a file descriptor until the
process hits its limit (measured: docs/libraries.md, "HTTP server"). This subclass adds:

- a **read deadline**: a request's headers and body must arrive within ``read_timeout_s`` of
  the connection opening (or of the previous response ending); otherwise the connection is
  closed (with a 408 if nothing of the response was sent). A request being answered, and a
  connection upgraded to a WebSocket, are not subject to it.
- a **connection cap**: at ``max_connections`` open connections a new one first makes room by
  closing the oldest connection still *reading* its request (a stalled client: this keeps the
  server reachable under a slow-client flood); if every connection is busy, the new one gets
  an immediate 503 and is closed, so descriptors never run out.

Use :func:`guarded_protocol` as uvicorn's ``http=`` class.
"""

from __future__ import annotations

import asyncio
import logging
import re
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

log = logging.getLogger(__name__)

_503 = (b"HTTP/1.1 503 Service Unavailable\r\ncontent-type: text/plain; charset=utf-8\r\n"
        b"connection: close\r\ncontent-length: 35\r\n\r\nserver busy: too many connections\r\n")
_408 = (b"HTTP/1.1 408 Request Timeout\r\ncontent-type: text/plain; charset=utf-8\r\n"
        b"connection: close\r\ncontent-length: 35\r\n\r\nrequest not received within limit\r\n")


class GuardedH11Protocol(H11Protocol):
    """See the module docstring; the class attributes are set by :func:`guarded_protocol`."""

    read_timeout_s: float = 20.0
    max_connections: int = 1000

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._deadline: asyncio.TimerHandle | None = None
        self._reading = False  # waiting for (the rest of) a request: may be evicted
        self._opened = 0.0
        self._refused = False  # answered 503 at once: what the client sends is discarded

    # ---- the cap -----------------------------------------------------------------------------
    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._opened = self.loop.time()
        if len(self.connections) > self.max_connections and not self._evict_one():
            # Half-close after the 503 and close a moment later: closing at once, with the
            # client's request still unread, would reset the connection and lose the 503.
            self._refused = True
            transport.write(_503)
            if transport.can_write_eof():
                transport.write_eof()
            self.loop.call_later(1.0, self._close)
            return
        self._arm()

    def data_received(self, data: bytes) -> None:
        if not self._refused:
            super().data_received(data)

    def _evict_one(self) -> bool:
        stalled = [c for c in self.connections
                   if isinstance(c, GuardedH11Protocol) and c is not self and c._reading]
        if not stalled:
            return False
        oldest = min(stalled, key=lambda c: c._opened)
        oldest._close()
        return True

    # ---- the read deadline -------------------------------------------------------------------
    def _arm(self) -> None:
        self._disarm()
        self._reading = True
        self._deadline = self.loop.call_later(self.read_timeout_s, self._expired)

    def _disarm(self) -> None:
        self._reading = False
        if self._deadline is not None:
            self._deadline.cancel()
            self._deadline = None

    def _expired(self) -> None:
        self._deadline = None
        if not self._reading:
            return
        cycle = self.cycle
        if cycle is None or not cycle.response_started:
            self.transport.write(_408)
        self._close()

    def _close(self) -> None:
        self._disarm()
        if not self.transport.is_closing():
            self.transport.close()

    def handle_events(self) -> None:
        super().handle_events()
        cycle = self.cycle
        # The whole request is in once h11 says the client's side is DONE; from then on the
        # app (not the client) decides how long the connection lives.
        if cycle is not None and not cycle.response_complete and \
                self.conn.their_state in (h11.DONE, h11.MUST_CLOSE):
            self._disarm()

    def handle_websocket_upgrade(self, event: Any) -> None:
        self._disarm()  # the WebSocket protocol owns the transport from here
        super().handle_websocket_upgrade(event)

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing():
            self._arm()  # the next request on this keep-alive connection gets a new deadline

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)


def guarded_protocol(read_timeout_s: float, max_connections: int) -> type[GuardedH11Protocol]:
    """A :class:`GuardedH11Protocol` subclass with these limits, for ``uvicorn.Config(http=)``."""
    if not read_timeout_s > 0:
        raise ValueError(f"read_timeout_s: must be > 0, got {read_timeout_s!r}")
    if max_connections < 1:
        raise ValueError(f"max_connections: must be >= 1, got {max_connections!r}")
    return type("GuardedH11", (GuardedH11Protocol,),
                {"read_timeout_s": float(read_timeout_s), "max_connections": int(max_connections)})



#: Query parameters whose values never reach a log line (tickets are one-time, but a log is
#: no place for a credential; ``token`` in case an old client still sends one).
_SECRET_QUERY = re.compile(r"(?i)([?&](?:token|ticket|access_token)=)[^&\s\"]*")


def redact(text: str) -> str:
    """``/ws?ticket=abc&x=1`` -> ``/ws?ticket=<redacted>&x=1``."""
    return _SECRET_QUERY.sub(r"\1<redacted>", text)


class RedactSecrets(logging.Filter):
    """Rewrites uvicorn's access-log record (its arguments hold the path with the query)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
        elif isinstance(record.msg, str):
            record.msg = redact(record.msg)
        return True


def uvicorn_config(app: Any, settings: Any, **overrides: Any) -> Any:
    """The ``uvicorn.Config`` every cnr server runs with: the guarded protocol with the
    settings' limits, and an access log that never prints a credential."""
    import uvicorn

    options: dict[str, Any] = {
        "host": settings.host, "port": settings.port, "ws": "auto",
        "http": guarded_protocol(settings.http_read_timeout_s, settings.http_max_connections),
        "timeout_keep_alive": 5,  # idle keep-alive connections (uvicorn's own timer)
        "h11_max_incomplete_event_size": 16 * 1024,  # headers larger than this: 400
        **overrides,
    }
    config = uvicorn.Config(app, **options)  # configures logging: add the filter after it
    access = logging.getLogger("uvicorn.access")
    if not any(isinstance(f, RedactSecrets) for f in access.filters):
        access.addFilter(RedactSecrets())
    return config
