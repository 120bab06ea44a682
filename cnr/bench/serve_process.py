"""``cnr serve`` as a child process for the benches that restart or kill it."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import httpx

from server.auth import operator_id
from server.local_run import CNR, free_port

OP_TOKEN, EX_TOKEN = "bench-op", "bench-ex"
OP_H = {"Authorization": f"Bearer {OP_TOKEN}"}
EX_H = {"Authorization": f"Bearer {EX_TOKEN}"}
#: The operator's public id (``server.auth.operator_id``), to grant it a session.
OP_ID = operator_id(OP_TOKEN)


class ServeProcess:
    """``cnr serve`` on ``data_dir`` (no 3-D scenes, Zenoh on a free loopback port); started
    by :meth:`start`, which returns the seconds it took to answer ``/api/health``."""

    def __init__(self, data_dir: Path, rate_hz: float = 4.0, **env: str) -> None:
        self.data_dir, self.rate_hz, self.extra_env = data_dir, rate_hz, env
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}/api"
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self, timeout_s: float = 600.0) -> float:
        env = {**os.environ, "CNR_OPERATOR_TOKENS": OP_TOKEN, "CNR_EXPERIMENTER_TOKENS": EX_TOKEN,
               "CNR_VISER_ENABLED": "false", "CNR_ROBOT_GRACE_S": "3600",
               "CNR_WEB_DIR": str(self.data_dir / "no-web"), **self.extra_env}
        cmd = [*CNR, "serve", "--port",
               str(self.port), "--data-dir", str(self.data_dir), "--zenoh-listen",
               f"tcp/127.0.0.1:{free_port()}", "--rate", str(self.rate_hz)]
        t0 = time.perf_counter()
        self.proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE)
        while True:
            if self.proc.poll() is not None:
                err = self.proc.stderr.read().decode(errors="replace") if self.proc.stderr else ""
                raise RuntimeError(f"cnr serve exited with {self.proc.returncode}: {err[-2000:]}")
            try:
                if httpx.get(f"{self.base}/health", timeout=1.0).is_success:
                    return time.perf_counter() - t0
            except httpx.HTTPError:
                pass
            if time.perf_counter() - t0 > timeout_s:
                self.stop()
                raise TimeoutError(f"cnr serve not healthy after {timeout_s} s")
            time.sleep(0.02)

    def kill(self) -> None:
        """SIGKILL: no shutdown code runs."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.kill()

    def __enter__(self) -> ServeProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
