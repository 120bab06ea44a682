"""One step of the robber belief filter: predict, viewcone, statements, reduce.

The belief is a Gaussian mixture over the robber's position [x_m, y_m] in the map frame; the
cop's position is known (odometry) and enters the models as a parameter, which is the same as
padding the softmax weights with zeros for the cop's components of the 4-D state
(docs/equations.md, "Notation and frames").
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from maps.model import Map
from policies.belief.codebook import Codebook, Statement
from policies.belief.observation_models import (
    Likelihood,
    clipped,
    label_likelihood,
    viewcone_polygon,
)
from policies.belief.observe import update
from policies.belief.params import FusionParams
from policies.belief.room_dynamics import predict_in_rooms
from policies.mixtures.gaussian import GaussianMixture
from policies.mixtures.reduction import reduce_mixture


def initial_belief(world: Map, n_mixands: int) -> GaussianMixture:
    """A near-uniform belief over the map's rooms: each room is cut along its long axis into
    strips in proportion to its area, each strip a Gaussian with the strip's uniform moments
    (variance ``L^2 / 12`` per axis) and weight proportional to its area."""
    areas = np.array([r.area_m2 for r in world.rooms])
    counts = np.maximum(1, np.round(n_mixands * areas / areas.sum()).astype(int))
    log_w, means, covs = [], [], []
    for room, n in zip(world.rooms, counts, strict=True):
        min_x, min_y, max_x, max_y = room.bounds
        along_x = (max_x - min_x) >= (max_y - min_y)
        edges = np.linspace(min_x if along_x else min_y, max_x if along_x else max_y, n + 1)
        for lo, hi in itertools.pairwise(edges):
            if along_x:
                box = (lo, min_y, hi, max_y)
            else:
                box = (min_x, lo, max_x, hi)
            w, h = box[2] - box[0], box[3] - box[1]
            log_w.append(np.log(w * h))
            means.append([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])
            covs.append(np.diag([w * w / 12.0, h * h / 12.0]))
    gm = GaussianMixture(np.array(log_w), np.array(means), np.array(covs))
    return gm.normalized()


def predict_robber(belief: GaussianMixture, world: Map, params: FusionParams) -> GaussianMixture:
    """Random walk ``x' = x + w``, ``w ~ N(0, q I)`` (docs/equations.md, "Target dynamics"), held
    by the walls and passed through the doors (policies.belief.room_dynamics)."""
    return predict_in_rooms(
        belief, world, params.robber_process_var_m2, interior_walls=params.interior_walls
    )


def viewcone_likelihood(
    world: Map, params: FusionParams, cop_pose: ArrayLike, detected: bool
) -> Likelihood | None:
    """Viewcone observation: the camera's cone cut to the cop's room (walls block the view).

    No detection: ``P(none | x) = (1 - p_d) + p_d P(outside | x)``, negative information.
    Detection: ``P(det | x) ∝ P(inside | x)`` (false alarms are for the human to reject).
    Returns None when the cone is empty (the cop is pressed against a wall).
    """
    pose = np.asarray(cop_pose, dtype=float)
    room = world.room_at(float(pose[0]), float(pose[1]))
    clip = None if room is None else np.asarray(world.room(room).polygon_xy, dtype=float)
    cone = clipped(
        viewcone_polygon(pose, params.viewcone_range_m, params.viewcone_half_fov_rad), clip
    )
    if len(cone) == 0:
        return None
    floor = 0.0 if detected else 1.0 - params.detect_prob
    text = "viewcone detection" if detected else "viewcone no detection"
    return label_likelihood(cone, params.viewcone_steepness_per_m, detected, floor, text)


def fuse(belief: GaussianMixture, likelihood: Likelihood) -> tuple[GaussianMixture, float]:
    """Bayes' rule ``p(x|o) = P(o|x) p(x) / P(o)`` by VB with corrected weights.

    Returns the normalised posterior and ``log P(o)`` under the prior.
    """
    post = update(belief, likelihood)
    log_evidence = post.log_total - belief.log_total
    return post.normalized(), log_evidence


@dataclass(frozen=True, slots=True)
class StepInput:
    """What arrived during one policy step."""

    cop_pose: tuple[float, float, float] | None
    statements: Sequence[Statement] = ()
    detected: bool | None = False  # None: no camera report this step


@dataclass(frozen=True, slots=True)
class StepResult:
    belief: GaussianMixture
    log_evidence: float  # log P(everything observed this step | past)
    fused: tuple[str, ...]  # descriptions of what was fused, in order
    skipped: tuple[str, ...]  # statements that could not be fused, with the reason


def step_likelihoods(step: StepInput, codebook: Codebook) -> tuple[list[Likelihood], list[str]]:
    """The likelihoods one step applies, in order (viewcone, statements), and the statements
    that could not be bound, with the reason. Shared with the grid filter."""
    params, world = codebook.params, codebook.world
    likelihoods: list[Likelihood] = []
    skipped: list[str] = []
    if step.cop_pose is not None and step.detected is not None:
        cone = viewcone_likelihood(world, params, step.cop_pose, step.detected)
        if cone is not None:
            likelihoods.append(cone)
    for statement in step.statements:
        try:
            likelihoods.append(codebook.likelihood(statement, step.cop_pose))
        except ValueError as err:
            skipped.append(f"{statement.text()}: {err}")
    return likelihoods, skipped


def fusion_step(belief: GaussianMixture, step: StepInput, codebook: Codebook) -> StepResult:
    """Predict, keep the belief inside the map, apply the viewcone and each statement, reduce."""
    params = codebook.params
    # Reduce the door mixands away first: every update after this costs per mixand, the
    # compiled reduction ~50 us.
    gm = reduce_mixture(predict_robber(belief, codebook.world, params), params.max_mixands)
    gm = gm.normalized()
    likelihoods, skipped = step_likelihoods(step, codebook)
    total = 0.0
    for lik in likelihoods:
        gm, log_ev = fuse(gm, lik)
        total += log_ev
        if gm.size > 4 * params.max_mixands:  # keep intermediate mixtures small
            gm = reduce_mixture(gm, params.max_mixands)
    gm = reduce_mixture(gm, params.max_mixands)
    return StepResult(gm, total, tuple(lik.description for lik in likelihoods), tuple(skipped))
