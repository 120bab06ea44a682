"""Solve every policy of a map: the upper room PBVI and one VB-POMDP per room.

Rooms are independent problems, so with ``workers > 1`` they run in a process pool (one
process per core; numpy releases little of the GIL in the solver's small-matrix loops, so
threads would not help). Seeds: ``SeedSequence(seed).spawn(rooms + 1)`` gives each room (in
map order) and the upper solve its own stream, so results do not depend on ``workers`` or on
which process ran a room. Timing (``time.perf_counter``) is the only impurity.
"""

from __future__ import annotations

import multiprocessing as mp
import queue as queue_mod
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any

import numpy as np

from maps.model import Map
from policies.belief.params import FusionParams
from policies.planning.cop_room_pomdp import CopUpperParams, build_cop_pomdp, solve_cop
from policies.planning.pbvi import solve_pbvi
from policies.planning.policy_store import PolicySet
from policies.planning.room_graph_pomdp import UpperParams, build_upper_pomdp
from policies.planning.room_policy import RoomPolicy
from policies.planning.room_pomdp import RoomPOMDP, RoomPOMDPParams
from policies.planning.room_solver import SolveProgress, solve_room

__all__ = ["COP_TASK", "UPPER_TASK", "Progress", "cop_seed", "room_seeds", "solve_cop_upper",
           "solve_policies", "solve_upper"]

#: progress(task, done, total): task is a room name or UPPER_TASK; done never decreases for a
#: task, and done == total at the end.
Progress = Callable[[str, int, int], None]
UPPER_TASK = "upper"
COP_TASK = "cop upper"
# Worker processes report iterations through this queue, set once per process by the pool's
# initializer (a multiprocessing queue can only be handed over when a process starts).
_WORKER_QUEUE: Any = None


def room_seeds(seed: int, n_rooms: int) -> list[np.random.SeedSequence]:
    """One independent seed per room (map order) and a last one for the upper solve."""
    return list(np.random.SeedSequence(seed).spawn(n_rooms + 1))


def cop_seed(seed: int, n_rooms: int) -> np.random.SeedSequence:
    """The cop-aware upper solve's seed: the next child after :func:`room_seeds` (theirs are
    unchanged by it)."""
    return np.random.SeedSequence(seed).spawn(n_rooms + 2)[-1]


def _set_queue(q: Any) -> None:
    global _WORKER_QUEUE
    _WORKER_QUEUE = q


def _solve_one(
    world: Map, room: str, room_params: RoomPOMDPParams, fusion: FusionParams,
    seed: np.random.SeedSequence, n_beliefs: int, max_iterations: int, tol: float,
    report: Callable[[str, int, int], None] | None,
) -> tuple[RoomPolicy, float]:
    model = RoomPOMDP.build(world, room, room_params, fusion)
    sink = report
    if sink is None and _WORKER_QUEUE is not None:
        q = _WORKER_QUEUE
        def sink(name: str, done: int, total: int) -> None:
            q.put((name, done, total))

    def cb(p: SolveProgress) -> None:
        if sink is not None:
            sink(room, p.iteration, p.max_iterations)

    t0 = time.perf_counter()
    policy = solve_room(model, n_beliefs=n_beliefs, max_iterations=max_iterations, tol=tol,
                        rng=np.random.default_rng(seed), progress=cb)
    return policy, time.perf_counter() - t0


def _pool_job(args: tuple[Any, ...]) -> tuple[RoomPolicy, float]:
    """``_solve_one(*args)`` in a worker (``report`` None: iterations go to the queue)."""
    return _solve_one(*args)


def solve_upper(
    world: Map, params: UpperParams, seed: np.random.SeedSequence, *, n_beliefs: int,
    max_iterations: int, tol: float, progress: Progress | None = None,
) -> tuple[Any, float]:
    """PBVI on the room POMDP; returns ``(AlphaPolicy, seconds)``."""
    model = build_upper_pomdp(world, params)
    t0 = time.perf_counter()

    def cb(it: int, _change: float) -> None:
        if progress is not None:
            progress(UPPER_TASK, it, max_iterations)

    policy = solve_pbvi(model, n_beliefs=n_beliefs, max_iterations=max_iterations, tol=tol,
                        rng=np.random.default_rng(seed), progress=cb)
    return policy, time.perf_counter() - t0


def solve_cop_upper(
    world: Map, params: CopUpperParams, seed: np.random.SeedSequence, *, n_beliefs: int,
    max_iterations: int, tol: float, progress: Progress | None = None,
) -> tuple[Any, float]:
    """PBVI on the cop-aware room POMDP; returns ``(AlphaPolicy, seconds)``."""
    model = build_cop_pomdp(world, params)
    t0 = time.perf_counter()

    def cb(it: int, _change: float) -> None:
        if progress is not None:
            progress(COP_TASK, it, max_iterations)

    policy = solve_cop(model, len(world.room_names()), np.random.default_rng(seed),
                       n_beliefs=n_beliefs, max_iterations=max_iterations, tol=tol,
                       progress=cb)
    return policy, time.perf_counter() - t0


