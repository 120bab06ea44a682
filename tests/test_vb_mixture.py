"""Fusion into a Gaussian mixture (policies.belief.vb_mixture: fuse_label,
fuse_mixture_likelihood) against fine grids, and the speed of the VB batch and of fusion.

Ground truth is the exact posterior of the mixture on a fine 2-D grid (``mixture_grid``: +-8 std
of every mixand); the VB update of one Gaussian is tested in tests/test_vb_gaussian.py.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import logsumexp
from test_vb_support import grid_for, grid_truth, room_model

from policies.belief import vb_mixture as vf
from policies.belief.softmax import Softmax, from_halfplanes
from policies.mixtures.gaussian import GaussianMixture, gaussian_logpdf, moments


def halfplane_model(steepness: float) -> Softmax:
    """Two classes: 'west of x = 2.5' (class 0) and 'east of it' (class 1)."""
    return from_halfplanes(np.array([[1.0, 0.0]]), np.array([-2.5]), steepness, ("east",), "west")


def mixture_grid(gm: GaussianMixture, h: float = 0.03) -> tuple[np.ndarray, float]:
    lo = (gm.means - 8.0 * np.sqrt(np.diagonal(gm.covs, axis1=1, axis2=2))).min(axis=0)
    hi = (gm.means + 8.0 * np.sqrt(np.diagonal(gm.covs, axis1=1, axis2=2))).max(axis=0)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], h), np.arange(lo[1], hi[1], h), indexing="ij")
    return np.column_stack([gx.ravel(), gy.ravel()]), h * h


def mixture_logpdf(gm: GaussianMixture, pts: np.ndarray) -> np.ndarray:
    return np.asarray(logsumexp(gm.log_w + gaussian_logpdf(pts, gm.means, gm.covs), axis=1))


# --------------------------------------------------------------------------------------------
# Mixture fusion
# --------------------------------------------------------------------------------------------


def three_mixands() -> GaussianMixture:
    return GaussianMixture(
        np.log(np.array([0.5, 0.3, 0.2])),
        np.array([[1.0, 1.0], [4.2, 2.0], [6.0, -1.0]]),
        np.array([[[0.4, 0.1], [0.1, 0.3]], [[0.6, -0.2], [-0.2, 0.5]], [[1.0, 0.0], [0.0, 1.0]]]),
    )


@pytest.mark.parametrize("steepness", [1.0, 3.0, 10.0])
@pytest.mark.parametrize("label", [(0,), (1, 2, 3, 4), (1,), (0, 2)])
def test_fuse_label_against_grid(steepness: float, label: tuple[int, ...]) -> None:
    """Evidence = log_total, and the normalised posterior's moments match the exact ones."""
    gm = three_mixands()
    model = room_model(steepness)
    post = vf.fuse_label(gm, model, label)
    assert post.size <= gm.size * len(label)
    pts, cell = mixture_grid(gm)
    lik = model.label_prob(pts, label)
    log_joint = mixture_logpdf(gm, pts) + np.log(lik)
    log_ev = logsumexp(log_joint) + np.log(cell)
    assert post.log_total == pytest.approx(log_ev, abs=2e-3)
    # The normalised fused mixture is a density (integrates to one on the grid) ...
    assert np.exp(logsumexp(mixture_logpdf(post.normalized(), pts)) + np.log(cell)) == (
        pytest.approx(1.0, abs=1e-4)
    )
    # ... with the exact posterior's mean and covariance (moment matching per mixand).
    w = np.exp(log_joint - logsumexp(log_joint))
    m_true = w @ pts
    d = pts - m_true
    mean, cov = moments(post)
    assert np.allclose(mean, m_true, atol=2e-3)
    assert np.allclose(cov, d.T @ (d * w[:, None]), atol=5e-3)


def test_fuse_label_all_classes_returns_prior() -> None:
    gm = three_mixands()
    for steepness in (1.0, 10.0):
        post = vf.fuse_label(gm, room_model(steepness), (0, 1, 2, 3, 4))
        assert post.size == gm.size
        assert np.allclose(post.log_w, gm.log_w, atol=1e-12)
        assert np.array_equal(post.means, gm.means)
        assert np.array_equal(post.covs, gm.covs)


