"""The same filter step as policies.belief.filter_step on a fine grid: ground truth for the mixture.

Prediction is the grid's random walk with the same per-step variance (reflected at the walls:
the grid covers exactly the map); the updates are the very
likelihood objects the mixture fusion uses (policies.belief.filter_step.step_likelihoods),
evaluated at the
cell centres, so that any difference is the mixture's approximation, not a model difference.
"""

from __future__ import annotations

from maps.model import Map
from policies.belief.codebook import Codebook
from policies.belief.filter_step import StepInput, step_likelihoods
from policies.belief.grid import Grid, GridBelief
from policies.belief.grid_filter import predict, update


def map_grid(world: Map, cell_m: float) -> Grid:
    """A grid over the map's bounds with square cells of side ``cell_m``."""
    min_x, min_y, max_x, max_y = world.bounds
    return Grid(min_x, min_y, max_x, max_y, cell_m)


def grid_fusion_step(
    belief: GridBelief, step: StepInput, codebook: Codebook
) -> tuple[GridBelief, float]:
    """Predict, then multiply in each likelihood of the step; returns belief and log evidence."""
    out = predict(belief, codebook.params.robber_process_var_m2)
    likelihoods, _ = step_likelihoods(step, codebook)
    total = 0.0
    for lik in likelihoods:
        out, log_z = update(out, lik)
        total += log_z
    return out, total
