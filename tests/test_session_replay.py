"""``server.session_replay.InputLog``: what each logged event kind contributes to a policy step.

The live session and the replay after a restart both feed the event log through this class, so
a wrong answer polarity or a lost input here changes every rebuilt belief. Events are fed with
the payloads the live session writes (``server/sessions.py``).
"""

from __future__ import annotations

from typing import Any

import pytest

from maps.model import Map
from policies.belief.codebook import ReferenceKind, StatementSource, make_statement
from policies.belief.filter_step import StepInput
from policies.belief.room_probability import exact_mass
from server.event_payloads import EventKind
from server.session_replay import MAX_KEPT_QUESTIONS, MAX_OPEN_QUESTIONS, InputLog, replay_belief


class Feeder:
    """An ``InputLog`` and a running ``seq``/``stamp_s``, as the event store would number them."""

    def __init__(self, world: Map) -> None:
        self.log = InputLog(world)
        self.seq = 0

    def __call__(self, event: EventKind | str, /, **payload: Any) -> StepInput | None:
        self.seq += 1
        return self.log.feed(event, payload, self.seq, 100.0 + self.seq)

    def odom(self, x: float, y: float, heading: float = 0.0) -> None:
        assert self(EventKind.ODOMETRY, robot_id="cop1", x_m=x, y_m=y,
                    heading_rad=heading) is None

    def ask(self, qid: str, relation: str, reference: str, kind: str = "room") -> int:
        assert self(EventKind.QUESTION_ASKED, question_id=qid, relation=relation,
                    reference=reference, kind=kind, value=-0.5,
                    text=f"Is the robber {relation} the {reference}?") is None
        return self.seq

    def push(self, positive: bool, relation: str, reference: str, kind: str = "room") -> None:
        assert self(EventKind.STATEMENT, positive=positive, relation=relation,
                    reference=reference, kind=kind, text="(as logged)") is None

    def step(self) -> StepInput:
        step = self(EventKind.BELIEF_SUMMARY, mean_xy=[0.0, 0.0], cov=[[1.0, 0.0], [0.0, 1.0]],
                    room_probs={}, n_mixands=1)
        assert step is not None, "a belief_summary must close the step"
        return step


@pytest.fixture
def feed(map_a: Map) -> Feeder:
    return Feeder(map_a)


def test_only_a_belief_summary_closes_a_step(feed: Feeder) -> None:
    for kind, payload in [
        (EventKind.SESSION_CREATED, {"map_name": "mapA", "map_digest": "d", "condition": "both",
                                     "params": {}}),
        (EventKind.SESSION_STARTED, {}),
        (EventKind.WAYPOINT, {"robot_id": "cop1", "x_m": 1.0, "y_m": 2.0, "room": "study"}),
        (EventKind.ROBOT_LOST, {"robot_id": "cop1"}),
        (EventKind.ROBOT_RETURNED, {"robot_id": "cop1"}),
        (EventKind.SESSION_STOPPED, {"reason": "done"}),
    ]:
        assert feed(kind, **payload) is None, kind
    assert feed.log.steps == 0
    # Nothing above is a fusion input: the step is empty, with no pose and no camera report.
    assert feed.step() == StepInput(cop_pose=None, statements=(), detected=None)
    assert feed.log.steps == 1 and feed.log.pending_statements == 0


def test_kinds_arrive_as_strings_from_an_export_and_unknown_kinds_are_refused(
        feed: Feeder) -> None:
    feed("odometry", robot_id="cop1", x_m=1.0, y_m=2.0, heading_rad=0.5)
    assert feed.log.cop_pose == (1.0, 2.0, 0.5)
    with pytest.raises(ValueError, match="teleport"):
        feed("teleport")


def test_the_latest_odometry_is_the_steps_pose_and_it_carries_over(feed: Feeder) -> None:
    feed.odom(1.0, 2.0, 0.5)
    feed.odom(1.5, 2.5, -0.25)
    assert feed.step() == StepInput(cop_pose=(1.5, 2.5, -0.25), statements=(), detected=False)
    # No new odometry in the next step: the cop is still where it was last seen.
    assert feed.step().cop_pose == (1.5, 2.5, -0.25)


