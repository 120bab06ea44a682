"""Timing of the room-level solver and its decisions (the only module here with a clock).

``bench_room_solve`` solves every room (or the given ones) of a map and reports, per room,
the solve time, policy size (alphas, mixands per alpha) and the median decision time
(values of all alphas on a belief, best action and top-3 questions) on a belief shaped like
the live one: the cop known to 0.1 m and a 20-mixand robber mixture.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from maps.model import Map
from policies.belief.params import FusionParams
from policies.mixtures.gaussian import GaussianMixture
from policies.planning.room_policy import RoomPolicy
from policies.planning.room_pomdp import RoomPOMDP, RoomPOMDPParams
from policies.planning.room_solver import solve_room

__all__ = ["bench_room_solve", "live_like_belief"]


def live_like_belief(
    bounds: tuple[float, float, float, float], n_mixands: int, rng: np.random.Generator
) -> GaussianMixture:
    """4-D belief: cop at one point (var 0.01 m^2), robber a GM of ``n_mixands`` in the room."""
    min_x, min_y, max_x, max_y = bounds
    cop = rng.uniform([min_x, min_y], [max_x, max_y])
    rob = rng.uniform([min_x, min_y], [max_x, max_y], size=(n_mixands, 2))
    means = np.column_stack([np.repeat(cop[None], n_mixands, axis=0), rob])
    covs = np.zeros((n_mixands, 4, 4))
    covs[:, 0, 0] = covs[:, 1, 1] = 0.01
    covs[:, 2, 2] = covs[:, 3, 3] = rng.uniform(0.05, 0.5, n_mixands)
    return GaussianMixture(np.full(n_mixands, -np.log(n_mixands)), means, covs)


def _decision_ms(policy: RoomPolicy, bounds: tuple[float, float, float, float],
                 rng: np.random.Generator, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        b = live_like_belief(bounds, 20, rng)
        t0 = time.perf_counter()
        values = policy.alpha_values(b)
        int(np.argmax(values))
        policy.top_questions(b, 3)
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def bench_room_solve(
    world: Map,
    params: RoomPOMDPParams | None = None,
    fusion: FusionParams | None = None,
    *,
    rooms: tuple[str, ...] | None = None,
    n_beliefs: int = 80,
    max_iterations: int = 30,
    tol: float = 0.05,
    seed: int = 0,
    decision_repeats: int = 50,
) -> dict[str, Any]:
    """Solve each room and time it; returns ``{"rooms": {name: {...}}, "total_solve_s": t}``."""
    out: dict[str, Any] = {"rooms": {}}
    total = 0.0
    for name in rooms or world.room_names():
        model = RoomPOMDP.build(world, name, params, fusion)
        rng = np.random.default_rng(seed)
        t0 = time.perf_counter()
        policy = solve_room(model, n_beliefs=n_beliefs, max_iterations=max_iterations, tol=tol,
                            rng=rng)
        solve_s = time.perf_counter() - t0
        total += solve_s
        sizes = policy.mixands_per_alpha()
        out["rooms"][name] = {
            "solve_s": solve_s,
            "iterations": policy.info["iterations"],
            "converged": policy.info["converged"],
            "n_questions": len(model.questions),
            "alphas": policy.n_alphas,
            "mixands_per_alpha": [min(sizes), float(np.mean(sizes)), max(sizes)],
            "decision_ms_median": _decision_ms(policy, model.bounds, rng, decision_repeats),
        }
    out["total_solve_s"] = total
    return out