def test_fuse_label_skips_mixands_inside_and_drops_negligible_pairs() -> None:
    model = room_model(10.0)
    gm = GaussianMixture(
        np.log(np.array([0.6, 0.4])),
        np.array([[2.0, 1.5], [5.5, 1.5]]),  # deep inside; well east of the room
        np.array([np.eye(2) * 0.05, np.eye(2) * 0.05]),
    )
    post = vf.fuse_label(gm, model, (0,))
    # The inside mixand (mass outside the room ~7.5e-6: softmax tails are exponential) is kept
    # as it is, its weight times E[P(inside)] ...
    assert np.array_equal(post.means[0], gm.means[0])
    assert np.array_equal(post.covs[0], gm.covs[0])
    pts, cell = grid_for(gm.means[0], gm.covs[0])
    p_in = np.exp(grid_truth(gm.means[0], gm.covs[0], model.probs(pts)[:, 0], pts, cell)[0])
    assert 1.0 - p_in == pytest.approx(7.5e-6, rel=0.1)
    assert post.log_w[0] == pytest.approx(gm.log_w[0] + np.log(p_in), abs=1e-7)
    # ... and the outside one (evidence ~e^-30) is dropped.
    assert post.size == 1
    # "Not inside": the inside mixand's four pairs carry ~1e-10 and are all dropped, as are
    # the outside mixand's faces other than east.
    post = vf.fuse_label(gm, model, (1, 2, 3, 4))
    assert post.size == 1
    assert post.means[0, 0] > 5.0
    assert post.log_total == pytest.approx(gm.log_w[1], abs=1e-4)


def test_fuse_label_prior_wholly_outside_keeps_its_evidence() -> None:
    model = room_model(3.0)
    gm = GaussianMixture(np.log([0.5, 0.5]), np.array([[9.0, 1.0], [10.0, 2.0]]),
                         np.array([np.eye(2) * 0.5, np.eye(2) * 0.3]))
    post = vf.fuse_label(gm, model, (0,))
    assert post.size >= 1
    pts, cell = mixture_grid(gm, h=0.02)
    log_ev = logsumexp(mixture_logpdf(gm, pts) + model.log_probs(pts)[:, 0]) + np.log(cell)
    assert log_ev < -10.0
    assert post.log_total == pytest.approx(log_ev, abs=2e-3)


def test_fuse_mixture_likelihood_limits_and_grid() -> None:
    gm = three_mixands()
    model = room_model(3.0)
    label = (1, 2, 3, 4)
    a = vf.fuse_mixture_likelihood(gm, model, label, 0.0)
    b = vf.fuse_label(gm, model, label)
    assert np.array_equal(a.log_w, b.log_w)
    assert np.array_equal(a.means, b.means)
    assert np.array_equal(a.covs, b.covs)
    for floor in (0.0, 0.1, 0.7):
        same = vf.fuse_mixture_likelihood(gm, model, (0, 1, 2, 3, 4), floor)
        assert same.size == gm.size
        assert np.allclose(same.log_w, gm.log_w, atol=1e-12)
        assert np.array_equal(same.means, gm.means)
    floor = 0.2
    post = vf.fuse_mixture_likelihood(gm, model, label, floor)
    pts, cell = mixture_grid(gm)
    lik = floor + (1.0 - floor) * model.label_prob(pts, label)
    log_ev = logsumexp(mixture_logpdf(gm, pts) + np.log(lik)) + np.log(cell)
    assert post.log_total == pytest.approx(log_ev, abs=2e-3)
    with pytest.raises(ValueError):
        vf.fuse_mixture_likelihood(gm, model, label, 1.0)


