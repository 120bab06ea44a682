"""Short-lived random tickets standing in for a bearer token where a URL or cookie must carry
a credential (the WebSocket handshake, the 3-D scene's iframe and its cookie).

A browser cannot put an ``Authorization`` header on a WebSocket or an iframe; putting the
token itself in the URL wrote it into access logs and history. So the panel asks for a ticket
(authenticated by its bearer token) and uses that: it names no token, works once, and expires
within seconds.
"""

from __future__ import annotations

import secrets
import threading
import time
from collections import OrderedDict
from typing import Generic, TypeVar

T = TypeVar("T")
#: The lifetime of a WebSocket or scene ticket [s]: enough to open the connection, no more.
TICKET_TTL_S = 30.0


class Tickets(Generic[T]):
    """Tickets mapping to a value: single use by default (``redeem``), or reusable until they
    expire (``peek``). At most ``max_items`` are outstanding; the oldest are dropped first,
    so unauthenticated callers cannot grow it (issuing needs a valid token anyway)."""

    def __init__(self, ttl_s: float, max_items: int = 10_000) -> None:
        if not ttl_s > 0:
            raise ValueError(f"ttl_s: must be > 0, got {ttl_s!r}")
        self.ttl_s, self.max_items = float(ttl_s), int(max_items)
        self._items: OrderedDict[str, tuple[float, T]] = OrderedDict()
        self._lock = threading.Lock()

    def issue(self, value: T) -> str:
        ticket = secrets.token_urlsafe(24)
        now = time.monotonic()
        with self._lock:
            while self._items and (len(self._items) >= self.max_items
                                   or next(iter(self._items.values()))[0] < now):
                self._items.popitem(last=False)
            self._items[ticket] = (now + self.ttl_s, value)
        return ticket

    def _get(self, ticket: str | None, remove: bool) -> T | None:
        if not ticket:
            return None
        with self._lock:
            item = self._items.pop(ticket, None) if remove else self._items.get(ticket)
        if item is None or item[0] < time.monotonic():
            return None
        return item[1]

    def redeem(self, ticket: str | None) -> T | None:
        """The ticket's value, once; None if unknown, used or expired."""
        return self._get(ticket, remove=True)

    def peek(self, ticket: str | None) -> T | None:
        """The ticket's value, leaving it valid until it expires."""
        return self._get(ticket, remove=False)
