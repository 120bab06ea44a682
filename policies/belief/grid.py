"""The fine grid over the robber's 2-D position and a belief on it (the grid filter's state).

The arena ``[min_x, max_x] x [min_y, max_y]`` is cut into square cells of side ``h = cell_m``.
A belief stores the log probability MASS of each cell, ``log p[iy, ix]``, with
``logsumexp(log p) = 0``; the density it stands for is piecewise constant, ``p / h^2`` [1/m^2].

Cell order (used by :meth:`Grid.points`, masks and ``log_p``): row-major with y along rows and
x along columns, so ``log_p[iy, ix]`` is the cell centred at ``(xs[ix], ys[iy])`` and
``log_p.ravel()[iy * nx + ix]`` lines up with ``grid.points()[iy * nx + ix]``.

The filter's steps are in :mod:`policies.belief.grid_filter`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import logsumexp

from policies.mixtures.gaussian import FloatArray, GaussianMixture, log_density

BoolArray = NDArray[np.bool_]

# Relative slack when checking that the extent is a whole number of cells and that two grids
# share their bounds: bounds are usually typed as decimals (0.1, 0.05) that are not exact in
# binary, so exact equality would reject grids that are the same.
_BOUNDS_RTOL = 1e-9


@dataclass(frozen=True, slots=True)
class Grid:
    """Square cells of side ``cell_m`` [m] tiling ``[min_x, max_x] x [min_y, max_y]``.

    The extent must be a whole number of cells in each direction (``nx = (max_x - min_x) / h``,
    ``ny = (max_y - min_y) / h``), so that cell edges fall on the arena's walls and the
    reflecting boundary of :func:`predict` sits exactly on them.
    """

    min_x: float
    min_y: float
    max_x: float
    max_y: float
    cell_m: float

    def __post_init__(self) -> None:
        vals = (self.min_x, self.min_y, self.max_x, self.max_y, self.cell_m)
        if not all(np.isfinite(v) for v in vals):
            raise ValueError(f"grid bounds and cell size must be finite, got {vals}")
        if not self.cell_m > 0:
            raise ValueError(f"cell_m must be positive, got {self.cell_m}")
        for lo, hi, axis in ((self.min_x, self.max_x, "x"), (self.min_y, self.max_y, "y")):
            extent = hi - lo
            if not extent > 0:
                raise ValueError(f"grid needs max_{axis} > min_{axis}, got {lo} .. {hi}")
            n = round(extent / self.cell_m)
            if n < 1 or abs(n * self.cell_m - extent) > _BOUNDS_RTOL * max(1.0, abs(extent)):
                raise ValueError(
                    f"the {axis} extent {extent} m is not a whole number of {self.cell_m} m cells"
                )

    @property
    def nx(self) -> int:
        """Number of columns (cells along x)."""
        return round((self.max_x - self.min_x) / self.cell_m)

    @property
    def ny(self) -> int:
        """Number of rows (cells along y)."""
        return round((self.max_y - self.min_y) / self.cell_m)

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)``: the shape of ``log_p`` and of masks."""
        return (self.ny, self.nx)

    @property
    def size(self) -> int:
        """Number of cells ``N = nx * ny``."""
        return self.nx * self.ny

    @property
    def cell_area_m2(self) -> float:
        """``h^2`` [m^2]."""
        return self.cell_m * self.cell_m

    @property
    def xs(self) -> FloatArray:
        """Cell-centre x coordinates ``min_x + (ix + 1/2) h``, shape ``(nx,)``."""
        return np.asarray(self.min_x + (np.arange(self.nx) + 0.5) * self.cell_m, dtype=float)

    @property
    def ys(self) -> FloatArray:
        """Cell-centre y coordinates ``min_y + (iy + 1/2) h``, shape ``(ny,)``."""
        return np.asarray(self.min_y + (np.arange(self.ny) + 0.5) * self.cell_m, dtype=float)

    def points(self) -> FloatArray:
        """Cell centres ``(N, 2)`` as ``[x, y]``, row-major: index ``iy * nx + ix``."""
        gx, gy = np.meshgrid(self.xs, self.ys, indexing="xy")  # both (ny, nx)
        return np.column_stack([gx.ravel(), gy.ravel()])

    def mask_where(self, predicate: Callable[[FloatArray], ArrayLike]) -> BoolArray:
        """Boolean ``(ny, nx)`` mask of the cells whose centre satisfies ``predicate``.

        ``predicate`` maps cell centres ``(N, 2)`` to ``(N,)`` booleans (e.g. "inside a room").
        """
        keep = np.asarray(predicate(self.points()), dtype=bool)
        if keep.shape != (self.size,):
            raise ValueError(f"predicate must return ({self.size},) booleans, got {keep.shape}")
        return keep.reshape(self.shape)

    def cell_index(self, xy: ArrayLike) -> tuple[int, int] | None:
        """``(iy, ix)`` of the cell containing the point ``xy``, or ``None`` outside the grid.

        ``ix = floor((x - min_x) / h)``; the upper walls ``x = max_x``, ``y = max_y`` belong to
        the last cell so that the closed arena is covered.
        """
        p = np.asarray(xy, dtype=float).reshape(-1)
        if p.shape != (2,):
            raise ValueError(f"need one point [x, y], got shape {np.shape(xy)}")
        x, y = float(p[0]), float(p[1])
        if not (self.min_x <= x <= self.max_x and self.min_y <= y <= self.max_y):
            return None
        ix = min(int(np.floor((x - self.min_x) / self.cell_m)), self.nx - 1)
        iy = min(int(np.floor((y - self.min_y) / self.cell_m)), self.ny - 1)
        return iy, ix

    def same_bounds(self, other: Grid) -> bool:
        """Whether ``other`` covers the same rectangle (to within float noise)."""
        scale = max(
            1.0,
            *(abs(v) for v in (self.min_x, self.min_y, self.max_x, self.max_y)),
        )
        mine = np.array([self.min_x, self.min_y, self.max_x, self.max_y])
        theirs = np.array([other.min_x, other.min_y, other.max_x, other.max_y])
        return bool(np.all(np.abs(mine - theirs) <= _BOUNDS_RTOL * scale))


