"""Helpers shared by the server tests (no tests here): free ports, settings, polling."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from server.auth import operator_id
from server.settings import Settings

T = TypeVar("T")
OP, EX = "op-token-1", "ex-token-1"
OP_H = {"Authorization": f"Bearer {OP}"}
EX_H = {"Authorization": f"Bearer {EX}"}
OP_ID = operator_id(OP)  # what grants name: sessions the tests create grant it


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def settings(tmp: Path, zenoh_port: int, **over: object) -> Settings:
    base: dict[str, object] = {
        "data_dir": tmp, "operator_tokens": OP, "experimenter_tokens": EX,
        "zenoh_listen": f"tcp/127.0.0.1:{zenoh_port}", "web_dir": tmp / "no-web",
    }
    base.update(over)
    return Settings(**base)  # type: ignore[arg-type]


def wait_for(fn: Callable[[], T | None], timeout_s: float = 20.0, what: str = "condition",
             poll_s: float = 0.05) -> T:
    """Poll ``fn`` until it returns something truthy; fail naming ``what`` on timeout."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = fn()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(poll_s)
