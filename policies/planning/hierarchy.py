"""The hierarchical policy: one decision from the robber belief and the cop's pose (paper,
Section III-C, "Hierarchy and Question Lists", and Algorithm 1).

1. Room belief ``b(r) = sum_k w_k integral_r N(x; mu_k, Sigma_k) dx`` (the exact mass, the
   quantity :func:`policies.belief.room_probability.exact_mass` computes), renormalised over the
   rooms. The paper hard-assigns each mixand to the room of its mean; a broad mixand
   straddling a wall then puts all its weight in one room, which the upper policy reads as
   certainty it does not have. ``HierarchyParams(room_belief="hard")`` gives the paper's rule.
2. The upper policy ranks every (search room, ask room) action by one-step lookahead
   ``Q(b, a)`` (:func:`policies.planning.pbvi.lookahead_q`; most ask choices own no alpha vector).
3. Cop outside the search room: a door-to-door path to the room's centroid (rooms are
   convex, so it lies inside); the waypoint is the first path point not yet reached.
   Cop inside: the room policy on the 4-D belief ``N(cop; c, s^2 I) x b_r(robber)``, with
   ``b_r`` the robber mixture re-weighted by each mixand's mass inside the room, gives the
   move and the object questions (Algorithm 1: value every alpha, sort).
4. Questions: "Is the robber inside the <room>?" for the ask rooms, and the room policy's
   object questions, merged (see :func:`merge_questions`; object questions count for as much
   as the search room's probability). An unanswered question is a null observation: the
   caller fuses nothing for it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np

from maps.model import Map
from policies.belief.codebook import Statement, StatementSource, make_statement
from policies.belief.room_probability import hard_assignment, polygon_mass
from policies.mixtures.gaussian import FloatArray, GaussianMixture
from policies.param_checks import check_numbers
from policies.planning.cop_room_pomdp import CopUpperParams, cop_room_belief, lookahead_from_pose
from policies.planning.discrete_pomdp import DiscretePOMDP
from policies.planning.pbvi import AlphaPolicy, lookahead_q
from policies.planning.questions import RankedQuestion, merge_questions
from policies.planning.room_graph_pomdp import decode_action
from policies.planning.room_paths import room_path, trim_passed, waypoints
from policies.planning.room_policy import RoomPolicy
from policies.planning.room_pomdp import Move, Question

__all__ = ["Decision", "HierarchicalPolicy", "HierarchyParams"]

Point = tuple[float, float]


@dataclass(frozen=True, slots=True)
class HierarchyParams:
    """Run-time settings of the hierarchy (lengths in m)."""

    # Cop position spread in the 4-D belief: the 0.1 m (0.01 m^2) of the belief points the
    # room solver backed up (vbpomdp_solver.sample_beliefs), so values are read where the
    # policy was solved; odometry over one step is about that good.
    cop_std_m: float = 0.1
    # A path point closer than this to the cop counts as reached (Turtlebot goal tolerance).
    reach_m: float = 0.15
    # Hysteresis of the search room, as a fraction of the spread of the upper Q values.
    switch_margin: float = 0.05
    # A room-policy waypoint keeps this far from the room's walls (the robot's half width
    # would be 0.18 m, but the move is a direction, not a goal to hold).
    wall_margin_m: float = 0.05
    # Robber mixands with less than this fraction of the room's mass are left out of the
    # 4-D belief: they change the values by less, and each costs a row of the decision.
    room_prune_rel: float = 1e-4
    room_belief: Literal["exact", "hard"] = "exact"
    # Ask about the rooms on the cop's own route (its room, the rooms it drives through, the
    # search room). Off: an answer comes 4-6 steps after the question, when the cop has
    # already looked there or is on its way anyway, and a true "no" about the destination
    # turns it around mid-route; the viewcone answers those rooms for free.
    ask_on_route: bool = False
    # Which upper policy picks the room: "rooms", the room POMDP (the robber's room only;
    # the search room may be anywhere), or "cop", the cop-aware POMDP
    # (policies.planning.cop_room_pomdp: the cop's room in the state, one room hop a
    # decision, travel time and detection on the way in the model).
    upper: Literal["rooms", "cop"] = "rooms"
    # upper="cop": time the first hop of the lookahead from the cop's position, not from its
    # room's centroid (the model's states know only the room; the cop is rarely at the centre).
    cop_from_pose: bool = False

    def __post_init__(self) -> None:
        check_numbers(self, skip=("room_belief", "ask_on_route", "upper", "cop_from_pose"),
                      positive=("cop_std_m",))
        if self.upper not in ("rooms", "cop"):
            raise ValueError(f"HierarchyParams.upper must be 'rooms' or 'cop', got "
                             f"{self.upper!r}")
        if self.room_belief not in ("exact", "hard"):
            raise ValueError(
                f"HierarchyParams.room_belief must be 'exact' or 'hard', got {self.room_belief!r}"
            )


@dataclass(frozen=True, slots=True)
class Decision:
    """One step of the hierarchy. ``path_xy`` is the route ahead, starting at the waypoint;
    ``move`` is the room policy's move (None while driving to another room)."""

    search_room: str
    ask_room: str
    cop_room: str
    waypoint_xy: Point
    path_xy: tuple[Point, ...]
    move: Move | None
    questions: tuple[RankedQuestion, ...]
    room_belief: tuple[tuple[str, float], ...]


