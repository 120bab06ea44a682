"""Running our own commands beside this process: the ``cnr`` command line in this very
interpreter (its virtual environment, whatever ``PATH`` says), and a free loopback port."""

from __future__ import annotations

import socket
import sys

#: ``cnr`` as a child process: ``[*CNR, "solve", ...]``.
CNR = [sys.executable, "-c", "from cnr.cli import main; main()"]


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (the OS picks it; another process may take it later)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
