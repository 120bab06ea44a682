"""Softmax likelihood models ``P(D=j | x) = exp(w_j.x + b_j) / sum_c exp(w_c.x + b_c)``.

Models are synthesised from geometry (Sweet & Ahmed 2016): for a convex polygon with unit outward
normals ``n_i`` and offsets ``o_i`` (face ``i``: ``n_i.x + o_i = 0``), class 0 is "inside" with
``w_0 = 0, b_0 = 0`` and class ``i`` has ``w_i = k n_i, b_i = k o_i``. With unit normals the
logit gap ``w_i.x + b_i - 0`` is ``k`` times the signed distance to face ``i``, so the
steepness ``k`` [1/m] means the same thing everywhere, whatever the frame or polygon size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import log_softmax

from maps.geometry import halfplanes
from policies.mixtures.gaussian import FloatArray

__all__ = ["Softmax", "from_halfplanes", "halfplanes"]


@dataclass(frozen=True, slots=True)
class Softmax:
    """An ``m``-class softmax over ``d`` state components: ``weights (m,d)``, ``biases (m,)``."""

    weights: FloatArray
    biases: FloatArray
    class_names: tuple[str, ...]

    def __post_init__(self) -> None:
        w = np.asarray(self.weights, dtype=float)
        b = np.asarray(self.biases, dtype=float)
        if w.ndim != 2 or b.shape != (w.shape[0],) or len(self.class_names) != w.shape[0]:
            raise ValueError(
                f"softmax needs weights (m,d), biases (m,), m names; got {w.shape}, {b.shape}, "
                f"{len(self.class_names)} names"
            )
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise ValueError("softmax weights and biases must be finite")
        w.setflags(write=False)
        b.setflags(write=False)
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "biases", b)

    @property
    def n_classes(self) -> int:
        return int(self.weights.shape[0])

    @property
    def dim(self) -> int:
        return int(self.weights.shape[1])

    def class_index(self, name: str) -> int:
        """Index of a class by name; a clear error names the model's classes."""
        try:
            return self.class_names.index(name)
        except ValueError:
            raise KeyError(
                f"unknown class {name!r}; this model has {', '.join(self.class_names)}"
            ) from None

    def log_probs(self, x: ArrayLike) -> FloatArray:
        """``log P(D=c | x)`` for points ``x (N,d)``: returns ``(N, m)``, via log-sum-exp."""
        pts = np.atleast_2d(np.asarray(x, dtype=float))
        return np.asarray(log_softmax(pts @ self.weights.T + self.biases, axis=1))

    def probs(self, x: ArrayLike) -> FloatArray:
        """``P(D=c | x)`` for points ``x (N,d)``: returns ``(N, m)``."""
        return np.exp(self.log_probs(x))

    def label_prob(self, x: ArrayLike, classes: tuple[int, ...]) -> FloatArray:
        """``P(label | x) = sum_{c in label} P(D=c | x)`` (a multimodal softmax label)."""
        return np.asarray(self.probs(x)[:, list(classes)].sum(axis=1))

    def embedded(self, dims: ArrayLike, full_dim: int) -> Softmax:
        """The same model over a larger state, its weights padded with zeros.

        ``dims`` says which components of the full state this model's inputs are (e.g. the
        robber's ``[2, 3]`` of ``[cop_x, cop_y, robber_x, robber_y]``).
        """
        idx = np.asarray(dims, dtype=int)
        w = np.zeros((self.n_classes, full_dim))
        w[:, idx] = self.weights
        return Softmax(w, self.biases, self.class_names)


def from_halfplanes(
    normals: ArrayLike,
    offsets: ArrayLike,
    steepness_per_m: float,
    face_names: tuple[str, ...],
    inside_name: str = "inside",
) -> Softmax:
    """Softmax of a convex polygon given as half-planes ``n_i.x + o_i <= 0`` (unit ``n_i``).

    Class 0 (``inside_name``) has ``w = 0, b = 0``; class ``i+1`` has ``w = k n_i``,
    ``b = k o_i`` (Sweet & Ahmed 2016, with normals normalised so that ``k`` is in 1/m).
    """
    n = np.asarray(normals, dtype=float)
    o = np.asarray(offsets, dtype=float)
    if n.ndim != 2 or o.shape != (n.shape[0],) or len(face_names) != n.shape[0]:
        raise ValueError("need normals (F,d), offsets (F,), and one name per face")
    if not steepness_per_m > 0 or not np.isfinite(steepness_per_m):
        raise ValueError(f"steepness must be a positive finite number, got {steepness_per_m}")
    norms = np.linalg.norm(n, axis=1)
    if np.any(norms <= 0):
        raise ValueError("a face normal is zero")
    n = n / norms[:, None]
    o = o / norms
    w = np.vstack([np.zeros(n.shape[1]), steepness_per_m * n])
    b = np.concatenate([[0.0], steepness_per_m * o])
    return Softmax(w, b, (inside_name, *face_names))
