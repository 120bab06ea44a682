"""Mixture fusion against the fine-grid Bayes filter (ground truth) and its basic properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maps.model import Map
from policies.belief.codebook import Codebook, StatementSource, make_statement
from policies.belief.filter_step import StepInput, fusion_step, initial_belief, viewcone_likelihood
from policies.belief.grid import GridBelief, region_mass
from policies.belief.grid_filter import hellinger, update
from policies.belief.grid_step import map_grid
from policies.belief.observation_models import Likelihood
from policies.belief.observe import update as gm_update
from policies.belief.params import FusionParams
from policies.belief.room_probability import exact_mass
from policies.mixtures.gaussian import gaussian

PARAMS = FusionParams()
COP = (0.5, 0.2, np.pi)  # in the hallway, looking west
CELL_M = 0.05  # reference grid: its own discretisation error is ~1e-3 in Hellinger here


def _likelihoods(world: Map) -> dict[str, Likelihood]:
    book = Codebook(world, PARAMS)

    def stmt(positive: bool, rel: str, ref: str) -> Likelihood:
        s = make_statement(world, positive, rel, ref, StatementSource.PUSH)
        return book.likelihood(s, COP)

    no_det = viewcone_likelihood(world, PARAMS, COP, False)
    det = viewcone_likelihood(world, PARAMS, COP, True)
    assert no_det is not None and det is not None
    return {
        "no detection": no_det,
        "detection": det,
        "inside kitchen": stmt(True, "inside", "kitchen"),
        "not inside kitchen": stmt(False, "inside", "kitchen"),
        "in front of desk": stmt(True, "in front of", "desk"),
        "not left of cop": stmt(False, "left of", "cop"),
    }


@pytest.fixture(scope="module")
def cases(map_a: Map) -> dict[str, Likelihood]:
    return _likelihoods(map_a)


@pytest.mark.parametrize(
    "name",
    ["no detection", "detection", "inside kitchen", "not inside kitchen", "in front of desk",
     "not left of cop"],
)
def test_one_update_matches_the_grid(map_a: Map, cases: dict[str, Likelihood], name: str) -> None:
    lik = cases[name]
    prior = initial_belief(map_a, PARAMS.initial_mixands)
    grid = GridBelief.from_mixture(map_grid(map_a, CELL_M), prior)
    post_grid, log_z_grid = update(grid, lik)
    post = gm_update(prior, lik)
    log_z = post.log_total - prior.log_total
    # Evidence: VB with corrected weights / the dent quadrature against the midpoint rule
    # (the grid's own error at 5 cm is ~1e-3 nats). Mixands of room size against the 1.5 m
    # cone leave the importance correction a few per cent of error: 0.05 nats bounds it.
    assert log_z == pytest.approx(log_z_grid, abs=0.05)
    # Shape: the mixture is the exact posterior up to moment matching of shallow dents and
    # VB/quadrature error; a Hellinger distance below 0.05 is a small fraction of the 0.2-0.6
    # that these observations move the belief by (checked below, so the test can fail).
    h = hellinger(post_grid, post)
    assert h < 0.05, f"{name}: Hellinger {h:.3f} to the grid"
    assert hellinger(post_grid, prior) > 2 * h


def test_exact_split_and_dent_agree(map_a: Map, cases: dict[str, Likelihood]) -> None:
    prior = initial_belief(map_a, PARAMS.initial_mixands)
    for name in ("no detection", "not inside kitchen", "not left of cop"):
        lik = cases[name]
        dent = gm_update(prior, lik)
        split = gm_update(prior, lik, collapse_tol=0.0)
        # Same Bayes posterior, two representations: the totals (evidence) agree to the
        # quadrature accuracy, and the dent form has fewer mixands.
        assert dent.log_total == pytest.approx(split.log_total, abs=5e-3), name
        assert dent.size <= split.size


def test_no_detection_removes_mass_from_the_cone(map_a: Map, cases: dict[str, Likelihood]) -> None:
    prior = initial_belief(map_a, PARAMS.initial_mixands)
    post = gm_update(prior, cases["no detection"]).normalized()
    grid = map_grid(map_a, CELL_M)
    cone = cases["detection"].model.label_prob(grid.points(), cases["detection"].classes) > 0.5
    mask = cone.reshape(grid.shape)
    prior_g = GridBelief.from_mixture(grid, prior)
    before = region_mass(prior_g, mask)
    after = region_mass(GridBelief.from_mixture(grid, post), mask)
    exact = region_mass(update(prior_g, cases["no detection"])[0], mask)
    assert after < 0.8 * before  # negative information: the cone loses mass
    # ... about as much as exact Bayes says. A shallow dent is moment-matched into its mixand,
    # which spreads the hole: measured +13 % left in the cone; 20 % bounds it.
    assert after == pytest.approx(exact, rel=0.2)


def test_statement_moves_room_probability(map_a: Map) -> None:
    book = Codebook(map_a, PARAMS)
    belief = initial_belief(map_a, PARAMS.initial_mixands)
    kitchen = make_statement(map_a, True, "inside", "kitchen", StatementSource.PUSH)
    out = fusion_step(belief, StepInput(None, (kitchen,), None), book)
    probs = exact_mass(out.belief, map_a)
    # Exact Bayes with a crisp room and a 90 %-reliable statement: 0.9 p / (0.9 p + 0.1 (1-p))
    # = 0.67 from the prior p = 0.185; the soft room model (steepness 4/m) is a little weaker.
    prior = exact_mass(belief, map_a)["kitchen"]
    assert 2.5 * prior < probs["kitchen"] < 0.9 * prior / (0.9 * prior + 0.1 * (1 - prior)) + 0.02
    assert out.belief.log_total == pytest.approx(0.0, abs=1e-9)


def test_all_classes_label_changes_nothing(map_a: Map, cases: dict[str, Likelihood]) -> None:
    lik = cases["inside kitchen"]
    everything = Likelihood(lik.model, tuple(range(lik.model.n_classes)), 0.0, "anything")
    prior = initial_belief(map_a, PARAMS.initial_mixands)
    assert gm_update(prior, everything) is prior


@settings(max_examples=25, deadline=None)
@given(
    x=st.floats(-4.5, 4.5), y=st.floats(-2.2, 2.2), std=st.floats(0.1, 2.0),
    which=st.sampled_from(["no detection", "not inside kitchen", "in front of desk"]),
)
def test_posterior_normalises_and_stays_finite(
    map_a: Map, cases: dict[str, Likelihood], x: float, y: float, std: float, which: str
) -> None:
    prior = gaussian((x, y), std**2 * np.eye(2))
    post = gm_update(prior, cases[which])
    assert np.all(np.isfinite(post.log_w)) and np.all(np.isfinite(post.means))
    assert post.log_total <= prior.log_total + 1e-9  # a likelihood <= 1 cannot add mass
    norm = post.normalized()
    assert np.exp(norm.log_w).sum() == pytest.approx(1.0, abs=1e-12)
    assert np.all(np.linalg.eigvalsh(norm.covs) > 0)


def test_fusion_step_inputs_in_any_order_give_nearly_the_same_belief(map_a: Map) -> None:
    # Independent observations commute in exact Bayes; the mixture's approximations (dents,
    # reduction) may break that only slightly.
    book = Codebook(map_a, PARAMS)
    belief = initial_belief(map_a, PARAMS.initial_mixands)
    s1 = make_statement(map_a, False, "inside", "study", StatementSource.PUSH)
    s2 = make_statement(map_a, True, "in front of", "desk", StatementSource.PULL)
    a = fusion_step(belief, StepInput(COP, (s1, s2), False), book).belief
    b = fusion_step(belief, StepInput(COP, (s2, s1), False), book).belief
    grid = GridBelief.from_mixture(map_grid(map_a, 0.1), a)
    assert hellinger(grid, b) < 0.03

