"""One simulated run: the true world (robber, cop, cameras, human) and the agent that only
sees its belief.

Per policy step of ``dt_s``: the robber and the cop move (in physics sub-steps of at most
``physics_dt_s``); the cop's viewcone is checked against the true geometry; a detection is
shown to the human, whose confirmation (the robber really visible) is the capture; otherwise
the human's answers and pushes that fell due are fused with the viewcone result, and the agent
picks the next path and questions. The truth lives only here (``RobberSim``,
``SimulatedHuman``); the agent's models (the fusion's likelihoods) are not used to simulate
anything.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np

from cnr.experiment.agents import Agent
from cnr.experiment.names import CONDITIONS
from maps.model import Map
from policies.belief.codebook import Codebook, Statement, StatementSource, make_statement
from policies.belief.filter_step import StepInput, fusion_step, initial_belief
from policies.belief.observation_models import Relation
from policies.belief.params import FusionParams
from policies.belief.room_probability import exact_mass
from policies.mixtures.gaussian import GaussianMixture, moments
from policies.param_checks import check_numbers
from robot_agent.human_params import HumanParams
from robot_agent.sim_human import Answer, Push, SimulatedHuman
from robot_agent.sim_world import (
    CopSim,
    RobberSim,
    camera_sees,
    random_free_point,
    viewcone_sees,
)

#: The condition pairs the experiment compares, (a, b) for ``steps(a) - steps(b)``.
CONDITION_PAIRS = (("both", "push_only"), ("pull_only", "push_only"), ("push_only", "no_human"),
                   ("both", "pull_only"))
_PUSH = frozenset({"push_only", "both"})
_PULL = frozenset({"pull_only", "both"})


@dataclass(frozen=True, slots=True)
class EpisodeParams:
    """The simulated world and operator. Times in seconds, speeds in m/s."""

    # One policy step. The mapA logs move the cop a median 0.25 m and the robber 0.24 m per
    # step (cnr bench kinematics); a Turtlebot cop at 0.3 m/s covers that in about 1 s. The
    # agent's models assume the same scale: the fusion's robber walk (0.1 m^2 per step) and
    # the room policies' 0.5 m moves.
    dt_s: float = 1.0
    # The robots' motion is integrated in sub-steps no longer than this [s].
    physics_dt_s: float = 0.1
    max_steps: int = 300
    # The logs' robber entered another room 6.8 times per 100 steps; wandering between objects
    # ("goal") does 4.5, a random walk 2.5 (cnr bench sim-calibration).
    robber_mode: str = "goal"
    # The logs' robber moved as far per step as the cop: both Turtlebots, at similar speeds.
    robber_speed_mps: float = 0.25
    cop_v_max_mps: float = 0.3
    cop_omega_max_rps: float = 1.5
    # The true viewcone (the fusion's model has its own, imperfect, detect_prob).
    view_range_m: float = 1.5
    view_half_fov_rad: float = math.radians(30.0)
    detect_prob: float = 0.9
    # Chance per step of a spurious detection (the human rejects it: the robber is not there).
    false_alarm_prob: float = 0.0
    # Chance the human confirms a detection when the robber really is in view.
    confirm_prob: float = 1.0
    # Pull questions waiting for an answer, at most; the same question not again within this.
    max_outstanding: int = 3
    question_cooldown_s: float = 10.0
    human: HumanParams = field(default_factory=HumanParams)
    fusion: FusionParams = field(default_factory=FusionParams)
    record_trace: bool = True
    # Record the top room's probability and truth each step (about 1 ms a step).
    record_top_room: bool = True
    # A diagnostic ceiling, not a robot: "Is the robber inside <the room it is really in>?"
    # goes before the agent's own questions whenever a slot is free (max_outstanding) and it
    # is not already waiting, with no cooldown. It measures how much better questions could
    # make robot pull with the same number of answers (cnr bench pull-ceiling).
    oracle_room_question: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.oracle_room_question, bool):
            raise ValueError(f"EpisodeParams.oracle_room_question must be true or false, "
                             f"got {self.oracle_room_question!r}")
        check_numbers(
            self, skip=("robber_mode", "human", "fusion", "record_trace", "record_top_room",
                        "oracle_room_question"),
            positive=("dt_s", "physics_dt_s", "robber_speed_mps", "cop_v_max_mps",
                      "cop_omega_max_rps", "view_range_m", "view_half_fov_rad"),
            unit_interval=[f.name for f in fields(self) if f.name.endswith("_prob")])
        if not isinstance(self.max_steps, int) or self.max_steps < 1:
            raise ValueError(f"EpisodeParams.max_steps must be an integer >= 1, "
                             f"got {self.max_steps!r}")
        if not isinstance(self.max_outstanding, int):
            raise ValueError(f"EpisodeParams.max_outstanding must be an integer, "
                             f"got {self.max_outstanding!r}")
        if self.robber_mode not in ("random", "goal"):
            raise ValueError(f"EpisodeParams.robber_mode must be 'random' or 'goal', "
                             f"got {self.robber_mode!r}")


@dataclass(frozen=True, slots=True)
class StepRecord:
    """The truth and the belief's first two moments after one step."""

    t_s: float
    robber_xy: tuple[float, float]
    cop_pose: tuple[float, float, float]
    mean_xy: tuple[float, float]
    cov: tuple[float, float, float]  # xx, xy, yy
    detected: bool


