"""Timing of the hierarchy's decisions and of the solve's growth with the number of rooms
(with room_pomdp_bench and solve_all, the only modules here with a clock).

``bench_hierarchy`` times ``HierarchicalPolicy.decide`` alone (fusion excluded) on beliefs
shaped like the live filter's: a 20-mixand robber mixture over the map. Half the samples put
the cop in the belief's most likely room, so both branches are timed: the room-policy
decision (4-D values of every alpha) and the door-to-door path.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from maps.mirror import make_doubled_map
from maps.model import Map
from policies.mixtures.gaussian import GaussianMixture
from policies.planning.hierarchy import HierarchyParams
from policies.planning.policy_store import PolicySet
from policies.planning.solve_map import Progress, solve_policies

__all__ = ["CHEAP_SETTINGS", "bench_hierarchy", "bench_solve_scaling", "deployed_settings",
           "sample_belief", "sample_pose"]

#: Settings that keep the scaling figure quick (seconds, not minutes).
CHEAP_SETTINGS: dict[str, Any] = {"n_beliefs": 20, "max_iterations": 5, "tol": 0.05,
                                  "workers": 1, "upper_n_beliefs": 100,
                                  "upper_max_iterations": 100}


def deployed_settings(workers: int = 2) -> dict[str, Any]:
    """``cnr solve``'s settings: ``solve_policies``' defaults (read from its signature, so
    there is one definition) with the command line's two workers."""
    params = inspect.signature(solve_policies).parameters
    out = {k: params[k].default for k in CHEAP_SETTINGS if k != "workers"}
    out["workers"] = workers
    return out


def sample_belief(world: Map, n_mixands: int, rng: np.random.Generator) -> GaussianMixture:
    """Robber GM: mixands in 1-3 random rooms (a belief after some fusion is lumpy), means
    uniform in their room, per-axis variances uniform in [0.05, 0.5] m^2, random weights."""
    rooms = world.rooms
    chosen = rng.choice(len(rooms), size=int(rng.integers(1, 4)), replace=False)
    means = np.empty((n_mixands, 2))
    for k in range(n_mixands):
        x0, y0, x1, y1 = rooms[int(rng.choice(chosen))].bounds
        means[k] = rng.uniform([x0, y0], [x1, y1])
    covs = np.zeros((n_mixands, 2, 2))
    covs[:, 0, 0], covs[:, 1, 1] = rng.uniform(0.05, 0.5, (2, n_mixands))
    w = rng.dirichlet(np.ones(n_mixands))
    return GaussianMixture(np.log(w), means, covs)


def sample_pose(world: Map, room: str, rng: np.random.Generator) -> tuple[float, float, float]:
    """A pose uniform in ``room`` (rejection from its bounding box), heading uniform."""
    r = world.room(room)
    x0, y0, x1, y1 = r.bounds
    while True:
        x, y = rng.uniform([x0, y0], [x1, y1])
        if r.contains(float(x), float(y), tol=0.0):
            return (float(x), float(y), float(rng.uniform(-np.pi, np.pi)))


def bench_hierarchy(
    world: Map, policy_set: PolicySet, *, n_samples: int = 200, n_mixands: int = 20,
    n_questions: int = 3, seed: int = 0, params: HierarchyParams | None = None,
) -> dict[str, Any]:
    """Median and 90th percentile of ``decide`` [ms], overall and per branch."""
    rng = np.random.default_rng(seed)
    policy = policy_set.hierarchy(world, params)
    times: dict[str, list[float]] = {"in_room": [], "path": []}
    for i in range(n_samples):
        b = sample_belief(world, n_mixands, rng)
        if i % 2 == 0:
            room = world.room_names()[int(np.argmax(policy.room_belief(b)))]
        else:
            room = world.room_names()[int(rng.integers(len(world.rooms)))]
        pose = sample_pose(world, room, rng)
        t0 = time.perf_counter()
        d = policy.decide(b, pose, n_questions)
        times["path" if d.move is None else "in_room"].append(time.perf_counter() - t0)

    def stats(ts: list[float]) -> dict[str, float | int]:
        if not ts:
            return {"n": 0}
        ms = 1e3 * np.asarray(ts)
        return {"n": len(ts), "median_ms": float(np.median(ms)),
                "p90_ms": float(np.percentile(ms, 90)), "max_ms": float(ms.max())}

    return {"all": stats(times["in_room"] + times["path"]),
            "in_room": stats(times["in_room"]), "path": stats(times["path"]),
            "n_mixands": n_mixands, "n_questions": n_questions}


def bench_solve_scaling(
    world: Map, *, seed: int = 0,
    progress: Callable[[str, int, int], None] | None = None, **settings: Any,
) -> dict[str, Any]:
    """Solve ``world`` and ``make_doubled_map(world)`` with the same settings
    (``CHEAP_SETTINGS`` updated by ``settings``: any of its keys).

    Cheap settings keep the figure quick; the growth in rooms is what is measured, and each
    room's cost does not depend on how many other rooms there are. ``deployed_settings()``
    measures what ``cnr solve`` costs, where the room solves outweigh the upper PBVI (whose
    actions grow as rooms squared). Reports the summed room-solve seconds, the upper PBVI
    seconds and wall seconds of each, and the ratios. ``progress(map_name, done, total)``
    counts solver iterations of that map (every room's and the upper's).
    """
    unknown = sorted(set(settings) - set(CHEAP_SETTINGS))
    if unknown:
        raise ValueError(f"bench_solve_scaling: unknown settings {unknown}; "
                         f"known: {sorted(CHEAP_SETTINGS)}")
    run = {**CHEAP_SETTINGS, **settings}
    out: dict[str, Any] = {"settings": dict(run)}
    for key, m in (("base", world), ("doubled", make_doubled_map(world))):
        _, st = solve_policies(m, seed=seed, progress=_map_progress(m, run, progress), **run)
        out[key] = {"map": m.name, "rooms": len(m.rooms),
                    "room_seconds": float(sum(r["seconds"] for r in st["rooms"].values())),
                    "upper_seconds": st["upper_seconds"], "wall_seconds": st["wall_seconds"]}
    for k in ("room_seconds", "upper_seconds", "wall_seconds"):
        out[f"{k}_ratio"] = out["doubled"][k] / max(out["base"][k], 1e-12)
    return out


def _map_progress(world: Map, run: dict[str, Any],
                  progress: Callable[[str, int, int], None] | None) -> Progress | None:
    """``solve_policies``' per-task reports summed into one count for ``world``."""
    if progress is None:
        return None
    total = len(world.rooms) * run["max_iterations"] + run["upper_max_iterations"]
    done_by_task: dict[str, int] = {}

    def report(task: str, done: int, _total: int) -> None:
        done_by_task[task] = done  # solve_policies' reports never go back
        progress(world.name, min(sum(done_by_task.values()), total), total)

    return report
