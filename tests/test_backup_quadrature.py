"""The room solver's backup against brute-force numerical integration on a tiny model.

A one-room map (3 m x 2 m, one crate) with one reward mixand per square metre. Ground truth
for each backed-up value is the 4-D integral

    <alpha_{a,o}, b> = E_{s' ~ b_a} [ P(o | s') alpha(s') ],  b_a = N(A mu + delta_a, A S A^T + Q),

over the predicted belief ``b_a``, with the model's exact softmax likelihoods: a midpoint grid
over the robber's two axes out to 6 sd, Gauss-Hermite over the cop's (its sd, 0.14 m, is
narrower than any feature of the integrand). The integrand is analytic and Gaussian-weighted,
so both rules converge fast; a test checks that a finer grid with more cop nodes
changes nothing before the others trust it. The solver replaces each softmax x mixand product
by its corrected VB Gaussian, which is where its error comes from.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from maps.loader import parse_map
from maps.model import Map
from policies.mixtures.gaussian import GaussianMixture
from policies.mixtures.signed import SignedMixture
from policies.planning.room_pomdp import RoomPOMDP, RoomPOMDPParams
from policies.planning.room_solver import (
    OBSERVATIONS,
    _BeliefSet,
    _Pieces,
    backup_alpha,
    backup_beliefs,
    observation_alpha,
)

TINY_MAP = {
    "format": "cnr-map/1", "name": "tiny", "units": "metres, radians",
    "bounds": [0.0, 0.0, 3.0, 2.0],
    "rooms": [{"name": "cell", "box": [0.0, 0.0, 3.0, 2.0]}],
    "doors": [],
    "objects": [{"name": "crate", "room": "cell", "centroid": [1.5, 1.0], "size": [0.6, 0.4],
                 "orientation_rad": 0.0, "shape": "rectangle", "color": "brown"}],
    "cameras": [],
    "cop_start": {"x": 0.5, "y": 0.5, "heading_rad": 0.0},
}


@pytest.fixture(scope="module")
def tiny() -> RoomPOMDP:
    world: Map = parse_map(TINY_MAP, "tiny map")
    return RoomPOMDP.build(world, "cell", RoomPOMDPParams(max_mixands_per_alpha=12))


def _beliefs() -> list[GaussianMixture]:
    """Cop near-known, robber broad or narrow, near and far from the cop and the crate."""
    out = []
    for cop, robber, var in (((0.8, 0.6), (1.2, 0.9), 0.3), ((2.2, 1.4), (1.6, 1.1), 0.05),
                             ((1.5, 0.4), (0.6, 1.5), 0.6), ((0.4, 1.6), (0.7, 1.3), 0.02)):
        cov = np.diag([0.01, 0.01, var, var])[None]
        out.append(GaussianMixture(np.zeros(1), np.array([[*cop, *robber]]), cov))
    return out


def _likelihood(model: RoomPOMDP, question: int, obs: int, s: np.ndarray) -> np.ndarray:
    view, answer = OBSERVATIONS[obs]
    p_det, p_yes = model.p_detect(s), model.p_yes(question, s)
    return (p_det if view == "det" else 1 - p_det) * (p_yes if answer == "yes" else 1 - p_yes)


def _bump(robber_xy: tuple[float, float], peak: float) -> SignedMixture:
    """An alpha of height ``peak`` valuing the robber near ``robber_xy`` wherever the cop is
    (a broad cop factor): fusing the viewcone into it is a genuinely 4-D VB update."""
    cov = np.diag([4.0, 4.0, 0.2, 0.2])
    weight = peak * (2.0 * np.pi) ** 2 * np.sqrt(np.linalg.det(cov))
    return SignedMixture(np.array([weight]), np.array([[1.5, 1.0, *robber_xy]]), cov[None])


def _points(model: RoomPOMDP, belief: GaussianMixture, move: int, step_m: float,
            cop_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadrature points ``s' (N, 4)`` and weights of ``b_move`` (a diagonal Gaussian)."""
    a = model.params.transition_matrix
    mean = a @ belief.means[0] + model.move_offset(model.moves[move])
    cov = a @ belief.covs[0] @ a.T + model.params.process_cov
    assert np.allclose(cov, np.diag(np.diag(cov)))  # the product rule below needs it
    sd = np.sqrt(np.diag(cov))
    x, w = np.polynomial.hermite.hermgauss(cop_nodes)
    axes = [mean[i] + np.sqrt(2.0) * sd[i] * x for i in (0, 1)]
    weights = [w / np.sqrt(np.pi)] * 2
    for i in (2, 3):
        n = int(np.ceil(6.0 * sd[i] / step_m))
        r = mean[i] + step_m * np.arange(-n, n + 1)
        axes.append(r)
        weights.append(step_m * np.exp(-0.5 * ((r - mean[i]) / sd[i]) ** 2)
                       / (np.sqrt(2.0 * np.pi) * sd[i]))
    grid = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    wt = np.einsum("i,j,k,l->ijkl", *weights).ravel()
    return grid, wt


