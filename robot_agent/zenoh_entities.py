"""The Zenoh publishers, subscribers and liveliness token of one agent, and their safe release.

zenoh-python runs each subscriber's callbacks on a thread of its own, fed by a queue that is
still drained after ``undeclare()`` returns: a robot's topics are handled in no order relative
to one another, and a callback may run after its subscriber is gone. A callback still putting
on a publisher makes that publisher's ``undeclare()`` fail ("Already borrowed"); one run after
it puts on an undeclared publisher. :meth:`Entities.close` therefore turns away callbacks
still queued and waits for those in flight before it undeclares anything. The simulated nodes
(``nodes.py``) and the ROS 2 adapter (``ros2_adapter.py``) both declare through this class.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from robot_agent import wire

log = logging.getLogger(__name__)
#: How long :meth:`Entities.close` waits for callbacks in flight (a put blocked by
#: congestion) before it undeclares anyway: Ctrl-C must not hang on a stuck link.
CLOSE_WAIT_S = 10.0


class Entities:
    """What one agent declared on ``session``; :meth:`close` releases it all, last first."""

    def __init__(self, session: zenoh.Session, owner: str) -> None:
        self.session, self.owner = session, owner
        self._declared: list[Any] = []
        self._idle = threading.Condition()  # guards the two below
        self._in_flight = 0  # callbacks running now
        self._closing = False  # set by close(): callbacks still queued do nothing

    def open(self) -> None:
        """Take callbacks again (after a :meth:`close`, for a restart)."""
        with self._idle:
            self._closing = False

    def publisher(self, key: str, encoding: str | None = None,
                  reliable: bool = False) -> zenoh.Publisher:
        """Streams (odometry, truth, frames) drop under congestion: a stale sample is
        worthless. Events (detections, goals) block (``reliable``): losing one loses
        information."""
        cc = zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP
        kwargs: dict[str, Any] = {"congestion_control": cc}
        if encoding is not None:
            kwargs["encoding"] = zenoh.Encoding(encoding)
        pub = self.session.declare_publisher(key, **kwargs)
        self._declared.append(pub)
        return pub

    def subscribe(self, key: str, handle: Callable[[str, bytes], None]) -> None:
        """``handle(key, payload)`` for each PUT on ``key``, never after :meth:`close` has
        begun; it must not raise (Zenoh's thread would log and drop it anyway)."""
        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            with self._idle:
                if self._closing:
                    return
                self._in_flight += 1
            try:
                handle(str(sample.key_expr), sample.payload.to_bytes())
            except Exception:  # the handler's own guard failed: say so, keep the thread
                log.exception("%s: handling %s failed", self.owner, sample.key_expr)
            finally:
                with self._idle:
                    self._in_flight -= 1
                    self._idle.notify_all()
        self._declared.append(self.session.declare_subscriber(key, on_sample))

    def token(self, site: str, kind: str, ident: str) -> None:
        """The liveliness token that says this agent is up."""
        key = wire.liveliness_key(site, kind, ident)
        self._declared.append(self.session.liveliness().declare_token(key))

    def close(self, wait_s: float = CLOSE_WAIT_S) -> None:
        """Turn away queued callbacks, wait for those in flight, undeclare everything."""
        with self._idle:
            self._closing = True
            if not self._idle.wait_for(lambda: self._in_flight == 0, timeout=wait_s):
                log.warning("%s: %d callback(s) still running after %.0f s; stopping anyway",
                            self.owner, self._in_flight, wait_s)
        for ent in reversed(self._declared):
            try:
                ent.undeclare()
            except zenoh.ZError:  # already gone with a closed session: nothing to release
                pass
        self._declared.clear()