def check_mask(grid: Grid, mask: ArrayLike | None) -> BoolArray | None:
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.dtype != np.bool_:
        raise TypeError(f"mask must be boolean, got dtype {m.dtype}")
    if m.shape != grid.shape:
        raise ValueError(f"mask must have the grid's shape {grid.shape}, got {m.shape}")
    return m


def normalise_log_mass(log_m: FloatArray, what: str) -> tuple[FloatArray, float]:
    """``log m - logsumexp(log m)`` and the log normaliser; refuses an all-zero mass."""
    log_z = float(logsumexp(log_m))
    if not np.isfinite(log_z):
        raise ValueError(f"{what}: no probability mass left on the grid (log total {log_z})")
    return log_m - log_z, log_z


@dataclass(frozen=True, slots=True)
class GridBelief:
    """A normalised belief on a :class:`Grid`: ``log_p (ny, nx)``, ``logsumexp(log_p) = 0``.

    ``log_p`` holds log cell MASSES; cells with no mass hold ``-inf``. Build one with
    :meth:`uniform`, :meth:`from_mixture` or :meth:`from_log_mass` (which normalises).
    """

    grid: Grid
    log_p: FloatArray

    def __post_init__(self) -> None:
        lp = np.array(self.log_p, dtype=float)  # a private copy, so freezing it is safe
        if lp.shape != self.grid.shape:
            raise ValueError(f"log_p must have the grid's shape {self.grid.shape}, got {lp.shape}")
        if np.any(np.isnan(lp)) or np.any(lp == np.inf):
            raise ValueError("log_p must not contain NaN or +inf")
        total = float(logsumexp(lp))
        # 1e-8 leaves room for the roundoff of a logsumexp over ~1e6 cells.
        if not abs(total) <= 1e-8:
            raise ValueError(
                f"log_p must be normalised (logsumexp = 0), got {total}; use from_log_mass"
            )
        lp.setflags(write=False)
        object.__setattr__(self, "log_p", lp)

    @classmethod
    def from_log_mass(cls, grid: Grid, log_mass: ArrayLike) -> GridBelief:
        """Normalise unnormalised log masses: ``log p = log m - logsumexp(log m)``."""
        lm = np.asarray(log_mass, dtype=float)
        if lm.shape != grid.shape:
            raise ValueError(f"log_mass must have the grid's shape {grid.shape}, got {lm.shape}")
        return cls(grid, normalise_log_mass(lm, "from_log_mass")[0])

    @classmethod
    def uniform(cls, grid: Grid, mask: ArrayLike | None = None) -> GridBelief:
        """``p = 1 / |allowed cells|`` on the cells where ``mask`` is true (all cells if None).

        ``mask`` is a boolean ``(ny, nx)`` array of the cells the target may be in (e.g. the
        cells whose centre is inside one of the map's rooms; see :meth:`Grid.mask_where`).
        """
        m = check_mask(grid, mask)
        count = grid.size if m is None else int(m.sum())
        if count == 0:
            raise ValueError("uniform: the mask allows no cell")
        lp = np.full(grid.shape, -np.log(count))
        if m is not None:
            lp[~m] = -np.inf
        return cls(grid, lp)

    @classmethod
    def from_mixture(
        cls, grid: Grid, gm: GaussianMixture, mask: ArrayLike | None = None
    ) -> GridBelief:
        """Discretise a 2-D mixture over ``[x, y]``: ``p_i ∝ f(x_i) h^2`` at cell centres.

        ``p_i = f(x_i) h^2 / sum_j f(x_j) h^2`` (midpoint rule; the renormalisation drops the
        mass ``f`` puts outside the grid or outside ``mask``). The mixture must be 2-D with its
        components in the order ``[x, y]``; take the robber's marginal first (e.g.
        ``marginal(gm, [2, 3])``) for a joint cop-robber mixture. Its weights may be
        unnormalised.
        """
        if gm.dim != 2:
            raise ValueError(
                f"from_mixture needs a 2-D mixture over [x, y], got d = {gm.dim}; "
                "take marginal(gm, dims) first"
            )
        m = check_mask(grid, mask)
        lm = log_density(gm, grid.points()).reshape(grid.shape) + np.log(grid.cell_area_m2)
        if m is not None:
            lm = np.where(m, lm, -np.inf)
        return cls(grid, normalise_log_mass(lm, "from_mixture")[0])

    @property
    def mass(self) -> FloatArray:
        """Cell masses ``p = exp(log_p)``, ``(ny, nx)``, summing to one."""
        return np.exp(self.log_p)

    @property
    def density(self) -> FloatArray:
        """Piecewise-constant density ``p / h^2`` [1/m^2], ``(ny, nx)``."""
        return self.mass / self.grid.cell_area_m2


