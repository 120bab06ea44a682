"""Views of a belief for the browser: moments, room probabilities and a density heatmap PNG."""

from __future__ import annotations

import base64
import io
from typing import Any

import numpy as np
from PIL import Image

from policies.gaussian_mixture import GaussianMixture, density, moments
from policies.map_model import Map
from policies.room_probability import exact_mass

#: Heatmap cells along the map's longer side (the browser smooths the upscaling).
HEATMAP_CELLS = 96
# A dark-blue -> teal -> yellow ramp (perceptually ordered, like viridis), 0..1 anchors.
_RAMP = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]],
                 dtype=float)


def heatmap_rgb(belief: GaussianMixture, world: Map,
                cells: int = HEATMAP_CELLS) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """``(ny, nx, 3)`` uint8 image of the density, row 0 at the map's top (max y)."""
    x0, y0, x1, y1 = world.bounds
    scale = cells / max(x1 - x0, y1 - y0)
    nx, ny = max(2, round((x1 - x0) * scale)), max(2, round((y1 - y0) * scale))
    xs = np.linspace(x0, x1, nx)
    ys = np.linspace(y1, y0, ny)
    gx, gy = np.meshgrid(xs, ys)
    d = density(belief, np.stack([gx.ravel(), gy.ravel()], axis=1)).reshape(ny, nx)
    top = float(d.max())
    t = d / top if top > 0 else d
    pos = t * (len(_RAMP) - 1)
    lo = np.clip(np.floor(pos).astype(int), 0, len(_RAMP) - 2)
    frac = (pos - lo)[..., None]
    rgb = _RAMP[lo] * (1 - frac) + _RAMP[lo + 1] * frac
    return rgb.astype(np.uint8), world.bounds


def png_base64(rgb: np.ndarray) -> str:
    buf = io.BytesIO()
    Image.fromarray(rgb, "RGB").save(buf, format="PNG", optimize=False)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def belief_view(belief: GaussianMixture, world: Map) -> dict[str, Any]:
    """Mixture, room probabilities, moments and heatmap as plain JSON values."""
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
                    "png_base64": png_base64(rgb)},
        "_rgb": rgb,
    }
