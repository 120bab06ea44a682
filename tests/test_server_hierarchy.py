"""The server driving a live session with a real solved hierarchy, over real Zenoh on loopback.

Every other server test runs the fallback planner (their data dirs hold no policy file). Here
mapA's policies are solved in the test (cheap settings) and written where the server looks for
them (``default_policy_path(world, data_dir)``); a test-side Zenoh peer plays the cop: it holds
its liveliness token, publishes a fixed odometry pose and records the waypoints the server
sends it. The first plan must be exactly what ``HierarchicalPolicy.decide`` gives for the
belief the server fused (rebuilt from its own event log) and the pose it used, and must differ
from what the greedy fallback planner would have sent for the same inputs.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from fastapi.testclient import TestClient
from test_server_support import EX_H, OP_H, OP_ID, free_port, settings, wait_for

from maps.model import Map
from policies.mixtures.gaussian import moments
from policies.planning.policy_store import PolicySet
from policies.planning.solve_map import solve_policies
from robot_agent import wire
from robot_agent.zenoh_config import ZenohSettings
from server.app import create_app
from server.planner import FallbackPlanner
from server.policy_file import default_policy_path, write_policy_set
from server.session_replay import MAX_OPEN_QUESTIONS, replay_belief
from server.store import EventStore

SITE, ROBOT = "lab", "cop1"  # the server's default site and robot id


@pytest.fixture(scope="module")
def policy_set(map_a: Map) -> PolicySet:
    # Tiny settings (about 0.5 s): a real solve of every room and of the upper level. The
    # test checks that the server runs this policy, not that the policy is good.
    ps, _ = solve_policies(map_a, seed=3, n_beliefs=8, max_iterations=2, upper_n_beliefs=20,
                           upper_max_iterations=30)
    return ps


class CopPeer:
    """The cop as a bare Zenoh peer: a liveliness token, odometry on demand, and every
    waypoint addressed to it, decoded through the wire contract."""

    def __init__(self, zs: zenoh.Session, pose: tuple[float, float, float]) -> None:
        self.zs, self.pose = zs, pose
        self.stats = wire.WireStats()
        self._lock = threading.Lock()
        self._waypoints: list[wire.Waypoint] = []
        self._entities: list[Any] = [
            zs.declare_subscriber(wire.waypoint_key(SITE, ROBOT), self._on_waypoint),
            zs.liveliness().declare_token(wire.liveliness_key(SITE, "robot", ROBOT)),
        ]

    def _on_waypoint(self, sample: zenoh.Sample) -> None:
        msg = self.stats.decode(str(sample.key_expr), sample.payload.to_bytes())
        if isinstance(msg, wire.Waypoint):
            with self._lock:
                self._waypoints.append(msg)

    def publish_odometry(self, stamp_s: float) -> None:
        x, y, heading = self.pose
        self.zs.put(wire.odom_key(SITE, ROBOT), wire.encode(wire.Odometry(
            robot_id=ROBOT, stamp_s=stamp_s, x_m=x, y_m=y, heading_rad=heading, v_mps=0.0,
            omega_rps=0.0)))

    def waypoints(self, session_id: str) -> list[wire.Waypoint]:
        with self._lock:
            return [w for w in self._waypoints if w.session_id == session_id]

    def close(self) -> None:
        for ent in reversed(self._entities):
            ent.undeclare()


def test_live_session_sends_the_solved_hierarchys_plan(tmp_path: Path, map_a: Map,
                                                       policy_set: PolicySet) -> None:
    write_policy_set(default_policy_path(map_a, tmp_path), policy_set)
    # The cop stands still in the kitchen and the operator says the robber is not in the
    # hallway. For this belief the greedy fallback heads for the study (the most mass once
    # the cop's own view of the kitchen is empty), while the hierarchy stays in the kitchen
    # and sends a room-policy step: the two plans differ (checked below, not assumed).
    kx, ky = map_a.room("kitchen").centroid_xy
    pose = (kx, ky, 0.0)
    port = free_port()
    app = create_app(settings(tmp_path, port, policy_rate_hz=2.0, viser_enabled=False))
    with TestClient(app) as c, ZenohSettings.agent_default(f"tcp/127.0.0.1:{port}").open() as zs:
        cop = CopPeer(zs, pose)
        try:
            def cop_known() -> bool:
                # Re-sent at each poll: a put before the peers have linked is dropped.
                cop.publish_odometry(1.0)
                robots = c.get("/api/health", headers=EX_H).json()["robots"]
                return {"id": ROBOT, "role": "cop", "alive": True} in robots

            wait_for(cop_known, what="the server to see the cop's token and odometry",
                     poll_s=0.1)
            r = c.post("/api/sessions", json={"map": "mapA", "condition": "both",
                                              "operators": [OP_ID]},
                       headers=EX_H)
            assert r.status_code == 201, r.text
            sid = str(r.json()["id"])
            assert r.json()["planner"] == "hierarchical"
            r = c.post(f"/api/sessions/{sid}/statements", headers=OP_H,
                       json={"positive": False, "relation": "inside", "reference": "hallway"})
            assert r.status_code == 200, r.text
            assert c.post(f"/api/sessions/{sid}/start", headers=EX_H).status_code == 200
            # The first step runs at once (the statement woke the loop) or within 0.5 s at
            # 2 Hz; 20 s is for a loaded machine. A step whose planner raises publishes
            # nothing, and this times out.
            wp = wait_for(lambda: next(iter(cop.waypoints(sid)), None),
                          what="the session's first waypoint over Zenoh")
            assert c.post(f"/api/sessions/{sid}/stop", headers=EX_H).status_code == 200
            assert c.get(f"/api/sessions/{sid}", headers=OP_H).json()["planner"] == \
                "hierarchical"
            events = c.get(f"/api/sessions/{sid}/events", headers=OP_H).json()
        finally:
            cop.close()
    assert cop.stats.rejected_total == 0, cop.stats.rejected

    # The first plan is decided in the step that ends with the first belief_summary; its
    # question_asked and waypoint events follow that summary (server/sessions.py, tick).
    kinds = [e["kind"] for e in events]
    first_summary, first_waypoint = kinds.index("belief_summary"), kinds.index("waypoint")
    assert first_summary < first_waypoint
    waypoint_ev = events[first_waypoint]["payload"]
    asked = [e["payload"] for e in events[first_summary + 1:first_waypoint]
             if e["kind"] == "question_asked"]
    belief, log = replay_belief(map_a, ((e["kind"], e["payload"], e["seq"], e["stamp_s"])
                                        for e in events[:first_summary + 1]))
    assert log.steps == 1 and log.cop_pose == pose  # the pose the cop published
    # The replay is the server's own belief: its summary's mean, bit for bit (same code on
    # the same logged inputs; JSON floats round-trip exactly).
    mean, _ = moments(belief)
    np.testing.assert_array_equal(mean, events[first_summary]["payload"]["mean_xy"])

    expected = policy_set.hierarchy(map_a).decide(belief, pose, MAX_OPEN_QUESTIONS)
    greedy = FallbackPlanner(map_a).decide(belief, pose, MAX_OPEN_QUESTIONS)
    goal = expected.path_xy[-1]
    assert (greedy.search_room, greedy.goal_xy) != (expected.search_room, goal), (
        "this setup no longer tells the hierarchy from the fallback: pick another pose or "
        f"statement (both go to {goal} in the {greedy.search_room})")

    # What the cop was sent, and what the log says was planned, is the hierarchy's decision.
    assert waypoint_ev["room"] == expected.search_room
    assert (wp.x_m, wp.y_m) == goal == (waypoint_ev["x_m"], waypoint_ev["y_m"])
    assert [tuple(p) for p in wp.path] == list(expected.path_xy[:-1])
    assert len(asked) == MAX_OPEN_QUESTIONS  # none open yet: a full list is asked
    assert [(q["text"], q["value"]) for q in asked] == [
        (q.text, q.value) for q in expected.questions]


def test_restart_resumes_from_a_checkpoint_to_the_replayed_belief(
        tmp_path: Path, map_a: Map, policy_set: PolicySet) -> None:
    # The server with the real planner asks questions in the steps that end in a checkpoint;
    # after a restart the session's belief and open questions are those of a full replay.
    from server.checkpoints import CheckpointStore, checkpoint_path, log_state

    write_policy_set(default_policy_path(map_a, tmp_path), policy_set)
    kx, ky = map_a.room("kitchen").centroid_xy
    port = free_port()
    cfg = settings(tmp_path, port, policy_rate_hz=10.0, viser_enabled=False, checkpoint_steps=4)
    with TestClient(create_app(cfg)) as c, \
            ZenohSettings.agent_default(f"tcp/127.0.0.1:{port}").open() as zs:
        cop = CopPeer(zs, (kx, ky, 0.0))
        try:
            def cop_known() -> bool:
                cop.publish_odometry(1.0)
                return {"id": ROBOT, "role": "cop", "alive": True} in \
                    c.get("/api/health", headers=OP_H).json()["robots"]

            wait_for(cop_known, what="the server to see the cop", poll_s=0.1)
            sid = str(c.post("/api/sessions", json={"map": "mapA", "condition": "both",
                                                    "operators": [OP_ID]},
                             headers=EX_H).json()["id"])
            assert c.post(f"/api/sessions/{sid}/start", headers=EX_H).status_code == 200
            answered: set[str] = set()

            def enough_steps() -> bool:
                cop.publish_odometry(time.time())  # fresh, or the session pauses as stale
                for q in c.get(f"/api/sessions/{sid}/questions", headers=OP_H).json():
                    if q["id"] not in answered and len(answered) < 3:
                        c.post(f"/api/sessions/{sid}/questions/{q['id']}/answer",
                               headers=OP_H, json={"answer": "no"})
                        answered.add(q["id"])
                events = c.get(f"/api/sessions/{sid}/events?limit=5000", headers=OP_H).json()
                return sum(e["kind"] == "belief_summary" for e in events) >= 14
            wait_for(enough_steps, timeout_s=60.0, what="14 policy steps", poll_s=0.2)
            assert c.post(f"/api/sessions/{sid}/stop", headers=EX_H).status_code == 200
        finally:
            cop.close()
    assert answered, "the hierarchy asked nothing: the test would not cover questions"
    cps = CheckpointStore(checkpoint_path(cfg.database_path))
    with EventStore(cfg.database_path) as store:
        cp = cps.latest(sid, map_a, store.last_seq(sid))
        assert cp is not None and cp.log.questions, "no checkpoint holding questions"
        events = store.events(sid)
    cps.close()
    full, full_log = replay_belief(map_a, ((e.kind, e.payload, e.seq, e.stamp_s) for e in events))
    with TestClient(create_app(cfg)) as c:
        restored = c.app.state.manager.get(sid)  # type: ignore[attr-defined]
        for a, b in ((restored.belief.log_w, full.log_w), (restored.belief.means, full.means),
                     (restored.belief.covs, full.covs)):
            np.testing.assert_array_equal(a, b)
        ours, theirs = log_state(restored.log), log_state(full_log)
    ours.pop("steps"), theirs.pop("steps")
    assert ours == theirs
