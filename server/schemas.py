"""Request and response bodies of the REST API (pydantic v2; requests refuse unknown fields,
non-finite numbers and type coercions)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

Point = tuple[float, float]


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class SessionCreate(_Request):
    map: str = Field(min_length=1, max_length=64, description="a bundled map name")
    condition: Literal["no_human", "push_only", "pull_only", "both"] = Field(
        description="which human channels are open")
    robot_id: str | None = Field(None, min_length=1, max_length=64,
                                 description="the cop this session drives (default: settings)")
    rate_hz: float | None = Field(None, gt=0.0, le=50.0, description="policy loop rate [Hz]")
    operators: list[str] = Field(default_factory=list, max_length=64,
                                 description="operator ids granted this session at once")


class GrantIn(_Request):
    operator: str = Field(min_length=1, max_length=64, description="an operator id")


class GrantsOut(BaseModel):
    session: str
    operators: list[str]


class TicketOut(BaseModel):
    ticket: str
    expires_s: float


class AnswerIn(_Request):
    answer: Literal["yes", "no", "skip"]


class StatementIn(_Request):
    positive: bool
    relation: str = Field(min_length=1, max_length=64)
    reference: str = Field(min_length=1, max_length=128)


class RobotOut(BaseModel):
    id: str
    role: str
    alive: bool
    pose: tuple[float, float, float] | None = None
    #: A finished session's robot, as its event log last recorded it (not live presence).
    recorded: bool = False
    last_seen_s: float | None = None
    lost_at_end: bool | None = None


class SessionOut(BaseModel):
    id: str
    map: str
    condition: str
    status: str  # created, running, paused, failed, stopped, captured
    status_reason: str | None = None  # why it is paused or failed
    created_s: float
    started_s: float | None
    stopped_s: float | None
    robots: list[RobotOut]
    elapsed_s: float | None
    planner: str | None = None
    #: The background solve while the fallback planner drives (server/solve_progress.py).
    solve: dict[str, Any] | None = None


class QuestionOut(BaseModel):
    id: str
    text: str
    kind: str
    value: float | None
    asked_s: float


class SeqOut(BaseModel):
    seq: int


class StatementOut(BaseModel):
    seq: int
    text: str


class DetectionOut(BaseModel):
    seq: int
    robot_id: str
    x_m: float
    y_m: float
    stamp_s: float


class DecisionOut(BaseModel):
    seq: int
    captured: bool


class Vocabulary(BaseModel):
    targets: list[str]
    relations: list[str]
    rooms: list[str]
    objects: list[str]
    cop: list[str]


class Heatmap(BaseModel):
    bounds: tuple[float, float, float, float]
    shape: tuple[int, int]
    png_base64: str


class BeliefOut(BaseModel):
    seq: int
    stamp_s: float
    n_mixands: int
    weights: list[float]
    means: list[Point]
    covs: list[tuple[Point, Point]]
    room_probs: dict[str, float]
    mean: Point
    cov: tuple[Point, Point]
    heatmap: Heatmap
    cop: tuple[float, float, float] | None
    path: list[Point]
    search_room: str | None


class CameraOut(BaseModel):
    id: str
    name: str
    room: str | None
    stamp_s: float | None


class MapSummary(BaseModel):
    name: str
    digest: str


class HealthRobot(BaseModel):
    id: str
    role: str
    alive: bool


class HealthBrief(BaseModel):
    status: str


class Health(BaseModel):
    status: str
    database: str
    zenoh: str
    robots: list[HealthRobot]
    viser_port: int | None
    wire: dict[str, object]
