"""``cnr bench fusion``: step time on the real logs, reduction speed, accuracy against a grid.

Figures:
- ``step_ms_median``: one full fusion step (predict inside the walls, viewcone, the step's
  statements, reduce to ``max_mixands``) over every step of the bundled mapA logs.
- ``reduce_1000_to_20_ms``, ``reduce_isd_ratio_vs_greedy``: cnr.bench.reduction.
- ``hellinger_vs_grid``: mean over steps of the Hellinger distance between the mixture and a
  0.05 m grid filter run over the same logs with the same likelihoods and dynamics (ground
  truth; the grid has no interior walls, so this pass runs the mixture without them too).
- ``grid_ms_matching``: the step time of the coarsest grid whose own Hellinger distance to the
  0.05 m grid is no larger than the mixture's (``grid_cell_m_matching`` says which).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from statistics import median
from typing import Any

import numpy as np

from cnr.bench.reduction import bench_reduction
from cnr.replay import step_inputs
from cnr.replay_log import ReplayLog
from maps.model import Map
from policies.belief.codebook import Codebook
from policies.belief.filter_step import fusion_step, initial_belief
from policies.belief.grid import GridBelief
from policies.belief.grid_filter import hellinger, hellinger_grids
from policies.belief.grid_step import grid_fusion_step, map_grid
from policies.belief.params import FusionParams

REFERENCE_CELL_M = 0.05
COARSE_CELLS_M = (0.5, 0.25, 0.2, 0.1)


def _time_fusion(
    logs: list[ReplayLog], world: Map, params: FusionParams, tick: Callable[[], None]
) -> list[float]:
    """Wall time of every production fusion step over the logs (nothing else interleaved)."""
    book = Codebook(world, params)
    step_ms: list[float] = []
    for log in logs:
        gm = initial_belief(world, params.initial_mixands)
        for step in step_inputs(log, world)[0]:
            t0 = time.perf_counter()
            gm = fusion_step(gm, step, book).belief
            step_ms.append((time.perf_counter() - t0) * 1e3)
            tick()
    return step_ms


def run_bench(
    logs: list[ReplayLog],
    world: Map,
    params: FusionParams | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """All figures of ``cnr bench fusion`` as one dictionary.

    The grid filter has no interior walls (its random walk is reflected at the map's edge
    only), so the accuracy pass runs the mixture with ``interior_walls=False``: the same
    model on both sides, and the distance measures the mixture's approximations alone.
    """
    params = params or FusionParams()
    free = replace(params, interior_walls=False)
    total_steps = 2 * sum(len(log.steps) for log in logs)
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress:
            progress(done, total_steps)

    step_ms = _time_fusion(logs, world, params, tick)
    book = Codebook(world, free)
    h_gm: list[float] = []
    h_coarse: dict[float, list[float]] = {c: [] for c in COARSE_CELLS_M}
    grid_ms: dict[float, list[float]] = {c: [] for c in (*COARSE_CELLS_M, REFERENCE_CELL_M)}
    for log in logs:
        gm = initial_belief(world, free.initial_mixands)
        grids = {c: GridBelief.from_mixture(map_grid(world, c), gm) for c in grid_ms}
        for step in step_inputs(log, world)[0]:
            gm = fusion_step(gm, step, book).belief
            for c in grids:
                t0 = time.perf_counter()
                grids[c] = grid_fusion_step(grids[c], step, book)[0]
                grid_ms[c].append((time.perf_counter() - t0) * 1e3)
            ref = grids[REFERENCE_CELL_M]
            h_gm.append(hellinger(ref, gm))
            for c in COARSE_CELLS_M:
                h_coarse[c].append(hellinger_grids(grids[c], ref))
            tick()
    h_mix = float(np.mean(h_gm))
    coarse_h = {c: float(np.mean(v)) for c, v in h_coarse.items()}
    matching = [c for c in COARSE_CELLS_M if coarse_h[c] <= h_mix]
    match_cell = max(matching) if matching else REFERENCE_CELL_M
    reduction = bench_reduction()
    return {
        "step_ms_median": median(step_ms),
        "step_ms_p90": float(np.percentile(step_ms, 90)),
        "steps": len(step_ms),
        "reduce_1000_to_20_ms": reduction["reduce_1000_to_20_ms"],
        "reduce_isd_ratio_vs_greedy": reduction["reduce_isd_ratio_vs_greedy"],
        "reduce_greedy_1000_to_20_ms": reduction["greedy_ms"],
        "hellinger_vs_grid": h_mix,
        "hellinger_model": "free walk reflected at the map edge (the grid's dynamics)",
        "grid_ms_matching": median(grid_ms[match_cell]),
        "grid_cell_m_matching": match_cell,
        "grid_reference_cell_m": REFERENCE_CELL_M,
        "grid_hellinger_by_cell_m": {str(c): coarse_h[c] for c in COARSE_CELLS_M},
        "grid_step_ms_by_cell_m": {str(c): median(v) for c, v in grid_ms.items()},
    }
