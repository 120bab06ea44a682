"""A simulated human operator watching the security cameras (paper, "robot pull"/"human push").

The human answers the robot's yes/no questions after a random delay and volunteers statements
at their own rate, from what the watched cameras show, and is sometimes wrong (the paper's
discussion: a run of false statements after the robber crossed a camera's view). Pure: the
randomness is an injected ``np.random.Generator``, time comes in as ``t_s`` arguments, and what
a camera sees is an injected predicate ``sees(camera, (x_m, y_m))``.

Answers (pull). When a watched camera sees the robber the human knows the truth and reports it
with probability ``p_correct`` (else the opposite). When no camera sees it, a question about a
watched room (or an object in one) has an answer the human believes: "not there", reported with
probability ``p_correct``; anything else is unknowable and skipped with ``p_no_answer_unknown``,
else guessed evenly. Answerable questions are skipped with ``p_no_answer``.

Attention. With ``camera_dwell_s`` set, the human watches one camera at a time, as a person
scanning a wall of feeds does: ``camera_dwell_s`` on each in turn, staying on a camera while it
shows the robber (tracking), and moving to the camera of a room asked about when that camera
shows the robber (a question tells them where to look). Pushes then come from the watched
camera alone. Unset (None), the human sees every camera at once.

Pushes arrive as a Poisson process of rate ``push_rate_per_s``. Robber seen: with
``p_push_negative`` a "not inside <other watched room>", else a positive statement about the
cop (``p_push_cop``), the nearest object in its room (``p_push_object``) or its room. Robber
unseen: made with ``p_push_unseen`` only (else the human keeps looking), as "not inside
<watched room>" (with attention: the room on the watched camera), as the real operators mostly
said. With ``p_push_wrong`` the statement is replaced by a false one of the same form (a
neighbouring room, another side of the object or cop, "not inside" the robber's own room).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from maps.geometry import polygon_area
from maps.model import Camera, Map, Pose2D
from policies.belief.codebook import (
    COP,
    SIDE_RELATIONS,
    ReferenceKind,
    Statement,
    StatementSource,
    make_statement,
)
from policies.belief.observation_models import Relation
from policies.belief.params import FusionParams
from robot_agent.human_params import HumanParams, watched_cameras
from robot_agent.statement_truth import as_pose_array, as_xy, statement_holds, statement_region

__all__ = ["Answer", "AnswerValue", "HumanOutput", "Push", "SimulatedHuman"]

# Smallest region a push may name [m^2]: about the robber's footprint (a 0.35 m Turtlebot).
_MIN_REGION_M2 = 0.1

AnswerValue = Literal["yes", "no"] | None
Sees = Callable[[Camera, tuple[float, float]], bool]

@dataclass(frozen=True, slots=True)
class Answer:
    """The human's reply to ``question``: "yes" (it holds), "no", or None (no answer)."""

    question: Statement
    value: AnswerValue
    stamp_s: float


@dataclass(frozen=True, slots=True)
class Push:
    """A statement the human volunteered."""

    statement: Statement
    stamp_s: float


HumanOutput = Answer | Push