def test_pushed_statements_are_fused_once_in_the_order_logged(feed: Feeder, map_a: Map) -> None:
    feed.push(False, "inside", "kitchen")
    feed.push(True, "in front of", "desk", "object")
    assert feed.log.pending_statements == 2
    step = feed.step()
    assert step.statements == (
        make_statement(map_a, False, "inside", "kitchen", StatementSource.PUSH),
        make_statement(map_a, True, "in front of", "desk", StatementSource.PUSH),
    )
    assert feed.log.pending_statements == 0
    assert feed.step().statements == ()  # fused once, not again at the next step


@pytest.mark.parametrize(("answer", "positive"), [("yes", True), ("no", False)])
@pytest.mark.parametrize(("relation", "reference", "kind"), [
    ("inside", "kitchen", ReferenceKind.ROOM),
    ("in front of", "desk", ReferenceKind.OBJECT),
])
def test_an_answer_is_the_question_stated_with_the_answers_polarity(
        feed: Feeder, map_a: Map, answer: str, positive: bool, relation: str, reference: str,
        kind: ReferenceKind) -> None:
    """"Is the robber inside the kitchen?" answered "yes" is "the robber is inside the kitchen";
    "no" is "the robber is not inside the kitchen". Both are PULL statements."""
    feed.ask("q1", relation, reference, kind.value)
    assert feed.log.pending_statements == 0  # asking tells the belief nothing
    feed("answer", question_id="q1", answer=answer)
    (st,) = feed.step().statements
    assert st.positive is positive, f"answer {answer!r} fused as positive={st.positive}"
    assert st == make_statement(map_a, positive, relation, reference, StatementSource.PULL)
    assert st.kind is kind
    assert st.text() == (f"the robber is {'' if positive else 'not '}{relation} the {reference}")


def test_yes_and_no_answers_in_one_step_keep_their_own_polarity(feed: Feeder) -> None:
    feed.ask("qa", "inside", "kitchen")
    feed.ask("qb", "inside", "study")
    feed.push(True, "inside", "library")
    feed(EventKind.ANSWER, question_id="qb", answer="no")
    feed(EventKind.ANSWER, question_id="qa", answer="yes")
    got = [(s.reference, s.positive, s.source) for s in feed.step().statements]
    assert got == [("library", True, StatementSource.PUSH),
                   ("study", False, StatementSource.PULL),
                   ("kitchen", True, StatementSource.PULL)]


def test_a_skipped_question_is_answered_but_states_nothing(feed: Feeder) -> None:
    feed.ask("q1", "inside", "kitchen")
    feed(EventKind.ANSWER, question_id="q1", answer="skip")
    assert feed.log.answered == {"q1"} and feed.log.open_questions == []
    assert feed.step().statements == ()


def test_questions_stay_open_until_answered_and_at_most_three(feed: Feeder) -> None:
    rooms = ["kitchen", "study", "library", "hallway"]
    seqs = [feed.ask(f"q{i}", "inside", r) for i, r in enumerate(rooms)]
    assert MAX_OPEN_QUESTIONS == 3  # the cap this test is written for
    # A fourth question withdraws the oldest, which stays known (it may still be answered).
    assert feed.log.open_questions == ["q1", "q2", "q3"]
    assert set(feed.log.questions) == {"q0", "q1", "q2", "q3"}
    assert feed.log.questions["q2"]["reference"] == "library"
    assert feed.log.asked_s == {f"q{i}": 100.0 + s for i, s in enumerate(seqs)}
    feed(EventKind.ANSWER, question_id="q2", answer="no")
    assert feed.log.open_questions == ["q1", "q3"] and feed.log.answered == {"q2"}
    feed(EventKind.ANSWER, question_id="q0", answer="yes")  # the withdrawn one
    assert feed.log.open_questions == ["q1", "q3"] and feed.log.answered == {"q0", "q2"}
    assert [(s.reference, s.positive) for s in feed.step().statements] == [
        ("library", False), ("kitchen", True)]


