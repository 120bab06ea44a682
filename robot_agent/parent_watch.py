"""End a child process when the process that started it dies, however it dies (SIGKILL too).

The parent keeps the write end of a pipe and hands the read end to its children
(:func:`child_pipe`, the fd number in ``CNR_PARENT_FD``). Nobody ever writes to it: when the
parent ends, the kernel closes its end, the child's blocking read returns end-of-file, and the
child (:func:`watch_parent`) sends SIGTERM to its own process group if it leads one (so the
solver's worker processes go too), else to itself. Unlike ``PR_SET_PDEATHSIG`` this does not
depend on which parent *thread* started the child, and it also works when the parent died
before the child got to watch.
"""

from __future__ import annotations

import os
import signal
import threading

ENV = "CNR_PARENT_FD"


class ParentPipe:
    """The parent's side: keep it open for as long as the children may run."""

    def __init__(self) -> None:
        self.read_fd, self._write_fd = os.pipe()  # neither is inherited unless passed on

    def child_env(self, env: dict[str, str]) -> dict[str, str]:
        """``env`` plus the variable that tells the child which fd to watch."""
        return {**env, ENV: str(self.read_fd)}

    def close(self) -> None:
        for fd in (self.read_fd, self._write_fd):
            try:
                os.close(fd)
            except OSError:
                pass  # already closed


def _wait_and_end(fd: int) -> None:
    try:
        while os.read(fd, 1):
            pass  # nothing is ever written; any byte is ignored
    except OSError:
        pass  # a broken fd counts as the parent gone
    target = -os.getpgrp() if os.getpgrp() == os.getpid() else os.getpid()
    if target < 0:
        os.killpg(-target, signal.SIGTERM)
    else:
        os.kill(target, signal.SIGTERM)


def watch_parent() -> bool:
    """If ``CNR_PARENT_FD`` is set, watch that fd on a daemon thread; True if watching.
    The variable is removed, so that this process's own children do not watch it too."""
    text = os.environ.pop(ENV, None)
    if text is None:
        return False
    try:
        fd = int(text)
        os.fstat(fd)
    except (ValueError, OSError):
        raise SystemExit(f"{ENV}={text!r} is not an open file descriptor") from None
    threading.Thread(target=_wait_and_end, args=(fd,), name="cnr-parent-watch",
                     daemon=True).start()
    return True