def test_order_of_two_observations_does_not_matter() -> None:
    """Exact Bayes is order-free. Here each fused (mixand, class) pair is moment-matched to one
    Gaussian, so the second update starts from a Gaussian projection of the first posterior
    (e.g. a Gaussian in place of a truncated one): the order effect is that projection's error,
    larger than the quadrature's. Measured (room at 3 /m, half-plane at 2 /m): 4.2e-3 nats in
    the evidence, 2.6e-3 m in the mean, 3.4e-3 m^2 in the covariance; each order is within
    6.4e-3 nats of the exact two-observation evidence. (At 10 /m for both models the order
    effect grows to ~2.5e-2 nats and ~3e-2 m.) Allowed: 1e-2 nats, 1e-2 m, 2e-2 m^2."""
    gm = three_mixands()
    room, half = room_model(3.0), halfplane_model(2.0)
    ab = vf.fuse_label(vf.fuse_label(gm, room, (0,)), half, (1,))
    ba = vf.fuse_label(vf.fuse_label(gm, half, (1,)), room, (0,))
    assert ab.log_total == pytest.approx(ba.log_total, abs=1e-2)
    (m_ab, c_ab), (m_ba, c_ba) = moments(ab), moments(ba)
    assert np.allclose(m_ab, m_ba, atol=1e-2)
    assert np.allclose(c_ab, c_ba, atol=2e-2)
    # Both agree with the exact two-observation posterior on a grid.
    pts, cell = mixture_grid(gm)
    log_joint = mixture_logpdf(gm, pts) + room.log_probs(pts)[:, 0] + half.log_probs(pts)[:, 1]
    log_ev = logsumexp(log_joint) + np.log(cell)
    assert ab.log_total == pytest.approx(log_ev, abs=1e-2)
    assert ba.log_total == pytest.approx(log_ev, abs=1e-2)


@settings(max_examples=30, deadline=None)
@given(
    m=st.integers(2, 6),
    d=st.sampled_from([2, 4]),
    k=st.integers(1, 4),
    bias=st.floats(-5.0, 5.0),
    cls=st.integers(0, 5),
    seed=st.integers(0, 2**31 - 1),
)
def test_uninformative_softmax_scales_weights_by_one_over_m(
    m: int, d: int, k: int, bias: float, cls: int, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    model = Softmax(np.zeros((m, d)), np.full(m, bias), tuple(f"c{i}" for i in range(m)))
    a = rng.normal(size=(k, d, d))
    gm = GaussianMixture(rng.normal(size=k), rng.normal(size=(k, d)) * 3.0,
                         a @ a.transpose(0, 2, 1) + 0.1 * np.eye(d))
    c = cls % m
    post = vf.fuse_label(gm, model, (c,))
    assert post.size == gm.size
    assert np.allclose(post.log_w, gm.log_w - np.log(m), atol=1e-12)
    assert np.allclose(post.means, gm.means)
    assert np.allclose(post.covs, gm.covs)
    log_z, pm, pc = vf.corrected_update(gm.means, gm.covs, model, np.full(k, c))
    assert np.allclose(log_z, -np.log(m), atol=1e-12)
    assert np.allclose(pm, gm.means)
    assert np.allclose(pc, gm.covs)


def test_fuse_label_rejects_bad_labels() -> None:
    gm, model = three_mixands(), room_model(3.0)
    for bad in [(), (0, 0), (5,), (-1,)]:
        with pytest.raises(ValueError):
            vf.fuse_label(gm, model, bad)


# --------------------------------------------------------------------------------------------
# Speed (loose bounds, ~10x the measured medians, only to catch gross regressions)
# --------------------------------------------------------------------------------------------


def _median_seconds(fn: Callable[[], object], repeats: int = 30) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def test_speed_vb_batch_and_fuse_label() -> None:
    rng = np.random.default_rng(0)
    model = room_model(3.0)
    mus = rng.uniform([-1.0, -1.0], [5.0, 4.0], size=(100, 2))
    a = rng.normal(size=(100, 2, 2)) * 0.4
    sigs = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(2)
    cls = rng.integers(0, 5, 100)
    assert _median_seconds(lambda: vf.vb_gaussian_batch(mus, sigs, model, cls)) < 10e-3
    gm = GaussianMixture(np.full(20, -np.log(20)), mus[:20], sigs[:20])
    assert _median_seconds(lambda: vf.fuse_label(gm, model, (1, 2, 3, 4))) < 40e-3