def test_detections_flag_the_step_and_wait_to_be_judged(feed: Feeder) -> None:
    feed.odom(0.0, 0.25)
    feed(EventKind.DETECTION, robot_id="cop1", x_m=1.0, y_m=0.5, confidence=0.9)
    first = feed.seq
    feed(EventKind.DETECTION, robot_id="cop1", x_m=1.1, y_m=0.6, confidence=0.8)
    second = feed.seq
    assert feed.log.pending_detections == {
        first: {"robot_id": "cop1", "x_m": 1.0, "y_m": 0.5, "confidence": 0.9, "seq": first,
                "stamp_s": 100.0 + first},
        second: {"robot_id": "cop1", "x_m": 1.1, "y_m": 0.6, "confidence": 0.8, "seq": second,
                 "stamp_s": 100.0 + second},
    }
    assert feed.step().detected is True
    assert feed.step().detected is False  # the flag is the step's, not the session's
    feed(EventKind.DETECTION_REJECTED, detection_seq=first)
    assert list(feed.log.pending_detections) == [second]
    feed(EventKind.DETECTION_CONFIRMED, detection_seq=second)
    feed(EventKind.CAPTURE, robot_id="cop1", x_m=1.1, y_m=0.6, detection_seq=second)
    assert feed.log.pending_detections == {}
    assert feed.log.captured == {"robot_id": "cop1", "x_m": 1.1, "y_m": 0.6,
                                 "detection_seq": second}


def test_a_detection_without_a_pose_is_no_camera_report(feed: Feeder) -> None:
    """No pose, no viewcone: the step says "no report" (None), not "seen" or "not seen"."""
    feed(EventKind.DETECTION, robot_id="cop1", x_m=1.0, y_m=0.5, confidence=0.9)
    assert feed.step().detected is None


def test_replayed_answers_move_the_belief_their_way(map_a: Map) -> None:
    """The polarity end to end through the fusion: "yes" to the kitchen question leaves more
    mass in the kitchen than the prior, "no" leaves less."""

    def kitchen_mass(answer: str | None) -> float:
        events: list[tuple[str, dict[str, Any], int, float]] = [
            ("question_asked", {"question_id": "q1", "relation": "inside",
                                "reference": "kitchen", "kind": "room", "value": 0.0,
                                "text": "Is the robber inside the kitchen?"}, 1, 1.0)]
        if answer is not None:
            events.append(("answer", {"question_id": "q1", "answer": answer}, 2, 2.0))
        events.append(("belief_summary", {}, 3, 3.0))
        belief, log = replay_belief(map_a, events)
        assert log.steps == 1
        return exact_mass(belief, map_a)["kitchen"]

    prior = kitchen_mass(None)
    assert 0.0 < prior < 1.0  # the unconditioned prior is uncertain about the kitchen
    assert kitchen_mass("yes") > prior > kitchen_mass("no")


def test_a_pushed_statement_settles_the_open_question_it_answers(feed: Feeder) -> None:
    # Issue #16: a question stayed listed after the operator pushed its answer.
    feed.ask("q1", "inside", "kitchen")
    feed.ask("q2", "inside", "study")
    feed.push(False, "inside", "kitchen")
    assert feed.log.open_questions == ["q2"]
    feed.push(True, "in front of", "desk")  # answers no open question
    assert feed.log.open_questions == ["q2"]
    step = feed.step()
    assert len(step.statements) == 2 and "q1" not in feed.log.answered


def test_only_the_newest_questions_are_kept_and_never_an_open_one(feed: Feeder) -> None:
    rooms = ["kitchen", "study", "library", "hallway"]
    feed.ask("first", "inside", "kitchen")
    feed(EventKind.ANSWER, question_id="first", answer="yes")
    n = MAX_KEPT_QUESTIONS + 40
    for i in range(n):
        feed.ask(f"q{i}", "inside", rooms[i % 4])
    # Bounded, as the checkpoints that save this state are; the open ones are the newest.
    assert len(feed.log.questions) == len(feed.log.asked_s) == MAX_KEPT_QUESTIONS
    assert list(feed.log.questions)[-MAX_OPEN_QUESTIONS:] == feed.log.open_questions
    assert "first" not in feed.log.answered and "q0" not in feed.log.questions
    assert f"q{n - MAX_KEPT_QUESTIONS}" in feed.log.questions
    # An answer to a forgotten question (only in logs written before they were forgotten)
    # fuses nothing and breaks nothing.
    feed(EventKind.ANSWER, question_id="q0", answer="yes")
    assert [s.reference for s in feed.step().statements] == ["kitchen"]  # "first"'s answer
