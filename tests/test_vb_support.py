"""Helpers shared by the VB tests (no tests here): the box room's softmax model and the
fine-grid ground truth of one Gaussian prior (tests/test_vb_gaussian.py,
tests/test_vb_mixture.py)."""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from policies.belief.softmax import Softmax, from_halfplanes, halfplanes
from policies.mixtures.gaussian import gaussian_logpdf

ROOM = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]])
FACES = ("south", "east", "north", "west")


def room_model(steepness: float) -> Softmax:
    normals, offsets = halfplanes(ROOM)
    return from_halfplanes(normals, offsets, steepness, FACES)


def grid_truth(
    mu: np.ndarray, sig: np.ndarray, lik: np.ndarray, pts: np.ndarray, cell: float
) -> tuple[float, np.ndarray, np.ndarray]:
    """``log int lik N dx`` and posterior moments on a 2-D grid (``lik`` at ``pts``)."""
    with np.errstate(divide="ignore"):
        lp = gaussian_logpdf(pts, mu[None], sig[None])[:, 0] + np.log(lik)
    lz = logsumexp(lp)
    w = np.exp(lp - lz)
    m = w @ pts
    d = pts - m
    return float(lz + np.log(cell)), m, d.T @ (d * w[:, None])


def grid_for(mu: np.ndarray, sig: np.ndarray, h: float = 0.02) -> tuple[np.ndarray, float]:
    half = 9.0 * np.sqrt(np.diag(sig))
    xs = np.arange(mu[0] - half[0], mu[0] + half[0], h)
    ys = np.arange(mu[1] - half[1], mu[1] + half[1], h)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return np.column_stack([gx.ravel(), gy.ravel()]), h * h
