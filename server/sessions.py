"""One live search session: its belief, policy loop, questions and the human inputs.

Every change goes through the event store first and then through :class:`InputLog`, under the
session's lock, so the log's order is the order things were fused in and a restart rebuilds the
same belief by replaying it (:mod:`server.session_replay`). Human inputs return only after their
event is committed; they also wake the loop so the answer is fused at once.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable
from typing import Any

from maps.model import Map
from policies.belief.codebook import Codebook, StatementSource, make_statement
from policies.belief.filter_step import fusion_step
from policies.belief.params import FusionParams
from robot_agent import wire
from server.belief_view import belief_view
from server.checkpoints import CheckpointStore, resume
from server.event_payloads import Condition, EventKind
from server.hub import Hub
from server.planner import Plan, Planner
from server.recorded_robots import recorded_robots
from server.session_replay import MAX_KEPT_QUESTIONS, MAX_OPEN_QUESTIONS
from server.session_supervision import FINAL, LOST, InputRefused, Supervised
from server.settings import RATE_HZ_MAX, RATE_HZ_MIN
from server.store import EventStore, NewEvent
from server.store_schema import EventRecord, SessionRecord, SessionStatus
from server.zenoh_bridge import ZenohBridge

log = logging.getLogger(__name__)
__all__ = ["FINAL", "InputRefused", "LiveSession", "bounded_rate"]
#: Events the browser is told about (odometry and belief summaries have their own messages).
NOTIFY = frozenset(EventKind) - {EventKind.ODOMETRY, EventKind.BELIEF_SUMMARY}


def bounded_rate(rate_hz: object, session_id: str = "") -> float:
    """``rate_hz`` clamped to [RATE_HZ_MIN, RATE_HZ_MAX]; a session stored before the bound
    (5e-324 Hz killed its loop) runs at the nearest sane rate, logged."""
    try:
        r = float(rate_hz)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        r = float("nan")
    good = min(max(r, RATE_HZ_MIN), RATE_HZ_MAX) if r == r else RATE_HZ_MIN
    if good != r:
        log.warning("session %s: rate_hz %r outside [%g, %g]; using %g", session_id, rate_hz,
                    RATE_HZ_MIN, RATE_HZ_MAX, good)
    return good


class LiveSession(Supervised):
    def __init__(self, record: SessionRecord, world: Map, store: EventStore,
                 bridge: ZenohBridge | None, planner: Planner, *, rate_hz: float,
                 question_refresh_s: float, params: FusionParams | None = None,
                 on_belief: Callable[[LiveSession, dict[str, Any]], None] | None = None,
                 odom_stale_s: float = 1.0,
                 checkpoints: CheckpointStore | None = None) -> None:
        self.id, self.world, self.store, self.bridge = record.id, world, store, bridge
        self.record, self.status, self.condition = record, record.status, record.condition
        self.robot_id = str(record.params.get("robot_id", "cop1"))
        self.rate_hz = bounded_rate(record.params.get("rate_hz") or rate_hz, self.id)
        self.odom_stale_s = odom_stale_s
        # Paused before a restart: for its robot until it is back (the watchdog checks).
        self.holds = {LOST: f"paused before the server restarted; waiting for robot "
                            f"{self.robot_id}"} if self.status is SessionStatus.PAUSED else {}
        self.beat_mono, self.loop_error, self.stalled = time.monotonic(), None, None
        #: Fault injection (tests, ``cnr bench chaos``): called with the step's attempt number
        #: after its inputs are read and before they are fused; an exception fails that step.
        self.step_fault: Callable[[int], None] | None = None
        self.step_attempts = self.step_failures = 0
        self.question_refresh_s, self.planner = question_refresh_s, planner
        self.params = params or FusionParams()
        self.codebook = Codebook(world, self.params)
        self.hub = Hub()
        self.on_belief = on_belief
        self.lock = threading.RLock()
        self._wake, self._stop = threading.Event(), threading.Event()
        self._thread: threading.Thread | None = None
        self._detections: list[wire.Detection] = []
        self._det_lock = threading.Lock()
        self._answered_s: dict[tuple[str, str], float] = {}
        self.plan: Plan | None = None
        self._sent_goal: tuple[float, float] | None = None
        self.view: dict[str, Any] | None = None
        self.view_seq, self.view_stamp_s = 0, record.created_s
        self._recorded: list[dict[str, Any]] | None = None  # robots of a final session
        # (scheduled, start, end) monotonic [s], odometry stamp used, waypoint stamp sent
        self.tick_log: deque[tuple[float, float, float, float | None, float | None]] = deque(
            maxlen=4096)
        self.always_publish = False  # benchmarks: send the route every step
        self.checkpoints = checkpoints
        # From the newest checkpoint when there is one: a restart replays at most
        # EVERY_STEPS steps instead of the whole session.
        last = store.last_seq(self.id)
        cp = None if checkpoints is None else checkpoints.latest(self.id, world, last)
        self.belief, self.log = resume(
            world, cp, ((e.kind, e.payload, e.seq, e.stamp_s)
                        for e in store.events(self.id, since_seq=0 if cp is None else cp.seq)),
            self.params)
        self._refresh_view(self.store.last_seq(self.id), time.time())

    # ------------------------------------------------------------------ loop
    def start_loop(self) -> None:
        if self._thread is None and self.status not in FINAL:
            self._stop.clear()
            self.beat_mono, self.loop_error = time.monotonic(), None
            thread = threading.Thread(target=self._run, name=f"cnr-session-{self.id[:8]}",
                                      daemon=True)
            thread.start()  # before it is published: the watchdog takes "not alive" as dead
            self._thread = thread

    def stop_loop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=10.0)
        self._thread = None

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as err:  # the watchdog sees the thread gone and reads this
            self.loop_error = f"{type(err).__name__}: {err}"
            log.exception("session %s: policy loop died", self.id)

    def _loop(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic() + period
        while not self._stop.is_set():
            woke = self._wake.wait(max(0.0, next_t - time.monotonic()))
            self._wake.clear()
            if self._stop.is_set():
                break
            scheduled = time.monotonic() if woke else next_t
            try:
                self.tick(scheduled)
            except Exception as err:  # the loop outlives a bad step; its inputs stay pending
                self.loop_error = f"{type(err).__name__}: {err}"
                self.step_failures += 1
                log.exception("session %s: policy step failed", self.id)
            else:
                self.beat_mono = time.monotonic()
            now = time.monotonic()
            next_t = now + period if woke else next_t + period
            if next_t < now - period:  # fell far behind: restart the schedule, no burst
                next_t = now

    # ------------------------------------------------------------------ one step
    def _append(self, events: list[NewEvent]) -> list[int]:
        """Commit ``events`` then feed them to the log, in order (caller holds the lock)."""
        seqs = self.store.append_many(self.id, events)
        for seq, ev in zip(seqs, events, strict=True):
            self.log.feed(ev.kind, ev.payload, seq, ev.stamp_s)
            if ev.kind in NOTIFY:
                self.hub.publish({"type": "event", "seq": seq, "kind": str(ev.kind),
                                  "stamp_s": ev.stamp_s, "payload": dict(ev.payload)})
        return seqs

    def add_detection(self, msg: wire.Detection) -> None:
        with self._det_lock:
            self._detections.append(msg)

    def tick(self, scheduled_mono: float | None = None) -> None:
        """Fuse what arrived, plan, ask, publish the waypoint."""
        t0 = time.monotonic()
        with self.lock:
            if self.status not in (SessionStatus.RUNNING, SessionStatus.PAUSED):
                return
            agent = self.bridge.robot(self.robot_id) if self.bridge is not None else None
            # Stale: paused, a frozen pose must not be fused as "nothing seen here".
            if not self._check_odometry(agent, t0) or not self._may_step():
                return
            now = time.time()
            odom = agent.odom if agent is not None else None
            first: list[NewEvent] = []
            if odom is not None:
                first.append(NewEvent(EventKind.ODOMETRY, f"robot:{self.robot_id}", {
                    "robot_id": self.robot_id, "x_m": odom.x_m, "y_m": odom.y_m,
                    "heading_rad": odom.heading_rad}, now))
            with self._det_lock:
                dets, self._detections = self._detections, []
            if dets:  # one per step is enough for the human to judge and for the viewcone
                d = dets[-1]
                first.append(NewEvent(EventKind.DETECTION, f"robot:{d.robot_id}", {
                    "robot_id": d.robot_id, "x_m": d.target_x_m, "y_m": d.target_y_m,
                    "confidence": d.confidence}, now))
            seqs = self._append(first)
            det_seq = seqs[-1] if dets else None
            # Peeked, not taken: if anything below raises, no belief_summary is logged and
            # every input stays pending for the next step, exactly as the replay sees it.
            step = self.log.peek_step()
            self.step_attempts += 1
            if self.step_fault is not None:
                self.step_fault(self.step_attempts)
            belief = fusion_step(self.belief, step, self.codebook).belief
            view = belief_view(belief, self.world)
            plan = self.planner.decide(belief, step.cop_pose, MAX_OPEN_QUESTIONS, self.plan)
            second = [NewEvent(EventKind.BELIEF_SUMMARY, "server", {
                "mean_xy": view["mean"], "cov": view["cov"], "room_probs": view["room_probs"],
                "n_mixands": view["n_mixands"]}, now)]
            second += self._questions_to_ask(plan, now)
            if self.plan is None or plan.search_room != self.plan.search_room:
                second.append(NewEvent(EventKind.WAYPOINT, "server", {
                    "robot_id": self.robot_id, "x_m": plan.goal_xy[0], "y_m": plan.goal_xy[1],
                    "room": plan.search_room}, now))
            second_seqs = self._append(second)  # its belief_summary takes the step
            summary_seq = second_seqs[0]
            asked = any(e.kind is EventKind.QUESTION_ASKED for e in second)
            self.belief, self.plan = belief, plan
            # The step's events are all in and the belief holds its fusion: a checkpoint now
            # is the state after the last of them, what a replay up to it gives.
            if self.checkpoints is not None and self.checkpoints.step_done(self.id):
                self.checkpoints.save(self.id, second_seqs[-1], self.belief, self.log)
            self._step_done()
            self._set_view(view, summary_seq, now)
        # A new route only when the goal moves: re-sending the same route from the cop's
        # current position would send it back to door points it has already passed.
        wp_stamp = None
        if self.bridge is not None and (plan.goal_xy != self._sent_goal or self.always_publish):
            self._sent_goal = plan.goal_xy
            wp_stamp = time.time()
            self.bridge.publish_waypoint(wire.Waypoint(
                session_id=self.id, robot_id=self.robot_id, stamp_s=wp_stamp,
                x_m=plan.goal_xy[0], y_m=plan.goal_xy[1], path=list(plan.path_xy)))
        odom_stamp = odom.stamp_s if odom is not None else None
        self.tick_log.append((scheduled_mono or t0, t0, time.monotonic(), odom_stamp, wp_stamp))
        self._publish_belief()
        self.hub.publish({"type": "robots", "robots": self.robots()})
        if asked or step.statements:
            self.hub.publish({"type": "questions", "questions": self.questions()})
        if det_seq is not None:
            self.hub.publish({"type": "detection", "detections": self.detections()})

    def _questions_to_ask(self, plan: Plan, now: float) -> list[NewEvent]:
        if self.condition not in (Condition.PULL_ONLY, Condition.BOTH):
            return []
        open_ids = self.log.open_questions
        open_keys = {(self.log.questions[q]["relation"], self.log.questions[q]["reference"])
                     for q in open_ids}
        fresh = [q for q in plan.questions
                 if (q.relation.value, q.reference) not in open_keys
                 and now - self._answered_s.get((q.relation.value, q.reference), -1e18)
                 > self.question_refresh_s]
        n = MAX_OPEN_QUESTIONS - len(open_ids)
        if n <= 0 and fresh and now - self.log.asked_s[open_ids[0]] > self.question_refresh_s:
            n = 1  # the oldest open question has waited long enough: replace it
        return [NewEvent(EventKind.QUESTION_ASKED, "policy", {
            "question_id": uuid.uuid4().hex[:12], "text": q.text, "relation": q.relation.value,
            "reference": q.reference, "kind": q.kind.value, "value": q.value}, now)
            for q in fresh[:max(0, n)]]

    # ------------------------------------------------------------------ views
    def _refresh_view(self, seq: int, stamp_s: float) -> None:
        self._set_view(belief_view(self.belief, self.world), seq, stamp_s)

    def _set_view(self, view: dict[str, Any], seq: int, stamp_s: float) -> None:
        self.view, self.view_seq, self.view_stamp_s = view, seq, stamp_s
        if self.on_belief is not None:
            self.on_belief(self, view)

    def cop_pose(self) -> tuple[float, float, float] | None:
        if self.status in FINAL:  # the pose last logged, not the robot's live one
            return self.log.cop_pose
        agent = self.bridge.robot(self.robot_id) if self.bridge is not None else None
        if agent is None or agent.odom is None:
            return self.log.cop_pose
        return (agent.odom.x_m, agent.odom.y_m, agent.odom.heading_rad)

    def belief_message(self) -> dict[str, Any]:
        view = self.view or {}
        path = [] if self.plan is None else [*self.plan.path_xy, self.plan.goal_xy]
        return {
            "seq": self.view_seq, "stamp_s": self.view_stamp_s,
            **{k: v for k, v in view.items() if not k.startswith("_")},
            "cop": self.cop_pose(), "path": [list(p) for p in path],
            "search_room": None if self.plan is None else self.plan.search_room,
        }

    def _publish_belief(self) -> None:
        self.hub.publish({"type": "belief", **self.belief_message()})

    def robots(self) -> list[dict[str, Any]]:
        if self.status in FINAL:  # as recorded: its robot may serve another session now
            if self._recorded is None:
                self._recorded = recorded_robots(self.store, self.id, self.robot_id)
            return self._recorded
        agent = self.bridge.robot(self.robot_id) if self.bridge is not None else None
        return [{"id": self.robot_id, "role": "cop", "alive": bool(agent and agent.alive),
                 "pose": self.cop_pose()}]

    def questions(self) -> list[dict[str, Any]]:
        with self.lock:
            return [{"id": q, "text": self.log.questions[q]["text"],
                     "kind": self.log.questions[q]["kind"],
                     "value": self.log.questions[q].get("value"),
                     "asked_s": self.log.asked_s[q]} for q in self.log.open_questions]

    def detections(self) -> list[dict[str, Any]]:
        """Detections waiting for the operator; none once the session is final (captured or
        stopped), as nothing can be decided then (deciding would be refused with 409)."""
        with self.lock:
            if self.status in FINAL:
                return []
            return [{k: d[k] for k in ("seq", "robot_id", "x_m", "y_m", "stamp_s")}
                    for d in list(self.log.pending_detections.values())[-20:]]

    # ------------------------------------------------------------------ human inputs
    def _check_open(self) -> None:
        if self.status in FINAL:
            raise InputRefused(f"session {self.id} is {self.status.value}")

    def _prior(self, idem_key: str | None, *kinds: EventKind) -> EventRecord | None:
        """The event an earlier request with this Idempotency-Key made (caller holds the lock),
        so that a retry returns the first result instead of appending a second event."""
        if idem_key is None:
            return None
        ev = self.store.by_idem_key(self.id, idem_key)
        if ev is not None and ev.kind not in kinds:
            raise InputRefused(f"Idempotency-Key {idem_key!r} was already used for a "
                               f"{ev.kind.value} in this session", 422)
        return ev

    def answer(self, question_id: str, answer: str, source: str,
               idem_key: str | None = None) -> int:
        with self.lock:
            if (prior := self._prior(idem_key, EventKind.ANSWER)) is not None:
                return prior.seq
            self._check_open()
            if question_id not in self.log.questions:
                raise InputRefused(f"question_id: no question {question_id!r} in this session "
                                   f"(or it is older than the newest {MAX_KEPT_QUESTIONS})",
                                   404)
            if question_id in self.log.answered:
                raise InputRefused(f"question {question_id!r} is already answered")
            seq = self._append([NewEvent(EventKind.ANSWER, source, {
                "question_id": question_id, "answer": answer}, time.time(), idem_key)])[0]
            q = self.log.questions[question_id]
            self._answered_s[(q["relation"], q["reference"])] = time.time()
        self._wake.set()
        self.hub.publish({"type": "questions", "questions": self.questions()})
        return seq

    def statement(self, positive: bool, relation: str, reference: str,
                  source: str, idem_key: str | None = None) -> tuple[int, str]:
        if self.condition not in (Condition.PUSH_ONLY, Condition.BOTH):
            raise InputRefused(f"condition {self.condition.value!r} takes no pushed statements")
        try:
            st = make_statement(self.world, positive, relation, reference, StatementSource.PUSH)
        except ValueError as err:
            raise InputRefused(str(err), 422) from None
        with self.lock:
            if (prior := self._prior(idem_key, EventKind.STATEMENT)) is not None:
                return prior.seq, str(prior.payload["text"])
            self._check_open()
            pose = self.cop_pose()
            cop = {} if pose is None else {"cop_x_m": pose[0], "cop_y_m": pose[1],
                                           "cop_heading_rad": pose[2]}
            seq = self._append([NewEvent(EventKind.STATEMENT, source, {
                "positive": st.positive, "relation": st.relation.value,
                "reference": st.reference, "kind": st.kind.value, "text": st.text(), **cop},
                time.time(), idem_key)])[0]
        self._wake.set()
        return seq, st.text()

    def decide_detection(self, detection_seq: int, confirm: bool, source: str,
                         idem_key: str | None = None) -> tuple[int, bool]:
        with self.lock:
            kinds = (EventKind.DETECTION_CONFIRMED, EventKind.DETECTION_REJECTED)
            if (prior := self._prior(idem_key, *kinds)) is not None:
                return prior.seq, prior.kind is EventKind.DETECTION_CONFIRMED
            self._check_open()
            det = self.log.pending_detections.get(detection_seq)
            if det is None:
                raise InputRefused(f"no pending detection with seq {detection_seq}", 404)
            now = time.time()
            kind = EventKind.DETECTION_CONFIRMED if confirm else EventKind.DETECTION_REJECTED
            events = [NewEvent(kind, source, {"detection_seq": detection_seq}, now, idem_key)]
            if confirm:
                events.append(NewEvent(EventKind.CAPTURE, "server", {
                    "robot_id": det["robot_id"], "x_m": det["x_m"], "y_m": det["y_m"],
                    "detection_seq": detection_seq}, now))
            seq = self._append(events)[0]
            if confirm:
                self._set_status(SessionStatus.CAPTURED, now)
        if confirm:
            self._stop.set()
            self._wake.set()
        self.hub.publish({"type": "detection", "detections": self.detections()})
        return seq, confirm