@dataclass(frozen=True, slots=True)
class StatementRecord:
    """A fused statement (a push, or an answered question as the statement it implies)."""

    step: int
    stamp_s: float
    source: str
    positive: bool
    relation: str
    reference: str
    kind: str


@dataclass(frozen=True, slots=True)
class EpisodeResult:
    policy: str
    condition: str
    start_room: str
    seed: int
    steps: int  # policy steps until capture, or max_steps when not captured
    captured: bool
    questions_asked: int
    answers: int  # questions the human answered yes or no
    pushes: int
    statements: tuple[StatementRecord, ...]
    trace: tuple[StepRecord, ...] = ()
    #: Per fused step: the belief's most likely room's probability, and whether the robber
    #: was in it (the reliability of the room belief, ``cnr bench generalize``).
    top_room: tuple[tuple[float, bool], ...] = ()


def answer_statement(answer: Answer) -> Statement | None:
    """An answered question as a statement: "yes" keeps it, "no" negates it, None is no
    observation (the paper's unanswered question: no update)."""
    if answer.value is None:
        return None
    q = answer.question
    positive = q.positive if answer.value == "yes" else not q.positive
    return replace(q, positive=positive, source=StatementSource.PULL)


@dataclass(frozen=True, slots=True)
class EpisodeSeeds:
    """Independent random streams, so conditions share the same robber start and walk."""

    start: np.random.SeedSequence
    robber: np.random.SeedSequence
    human: np.random.SeedSequence
    sensor: np.random.SeedSequence

    @staticmethod
    def derive(entropy: int, seed: int, start_index: int) -> EpisodeSeeds:
        """Four streams keyed by (seed, start room), independent of condition and policy."""
        kids = [np.random.SeedSequence(entropy, spawn_key=(seed, start_index, k)) for k in range(4)]
        return EpisodeSeeds(*kids)


