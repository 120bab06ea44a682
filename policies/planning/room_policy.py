"""A solved room policy: Gaussian-mixture alpha functions with their factored actions.

Decisions follow the paper's Algorithm 1: value every alpha on the belief,
``V(alpha) = integral alpha(s) b(s) ds`` (closed form for Gaussian mixtures), take the best
for the action, and sort for the top N distinct questions. Policies go to and from plain
dicts (JSON-ready lists) with metadata, so that a policy solved for another map or other
parameters is refused with :class:`StalePolicyError`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from policies.belief.observation_models import Relation
from policies.mixtures.gaussian import FloatArray, GaussianMixture
from policies.mixtures.signed import SignedMixture, concatenate_signed, mixand_inner_products
from policies.planning.room_pomdp import STATE_DIM, Move, Question, RoomAction

__all__ = ["FORMAT", "AlphaFunction", "RoomPolicy", "StalePolicyError"]

FORMAT = "cnr-room-policy/1"


class StalePolicyError(ValueError):
    """A stored policy does not match the map, parameters or solver it is loaded for."""


@dataclass(frozen=True, slots=True)
class AlphaFunction:
    """One alpha function ``alpha(s)`` (a signed GM over the 4-D state) and its action."""

    mixture: SignedMixture
    action: RoomAction


def _action_dict(a: RoomAction) -> dict[str, Any]:
    q = None if a.question is None else [a.question.reference, a.question.relation.value]
    return {"move": a.move.value, "question": q}


def _action_from(d: dict[str, Any]) -> RoomAction:
    q = d["question"]
    return RoomAction(Move(d["move"]), None if q is None else Question(q[0], Relation(q[1])))


def _canonical(value: Any) -> Any:
    """JSON round trip: tuples become lists, so stored and live records compare equal."""
    return json.loads(json.dumps(value))


@dataclass(frozen=True, slots=True)
class RoomPolicy:
    """The alphas of one room, with what they were solved for."""

    map_name: str
    map_digest: str
    room: str
    params: dict[str, Any]  # policies.planning.room_pomdp.params_record(...)
    solver: str
    alphas: tuple[AlphaFunction, ...]
    info: dict[str, Any] = field(default_factory=dict)  # iterations, convergence, timings
    _stack: SignedMixture = field(init=False, repr=False, compare=False)
    _owner: NDArray[np.intp] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.alphas:
            raise ValueError("a room policy needs at least one alpha function")
        object.__setattr__(self, "alphas", tuple(self.alphas))
        mixtures = [a.mixture for a in self.alphas]
        # All mixands side by side, so a decision is one vectorised pass (Algorithm 1).
        object.__setattr__(self, "_stack", concatenate_signed(mixtures, STATE_DIM))
        owner = np.repeat(np.arange(len(mixtures)), [m.size for m in mixtures])
        object.__setattr__(self, "_owner", owner)

    # ---------------------------------------------------------------- decisions

    def alpha_values(self, belief: GaussianMixture) -> FloatArray:
        """``V(alpha_i) = <alpha_i, b>`` for every alpha: ``(n_alphas,)``."""
        if belief.dim != STATE_DIM:
            raise ValueError(
                f"belief must be over [cop_x, cop_y, robber_x, robber_y], got d={belief.dim}"
            )
        b = belief.normalized()
        per_mixand = mixand_inner_products(self._stack, b)
        counts = np.bincount(self._owner, weights=per_mixand, minlength=len(self.alphas))
        return np.asarray(counts, dtype=float)

    def value(self, belief: GaussianMixture) -> float:
        """``V(b) = max_i <alpha_i, b>``."""
        return float(np.max(self.alpha_values(belief)))

    def best_action(self, belief: GaussianMixture) -> RoomAction:
        """The action of the best alpha at ``b``."""
        return self.alphas[int(np.argmax(self.alpha_values(belief)))].action

    def top_questions(self, belief: GaussianMixture, n: int) -> list[tuple[Question, float]]:
        """The ``n`` best distinct questions, each valued by its best alpha (Algorithm 1).

        Alphas are sorted by value; each question is ranked by the first (best) alpha whose
        action asks it, whatever its move. Fewer than ``n`` come back if fewer questions
        appear in the policy.
        """
        if n < 0:
            raise ValueError(f"n must be non-negative, got {n}")
        values = self.alpha_values(belief)
        out: list[tuple[Question, float]] = []
        seen: set[Question] = set()
        for i in np.argsort(-values, kind="stable"):
            q = self.alphas[int(i)].action.question
            if q is None or q in seen:
                continue
            seen.add(q)
            out.append((q, float(values[i])))
            if len(out) >= n:
                break
        return out

    # ---------------------------------------------------------------- size

    @property
    def n_alphas(self) -> int:
        return len(self.alphas)

    def mixands_per_alpha(self) -> list[int]:
        return [a.mixture.size for a in self.alphas]

    # ---------------------------------------------------------------- storage

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: metadata plus each alpha's action, weights, means and covs."""
        return {
            "format": FORMAT,
            "map_name": self.map_name,
            "map_digest": self.map_digest,
            "room": self.room,
            "solver": self.solver,
            "params": _canonical(self.params),
            "info": _canonical(self.info),
            "alphas": [
                {
                    "action": _action_dict(a.action),
                    "weights": a.mixture.weights.tolist(),
                    "means": a.mixture.means.tolist(),
                    "covs": a.mixture.covs.tolist(),
                }
                for a in self.alphas
            ],
        }

    @staticmethod
    def from_dict(
        d: dict[str, Any],
        expected_digest: str,
        expected_params: dict[str, Any],
    ) -> RoomPolicy:
        """Load a policy, refusing one solved for another map, parameters or solver.

        ``expected_params`` is :func:`policies.planning.room_pomdp.params_record` of the live
        parameters; ``StalePolicyError`` names every field that differs.
        """
        if d.get("format") != FORMAT:
            raise StalePolicyError(
                f"not a room policy: format {d.get('format')!r}, expected {FORMAT!r}"
            )
        where = f"policy for room {d.get('room')!r} of map {d.get('map_name')!r}"
        problems: list[str] = []
        if d["map_digest"] != expected_digest:
            problems.append(
                f"map digest differs (policy {d['map_digest'][:12]}, map {expected_digest[:12]}): "
                "the map changed since the policy was solved"
            )
        stored, live = _canonical(d["params"]), _canonical(expected_params)
        for key in sorted(set(stored) | set(live)):
            if stored.get(key, "<missing>") != live.get(key, "<missing>"):
                problems.append(
                    f"parameter {key} differs (policy {stored.get(key, '<missing>')!r}, "
                    f"now {live.get(key, '<missing>')!r})"
                )
        if problems:
            raise StalePolicyError(f"stale {where}; re-solve it: " + "; ".join(problems))
        alphas = tuple(
            AlphaFunction(
                SignedMixture(
                    np.asarray(a["weights"], float).reshape(-1),
                    np.asarray(a["means"], float).reshape(-1, STATE_DIM),
                    np.asarray(a["covs"], float).reshape(-1, STATE_DIM, STATE_DIM),
                ),
                _action_from(a["action"]),
            )
            for a in d["alphas"]
        )
        return RoomPolicy(
            d["map_name"], d["map_digest"], d["room"], stored, d["solver"], alphas,
            dict(d.get("info", {})),
        )
