"""Rebuild a session's belief from its event log: the live engine and the replay share this.

Each policy step ends with a ``belief_summary`` event. The step's inputs are the events logged
since the previous step: the last ``odometry`` before it (the cop's pose), every ``statement``
and yes/no ``answer`` (to a ``question_asked``), and whether any ``detection`` arrived. The live
engine feeds :class:`InputLog` the same events in the same order as it appends them, so
replaying the log reproduces its belief exactly (same code, same floats).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from maps.model import Map
from policies.belief.codebook import Codebook, Statement, StatementSource, make_statement
from policies.belief.filter_step import StepInput, fusion_step, initial_belief
from policies.belief.params import FusionParams
from policies.mixtures.gaussian import GaussianMixture
from server.event_payloads import EventKind

#: At most this many questions are open; asking another withdraws the oldest.
MAX_OPEN_QUESTIONS = 3
#: The newest this many questions stay answerable (late answers to withdrawn ones count);
#: older ones are forgotten, so a long session's log state (and checkpoints) stay bounded.
MAX_KEPT_QUESTIONS = 256


@dataclass
class InputLog:
    """What the event log says so far: pending step inputs, questions, detections, capture."""

    world: Map
    cop_pose: tuple[float, float, float] | None = None
    questions: dict[str, dict[str, Any]] = field(default_factory=dict)
    asked_s: dict[str, float] = field(default_factory=dict)
    open_questions: list[str] = field(default_factory=list)
    answered: set[str] = field(default_factory=set)
    pending_detections: dict[int, dict[str, Any]] = field(default_factory=dict)
    captured: dict[str, Any] | None = None
    steps: int = 0
    _statements: list[Statement] = field(default_factory=list)
    _detected: bool = False

    def feed(self, kind: EventKind | str, payload: Mapping[str, Any], seq: int,
             stamp_s: float) -> StepInput | None:
        """Take one logged event; a ``belief_summary`` closes the step and returns its input."""
        k = EventKind(kind)
        if k is EventKind.ODOMETRY:
            self.cop_pose = (payload["x_m"], payload["y_m"], payload["heading_rad"])
        elif k is EventKind.STATEMENT:
            self._statements.append(make_statement(
                self.world, payload["positive"], payload["relation"], payload["reference"],
                StatementSource.PUSH))
            # The operator has just said what an open question asks: it is settled, not
            # left listed to be answered a second time.
            self.open_questions = [
                q for q in self.open_questions
                if (self.questions[q]["relation"], self.questions[q]["reference"])
                != (payload["relation"], payload["reference"])]
        elif k is EventKind.QUESTION_ASKED:
            qid = payload["question_id"]
            self.questions[qid] = dict(payload)
            self.asked_s[qid] = stamp_s
            self.open_questions.append(qid)
            del self.open_questions[:-MAX_OPEN_QUESTIONS]
            self._forget_old_questions()
        elif k is EventKind.ANSWER:
            qid = payload["question_id"]
            self.answered.add(qid)
            if qid in self.open_questions:
                self.open_questions.remove(qid)
            q = self.questions.get(qid)
            if q is None:  # logged before questions were forgotten: nothing left to fuse
                return None
            if payload["answer"] != "skip":
                self._statements.append(make_statement(
                    self.world, payload["answer"] == "yes", q["relation"], q["reference"],
                    StatementSource.PULL))
        elif k is EventKind.DETECTION:
            self._detected = True
            self.pending_detections[seq] = {**payload, "seq": seq, "stamp_s": stamp_s}
        elif k in (EventKind.DETECTION_CONFIRMED, EventKind.DETECTION_REJECTED):
            self.pending_detections.pop(payload["detection_seq"], None)
        elif k is EventKind.CAPTURE:
            self.captured = dict(payload)
        elif k is EventKind.BELIEF_SUMMARY:
            return self.take_step()
        return None

    def _forget_old_questions(self) -> None:
        """Drop the oldest questions beyond ``MAX_KEPT_QUESTIONS`` (never an open one); the
        live session and the replay both do it here, so they agree on what is answerable."""
        extra = len(self.questions) - MAX_KEPT_QUESTIONS
        for qid in [q for q in self.questions if q not in self.open_questions][:max(0, extra)]:
            del self.questions[qid]
            self.asked_s.pop(qid, None)
            self.answered.discard(qid)

    def peek_step(self) -> StepInput:
        """The input the next step would take, without taking it: the live engine fuses this
        and lets the step's ``belief_summary`` take it, so a step that fails before its summary
        is logged leaves every input pending for the next one (as the replay sees it)."""
        return StepInput(
            cop_pose=self.cop_pose,
            statements=tuple(self._statements),
            detected=None if self.cop_pose is None else self._detected,
        )

    def take_step(self) -> StepInput:
        """Close the current step: its input, and start collecting the next one."""
        step = self.peek_step()
        self._statements = []
        self._detected = False
        self.steps += 1
        return step

    @property
    def pending_statements(self) -> int:
        return len(self._statements)


def replay_belief(
    world: Map, events: Iterable[tuple[EventKind | str, Mapping[str, Any], int, float]],
    params: FusionParams | None = None,
    start: tuple[GaussianMixture, InputLog] | None = None,
) -> tuple[GaussianMixture, InputLog]:
    """The belief after every step in ``events`` (``(kind, payload, seq, stamp_s)``), and the
    log state (pending inputs, open questions) to carry on from; from ``start`` (a belief and
    the log state it was saved with: a checkpoint) instead of the prior when given."""
    p = params or FusionParams()
    codebook = Codebook(world, p)
    belief, log = start or (initial_belief(world, p.initial_mixands), InputLog(world))
    for kind, payload, seq, stamp in events:
        step = log.feed(kind, payload, seq, stamp)
        if step is not None:
            belief = fusion_step(belief, step, codebook).belief
    return belief, log


def step_inputs_from_events(world: Map, events: Iterable[Mapping[str, Any]]) -> list[StepInput]:
    """The fusion inputs of every closed policy step of exported events (dicts with ``kind``,
    ``payload``, ``seq``, ``stamp_s``, as :func:`server.export.read_exported_events` gives)."""
    log = InputLog(world)
    steps = []
    for ev in events:
        step = log.feed(ev["kind"], ev["payload"], ev["seq"], ev["stamp_s"])
        if step is not None:
            steps.append(step)
    return steps


def replay_inputs_from_export(path: Path | str, world: Map | None = None) -> list[StepInput]:
    """The fusion inputs of every policy step of an exported session (``cnr export``), in order.

    ``world`` defaults to the bundled map the session names; feeding the returned inputs to
    :func:`policies.belief.filter_step.fusion_step` from
    :func:`policies.belief.filter_step.initial_belief` (default
    :class:`FusionParams`) reproduces the live session's belief.
    """
    from maps import bundled_map_path
    from maps.loader import load_map
    from server.export import read_exported_events

    session, events = read_exported_events(path)
    w = world if world is not None else load_map(bundled_map_path(str(session["map_name"])))
    if world is not None and world.digest != session.get("map_digest", world.digest):
        raise ValueError(f"world: map digest {world.digest[:12]} is not the session's "
                         f"{str(session['map_digest'])[:12]}")
    return step_inputs_from_events(w, events)
