"""The belief as a floor heatmap: a density grid, its colours, a PNG and an update throttle.

Shared by the viser scene (:mod:`server.scene`) and the REST API (a PNG of the same picture).
Grid convention: ``density[j, i]`` is the value at the centre of cell ``(i, j)``, row ``j``
counting **up** from ``y_min`` (map frame, y north), as arrays index. Pictures (RGB images,
PNGs) are north-up, row 0 at ``y_max``, as image viewers expect.
"""

from __future__ import annotations

import io
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from matplotlib import colormaps
from numpy.typing import NDArray
from PIL import Image

from policies.mixtures.gaussian import GaussianMixture, density, marginal

FloatArray = NDArray[np.float64]
Bounds = tuple[float, float, float, float]

#: Points evaluated per call of the mixture density: bounds the (N, K, d) temporaries to a few
#: tens of MB for K of a few hundred mixands.
_CHUNK_POINTS = 16384


def grid_centres(bounds: Bounds, cell_m: float) -> tuple[FloatArray, FloatArray, Bounds]:
    """Cell centres along x ``(nx,)`` and y ``(ny,)`` and the bounds the cells cover.

    ``nx = ceil((x_max - x_min) / cell_m)``, ``x_i = x_min + (i + 1/2) cell_m``; the covered
    bounds end at ``x_min + nx cell_m`` (at most one cell past ``x_max``), likewise for y.
    """
    x0, y0, x1, y1 = (float(v) for v in bounds)
    if not (math.isfinite(cell_m) and cell_m > 0.0):
        raise ValueError(f"cell_m must be a positive finite number, got {cell_m!r}")
    if not all(math.isfinite(v) for v in (x0, y0, x1, y1)) or x1 <= x0 or y1 <= y0:
        raise ValueError(f"bounds must be finite (x_min, y_min, x_max, y_max), got {bounds!r}")
    # The small slack stops a float like 10.000000001 / 0.1 from adding an empty cell.
    nx = max(1, math.ceil((x1 - x0) / cell_m - 1e-9))
    ny = max(1, math.ceil((y1 - y0) / cell_m - 1e-9))
    xs = np.asarray(x0 + (np.arange(nx) + 0.5) * cell_m, dtype=np.float64)
    ys = np.asarray(y0 + (np.arange(ny) + 0.5) * cell_m, dtype=np.float64)
    return xs, ys, (x0, y0, x0 + nx * cell_m, y0 + ny * cell_m)


def belief_heatmap(
    gm: GaussianMixture, bounds: Bounds, cell_m: float = 0.1
) -> tuple[FloatArray, Bounds]:
    """The normalised mixture's position density on a grid of cell centres.

    ``p(x_i, y_j) = sum_k w_k N([x_i, y_j]; mu_k, Sigma_k) / sum_k w_k`` (docs/equations.md,
    "Gaussian mixtures"), evaluated with :func:`policies.mixtures.gaussian.density`. A mixture
    over more than (x, y) is first marginalised onto its first two dimensions.
    Returns ``density (ny, nx)`` [1/m^2] and the bounds the cells cover (see
    :func:`grid_centres`).
    """
    if gm.dim < 2:
        raise ValueError(f"gm.dim must be >= 2 (x, y first), got {gm.dim}")
    if gm.size == 0:
        raise ValueError("gm has no mixands")
    planar = gm if gm.dim == 2 else marginal(gm, [0, 1])
    planar = planar.normalized()
    xs, ys, covered = grid_centres(bounds, cell_m)
    gx, gy = np.meshgrid(xs, ys)  # (ny, nx): row j is y_j, as documented
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    out = np.empty(pts.shape[0])
    for start in range(0, pts.shape[0], _CHUNK_POINTS):
        out[start : start + _CHUNK_POINTS] = density(planar, pts[start : start + _CHUNK_POINTS])
    return out.reshape(gx.shape), covered


