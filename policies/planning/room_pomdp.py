"""The room-level continuous POMDP of the hierarchy (paper, Section III-A; Burks & Ahmed 2017).

State ``s = [cop_x, cop_y, robber_x, robber_y]`` [m], map frame. Factored actions: a move
{E, W, N, S, Stay} of ``step_m`` times a question "Is the robber <relation> the <object>?"
over the room's objects and the four side relations. Factored observations: viewcone
{detection, none} times answer {yes, no}. Dynamics ``p(s'|s,a) = N(s'; A s + delta_a, Q)``.

Observation models use the fusion's own models and parameters (FusionParams), so the policy
plans with the likelihoods the live filter applies:

* answer: ``P(yes | s) = e + (1 - 2e) P(inside region | robber)`` with the codebook's region
  (object side wedge cut to the room), relation steepness and human error ``e``;
* viewcone: ``P(det | s) = p_d P(inside box | robber - cop)``. Inside the 4-D POMDP the cone's
  heading is not part of the state, so (as the paper did) the cone is replaced by a
  heading-free square around the cop over the RELATIVE position ``robber - cop``, by default
  of the same area as the live cone (``range^2 * half_fov``); the live fusion keeps the true
  cone. Its steepness is the fusion's viewcone steepness.

Reward: a Gaussian mixture over the room giving ``reward_weight`` where the cop, after its
move, is within about ``reward_radius_m`` of the robber (see :func:`reward_mixture`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from enum import StrEnum
from typing import Any

import numpy as np

from maps.geometry import box_polygon, halfplanes
from maps.model import Map
from policies.belief.codebook import Codebook, CodebookError, ReferenceKind, Statement
from policies.belief.observation_models import SIDE_RELATIONS, Relation, region_model
from policies.belief.params import FusionParams
from policies.belief.softmax import Softmax, from_halfplanes
from policies.mixtures.gaussian import FloatArray
from policies.mixtures.signed import SignedMixture
from policies.param_checks import check_numbers

__all__ = [
    "STATE_DIM",
    "Move",
    "Question",
    "RoomAction",
    "RoomPOMDP",
    "RoomPOMDPParams",
    "params_record",
    "reward_mixture",
]

STATE_DIM = 4
COP = (0, 1)
ROBBER = (2, 3)
_IDENTITY4 = (
    (1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0)
)


class Move(StrEnum):
    """The cop's movement actions; ``unit_xy`` is the direction (map frame, +x east)."""

    EAST = "E"
    WEST = "W"
    NORTH = "N"
    SOUTH = "S"
    STAY = "Stay"

    @property
    def unit_xy(self) -> tuple[float, float]:
        return {"E": (1.0, 0.0), "W": (-1.0, 0.0), "N": (0.0, 1.0), "S": (0.0, -1.0)}.get(
            self.value, (0.0, 0.0)
        )


@dataclass(frozen=True, slots=True)
class Question:
    """"Is the robber <relation> the <object>?"."""

    reference: str
    relation: Relation

    def text(self) -> str:
        return f"Is the robber {self.relation.value} the {self.reference}?"


@dataclass(frozen=True, slots=True)
class RoomAction:
    """A factored action: a move and a question (None when the room has no usable object)."""

    move: Move
    question: Question | None


