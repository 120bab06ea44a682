"""Crash recovery: ``cnr serve`` killed with SIGKILL mid-session loses no acknowledged input,
and the restarted server resumes with the same belief, rebuilt by replaying the event log.
The export of the session replays (``replay_inputs_from_export``) to that belief too."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import numpy as np
import pytest
from test_server_support import EX, EX_H, OP, OP_H, OP_ID, free_port, wait_for

from maps.model import Map
from policies.belief.codebook import Codebook
from policies.belief.filter_step import fusion_step, initial_belief
from policies.belief.params import FusionParams
from policies.mixtures.gaussian import moments
from server.session_replay import replay_inputs_from_export

pytestmark = pytest.mark.slow


@contextmanager
def server(tmp: Path, port: int, rate_hz: float,
           robot_grace_s: float = 600.0) -> Iterator[subprocess.Popen[bytes]]:
    """``cnr serve`` on ``tmp``. No robot runs here: the default grace keeps a restored session
    running for the test's length instead of marking its cop lost."""
    env = {**os.environ, "CNR_OPERATOR_TOKENS": OP, "CNR_EXPERIMENTER_TOKENS": EX,
           "CNR_WEB_DIR": str(tmp / "no-web"), "CNR_ROBOT_GRACE_S": str(robot_grace_s)}
    cmd = [sys.executable, "-c", "from cnr.cli import main; main()", "serve", "--port",
           str(port), "--data-dir", str(tmp), "--zenoh-listen",
           f"tcp/127.0.0.1:{free_port()}", "--rate", str(rate_hz)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        def up() -> bool:
            assert proc.poll() is None, "the server exited"
            try:
                return httpx.get(f"http://127.0.0.1:{port}/api/health").status_code == 200
            except httpx.TransportError:
                return False

        wait_for(up, timeout_s=40.0, what="the server to answer", poll_s=0.2)
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=10)


def test_sigkill_loses_nothing_acknowledged_and_belief_is_rebuilt(tmp_path: Path,
                                                                  map_a: Map) -> None:
    port = free_port()
    base = f"http://127.0.0.1:{port}/api"
    acked: dict[int, str] = {}
    with server(tmp_path, port, rate_hz=4.0) as proc, httpx.Client(base_url=base) as c:
        sid = c.post("/sessions", json={"map": "mapA", "condition": "both", "operators": [OP_ID]},
                     headers=EX_H).json()["id"]
        c.post(f"/sessions/{sid}/start", headers=EX_H)
        for ref, positive in (("kitchen", False), ("desk", True)):
            rel = "inside" if ref == "kitchen" else "in front of"
            r = c.post(f"/sessions/{sid}/statements", headers=OP_H,
                       json={"positive": positive, "relation": rel, "reference": ref})
            acked[r.json()["seq"]] = "statement"
        qs = wait_for(lambda: c.get(f"/sessions/{sid}/questions", headers=OP_H).json(),
                      what="questions")
        for q, ans in zip(qs, ("no", "yes"), strict=False):
            r = c.post(f"/sessions/{sid}/questions/{q['id']}/answer", json={"answer": ans},
                       headers=OP_H)
            acked[r.json()["seq"]] = "answer"
        # The last input goes in right before the kill: acknowledged, maybe not yet fused.
        r = c.post(f"/sessions/{sid}/statements", headers=OP_H,
                   json={"positive": False, "relation": "inside", "reference": "study"})
        acked[r.json()["seq"]] = "statement"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)

    # A 0.01 Hz loop: the first timed step after the restart is 100 s away, so what the
    # restarted server shows is the replayed belief, untouched by new steps.
    with server(tmp_path, port, rate_hz=0.01), httpx.Client(base_url=base) as c:
        events = c.get(f"/sessions/{sid}/events", headers=OP_H).json()
        kinds = {e["seq"]: e["kind"] for e in events}
        for seq, kind in acked.items():
            assert kinds.get(seq) == kind, f"acknowledged {kind} #{seq} lost"
        s = c.get(f"/sessions/{sid}", headers=OP_H).json()
        assert s["status"] == "running", s  # with its status_reason if not
        last = [e for e in events if e["kind"] == "belief_summary"][-1]["payload"]
        live = c.get(f"/sessions/{sid}/belief", headers=OP_H).json()
        # Same code on the same logged inputs: identical floats. 1e-12 only allows for the
        # JSON round trip of the logged summary (repr floats round-trip exactly).
        np.testing.assert_allclose(live["mean"], last["mean_xy"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(live["cov"], last["cov"], rtol=0, atol=1e-12)
        for room, p in last["room_probs"].items():
            assert live["room_probs"][room] == pytest.approx(p, abs=1e-12)
        # The session goes on: a new input wakes the loop and is fused with the pending one.
        q2 = c.post(f"/sessions/{sid}/statements", headers=OP_H,
                    json={"positive": True, "relation": "inside", "reference": "library"})
        assert q2.status_code == 200
        wait_for(lambda: c.get(f"/sessions/{sid}/belief", headers=OP_H).json()["seq"]
                 > q2.json()["seq"], what="a step after the restart")
        after = c.get(f"/sessions/{sid}/belief", headers=OP_H).json()
        assert after["room_probs"]["library"] > live["room_probs"]["library"]
        z = c.get(f"/sessions/{sid}/export", params={"format": "csv"}, headers=EX_H)
        assert z.status_code == 200
        zipfile.ZipFile(io.BytesIO(z.content)).extractall(tmp_path / "export")

    steps = replay_inputs_from_export(tmp_path / "export" / sid)
    params = FusionParams()
    belief = initial_belief(map_a, params.initial_mixands)
    for step in steps:
        belief = fusion_step(belief, step, Codebook(map_a, params)).belief
    mean, _ = moments(belief)
    np.testing.assert_allclose(mean, after["mean"], rtol=0, atol=1e-12)  # same as above
    n_answers = sum(1 for k in acked.values() if k == "answer")
    assert sum(len(s.statements) for s in steps) == 4 + n_answers  # 4 pushed, all yes/no


def test_a_robot_not_back_after_a_restart_is_marked_lost(tmp_path: Path) -> None:
    """Its liveliness token vanished with the old server: nothing else would ever say so."""
    port = free_port()
    base = f"http://127.0.0.1:{port}/api"
    with server(tmp_path, port, rate_hz=2.0) as proc, httpx.Client(base_url=base) as c:
        sid = c.post("/sessions", json={"map": "mapA", "condition": "both", "operators": [OP_ID]},
                     headers=EX_H).json()["id"]
        c.post(f"/sessions/{sid}/start", headers=EX_H)
        s = c.get(f"/sessions/{sid}", headers=OP_H).json()
        assert s["status"] == "running", s  # with its status_reason if not
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    with server(tmp_path, port, rate_hz=2.0, robot_grace_s=1.0), \
            httpx.Client(base_url=base) as c:
        wait_for(lambda: c.get(f"/sessions/{sid}", headers=OP_H).json()["status"] == "paused",
                 what="the session to pause for its lost robot")
        kinds = [e["kind"] for e in c.get(f"/sessions/{sid}/events", headers=OP_H).json()]
        assert kinds.count("robot_lost") == 1
