"""Fan-out of session messages from the engine's threads to WebSocket clients on the event loop.

Each client gets a :class:`Subscription`: "latest wins" slots for state messages (belief,
questions, robots, status), so a slow browser never queues stale beliefs, and a bounded queue
for events and detections (the oldest dropped when full).
"""

from __future__ import annotations

import asyncio
import threading
from collections import deque
from typing import Any

#: Message types where only the newest matters.
STATE_TYPES = frozenset({"belief", "questions", "robots", "status"})
QUEUE_MAX = 256


class Subscription:
    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.wake = asyncio.Event()
        self.state: dict[str, dict[str, Any]] = {}
        self.queue: deque[dict[str, Any]] = deque(maxlen=QUEUE_MAX)
        self.closed = False

    def _put(self, msg: dict[str, Any]) -> None:  # on the loop
        if msg["type"] in STATE_TYPES:
            self.state[msg["type"]] = msg
        else:
            self.queue.append(msg)
        self.wake.set()

    def take(self) -> list[dict[str, Any]]:
        """Everything waiting, events first (in order), then the latest of each state."""
        out = list(self.queue)
        self.queue.clear()
        out.extend(self.state.values())
        self.state.clear()
        self.wake.clear()
        return out


class Hub:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subs: list[Subscription] = []

    def subscribe(self, loop: asyncio.AbstractEventLoop) -> Subscription:
        sub = Subscription(loop)
        with self._lock:
            self._subs.append(sub)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        sub.closed = True
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)

    def publish(self, msg: dict[str, Any]) -> None:
        """Thread-safe: hand ``msg`` to every subscriber's loop."""
        with self._lock:
            subs = list(self._subs)
        for sub in subs:
            try:
                sub.loop.call_soon_threadsafe(sub._put, msg)
            except RuntimeError:  # that client's loop is closed: it is going away
                self.unsubscribe(sub)

    @property
    def n_subscribers(self) -> int:
        with self._lock:
            return len(self._subs)