def _quadrature(model: RoomPOMDP, belief: GaussianMixture, move: int,
                alphas: list[SignedMixture], step_m: float = 0.2,
                cop_nodes: int = 5) -> np.ndarray:
    """``Q[q, o, j] = E_{s' ~ b_move}[P(o|s') alpha_j(s')]`` for every question ``q``."""
    s, wt = _points(model, belief, move, step_m, cop_nodes)
    vals = np.stack([alpha.evaluate(s) for alpha in alphas])  # (J, N)
    return np.stack([np.stack([(wt * _likelihood(model, q, o, s)) @ vals.T
                               for o in range(len(OBSERVATIONS))])
                     for q in range(len(model.questions))])


def test_quadrature_has_converged(tiny: RoomPOMDP) -> None:
    alphas = [tiny.rewards[1], _bump((2.4, 1.0), 1.0)]
    for belief in _beliefs():
        used = _quadrature(tiny, belief, 1, alphas)
        finer = _quadrature(tiny, belief, 1, alphas, step_m=0.13, cop_nodes=7)
        # 1e-6 of the largest value (measured: 2e-7): a thousand times below the
        # tolerances below.
        assert np.abs(used - finer).max() < 1e-6 * np.abs(finer).max()


def _worst(model: RoomPOMDP, pieces: list[list[SignedMixture]], belief: GaussianMixture,
           move: int, question: int, truth: np.ndarray) -> float:
    """Largest error of the solver's ``<alpha_{a,o}, b>`` over alphas and observations, as a
    share of the alpha's predicted value (``truth (O, J)`` summed over observations)."""
    scale = np.abs(truth).sum(axis=0)  # (J,): each alpha's own predicted value
    worst = 0.0
    for j, o in itertools.product(range(len(pieces)), range(len(OBSERVATIONS))):
        got = observation_alpha(model, pieces[j], move, question, o).inner(belief)
        worst = max(worst, abs(got - truth[o, j]) / scale[j])
    return worst


def test_observation_backups_match_quadrature(tiny: RoomPOMDP) -> None:
    alphas = [tiny.rewards[0], tiny.rewards[3], _bump((0.6, 1.0), 1.0), _bump((1.5, 1.7), 1.0)]
    pieces = [_Pieces(tiny, a).list for a in alphas]
    worst = 0.0
    for belief, move in itertools.product(_beliefs(), (0, 2, 4)):
        for question, truth in enumerate(_quadrature(tiny, belief, move, alphas)):
            worst = max(worst, _worst(tiny, pieces, belief, move, question, truth))
    # Corrected VB moment-matches each fused mixand: measured 2.0% of the alpha's value at
    # worst over these 4 beliefs x 3 moves x 4 questions x 4 alphas x 4 observations, as the
    # Monte Carlo check on map A's dining room finds (test_vbpomdp_solver: within 2.5%).
    assert worst < 0.03, worst


def test_point_backup_value_matches_quadrature(tiny: RoomPOMDP) -> None:
    """The whole backup at a belief, ``max_a [<R_a, b> + gamma sum_o max_j <alpha_j,a,o, b>]``,
    with every inner value integrated numerically, against the solver's vectorised backup and
    against the built (and reduced) alpha's value."""
    # West, east, north and south of the crate: detections and answers call for different
    # alphas, so the backups mix them (one alpha for all four observations would cancel the
    # fused pieces exactly, testing nothing of VB).
    alphas = [_bump((0.6, 1.0), 1.0), _bump((2.4, 1.0), 1.0), _bump((1.5, 1.7), 1.0),
              _bump((1.5, 0.3), 0.9)]
    beliefs = _beliefs()
    bset = _BeliefSet(tiny, beliefs)
    pieces = [_Pieces(tiny, a).list for a in alphas]
    inner = np.stack([bset.predicted_inner(p) for p in pieces])
    reward = np.stack([bset.values(r) for r in tiny.rewards])
    bk = backup_beliefs(tiny, inner, reward)
    gamma = tiny.params.discount
    mixed = 0
    for b, belief in enumerate(beliefs):
        # Q (moves, questions, O, J): the best alpha per observation, the best action.
        q = np.stack([_quadrature(tiny, belief, m, alphas) for m in range(len(tiny.moves))])
        future = gamma * q.max(axis=3).sum(axis=2)
        total = reward[:, b, None] + future
        m, k = np.unravel_index(int(total.argmax()), total.shape)
        mixed += len(set(q[m, k].argmax(axis=1))) > 1
        # The reward's inner product is exact (Gaussian products); the future's carries the
        # VB approximation. Measured at worst: 1.1% of the future at the solver's action,
        # 0.4% of the whole value.
        move, question = int(bk.move[b]), int(bk.question[b])
        assert bk.value[b] - reward[move, b] == pytest.approx(future[move, question], rel=0.03)
        assert bk.value[b] == pytest.approx(float(total.max()), rel=0.01), b
        built = backup_alpha(tiny, pieces, move, question, bk.chosen[b])
        reduced = built.reduced(tiny.params.max_mixands_per_alpha)
        # Runnalls reduction (16 mixands to 12 here) adds its own error: measured 4.5% at
        # worst, as the room solver's notes give for its cap (RoomPOMDPParams).
        assert reduced.inner(belief) == pytest.approx(float(total.max()), rel=0.08), b
    assert mixed >= 2  # the backups under test do mix alphas (measured: 3 of 4)
