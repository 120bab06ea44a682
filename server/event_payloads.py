"""The one definition of every event kind and its payload (see ``server/EXPORT_SCHEMA.md``).

Payloads are validated from their JSON text in pydantic's strict mode, so a string is never
silently turned into a number or a bool, and enums arrive as their spelled values. Units are in
the field names (``x_m``, ``heading_rad``); positions are in the map frame.
"""

from __future__ import annotations

import json
from enum import StrEnum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from policies.belief.codebook import ReferenceKind
from policies.belief.observation_models import Relation


class Condition(StrEnum):
    """The experiment's four conditions (paper, Section V): which human channels are open."""

    NO_HUMAN = "no_human"
    PUSH_ONLY = "push_only"
    PULL_ONLY = "pull_only"
    BOTH = "both"


class EventKind(StrEnum):
    SESSION_CREATED = "session_created"
    SESSION_STARTED = "session_started"
    SESSION_STOPPED = "session_stopped"
    QUESTION_ASKED = "question_asked"
    ANSWER = "answer"
    STATEMENT = "statement"
    DETECTION = "detection"
    DETECTION_CONFIRMED = "detection_confirmed"
    DETECTION_REJECTED = "detection_rejected"
    WAYPOINT = "waypoint"
    ODOMETRY = "odometry"
    BELIEF_SUMMARY = "belief_summary"
    ROBOT_LOST = "robot_lost"
    ROBOT_RETURNED = "robot_returned"
    CAPTURE = "capture"
    ROBOT_STALE = "robot_stale"
    ROBOT_FRESH = "robot_fresh"
    POLICY_FAILED = "policy_failed"
    POLICY_RESUMED = "policy_resumed"


#: Kinds that carry a human's input: the server acknowledges them only after their commit.
HUMAN_INPUT_KINDS = frozenset(
    {
        EventKind.ANSWER,
        EventKind.STATEMENT,
        EventKind.DETECTION_CONFIRMED,
        EventKind.DETECTION_REJECTED,
    }
)


class _Payload(BaseModel):
    # Unknown fields are refused so that a typo cannot hide data from the experimenters.
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


def _check_relation(relation: Relation, kind: ReferenceKind) -> None:
    # The codebook's rule (policies.belief.codebook.make_statement), checkable without the map.
    if (kind is ReferenceKind.ROOM) != (relation is Relation.INSIDE):
        raise ValueError(
            f"relation {relation.value!r} does not fit reference kind {kind.value!r}: "
            "rooms take only 'inside', objects and the cop only the side relations"
        )


class SessionCreated(_Payload):
    map_name: str = Field(min_length=1)
    map_digest: str = Field(min_length=1)
    condition: Condition
    params: dict[str, Any] = Field(default_factory=dict)


class SessionStarted(_Payload):
    pass


class SessionStopped(_Payload):
    reason: str | None = None


class QuestionAsked(_Payload):
    question_id: str = Field(min_length=1)
    text: str = Field(min_length=1)
    relation: Relation
    reference: str = Field(min_length=1)
    kind: ReferenceKind
    value: float | None = None  # the policy's value of asking (unitless), if it ranked it

    @model_validator(mode="after")
    def _fits(self) -> QuestionAsked:
        _check_relation(self.relation, self.kind)
        return self


class Answer(_Payload):
    question_id: str = Field(min_length=1)
    answer: Literal["yes", "no", "skip"]


class StatementPayload(_Payload):
    positive: bool
    relation: Relation
    reference: str = Field(min_length=1)
    kind: ReferenceKind
    text: str
    # The cop's pose when the human spoke: cop-relative statements need it to be replayed.
    cop_x_m: float | None = None
    cop_y_m: float | None = None
    cop_heading_rad: float | None = None

    @model_validator(mode="after")
    def _fits(self) -> StatementPayload:
        _check_relation(self.relation, self.kind)
        pose = (self.cop_x_m, self.cop_y_m, self.cop_heading_rad)
        if any(v is None for v in pose) and any(v is not None for v in pose):
            raise ValueError("cop_x_m, cop_y_m, cop_heading_rad: give all three or none")
        return self


class Detection(_Payload):
    robot_id: str = Field(min_length=1)
    x_m: float
    y_m: float
    confidence: float | None = Field(default=None, ge=0.0, le=1.0)