@dataclass(frozen=True, slots=True)
class RoomPOMDPParams:
    """Planning parameters of one room POMDP (lengths in m, variances in m^2 per step)."""

    step_m: float = 0.5  # cop displacement of one move (~ a Turtlebot's step per policy call)
    discount: float = 0.85  # horizon ~7 steps: converges in ~20 Perseus iterations
    reward_radius_m: float = 1.0  # "cop and robber within about 1 m" (paper)
    reward_weight: float = 1.0  # reward where cop and robber coincide
    reward_spacing_m: float = 1.0  # grid spacing of the reward mixands over the room
    cop_process_var_m2: float = 0.01  # the cop's moves are noisy (paper: "noisy movement")
    robber_process_var_m2: float = 0.1  # as FusionParams' default: plan with the filter's walk
    transition: tuple[tuple[float, ...], ...] = field(default=_IDENTITY4)  # A (random walk)
    viewcone_half_side_m: float = 0.0  # 0: the square of the live cone's area
    max_mixands_per_alpha: int = 30  # 20 gave ~10% value error after reduction, 30 ~5%

    def __post_init__(self) -> None:
        check_numbers(self, skip=("transition",), positive=[
            f.name for f in fields(self) if f.name != "viewcone_half_side_m"])
        if not self.discount < 1.0:
            raise ValueError(f"RoomPOMDPParams.discount must be in (0, 1), got {self.discount}")
        if int(self.max_mixands_per_alpha) != self.max_mixands_per_alpha:
            raise ValueError(
                f"RoomPOMDPParams.max_mixands_per_alpha must be an integer, got "
                f"{self.max_mixands_per_alpha!r}"
            )
        a = np.asarray(self.transition, dtype=float)
        if a.shape != (STATE_DIM, STATE_DIM) or not np.all(np.isfinite(a)):
            raise ValueError(f"RoomPOMDPParams.transition must be a finite 4x4 matrix, got {a}")
        if abs(np.linalg.det(a)) < 1e-9:
            raise ValueError("RoomPOMDPParams.transition must be invertible (the backup uses A^-1)")
        object.__setattr__(self, "transition", tuple(tuple(float(v) for v in r) for r in a))

    @property
    def transition_matrix(self) -> FloatArray:
        return np.asarray(self.transition, dtype=float)

    @property
    def process_cov(self) -> FloatArray:
        """``Q = diag(q_cop, q_cop, q_robber, q_robber)``."""
        q_c, q_r = self.cop_process_var_m2, self.robber_process_var_m2
        return np.diag([q_c, q_c, q_r, q_r])


def params_record(params: RoomPOMDPParams, fusion: FusionParams) -> dict[str, Any]:
    """Flat record of everything a solved room policy depends on besides the map."""
    rec: dict[str, Any] = {f"room.{k}": v for k, v in asdict(params).items()}
    rec["room.transition"] = [list(r) for r in params.transition]
    rec.update({f"fusion.{k}": v for k, v in asdict(fusion).items()})
    return rec


def _relative_box_model(half_m: float, steepness_per_m: float) -> Softmax:
    """Square ``|robber - cop|_inf <= half_m`` as a softmax over the 4-D state.

    Box faces ``n_i . d + o_i = 0`` over ``d = robber - cop`` become weights ``k [-n_i, n_i]``
    on ``[cop, robber]`` (Sweet & Ahmed 2016 with unit normals).
    """
    normals, offsets = halfplanes(box_polygon(-half_m, -half_m, half_m, half_m))
    rel = from_halfplanes(normals, offsets, steepness_per_m, ("E", "N", "W", "S"))
    w = np.hstack([-rel.weights, rel.weights])
    return Softmax(w, rel.biases, rel.class_names)


def reward_mixture(
    bounds: tuple[float, float, float, float], delta_xy: tuple[float, float],
    params: RoomPOMDPParams,
) -> SignedMixture:
    """Reward ``R_a(s) ~ r N(r - (c + delta); 0, sd^2 I)`` over the room, as a 4-D GM.

    In midpoint/difference coordinates ``u = (c + r)/2``, ``d = r - c`` (unit Jacobian) each
    mixand is ``N(u; p_i, su^2 I) N(d; delta, sd^2 I)`` on a grid ``p_i`` of the room with
    cell ``hx x hy`` and ``su = 0.6 cell side``, so ``sum_i N(u; p_i, su^2)`` is ~``1/(hx hy)``
    (ripple 0.2%) inside the room; weight ``r hx hy 2 pi sd^2`` makes the peak ``r``.
    ``sd = radius / 2`` puts 86% of the reward within the radius. The mean of ``d`` is the
    move ``delta`` (paper: mixand means shifted by the move, rewarding a move toward the
    robber). Per axis,
    ``Var c = Var r = su^2 + sd^2/4``, ``Cov(c, r) = su^2 - sd^2/4``.
    """
    min_x, min_y, max_x, max_y = bounds
    sd = params.reward_radius_m / 2.0
    nx = max(1, math.ceil((max_x - min_x) / params.reward_spacing_m - 1e-9))
    ny = max(1, math.ceil((max_y - min_y) / params.reward_spacing_m - 1e-9))
    hx, hy = (max_x - min_x) / nx, (max_y - min_y) / ny
    gx = min_x + hx * (np.arange(nx) + 0.5)
    gy = min_y + hy * (np.arange(ny) + 0.5)
    px, py = (v.ravel() for v in np.meshgrid(gx, gy, indexing="ij"))
    dx, dy = delta_xy
    means = np.column_stack([px - dx / 2, py - dy / 2, px + dx / 2, py + dy / 2])
    cov = np.zeros((STATE_DIM, STATE_DIM))
    for axis, h in ((0, hx), (1, hy)):
        su2 = (0.6 * h) ** 2
        c, r = COP[axis], ROBBER[axis]
        cov[c, c] = cov[r, r] = su2 + sd * sd / 4.0
        cov[c, r] = cov[r, c] = su2 - sd * sd / 4.0
    weight = params.reward_weight * hx * hy * 2.0 * math.pi * sd * sd
    k = px.size
    return SignedMixture(np.full(k, weight), means, np.broadcast_to(cov, (k, 4, 4)).copy())


