"""The VB update of one Gaussian (policies.belief.vb_mixture: lambda(xi), the bound and the
corrected update) against Monte Carlo, fine grids and closed forms.

Ground truth for ``z = int P(c|x) N(x; mu, S) dx`` and the posterior moments:

* Monte Carlo: ``N_MC`` seeded samples from the prior; ``z`` = mean of ``P(c|x)``, moments are
  ``P``-weighted. Standard errors: ``se(z) = std(P) / sqrt(N)`` (so ``se(log z) = se(z)/z``),
  and for a weighted mean (delta method) ``se^2 = sum p_i^2 (x_i - m)^2 / (sum p_i)^2``; the
  same with ``(x - m)(x - m)^T - C`` for covariance entries. Tolerances are ``Z_SE`` standard
  errors plus the quadrature's own error budget (see ``QUAD_TOL``).
* A fine grid (2-D, 0.02 m spacing over +-9 std), accurate to ~1e-6 here, for tighter checks.

Measured (2-D box room 4 m x 3 m, 5 classes, 9 priors of 0.1-2 m std inside / across /
outside / far from the room, every class, steepness 1, 3, 10 /m: 135 cases against a fine
grid): the raw VB bound lies below the true log evidence by 0.68-1.10 nats (median 0.86) at
1 /m, 0.61-1.55 (1.02) at 3 /m and 0.83-2.41 (1.51) at 10 /m; even a flat likelihood leaves
(m-1) log(m/(m-1)) = 0.89 nats for m = 5. The corrected log evidence is within 4.9e-4 nats
(median 2.5e-5), the corrected mean within 6.5e-4 m, the covariance within 1e-3 of its trace.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_vb_support import grid_for, grid_truth, room_model

from policies.belief import vb_mixture as vf
from policies.belief.softmax import Softmax

N_MC = 400_000
Z_SE = 5.0  # standard errors allowed against Monte Carlo
QUAD_TOL = 3e-3  # quadrature budget: measured worst 4.9e-4 nats, 6.5e-4 m, 3.2e-3 m^2 (135 cases)

PRIORS = {
    "inside": (np.array([2.0, 1.5]), np.array([[0.3, 0.05], [0.05, 0.25]])),
    "straddle": (np.array([4.0, 1.5]), np.array([[0.5, 0.2], [0.2, 0.4]])),
    "outside": (np.array([5.2, 1.2]), np.array([[0.3, 0.0], [0.0, 0.5]])),
}


# --------------------------------------------------------------------------------------------
# ground truth helpers
# --------------------------------------------------------------------------------------------


def prior_samples(mu: np.ndarray, sig: np.ndarray, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return mu + rng.standard_normal((N_MC, mu.size)) @ np.linalg.cholesky(sig).T


def mc_truth(x: np.ndarray, p: np.ndarray) -> dict[str, np.ndarray | float]:
    """Evidence and weighted moments of samples ``x`` with likelihoods ``p``, with SEs."""
    n = p.size
    z = p.mean()
    w = p / p.sum()
    m = w @ x
    dx = x - m
    cov = dx.T @ (dx * w[:, None])
    se_mean = np.sqrt((w[:, None] ** 2 * dx**2).sum(axis=0))
    outer = dx[:, :, None] * dx[:, None, :] - cov
    se_cov = np.sqrt(np.einsum("n,nij->ij", w**2, outer**2))
    return {
        "log_z": float(np.log(z)),
        "se_log_z": float(p.std() / np.sqrt(n) / z),
        "mean": m,
        "se_mean": se_mean,
        "cov": cov,
        "se_cov": se_cov,
    }



# --------------------------------------------------------------------------------------------
# lambda(xi)
# --------------------------------------------------------------------------------------------


def test_lambda_limit_and_values() -> None:
    assert vf.vb_lambda(0.0) == pytest.approx(0.125, abs=1e-15)
    xi = np.array([1e-12, 1e-6, 9.9e-5, 1.01e-4, 1e-3, 0.5, 3.0, 40.0, 800.0])
    ref = (1.0 / (1.0 + np.exp(-xi)) - 0.5) / (2.0 * xi)
    got = vf.vb_lambda(xi)
    # The direct quotient loses digits near 0 (cancellation in sigma - 1/2); compare loosely
    # there and tightly elsewhere; the series branch must join the quotient continuously.
    assert np.allclose(got[4:], ref[4:], rtol=1e-12)
    assert np.allclose(got[:4], 0.125 - xi[:4] ** 2 / 96.0, rtol=1e-14)
    assert np.all(np.diff(got) <= 0.0)  # decreasing in |xi|
    assert np.array_equal(vf.vb_lambda(-xi), got)  # even
    assert np.all(np.isfinite(got))


# --------------------------------------------------------------------------------------------
# VB: the bound and its evidence formula
# --------------------------------------------------------------------------------------------


def quadratic_bound_log_integral(
    mu: np.ndarray, sig: np.ndarray, model: Softmax, j: int, xi: np.ndarray, alpha: float
) -> float:
    """``log int N(x; mu, S) exp(L(x)) dx`` in closed form, independent of vb_fusion's KL.

    ``L(x) = y_j - alpha - sum_c [(y_c - alpha - xi_c)/2 + lambda_c ((y_c - alpha)^2 - xi_c^2)
    + log(1 + e^xi_c)] = -1/2 x^T K x + h^T x + g``; completing the square gives
    ``g - 1/2 mu^T S^-1 mu + 1/2 eta^T P^-1 eta - 1/2 log|S| - 1/2 log|P|``,
    ``P = S^-1 + K``, ``eta = S^-1 mu + h``.
    """
    w, b = model.weights, model.biases
    lam = vf.vb_lambda(xi)
    t = b - alpha  # constant part of y_c - alpha
    k = 2.0 * np.einsum("c,ci,cj->ij", lam, w, w)
    h = w[j] - 0.5 * w.sum(axis=0) - 2.0 * (lam * t) @ w
    g = b[j] - alpha - np.sum(0.5 * (t - xi) + lam * (t * t - xi * xi) + np.logaddexp(0, xi))
    prec = np.linalg.inv(sig)
    p = prec + k
    eta = prec @ mu + h
    return float(
        g
        - 0.5 * mu @ prec @ mu
        + 0.5 * eta @ np.linalg.solve(p, eta)
        - 0.5 * np.linalg.slogdet(sig)[1]
        - 0.5 * np.linalg.slogdet(p)[1]
    )


@pytest.mark.parametrize("steepness", [1.0, 3.0, 10.0])
def test_vb_evidence_equals_closed_form_of_its_bound(steepness: float) -> None:
    """The ELBO with the FULL KL equals the closed-form integral of the quadratic bound."""
    model = room_model(steepness)
    mus = np.array([m for m, _ in PRIORS.values()] * 5)
    sigs = np.array([s for _, s in PRIORS.values()] * 5)
    cls = np.repeat(np.arange(5), 3)
    res = vf.vb_gaussian_batch(mus, sigs, model, cls)
    assert res.converged
    for b in range(cls.size):
        ref = quadratic_bound_log_integral(
            mus[b], sigs[b], model, int(cls[b]), res.xi[b], float(res.alpha[b])
        )
        assert res.log_evidence_bound[b] == pytest.approx(ref, abs=1e-9)


def test_vb_general_dimension_path_matches_closed_form() -> None:
    """A 3-D model with weights in every direction exercises the batched-matrix path."""
    rng = np.random.default_rng(7)
    model = Softmax(rng.normal(size=(4, 3)), rng.normal(size=4), ("a", "b", "c", "d"))
    a = rng.normal(size=(6, 3, 3))
    sigs = a @ a.transpose(0, 2, 1) + 0.3 * np.eye(3)
    mus = rng.normal(size=(6, 3))
    cls = np.array([0, 1, 2, 3, 0, 2])
    res = vf.vb_gaussian_batch(mus, sigs, model, cls)
    for b in range(6):
        ref = quadratic_bound_log_integral(
            mus[b], sigs[b], model, int(cls[b]), res.xi[b], float(res.alpha[b])
        )
        assert res.log_evidence_bound[b] == pytest.approx(ref, abs=1e-9)
        # The returned posterior is the exact E-step for the returned parameters.
        lam = vf.vb_lambda(res.xi[b])
        k = 2.0 * np.einsum("c,ci,cj->ij", lam, model.weights, model.weights)
        assert np.allclose(res.post_covs[b], np.linalg.inv(np.linalg.inv(sigs[b]) + k))


def test_vb_bound_rises_monotonically_with_sweeps() -> None:
    model = room_model(10.0)
    mus = np.array([[-0.7, 3.9], [4.0, 1.5], [2.0, 1.5]])
    sigs = np.array([[[0.58, 0.78], [0.78, 1.53]], [[0.5, 0.2], [0.2, 0.4]], [[4.0, 0], [0, 4.0]]])
    cls = np.array([1, 2, 4])
    bounds = np.array(
        [vf.vb_gaussian_batch(mus, sigs, model, cls, max_iter=n).log_evidence_bound
         for n in range(1, 40)]
    )
    assert np.all(np.diff(bounds, axis=0) >= -1e-10)
    final = vf.vb_gaussian_batch(mus, sigs, model, cls, tol=1e-9, max_iter=2000)
    assert final.converged
    assert np.all(final.log_evidence_bound >= bounds[-1] - 1e-10)
    # Converged at the default tolerance: within a few tolerances of the optimum.
    default = vf.vb_gaussian_batch(mus, sigs, model, cls)
    assert default.converged
    assert np.all(final.log_evidence_bound - default.log_evidence_bound < 1e-2)


def test_vb_flat_model_closed_form() -> None:
    """Zero weights: q is the prior and the optimal Bouchard bound is analytic.

    With all logits equal, alpha - b = log(m - 1) and the bound is
    (m - 1) log(m - 1) - m log m, below the true -log m by (m - 1) log(m / (m - 1)).
    """
    for m in (2, 3, 5, 8):
        model = Softmax(np.zeros((m, 2)), np.full(m, 0.7), tuple(f"c{i}" for i in range(m)))
        mus = np.array([[1.0, 2.0], [0.0, 0.0]])
        sigs = np.array([np.eye(2), [[2.0, 0.5], [0.5, 1.0]]])
        res = vf.vb_gaussian_batch(mus, sigs, model, np.array([0, m - 1]), tol=1e-10)
        expected = (m - 1) * np.log(m - 1) - m * np.log(m) if m > 2 else -2.0 * np.log(2.0)
        assert np.allclose(res.log_evidence_bound, expected, atol=1e-8)
        assert np.allclose(res.post_means, mus)
        assert np.allclose(res.post_covs, sigs)


def test_vb_one_class_model_is_certain() -> None:
    model = Softmax(np.array([[1.0, 2.0]]), np.array([0.3]), ("all",))
    res = vf.vb_gaussian_batch(np.zeros((2, 2)), np.array([np.eye(2)] * 2), model, [0, 0])
    assert np.array_equal(res.log_evidence_bound, np.zeros(2))


def test_vb_rejects_bad_input() -> None:
    model = room_model(3.0)
    with pytest.raises(ValueError):
        vf.vb_gaussian_batch(np.zeros((2, 3)), np.zeros((2, 3, 3)), model, [0, 0])
    with pytest.raises(ValueError):
        vf.vb_gaussian_batch(np.zeros((2, 2)), np.array([np.eye(2)] * 2), model, [0, 5])
    with pytest.raises(ValueError):
        vf.vb_gaussian_batch(np.zeros((1, 2)), -np.eye(2)[None], model, [0])


# --------------------------------------------------------------------------------------------
# Against Monte Carlo: 2-D, three steepnesses, priors inside / straddling / outside
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def mc_samples() -> dict[str, np.ndarray]:
    return {name: prior_samples(mu, sig, seed=i) for i, (name, (mu, sig)) in
            enumerate(PRIORS.items())}


@pytest.mark.parametrize("steepness", [1.0, 3.0, 10.0])
@pytest.mark.parametrize("prior", list(PRIORS))
def test_corrected_update_matches_monte_carlo(
    steepness: float, prior: str, mc_samples: dict[str, np.ndarray]
) -> None:
    model = room_model(steepness)
    mu, sig = PRIORS[prior]
    x = mc_samples[prior]
    probs = model.probs(x)
    # Classes with enough Monte-Carlo mass for a meaningful comparison (relative SE < 2%).
    classes = [c for c in range(5) if probs[:, c].std() / np.sqrt(N_MC) < 0.02 * probs[:, c].mean()]
    assert classes
    cls = np.array(classes)
    mus = np.repeat(mu[None], cls.size, axis=0)
    sigs = np.repeat(sig[None], cls.size, axis=0)
    vb = vf.vb_gaussian_batch(mus, sigs, model, cls)
    log_z, pm, pc = vf.corrected_update(mus, sigs, model, cls, vb=vb)
    for i, c in enumerate(classes):
        t = mc_truth(x, probs[:, c])
        tol_z = Z_SE * t["se_log_z"] + QUAD_TOL
        assert abs(log_z[i] - t["log_z"]) < tol_z, (c, log_z[i], t["log_z"])
        # The raw VB value is a lower bound of the true log evidence ...
        assert vb.log_evidence_bound[i] < t["log_z"] + Z_SE * t["se_log_z"]
        # ... and a loose one (for a 5-class model at least ~0.5 nats, see module docstring).
        assert vb.log_evidence_bound[i] < log_z[i] - 0.3
        assert np.all(np.abs(pm[i] - t["mean"]) < Z_SE * t["se_mean"] + QUAD_TOL)
        assert np.all(np.abs(pc[i] - t["cov"]) < Z_SE * t["se_cov"] + QUAD_TOL)


@pytest.mark.parametrize("steepness", [1.0, 3.0, 10.0])
def test_corrected_update_matches_fine_grid(steepness: float) -> None:
    """Tighter than Monte Carlo allows: the quadrature error itself, including broad priors."""
    model = room_model(steepness)
    cases = [*PRIORS.values(), (np.array([3.5, 2.5]), np.array([[1.0, 0.5], [0.5, 1.0]]))]
    for mu, sig in cases:
        pts, cell = grid_for(mu, sig)
        probs = model.probs(pts)
        cls = np.arange(5)
        log_z, pm, pc = vf.corrected_update(
            np.repeat(mu[None], 5, axis=0), np.repeat(sig[None], 5, axis=0), model, cls
        )
        for c in cls:
            lz, m, cov = grid_truth(mu, sig, probs[:, c], pts, cell)
            assert abs(log_z[c] - lz) < 1e-3
            assert np.max(np.abs(pm[c] - m)) < 1e-3
            assert np.max(np.abs(pc[c] - cov)) < 2e-3


def test_corrected_update_4d_embedded_matches_monte_carlo() -> None:
    """Room model over the robber's [2, 3] of [cop_x, cop_y, robber_x, robber_y]."""
    model2 = room_model(3.0)
    model4 = model2.embedded([2, 3], 4)
    rng = np.random.default_rng(11)
    a = rng.normal(size=(4, 4)) * 0.4
    sig = a @ a.T + 0.2 * np.eye(4)  # cop and robber correlated: the lift matters
    mu = np.array([1.0, -0.5, 3.7, 1.4])
    x = mu + rng.standard_normal((N_MC, 4)) @ np.linalg.cholesky(sig).T
    probs = model4.probs(x)
    cls = np.array([0, 1, 2])
    mus, sigs = np.repeat(mu[None], 3, axis=0), np.repeat(sig[None], 3, axis=0)
    vb = vf.vb_gaussian_batch(mus, sigs, model4, cls)
    log_z, pm, pc = vf.corrected_update(mus, sigs, model4, cls, vb=vb)
    for i, c in enumerate(cls):
        t = mc_truth(x, probs[:, c])
        assert abs(log_z[i] - t["log_z"]) < Z_SE * t["se_log_z"] + QUAD_TOL
        assert vb.log_evidence_bound[i] < t["log_z"]
        assert np.all(np.abs(pm[i] - t["mean"]) < Z_SE * t["se_mean"] + QUAD_TOL)
        assert np.all(np.abs(pc[i] - t["cov"]) < Z_SE * t["se_cov"] + QUAD_TOL)
    # Exact identities: the 4-D result on the robber marginal is the 2-D result, and VB too.
    r = [2, 3]
    m_mu, m_sig = mus[:, r], sigs[:, r][:, :, r]
    log_z2, pm2, pc2 = vf.corrected_update(m_mu, m_sig, model2, cls)
    vb2 = vf.vb_gaussian_batch(m_mu, m_sig, model2, cls)
    assert np.allclose(log_z, log_z2, atol=1e-12)
    assert np.allclose(pm[:, r], pm2, atol=1e-12)
    assert np.allclose(pc[:, r][:, :, r], pc2, atol=1e-12)
    assert np.allclose(vb.log_evidence_bound, vb2.log_evidence_bound, atol=1e-12)


def test_sampling_method_is_reproducible_and_close() -> None:
    model = room_model(3.0)
    mu, sig = PRIORS["straddle"]
    mus, sigs = np.repeat(mu[None], 5, axis=0), np.repeat(sig[None], 5, axis=0)
    cls = np.arange(5)
    exact = vf.corrected_update(mus, sigs, model, cls)
    a = vf.corrected_update(mus, sigs, model, cls, method="sampling", n_samples=20_000,
                            rng=np.random.default_rng(3))
    b = vf.corrected_update(mus, sigs, model, cls, method="sampling", n_samples=20_000,
                            rng=np.random.default_rng(3))
    for u, v in zip(a, b, strict=True):
        assert np.array_equal(u, v)
    # 20 000 importance samples; measured over 5 seeds: <= 4e-3 nats, <= 1.1e-2 m.
    assert np.max(np.abs(a[0] - exact[0])) < 2e-2
    assert np.max(np.abs(a[1] - exact[1])) < 3e-2
    with pytest.raises(ValueError):
        vf.corrected_update(mus, sigs, model, cls, method="sampling")