class HierarchicalPolicy:
    """The upper room POMDP policy over the per-room VB-POMDP policies of one map."""

    def __init__(
        self,
        world: Map,
        upper_model: DiscretePOMDP,
        upper_policy: AlphaPolicy,
        room_policies: Mapping[str, RoomPolicy],
        params: HierarchyParams | None = None,
        cop_model: DiscretePOMDP | None = None,
        cop_policy: AlphaPolicy | None = None,
        cop_params: CopUpperParams | None = None,
    ) -> None:
        """``cop_model``/``cop_policy``: the cop-aware upper POMDP and its policy, needed
        (only) with ``HierarchyParams(upper="cop")``."""
        rooms = world.room_names()
        if tuple(upper_model.state_names) != rooms:
            raise ValueError(f"upper model states {list(upper_model.state_names)} are not the "
                             f"rooms of map {world.name!r}: {list(rooms)}")
        n = len(rooms)
        if upper_model.n_actions != n * n or upper_policy.alphas.shape[1] != n:
            raise ValueError(f"upper policy/model sizes {upper_policy.alphas.shape}, "
                             f"{upper_model.n_actions} actions do not fit {n} rooms")
        unknown = sorted(set(room_policies) - set(rooms))
        if unknown:
            raise ValueError(f"room policies for unknown room(s) {unknown} on map "
                             f"{world.name!r}; rooms: {list(rooms)}")
        missing = [r for r in rooms if r not in room_policies]
        if missing:
            raise ValueError(f"missing room policies for {missing} on map {world.name!r}")
        for name, pol in room_policies.items():
            if pol.room != name:
                raise ValueError(f"room_policies[{name!r}] is the policy of room {pol.room!r}")
            if pol.map_digest != world.digest:
                raise ValueError(f"room_policies[{name!r}] was solved for another map (digest "
                                 f"{pol.map_digest[:12]}, map {world.digest[:12]})")
            step = pol.params.get("room.step_m")
            if not isinstance(step, int | float) or not step > 0:
                raise ValueError(f"room_policies[{name!r}] has room.step_m = {step!r}; "
                                 "need a positive step")
        self.world = world
        self.upper_model = upper_model
        self.upper_policy = upper_policy
        self.room_policies = dict(room_policies)
        self.params = params or HierarchyParams()
        if self.params.upper == "cop":
            if cop_model is None or cop_policy is None:
                raise ValueError("HierarchyParams(upper='cop') needs the cop-aware upper model "
                                 "and policy (re-solve the map: cnr solve)")
            if cop_model.n_states != n * n + 1 or cop_model.n_actions != n * n or \
                    cop_policy.alphas.shape[1] != n * n + 1:
                raise ValueError(f"cop upper model/policy sizes {cop_policy.alphas.shape}, "
                                 f"{cop_model.n_actions} actions do not fit {n} rooms")
        self.cop_model = cop_model
        self.cop_policy = cop_policy
        self.cop_params = cop_params or CopUpperParams()
        self._adjacency = world.adjacency()
        self._polys = [np.asarray(r.polygon_xy, dtype=float) for r in world.rooms]
        self._halfplanes = {r.name: r.halfplanes() for r in world.rooms}

    # ------------------------------------------------------------------ pieces

    def room_masses(self, belief: GaussianMixture) -> FloatArray:
        """``m[r, k] = integral_room_r N(x; mu_k, Sigma_k) dx``: ``(rooms, mixands)``."""
        return np.stack([polygon_mass(belief.means, belief.covs, p) for p in self._polys])

    def room_belief(self, belief: GaussianMixture, masses: FloatArray | None = None) -> FloatArray:
        """Room probabilities ``b(r)`` (module docstring, step 1), in map room order."""
        w = np.exp(belief.log_w - belief.log_total)
        if self.params.room_belief == "hard":
            hard = hard_assignment(belief, self.world)
            b = np.array([hard[r] for r in self.world.room_names()])
        else:
            b = (self.room_masses(belief) if masses is None else masses) @ w
        total = float(b.sum())
        if not total > 1e-12:
            raise ValueError("the belief puts no mass inside any room of map "
                             f"{self.world.name!r}: cannot choose a room")
        return np.asarray(b / total)

    def room_belief_4d(
        self, belief: GaussianMixture, room: str, cop_xy: Point, masses: FloatArray
    ) -> GaussianMixture:
        """``N(cop; c, s^2 I) x sum_k w_k m_rk N(robber; mu_k, Sigma_k)`` (normalised).

        Re-weighting by the in-room mass ``m_rk`` keeps each mixand's shape (truncating it
        at the walls would leave the Gaussian family); mass beyond the walls is what the room
        policy cannot act on anyway. If the room holds no mass the whole mixture is used.
        """
        r = self.world.room_names().index(room)
        w = np.exp(belief.log_w - belief.log_total) * masses[r]
        if not w.sum() > 1e-12:
            w = np.exp(belief.log_w - belief.log_total)
        keep = w >= self.params.room_prune_rel * w.sum()
        k = int(keep.sum())
        s2 = self.params.cop_std_m ** 2
        means = np.column_stack([np.repeat(np.asarray(cop_xy, float)[None], k, axis=0),
                                 belief.means[keep]])
        covs = np.zeros((k, 4, 4))
        covs[:, 0, 0] = covs[:, 1, 1] = s2
        covs[:, 2:, 2:] = belief.covs[keep]
        return GaussianMixture(np.log(w[keep] / w[keep].sum()), means, covs)

    def clip_step(self, room: str, cop_xy: Point, move: Move, step_m: float) -> Point:
        """``c + t* step u`` with the largest ``t*`` in [0, 1] keeping ``wall_margin_m`` inside
        every face ``n.x + o <= 0`` of the convex room: ``t <= -(n.c + o + margin) / (step
        n.u)`` for faces with ``n.u > 0`` (no face is crossed going away from it)."""
        normals, offsets = self._halfplanes[room]
        c = np.asarray(cop_xy, dtype=float)
        d = step_m * np.asarray(move.unit_xy)
        t = 1.0
        toward = normals @ d
        slack = -(normals @ c + offsets) - self.params.wall_margin_m
        for tw, sl in zip(toward, slack, strict=True):
            if tw > 1e-12:
                t = min(t, sl / tw)
        p = c + max(t, 0.0) * d
        return (float(p[0]), float(p[1]))

    # ------------------------------------------------------------------ decision

    def decide(
        self,
        belief: GaussianMixture,
        cop_pose: tuple[float, float, float],
        n_questions: int = 3,
        keep_search: str | None = None,
    ) -> Decision:
        """The next waypoint and the top ``n_questions`` distinct questions (module
        docstring). ``ValueError`` for a belief that is not 2-D, a pose outside the map,
        or a negative ``n_questions``.

        ``keep_search``: the room the previous decision searched. It stays the search room
        unless another room's best upper value beats it by ``switch_margin`` of the spread of
        the values: near-ties would otherwise flip the goal between two rooms at every step
        and the cop would dither in the hallway between them.
        """
        if belief.dim != 2:
            raise ValueError(f"belief must be the 2-D robber mixture [x, y], got d={belief.dim}")
        if isinstance(n_questions, bool) or int(n_questions) != n_questions or n_questions < 0:
            raise ValueError(f"n_questions must be a non-negative integer, got {n_questions!r}")
        pose = np.asarray(cop_pose, dtype=float).reshape(-1)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"cop_pose must be finite (x_m, y_m, heading_rad), got {cop_pose!r}")
        cop_xy = (float(pose[0]), float(pose[1]))
        cop_room = self.world.room_at(*cop_xy)
        if cop_room is None:
            raise ValueError(f"cop_pose {cop_xy} lies in no room of map {self.world.name!r}")

        rooms = self.world.room_names()
        masses = self.room_masses(belief)
        b_room = self.room_belief(belief, masses)
        if self.params.upper == "cop":
            return self._decide_cop(belief, cop_xy, cop_room, masses, b_room, n_questions,
                                    keep_search)
        q = lookahead_q(self.upper_model, self.upper_policy, b_room)
        best = int(np.argmax(q))
        if keep_search is not None and keep_search in rooms:
            per_room = q.reshape(len(rooms), len(rooms))
            k = rooms.index(keep_search)
            spread = float(q.max() - q.min())
            if float(q[best] - per_room[k].max()) <= self.params.switch_margin * spread:
                best = k * len(rooms) + int(np.argmax(per_room[k]))
        search, ask = decode_action(rooms, best)
        s = rooms.index(search)
        # Ask-room questions valued given the chosen search room: Q(search*, ask).
        on_route = () if self.params.ask_on_route else room_path(self.world, cop_room, search)
        room_qs = [
            (self._room_statement(r), f"Is the robber inside the {r}?", float(v))
            for r, v in zip(rooms, q.reshape(len(rooms), len(rooms))[s], strict=True)
            if r not in on_route
        ]
        room_qs.sort(key=lambda t: -t[2])
        path_xy, move, obj_qs = self._act(belief, search, cop_room, cop_xy, masses)
        return Decision(
            search_room=search, ask_room=ask, cop_room=cop_room, waypoint_xy=path_xy[0],
            path_xy=path_xy, move=move,
            questions=merge_questions(room_qs, obj_qs, int(n_questions),
                                      float(b_room[s])),
            room_belief=tuple((r, float(p)) for r, p in zip(rooms, b_room, strict=True)),
        )

    def _decide_cop(
        self, belief: GaussianMixture, cop_xy: Point, cop_room: str, masses: FloatArray,
        b_room: FloatArray, n_questions: int, keep_search: str | None,
    ) -> Decision:
        """``upper="cop"``: Q over (target, ask) at the belief "cop in its room (certain) x
        room belief"; the target is the cop's room (search it with the room policy) or a
        neighbour (drive toward its centroid). Targets that are neither are masked out (the
        model treats them as the search). Hysteresis as for the room POMDP, on the target."""
        assert self.cop_model is not None and self.cop_policy is not None
        rooms = self.world.room_names()
        n = len(rooms)
        b = cop_room_belief(rooms, cop_room, b_room)
        if self.params.cop_from_pose:
            q = lookahead_from_pose(self.world, self.cop_params, self.cop_model, self.cop_policy,
                                    cop_room, cop_xy, b_room).reshape(n, n)  # [target, ask]
        else:
            q = lookahead_q(self.cop_model, self.cop_policy, b).reshape(n, n)
        valid = np.array([r == cop_room or r in self._adjacency.get(cop_room, ())
                          for r in rooms])
        q = np.where(valid[:, None], q, -np.inf)
        per_target = q.max(axis=1)
        t = int(np.argmax(per_target))
        if keep_search is not None and keep_search in rooms and valid[rooms.index(keep_search)]:
            k = rooms.index(keep_search)
            finite = q[valid]
            spread = float(finite.max() - finite.min())
            if float(per_target[t] - per_target[k]) <= self.params.switch_margin * spread:
                t = k
        target = rooms[t]
        ask = rooms[int(np.argmax(q[t]))]
        on_route = () if self.params.ask_on_route else room_path(self.world, cop_room, target)
        room_qs = [
            (self._room_statement(r), f"Is the robber inside the {r}?", float(v))
            for r, v in zip(rooms, q[t], strict=True)
            if r not in on_route
        ]
        room_qs.sort(key=lambda x: -x[2])
        path_xy, move, obj_qs = self._act(belief, target, cop_room, cop_xy, masses)
        return Decision(
            search_room=target, ask_room=ask, cop_room=cop_room, waypoint_xy=path_xy[0],
            path_xy=path_xy, move=move,
            questions=merge_questions(room_qs, obj_qs, int(n_questions), float(b_room[t])),
            room_belief=tuple((r, float(p)) for r, p in zip(rooms, b_room, strict=True)),
        )

    def _act(
        self, belief: GaussianMixture, search: str, cop_room: str, cop_xy: Point,
        masses: FloatArray,
    ) -> tuple[tuple[Point, ...], Move | None, list[tuple[Statement, str, float]]]:
        """Drive toward ``search`` (door path to its centroid) or, inside it, the room
        policy's move and object questions: ``(path_xy, move, object questions)``."""
        obj_qs: list[tuple[Statement, str, float]] = []
        move: Move | None = None
        if cop_room != search:
            path = waypoints(self.world, cop_xy, self.world.room(search).centroid_xy)[1:]
            path = list(trim_passed(tuple(path), cop_xy, 2 * self.params.reach_m))
            # Re-planned from the cop's room at every call, so passed doors drop out; aim past
            # the furthest point already reached (within reach_m), e.g. in a doorway.
            reached = [i for i, p in enumerate(path) if math.dist(p, cop_xy) <= self.params.reach_m]
            first = min(reached[-1] + 1, len(path) - 1) if reached else 0
            path_xy = tuple(path[first:])
        else:
            policy = self.room_policies[search]
            b4 = self.room_belief_4d(belief, search, cop_xy, masses)
            values = policy.alpha_values(b4)
            order = np.argsort(-values, kind="stable")
            move = policy.alphas[int(order[0])].action.move
            obj_qs = self._object_questions(policy, values, order)
            step = float(policy.params["room.step_m"])
            path_xy = (self.clip_step(search, cop_xy, move, step),)
        return path_xy, move, obj_qs

    def _room_statement(self, room: str) -> Statement:
        return make_statement(self.world, True, "inside", room, StatementSource.PULL)

    def _object_questions(
        self, policy: RoomPolicy, values: FloatArray, order: np.ndarray
    ) -> list[tuple[Statement, str, float]]:
        """Each distinct question valued by its best alpha (Algorithm 1: one sort of the
        alpha values, computed once for the move as well)."""
        out: list[tuple[Statement, str, float]] = []
        seen: set[Question] = set()
        for i in order:
            question = policy.alphas[int(i)].action.question
            if question is None or question in seen:
                continue
            seen.add(question)
            st = make_statement(self.world, True, question.relation, question.reference,
                                StatementSource.PULL)
            out.append((st, question.text(), float(values[int(i)])))
        return out
