"""Views of a belief for the browser: moments, room probabilities and a density heatmap PNG.

The heatmap is :mod:`server.heatmap`'s (one definition for the REST/WebSocket panel and the
viser scene): computed once per step, colourised once, and handed to the scene as the same
north-up picture (the private ``_rgb`` key, never sent to browsers).
"""

from __future__ import annotations

import base64
from typing import Any

import numpy as np
from numpy.typing import NDArray

from maps.model import Map
from policies.belief.room_probability import exact_mass
from policies.mixtures.gaussian import GaussianMixture, moments
from server.heatmap import Bounds, as_picture, belief_heatmap, heatmap_png

#: Heatmap cells along the map's longer side: ~5k density evaluations per step and session
#: (the browser smooths the upscaling).
HEATMAP_CELLS = 96


def heatmap_rgb(belief: GaussianMixture, world: Map,
                cells: int = HEATMAP_CELLS) -> tuple[NDArray[np.uint8], Bounds]:
    """North-up ``(ny, nx, 3)`` uint8 picture of the density (row 0 at max y) and the bounds
    its cells cover (square cells of ``long side / cells``; at most one cell past the map)."""
    if cells < 1:
        raise ValueError(f"cells must be >= 1, got {cells!r}")
    x0, y0, x1, y1 = world.bounds
    density, covered = belief_heatmap(belief, world.bounds, max(x1 - x0, y1 - y0) / cells)
    return as_picture(density), covered


def belief_view(belief: GaussianMixture, world: Map) -> dict[str, Any]:
    """Mixture, room probabilities, moments and heatmap as plain JSON values (plus the private
    ``_rgb`` picture for the 3-D scene)."""
    mean, cov = moments(belief)
    rgb, bounds = heatmap_rgb(belief, world)
    probs = exact_mass(belief, world)
    return {
        "n_mixands": int(belief.size),
        "weights": belief.weights.tolist(),
        "means": belief.means.tolist(),
        "covs": belief.covs.tolist(),
        "room_probs": {r: float(min(1.0, max(0.0, p))) for r, p in probs.items()},
        "mean": [float(mean[0]), float(mean[1])],
        "cov": cov.tolist(),
        "heatmap": {"bounds": list(bounds), "shape": [int(rgb.shape[0]), int(rgb.shape[1])],
                    "png_base64": base64.b64encode(heatmap_png(rgb)).decode("ascii")},
        "_rgb": rgb,
    }