class Episode:
    """A run in progress; ``step()`` advances one policy step and says whether it captured."""

    def __init__(self, world: Map, agent: Agent, condition: str, start_room: str,
                 seeds: EpisodeSeeds, params: EpisodeParams | None = None, seed: int = 0,
                 robber_start_xy: tuple[float, float] | None = None) -> None:
        if condition not in CONDITIONS:
            raise ValueError(f"unknown condition {condition!r}; known: {', '.join(CONDITIONS)}")
        if start_room not in world.room_names():
            raise ValueError(f"unknown start room {start_room!r}; rooms: {world.room_names()}")
        self.world, self.agent, self.condition = world, agent, condition
        self.start_room, self.seed = start_room, seed
        self.params = p = params if params is not None else EpisodeParams()
        self.codebook = Codebook(world, p.fusion)
        start = robber_start_xy or random_free_point(
            world, np.random.default_rng(seeds.start), start_room, margin_m=0.3)
        self.robber = RobberSim(world, np.random.default_rng(seeds.robber), start,
                                p.robber_mode, p.robber_speed_mps)  # type: ignore[arg-type]
        self.cop = CopSim(world, world.cop_start, p.cop_v_max_mps, p.cop_omega_max_rps)
        self.sensor_rng = np.random.default_rng(seeds.sensor)
        self.human: SimulatedHuman | None = None
        if condition != "no_human":
            hp = p.human if condition in _PUSH else replace(p.human, push_rate_per_s=0.0)
            self.human = SimulatedHuman(
                world, hp, np.random.default_rng(seeds.human),
                lambda cam, xy: camera_sees(world, cam, xy), p.fusion)
        self.belief = initial_belief(world, p.fusion.initial_mixands)
        self.step_index = 0
        self.captured = False
        self.questions_asked = self.answers = self.pushes = 0
        self.statements: list[StatementRecord] = []
        self.trace: list[StepRecord] = []
        self.top_room: list[tuple[float, bool]] = []
        self._asked_at: dict[Statement, float] = {}
        self._decide(0.0)

    @property
    def t_s(self) -> float:
        return self.step_index * self.params.dt_s

    def _decide(self, t_s: float) -> None:
        decision = self.agent.decide(self.belief, self.cop.pose)
        self.cop.set_waypoints(list(decision.path_xy))
        if self.human is None or self.condition not in _PULL:
            return
        questions = decision.questions
        oracle: Statement | None = None
        if self.params.oracle_room_question:
            room = self.world.room_at(self.robber.x_m, self.robber.y_m)
            if room is not None:
                oracle = make_statement(self.world, True, Relation.INSIDE, room,
                                        StatementSource.PULL)
                questions = (oracle, *(q for q in questions if q != oracle))
        for q in questions:
            if self.human.pending() >= self.params.max_outstanding:
                break
            if q == oracle:  # no cooldown: asked again as soon as its answer is in
                if self.human.is_pending(q):
                    continue
            else:
                last = self._asked_at.get(q)
                if last is not None and t_s - last < self.params.question_cooldown_s:
                    continue
            self.human.ask(q, t_s)
            self._asked_at[q] = t_s
            self.questions_asked += 1

    def detect(self) -> tuple[bool, bool]:
        """(detection reported, human confirms it). True geometry; the human confirms only a
        robber that really is in the cop's view."""
        p = self.params
        robber_xy = (self.robber.x_m, self.robber.y_m)
        visible = viewcone_sees(self.world, self.cop.pose, robber_xy, p.view_range_m,
                                p.view_half_fov_rad)
        # Draw both numbers every step: the stream stays aligned whatever happens.
        u_detect, u_false, u_confirm = self.sensor_rng.random(3)
        detected = (visible and u_detect < p.detect_prob) or u_false < p.false_alarm_prob
        confirmed = detected and visible and u_confirm < p.confirm_prob
        return bool(detected), bool(confirmed)

    def step(self) -> bool:
        """One policy step; True when the robber is captured (then the episode is over)."""
        if self.captured:
            return True
        p = self.params
        self.step_index += 1
        t = self.t_s
        n_sub = max(1, math.ceil(p.dt_s / p.physics_dt_s - 1e-9))
        for _ in range(n_sub):
            self.robber.step(p.dt_s / n_sub)
            self.cop.step(p.dt_s / n_sub)
        detected, confirmed = self.detect()
        if confirmed:
            self.captured = True
            self._record(t, detected)
            return True
        pose = self.cop.pose
        pose_t = (pose.x_m, pose.y_m, pose.heading_rad)
        fused: list[Statement] = []
        if self.human is not None:
            for out in self.human.poll(t, (self.robber.x_m, self.robber.y_m), pose):
                s = out.statement if isinstance(out, Push) else answer_statement(out)
                if isinstance(out, Push):
                    self.pushes += 1
                elif s is not None:
                    self.answers += 1
                if s is not None:
                    fused.append(s)
                    self.statements.append(StatementRecord(
                        self.step_index, out.stamp_s, s.source.value, s.positive,
                        s.relation.value, s.reference, s.kind.value))
        # A detection the human rejected was a false alarm: the cop saw nothing there.
        self.belief = self._fuse(StepInput(pose_t, fused, False))
        self._record(t, detected)
        if p.record_top_room:
            self._record_top_room()
        self._decide(t)
        return False

    def _fuse(self, step: StepInput) -> GaussianMixture:
        """The belief after ``step`` (a hook: calibration measures each statement's worth)."""
        return fusion_step(self.belief, step, self.codebook).belief

    def _record(self, t_s: float, detected: bool) -> None:
        if not self.params.record_trace:
            return
        mu, cov = moments(self.belief)
        pose = self.cop.pose
        self.trace.append(StepRecord(
            t_s, (self.robber.x_m, self.robber.y_m), (pose.x_m, pose.y_m, pose.heading_rad),
            (float(mu[0]), float(mu[1])),
            (float(cov[0, 0]), float(cov[0, 1]), float(cov[1, 1])), detected))

    def _record_top_room(self) -> None:
        mass = exact_mass(self.belief, self.world)
        total = sum(mass.values())
        top = max(mass, key=lambda r: mass[r])
        truth = self.world.room_at(self.robber.x_m, self.robber.y_m)
        self.top_room.append((mass[top] / total if total > 0 else 0.0, truth == top))

    def run(self) -> EpisodeResult:
        while self.step_index < self.params.max_steps and not self.step():
            pass
        return self.result()

    def result(self) -> EpisodeResult:
        return EpisodeResult(
            self.agent.name, self.condition, self.start_room, self.seed,
            self.step_index if self.captured else self.params.max_steps, self.captured,
            self.questions_asked, self.answers, self.pushes, tuple(self.statements),
            tuple(self.trace), tuple(self.top_room))


def run_episode(world: Map, agent: Agent, condition: str, start_room: str, seed: int,
                params: EpisodeParams | None = None, entropy: int = 0,
                start_index: int = 0) -> EpisodeResult:
    """One full run with streams derived from ``(entropy, seed, start_index)``."""
    seeds = EpisodeSeeds.derive(entropy, seed, start_index)
    return Episode(world, agent, condition, start_room, seeds, params, seed).run()