def log_density_at(belief: GridBelief, xy: ArrayLike) -> float:
    """``log(p_cell / h^2)`` [log 1/m^2] of the cell containing ``xy``; ``-inf`` off the grid."""
    idx = belief.grid.cell_index(xy)
    if idx is None:
        return -np.inf
    return float(belief.log_p[idx] - np.log(belief.grid.cell_area_m2))


def moments(belief: GridBelief) -> tuple[FloatArray, FloatArray]:
    """Mean ``(2,)`` and covariance ``(2, 2)`` of the cell masses placed at the cell centres.

    ``mu = sum_i p_i x_i``, ``P = sum_i p_i (x_i - mu)(x_i - mu)^T``. This is the midpoint-rule
    estimate of the continuous belief's moments, which is what :meth:`GridBelief.from_mixture`
    samples, so no Sheppard correction (``+ h^2/12`` per axis, right only for masses that are
    integrals over cells of a density) is added.
    """
    p = belief.mass
    grid = belief.grid
    px = p.sum(axis=0)  # marginal over y rows -> (nx,)
    py = p.sum(axis=1)  # marginal over x columns -> (ny,)
    # Centre the coordinates on the mean before the second moments: sums of squares of raw
    # coordinates far from the origin would cancel catastrophically.
    mu = np.array([px @ grid.xs, py @ grid.ys])
    dx = grid.xs - mu[0]
    dy = grid.ys - mu[1]
    cxy = float(dy @ p @ dx)
    cov = np.array([[px @ dx**2, cxy], [cxy, py @ dy**2]])
    return mu, cov


def region_mass(belief: GridBelief, mask: ArrayLike) -> float:
    """``sum_{i in mask} p_i``: probability that the target is in the masked cells."""
    m = check_mask(belief.grid, np.asarray(mask))
    if m is None or not m.any():
        return 0.0
    return float(np.exp(logsumexp(belief.log_p[m])))