def colorize(
    values: NDArray[np.floating], cmap: str = "viridis", vmax: float | None = None
) -> NDArray[np.uint8]:
    """Map a non-negative grid ``(ny, nx)`` to RGB ``(ny, nx, 3) uint8``, same row order.

    Linear in ``values / vmax`` (default ``vmax = max(values)``) through a perceptually uniform
    matplotlib colormap, so equal steps of probability look like equal steps of colour. An
    all-zero grid maps to the colormap's low end.
    """
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 2 or arr.size == 0:
        raise ValueError(f"values must be a non-empty 2-D grid, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("values must be finite (found NaN or inf)")
    if np.any(arr < 0.0):
        raise ValueError(f"values must be >= 0, min is {float(arr.min())!r}")
    top = float(arr.max()) if vmax is None else float(vmax)
    if not (math.isfinite(top) and top >= 0.0):
        raise ValueError(f"vmax must be finite and >= 0, got {vmax!r}")
    scaled = np.clip(arr / top, 0.0, 1.0) if top > 0.0 else np.zeros_like(arr)
    try:
        lut = colormaps[cmap]
    except KeyError as exc:
        raise ValueError(f"unknown colormap cmap={cmap!r}") from exc
    rgba = lut(scaled, bytes=True)  # (ny, nx, 4) uint8
    return np.ascontiguousarray(rgba[..., :3])


def as_picture(image: NDArray[np.generic], cmap: str = "viridis") -> NDArray[np.uint8]:
    """A north-up RGB picture ``(ny, nx, 3) uint8`` (row 0 = max y).

    A density grid ``(ny, nx)`` (row 0 = min y, as :func:`belief_heatmap` returns) is
    colourised and flipped; an RGB ``(ny, nx, 3) uint8`` is taken to be a picture already.
    """
    arr = np.asarray(image)
    if arr.ndim == 3:
        if arr.shape[2] != 3 or arr.dtype != np.uint8 or arr.shape[0] == 0 or arr.shape[1] == 0:
            raise ValueError(
                f"an RGB image must be (ny, nx, 3) uint8, got {arr.shape} {arr.dtype}"
            )
        return np.ascontiguousarray(arr)
    return np.ascontiguousarray(np.flipud(colorize(arr.astype(float), cmap=cmap)))


def heatmap_png(values: NDArray[np.generic], cmap: str = "viridis") -> bytes:
    """PNG bytes of a density grid or an RGB picture (see :func:`as_picture`), north up."""
    buf = io.BytesIO()
    Image.fromarray(as_picture(values, cmap)).save(buf, format="PNG")
    return buf.getvalue()


class BeliefThrottle:
    """At most one send per ``period_s``, none when the content is unchanged, and the latest
    content always sent in the end (a deferred send fires once the period has passed)."""

    def __init__(self, period_s: float, send: Callable[[Any], None],
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not (math.isfinite(period_s) and period_s >= 0.0):
            raise ValueError(f"period_s must be finite and >= 0, got {period_s!r}")
        self._period_s = period_s
        self._send = send
        self._clock = clock
        self._lock = threading.Lock()
        self._last_send_s = -math.inf
        self._last_key: bytes | None = None
        self._pending: tuple[Any, bytes] | None = None
        self._timer: threading.Timer | None = None
        self._closed = False
        self.sends = 0
        self.skips = 0

    @property
    def pending(self) -> bool:
        """Content waiting for its deferred send."""
        with self._lock:
            return self._pending is not None

    def offer(self, payload: Any, key: bytes) -> str:
        """Offer new content; returns ``"sent"``, ``"deferred"`` or ``"unchanged"``."""
        with self._lock:
            if self._closed:
                raise RuntimeError("the belief throttle is closed (scene stopped)")
            if key == self._last_key:
                self._pending = None  # content went back to what is on screen
                self.skips += 1
                return "unchanged"
            wait_s = self._last_send_s + self._period_s - self._clock()
            if wait_s > 0.0:
                self._pending = (payload, key)
                if self._timer is None:
                    self._timer = threading.Timer(wait_s, self._flush_pending)
                    self._timer.daemon = True
                    self._timer.start()
                return "deferred"
            self._send_locked(payload, key)
            return "sent"

    def _send_locked(self, payload: Any, key: bytes) -> None:
        self._send(payload)
        self._last_send_s = self._clock()
        self._last_key = key
        self.sends += 1

    def _flush_pending(self) -> None:
        with self._lock:
            self._timer = None
            if self._pending is not None and not self._closed:
                payload, key = self._pending
                self._pending = None
                self._send_locked(payload, key)

    def close(self) -> None:
        with self._lock:
            self._closed = True
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