class SimulatedHuman:
    """One operator: ``ask`` queues questions, ``poll`` returns what is due by ``t_s``.

    Calls must come in non-decreasing time. Answers and pushes are computed when they fall due,
    from the robber position and cop pose passed to that ``poll`` (the human looks when
    replying); pushes due within one poll interval all see the same positions.
    """

    def __init__(
        self,
        world: Map,
        params: HumanParams,
        rng: np.random.Generator,
        sees: Sees,
        fusion: FusionParams | None = None,
    ) -> None:
        self.world = world
        self.params = params
        self._rng = rng
        self._sees = sees
        self._fusion = fusion if fusion is not None else FusionParams()
        self.cameras = watched_cameras(world, params)
        self.watched_rooms = tuple(dict.fromkeys(c.room for c in self.cameras))
        self._pending: list[tuple[float, int, Statement]] = []
        self._seq = 0
        self._now_s: float | None = None
        self._next_push_s: float | None = None
        # Attention (camera_dwell_s): the watched camera's index and when the human moves on.
        self._attended = 0
        self._attend_until_s: float | None = None
        if params.camera_dwell_s is not None and self.cameras:
            self._attended = int(rng.integers(len(self.cameras)))

    # -- time ---------------------------------------------------------------------------
    def _advance(self, t_s: float) -> float:
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"t_s must be finite, got {t_s!r}")
        if self._now_s is not None and t < self._now_s:
            raise ValueError(f"t_s must not go back in time: {t} < {self._now_s}")
        if self._now_s is None:
            self._next_push_s = t + self._push_gap_s()
        self._now_s = t
        return t

    def _push_gap_s(self) -> float:
        """Poisson process: gaps ``~ Exp(rate)``; rate 0 never pushes."""
        rate = self.params.push_rate_per_s
        return math.inf if rate == 0 else float(self._rng.exponential(1.0 / rate))

    # -- public verbs ---------------------------------------------------------------------
    def ask(self, question: Statement, t_s: float) -> None:
        """Queue a yes/no question; its answer falls due after an ``Exp(mean=answer_delay_s)``."""
        if not isinstance(question, Statement):
            raise TypeError(f"question must be a Statement, got {type(question).__name__}")
        t = self._advance(t_s)
        mean = self.params.answer_delay_s
        delay = float(self._rng.exponential(mean)) if mean > 0 else 0.0
        heapq.heappush(self._pending, (t + delay, self._seq, question))
        self._seq += 1

    def pending(self) -> int:
        """Questions asked and not yet answered."""
        return len(self._pending)

    def is_pending(self, question: Statement) -> bool:
        """Whether ``question`` was asked and its answer has not come yet."""
        return any(q == question for _, _, q in self._pending)

    def poll(
        self, t_s: float, robber_xy: ArrayLike, cop_pose: Pose2D | ArrayLike | None
    ) -> list[HumanOutput]:
        """Answers and pushes due by ``t_s``, in time order."""
        t = self._advance(t_s)
        xy = as_xy(robber_xy)
        pose = as_pose_array(cop_pose)
        seen = self.robber_seen(xy)
        out: list[HumanOutput] = []
        while self._pending and self._pending[0][0] <= t:
            due, _, question = heapq.heappop(self._pending)
            out.append(Answer(question, self._answer(question, xy, pose, seen), due))
            self._look_at(question, xy)
        watched, on_watched = self._attend(t, xy)
        push_seen = seen if watched is None else on_watched
        assert self._next_push_s is not None  # set by _advance
        while self._next_push_s <= t:
            statement = self._push(xy, pose, push_seen, watched)
            if statement is not None:
                out.append(Push(statement, self._next_push_s))
            self._next_push_s += self._push_gap_s()
        out.sort(key=lambda o: o.stamp_s)
        return out

    # -- attention ------------------------------------------------------------------------
    @property
    def attended_camera(self) -> Camera | None:
        """The camera the human is looking at; None without attention (they see them all)."""
        if self.params.camera_dwell_s is None or not self.cameras:
            return None
        return self.cameras[self._attended]

    def _attend(self, t: float, xy: np.ndarray) -> tuple[Camera | None, bool]:
        """Scan on to time ``t``: stay while the watched camera shows the robber, else move to
        the next camera every ``camera_dwell_s``. The camera watched now (None without
        attention) and whether it shows the robber."""
        cam = self.attended_camera
        dwell = self.params.camera_dwell_s
        if cam is None or dwell is None:
            return None, False
        pt = (float(xy[0]), float(xy[1]))
        if self._attend_until_s is None:
            self._attend_until_s = t + dwell
        if self._sees(cam, pt):
            self._attend_until_s = t + dwell  # tracking: the dwell restarts when it leaves
            return cam, True
        if self._attend_until_s > t:
            return cam, False
        while self._attend_until_s <= t:
            self._attended = (self._attended + 1) % len(self.cameras)
            self._attend_until_s += dwell
        cam = self.cameras[self._attended]
        return cam, self._sees(cam, pt)

    def _look_at(self, q: Statement, xy: np.ndarray) -> None:
        """Answering about a room means looking at its camera: one that shows the robber holds
        the human's attention from then on."""
        if self.attended_camera is None:
            return
        room = q.reference if q.kind is ReferenceKind.ROOM else (
            self.world.object(q.reference).room if q.kind is ReferenceKind.OBJECT else None)
        pt = (float(xy[0]), float(xy[1]))
        for i, cam in enumerate(self.cameras):
            if cam.room == room and self._sees(cam, pt):
                self._attended = i
                if self._now_s is not None and self.params.camera_dwell_s is not None:
                    self._attend_until_s = self._now_s + self.params.camera_dwell_s
                return

    def robber_seen(self, robber_xy: ArrayLike) -> bool:
        """Whether any watched camera shows the robber."""
        xy = as_xy(robber_xy)
        pt = (float(xy[0]), float(xy[1]))
        return any(self._sees(cam, pt) for cam in self.cameras)

    # -- answers --------------------------------------------------------------------------
    def _holds(self, s: Statement, xy: np.ndarray, pose: np.ndarray | None) -> bool:
        return statement_holds(self.world, s, xy, pose, self._fusion)

    def _watched_reference(self, q: Statement) -> bool:
        """A question whose region lies in a watched room (a room, or an object in one)."""
        if q.kind is ReferenceKind.ROOM:
            return q.reference in self.watched_rooms
        if q.kind is ReferenceKind.OBJECT:
            return self.world.object(q.reference).room in self.watched_rooms
        return False

    def _answer(
        self, q: Statement, xy: np.ndarray, pose: np.ndarray | None, seen: bool
    ) -> AnswerValue:
        p = self.params
        rng = self._rng
        if q.kind is ReferenceKind.COP and pose is None:
            return None  # "behind the cop?" means nothing without knowing where the cop is
        if seen or self._watched_reference(q):
            if rng.random() < p.p_no_answer:
                return None
            # Unseen: the watched room shows nothing, so the human believes "not there".
            believed = self._holds(q, xy, pose) if seen else not q.positive
            told = believed if rng.random() < p.p_correct else not believed
            return "yes" if told else "no"
        if rng.random() < p.p_no_answer_unknown:
            return None
        return "yes" if rng.random() < 0.5 else "no"

    # -- pushes ---------------------------------------------------------------------------
    def _make(self, positive: bool, relation: Relation, reference: str) -> Statement:
        return make_statement(self.world, positive, relation, reference, StatementSource.PUSH)

    def _binds(self, s: Statement, pose: np.ndarray | None) -> bool:
        """The codebook can build a likelihood, and the region is big enough to stand in.

        Clipping to the room leaves slivers (behind a fridge against a wall: ~0.03 m^2); a
        person watching a camera does not name those, right or wrong.
        """
        region = statement_region(self.world, s, pose, self._fusion)
        return len(region) >= 3 and polygon_area(region) >= _MIN_REGION_M2

    def _pick(self, options: list[Statement]) -> Statement | None:
        return options[int(self._rng.integers(len(options)))] if options else None

    def _push(self, xy: np.ndarray, pose: np.ndarray | None, seen: bool,
              watched: Camera | None = None) -> Statement | None:
        """One volunteered statement, or None when nothing fits (then the push is dropped).
        ``watched``: the one camera the human looks at (attention), else None."""
        p = self.params
        rng = self._rng
        room = self.world.room_at(float(xy[0]), float(xy[1]))
        wrong = bool(rng.random() < p.p_push_wrong)
        if room is None:
            return None  # off the rooms: nothing a camera-watcher would say
        if seen and rng.random() >= p.p_push_negative:
            return self._positive_push(room, xy, pose, wrong)
        if not seen and p.p_push_unseen < 1.0 and rng.random() >= p.p_push_unseen:
            return None
        if wrong:
            return self._make(False, Relation.INSIDE, room)
        if watched is not None and not seen:
            # An empty feed: its room, unless the robber stands in a corner the camera misses.
            return self._make(False, Relation.INSIDE, watched.room)
        others = [self._make(False, Relation.INSIDE, r) for r in self.watched_rooms if r != room]
        return self._pick(others)

    def _side_push(
        self, reference: str, xy: np.ndarray, pose: np.ndarray | None, wrong: bool
    ) -> Statement | None:
        """A side of an object or the cop: one that holds, or if ``wrong`` one that does not.

        None when no side holds (the robber is not near it: the human would not use it) or no
        bindable false side exists.
        """
        truths: dict[bool, list[Statement]] = {True: [], False: []}
        for rel in SIDE_RELATIONS:
            s = self._make(True, rel, reference)
            if self._binds(s, pose):
                truths[self._holds(s, xy, pose)].append(s)
        return self._pick(truths[not wrong]) if truths[True] else None

    def _positive_push(
        self, room: str, xy: np.ndarray, pose: np.ndarray | None, wrong: bool
    ) -> Statement:
        """Cop side, nearest object's side or the room; a false one of the same form if wrong."""
        rng = self._rng
        p = self.params
        side: Statement | None = None
        if pose is not None and rng.random() < p.p_push_cop:
            side = self._side_push(COP, xy, pose, wrong)
        elif rng.random() < p.p_push_object:
            near = self._nearest_object(room, xy)
            side = None if near is None else self._side_push(near, xy, pose, wrong)
        if side is not None:
            return side
        if not wrong:
            return self._make(True, Relation.INSIDE, room)
        # A human who loses track most likely puts the robber next door.
        nbrs = list(self.world.adjacency().get(room, ())) or [
            r for r in self.world.room_names() if r != room
        ]
        if not nbrs:
            return self._make(False, Relation.INSIDE, room)  # a one-room map: deny the room
        return self._make(True, Relation.INSIDE, nbrs[int(rng.integers(len(nbrs)))])

    def _nearest_object(self, room: str, xy: np.ndarray) -> str | None:
        objs = [o for o in self.world.objects if o.room == room]
        if not objs:
            return None
        return min(objs, key=lambda o: math.dist(o.centroid_xy, (xy[0], xy[1]))).name