@dataclass(frozen=True, slots=True)
class RoomPOMDP:
    """One room's POMDP; build with :meth:`build`. Models are 4-D softmaxes (``inside`` = 0)."""

    map_name: str
    map_digest: str
    room: str
    bounds: tuple[float, float, float, float]
    params: RoomPOMDPParams
    fusion: FusionParams
    moves: tuple[Move, ...]
    questions: tuple[Question | None, ...]
    question_models: tuple[Softmax | None, ...]
    viewcone_model: Softmax
    human_error: float
    detect_prob: float
    rewards: tuple[SignedMixture, ...]  # one per move

    @staticmethod
    def build(
        world: Map, room: str, params: RoomPOMDPParams | None = None,
        fusion: FusionParams | None = None,
    ) -> RoomPOMDP:
        """The POMDP of ``room`` on ``world``; ``ValueError`` names an unknown room."""
        params = params or RoomPOMDPParams()
        fusion = fusion or FusionParams()
        if room not in world.room_names():
            raise ValueError(
                f"unknown room {room!r} on map {world.name!r}; rooms: "
                f"{', '.join(world.room_names())}"
            )
        codebook = Codebook(world, fusion)
        questions: list[Question | None] = []
        models: list[Softmax | None] = []
        for obj in world.objects:
            if obj.room != room:
                continue
            for rel in SIDE_RELATIONS:
                st = Statement(True, rel, obj.name, ReferenceKind.OBJECT)
                try:
                    poly = codebook.region(st, None)
                except CodebookError:
                    continue
                if len(poly) < 3:
                    continue  # that side faces a wall: nobody can be there
                model = region_model(poly, fusion.relation_steepness_per_m)
                questions.append(Question(obj.name, rel))
                models.append(model.embedded(ROBBER, STATE_DIM))
        if not questions:
            questions, models = [None], [None]
        half = params.viewcone_half_side_m or 0.5 * math.sqrt(
            fusion.viewcone_range_m**2 * fusion.viewcone_half_fov_rad
        )
        moves = tuple(Move)
        bounds = world.room(room).bounds
        rewards = tuple(
            reward_mixture(bounds, (params.step_m * m.unit_xy[0], params.step_m * m.unit_xy[1]),
                           params)
            for m in moves
        )
        return RoomPOMDP(
            world.name, world.digest, room, bounds, params, fusion, moves, tuple(questions),
            tuple(models), _relative_box_model(half, fusion.viewcone_steepness_per_m),
            fusion.human_error, fusion.detect_prob, rewards,
        )

    @property
    def actions(self) -> tuple[RoomAction, ...]:
        """All factored actions, move-major."""
        return tuple(RoomAction(m, q) for m in self.moves for q in self.questions)

    def move_offset(self, move: Move) -> FloatArray:
        """``delta_a = [step ux, step uy, 0, 0]``: only the cop is moved by the action."""
        ux, uy = move.unit_xy
        return np.array([self.params.step_m * ux, self.params.step_m * uy, 0.0, 0.0])

    def p_detect(self, states: FloatArray) -> FloatArray:
        """``P(det | s) = p_d P(inside | robber - cop)`` at states ``(N, 4)``."""
        return self.detect_prob * self.viewcone_model.probs(states)[:, 0]

    def p_yes(self, q: int, states: FloatArray) -> FloatArray:
        """``P(yes | s) = e + (1 - 2e) P(inside region_q | robber)`` (1/2 for no question)."""
        model = self.question_models[q]
        if model is None:
            return np.full(np.atleast_2d(states).shape[0], 0.5)
        e = self.human_error
        return e + (1.0 - 2.0 * e) * model.probs(states)[:, 0]