class DetectionDecision(_Payload):
    detection_seq: int = Field(ge=1)  # seq of the detection event the human judged


class Waypoint(_Payload):
    robot_id: str = Field(min_length=1)
    x_m: float
    y_m: float
    room: str = Field(min_length=1)


class Odometry(_Payload):
    robot_id: str = Field(min_length=1)
    x_m: float
    y_m: float
    heading_rad: float


class BeliefSummary(_Payload):
    mean_xy: tuple[float, float]  # robber position mean [m]
    cov: tuple[tuple[float, float], tuple[float, float]]  # its covariance [m^2]
    room_probs: dict[str, float]
    n_mixands: int = Field(ge=1)

    @model_validator(mode="after")
    def _probabilities(self) -> BeliefSummary:
        for room, p in self.room_probs.items():
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"room_probs.{room}: probability {p!r} outside [0, 1]")
        return self


class RobotPresence(_Payload):
    robot_id: str = Field(min_length=1)


class RobotStale(_Payload):
    robot_id: str = Field(min_length=1)
    reason: str = Field(min_length=1)  # e.g. "odometry from cop1 is 1.2 s old (limit 1 s)"


class PolicyStatus(_Payload):
    reason: str = Field(min_length=1)  # why the loop failed, or why it runs again


class Capture(_Payload):
    robot_id: str = Field(min_length=1)
    x_m: float
    y_m: float
    detection_seq: int | None = Field(default=None, ge=1)


PAYLOAD_MODELS: dict[EventKind, type[_Payload]] = {
    EventKind.SESSION_CREATED: SessionCreated,
    EventKind.SESSION_STARTED: SessionStarted,
    EventKind.SESSION_STOPPED: SessionStopped,
    EventKind.QUESTION_ASKED: QuestionAsked,
    EventKind.ANSWER: Answer,
    EventKind.STATEMENT: StatementPayload,
    EventKind.DETECTION: Detection,
    EventKind.DETECTION_CONFIRMED: DetectionDecision,
    EventKind.DETECTION_REJECTED: DetectionDecision,
    EventKind.WAYPOINT: Waypoint,
    EventKind.ODOMETRY: Odometry,
    EventKind.BELIEF_SUMMARY: BeliefSummary,
    EventKind.ROBOT_LOST: RobotPresence,
    EventKind.ROBOT_RETURNED: RobotPresence,
    EventKind.CAPTURE: Capture,
    EventKind.ROBOT_STALE: RobotStale,
    EventKind.ROBOT_FRESH: RobotPresence,
    EventKind.POLICY_FAILED: PolicyStatus,
    EventKind.POLICY_RESUMED: PolicyStatus,
}


def event_kind(kind: str) -> EventKind:
    """``kind`` as an :class:`EventKind`; a ValueError lists the known kinds."""
    try:
        return EventKind(kind)
    except ValueError:
        known = ", ".join(k.value for k in EventKind)
        raise ValueError(f"kind: unknown event kind {kind!r}; known: {known}") from None


def validate_payload(kind: EventKind, payload_json: str) -> str:
    """Validate ``payload_json`` against ``kind``'s model; return its canonical JSON text.

    Canonical = the model's own dump (defaults filled in), keys sorted, so two equal payloads
    are stored as equal text.
    """
    model = PAYLOAD_MODELS[kind]
    try:
        parsed = model.model_validate_json(payload_json)
    except ValidationError as err:
        problems = "; ".join(
            f"{'.'.join(['payload', *(str(p) for p in e['loc'])])}: {e['msg']}"
            for e in err.errors()
        )
        raise ValueError(f"{kind.value} payload is invalid: {problems}") from None
    return json.dumps(parsed.model_dump(mode="json"), sort_keys=True, allow_nan=False)


__all__ = [
    "HUMAN_INPUT_KINDS",
    "PAYLOAD_MODELS",
    "Answer",
    "BeliefSummary",
    "Capture",
    "Condition",
    "Detection",
    "DetectionDecision",
    "EventKind",
    "Odometry",
    "PolicyStatus",
    "QuestionAsked",
    "RobotPresence",
    "RobotStale",
    "SessionCreated",
    "SessionStarted",
    "SessionStopped",
    "StatementPayload",
    "Waypoint",
    "event_kind",
    "validate_payload",
]
