"""Benchmark of mixture reduction: production reducer against plain greedy Runnalls.

Pure apart from the clock (``time.perf_counter``): no files, no printing; ``cnr bench fusion``
formats the returned dictionary.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from policies.mixtures.gaussian import GaussianMixture, integral_squared_difference
from policies.mixtures.reduction import reduce_greedy_runnalls, reduce_mixture

__all__ = ["bench_reduction", "random_mixture_2d"]

ARENA_M = (10.0, 5.0)  # arena extent [m] along x and y
STD_RANGE_M = (0.1, 1.0)  # per-axis standard deviation of a mixand [m]


def random_mixture_2d(n: int, rng: np.random.Generator) -> GaussianMixture:
    """A reproducible random 2-D mixture over the ``10 m x 5 m`` arena.

    Means uniform over the arena; covariances ``R diag(s1^2, s2^2) R^T`` with per-axis standard
    deviations uniform in [0.1, 1] m and a uniform orientation; weights ``Dirichlet(1, ..., 1)``
    (uniform on the simplex, so they sum to one and span a few orders of magnitude).
    """
    means = rng.uniform((0.0, 0.0), ARENA_M, size=(n, 2))
    std = rng.uniform(*STD_RANGE_M, size=(n, 2))
    theta = rng.uniform(0.0, np.pi, size=n)
    cos, sin = np.cos(theta), np.sin(theta)
    rot = np.stack([np.stack([cos, -sin], -1), np.stack([sin, cos], -1)], -2)  # (n, 2, 2)
    covs = np.einsum("nij,nj,nkj->nik", rot, std**2, rot)
    weights = rng.dirichlet(np.ones(n))
    return GaussianMixture(np.log(weights), means, 0.5 * (covs + covs.transpose(0, 2, 1)))


def _median_ms(fn: Callable[[], object], repeats: int) -> tuple[float, object]:
    """Median wall time of ``fn()`` over ``repeats`` calls [ms], and the last result."""
    times = []
    out: object = None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times)), out


def bench_reduction(
    n_in: int = 1000, n_out: int = 20, seed: int = 0, repeats: int = 5
) -> dict[str, float]:
    """Time :func:`reduce_mixture` on a random 2-D mixture and compare it with plain greedy.

    Builds :func:`random_mixture_2d` (``n_in`` mixands, ``np.random.default_rng(seed)``),
    reduces it to ``n_out`` mixands ``repeats`` times with each reducer and returns:

    * ``reduce_1000_to_20_ms``: median wall time of ``reduce_mixture`` [ms] (the key keeps its
      name for other sizes so dashboards can track it);
    * ``greedy_ms``: median wall time of ``reduce_greedy_runnalls`` [ms];
    * ``reduce_isd_ratio_vs_greedy``: ``ISD(f, ours) / ISD(f, greedy)`` on the normalised
      mixtures (Williams & Maybeck integral squared difference); ``<= 1`` means ours is no worse.
    """
    gm = random_mixture_2d(n_in, np.random.default_rng(seed))
    ours_ms, ours = _median_ms(lambda: reduce_mixture(gm, n_out), repeats)
    greedy_ms, greedy = _median_ms(lambda: reduce_greedy_runnalls(gm, n_out), repeats)
    assert isinstance(ours, GaussianMixture) and isinstance(greedy, GaussianMixture)
    ref = gm.normalized()
    isd_ours = integral_squared_difference(ref, ours.normalized())
    isd_greedy = integral_squared_difference(ref, greedy.normalized())
    ratio = isd_ours / isd_greedy if isd_greedy > 0.0 else (1.0 if isd_ours == 0.0 else np.inf)
    return {
        "reduce_1000_to_20_ms": ours_ms,
        "reduce_isd_ratio_vs_greedy": float(ratio),
        "greedy_ms": greedy_ms,
    }