def solve_policies(
    world: Map,
    upper_params: UpperParams | None = None,
    room_params: RoomPOMDPParams | None = None,
    fusion_params: FusionParams | None = None,
    *,
    seed: int = 0,
    n_beliefs: int = 80,
    max_iterations: int = 30,
    tol: float = 0.05,
    workers: int = 1,
    upper_n_beliefs: int = 200,
    upper_max_iterations: int = 300,
    upper_tol: float = 1e-3,
    progress: Progress | None = None,
    cop_params: CopUpperParams | None = None,
    cop_upper: bool = False,
    cop_n_beliefs: int = 200,
    cop_max_iterations: int = 60,
    cop_tol: float = 1e-2,
) -> tuple[PolicySet, dict[str, Any]]:
    """All policies of ``world`` and timing/size statistics.

    ``stats``: ``rooms[name] = {seconds, alphas, mixands_per_alpha [min, mean, max],
    iterations, converged}``, ``upper_seconds``, ``upper_alphas``, ``wall_seconds``,
    ``workers``, and (``cop_upper``) ``cop_seconds``, ``cop_alphas`` of the cop-aware upper
    policy, stored beside the upper one. Room defaults (80 beliefs, 30 iterations, tol 0.05)
    are the room solver's.
    """
    up = upper_params or UpperParams()
    rp = room_params or RoomPOMDPParams()
    fp = fusion_params or FusionParams()
    for name, v in (("n_beliefs", n_beliefs), ("max_iterations", max_iterations),
                    ("workers", workers), ("upper_n_beliefs", upper_n_beliefs),
                    ("upper_max_iterations", upper_max_iterations)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    if not tol > 0 or not upper_tol > 0:
        raise ValueError(f"tol and upper_tol must be > 0, got {tol!r}, {upper_tol!r}")
    rooms = world.room_names()
    seeds = room_seeds(seed, len(rooms))
    progress = _monotone(progress)
    t_wall = time.perf_counter()
    upper, upper_s = solve_upper(world, up, seeds[-1], n_beliefs=upper_n_beliefs,
                                 max_iterations=upper_max_iterations, tol=upper_tol,
                                 progress=progress)
    if progress is not None:
        progress(UPPER_TASK, upper_max_iterations, upper_max_iterations)
    cp = cop_params or CopUpperParams()
    cop_policy = None
    cop_s = 0.0
    if cop_upper:
        cop_policy, cop_s = solve_cop_upper(world, cp, cop_seed(seed, len(rooms)),
                                            n_beliefs=cop_n_beliefs,
                                            max_iterations=cop_max_iterations, tol=cop_tol)
        # Not reported to ``progress``: its callers know the tasks UPPER_TASK and the rooms
        # only (a progress bar per task); the cop solve takes about as long as the upper one.
    args = [(world, r, rp, fp, seeds[i], n_beliefs, max_iterations, tol)
            for i, r in enumerate(rooms)]
    results: dict[str, tuple[RoomPolicy, float]] = {}
    if workers == 1 or len(rooms) == 1:
        for a in args:
            results[a[1]] = _solve_one(*a, progress)
            if progress is not None:
                progress(a[1], max_iterations, max_iterations)
    else:
        results = _solve_pool(args, min(workers, len(rooms)), max_iterations, progress)
    room_policies = {r: results[r][0] for r in rooms}
    stats: dict[str, Any] = {"rooms": {}, "upper_seconds": upper_s,
                             "upper_alphas": len(upper.alphas), "workers": workers}
    if cop_policy is not None:
        stats.update(cop_seconds=cop_s, cop_alphas=len(cop_policy.alphas))
    for r in rooms:
        pol, secs = results[r]
        m = pol.mixands_per_alpha()
        stats["rooms"][r] = {
            "seconds": secs, "alphas": pol.n_alphas,
            "mixands_per_alpha": [min(m), float(np.mean(m)), max(m)],
            "iterations": pol.info.get("iterations"), "converged": pol.info.get("converged"),
        }
    stats["wall_seconds"] = time.perf_counter() - t_wall
    info = {"seed": seed, "n_beliefs": n_beliefs, "max_iterations": max_iterations, "tol": tol,
            "upper_n_beliefs": upper_n_beliefs, "upper_max_iterations": upper_max_iterations,
            "upper_tol": upper_tol}
    if cop_upper:
        info.update(cop_n_beliefs=cop_n_beliefs, cop_max_iterations=cop_max_iterations,
                    cop_tol=cop_tol)
    policy_set = PolicySet(world.name, world.digest, up, rp, fp, upper, room_policies,
                           info=info, cop_params=cp if cop_upper else None,
                           cop_policy=cop_policy)
    return policy_set, stats


def _monotone(progress: Progress | None) -> Progress | None:
    """``progress`` with stale reports dropped: a worker's queued iteration can arrive after
    its room was reported finished."""
    if progress is None:
        return None
    best: dict[str, int] = {}

    def report(task: str, done: int, total: int) -> None:
        if done >= best.get(task, 0):
            best[task] = done
            progress(task, done, total)

    return report


def _solve_pool(
    args: list[tuple[Any, ...]], workers: int, max_iterations: int, progress: Progress | None
) -> dict[str, tuple[RoomPolicy, float]]:
    """Rooms in a pool of ``workers`` processes; iteration reports forwarded to ``progress``.

    "spawn" processes: forking a parent that runs threads (a progress bar's refresher, a
    server) can copy a held lock into the child and hang it.
    """
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    results: dict[str, tuple[RoomPolicy, float]] = {}

    def drain() -> None:
        while True:
            try:
                item = q.get_nowait()
            except queue_mod.Empty:
                return
            if progress is not None:
                progress(*item)

    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_set_queue,
                             initargs=(q,)) as pool:
        futures: dict[Future[tuple[RoomPolicy, float]], str] = {
            pool.submit(_pool_job, (*a, None)): a[1] for a in args
        }
        pending = set(futures)
        while pending:
            # Wake at least every 0.2 s to forward iteration reports while rooms run.
            done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            drain()
            for f in done:
                results[futures[f]] = f.result()
                if progress is not None:
                    progress(futures[f], max_iterations, max_iterations)
    drain()
    q.close()
    return results
