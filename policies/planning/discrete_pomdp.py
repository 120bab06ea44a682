"""A finite (discrete) POMDP as arrays, its model checker, and the Bayes belief update.

Conventions (POMDPs.jl-style, action axis first):
``T[a, s, s'] = p(s' | s, a)``, ``O[a, s', o] = p(o | s', a)`` (the observation depends on the
state reached), ``R[s, a]`` the expected immediate reward, ``discount`` in (0, 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: Row-sum tolerance of the model checker: far above float rounding of a handful of terms,
#: far below any probability a modeller means.
SUM_TOL = 1e-9


def _set(obj: object, name: str, value: object) -> None:
    # Frozen dataclasses forbid assignment; __post_init__ normalisation is the escape hatch.
    object.__setattr__(obj, name, value)


def _frozen_array(name: str, value: ArrayLike, ndim: int) -> FloatArray:
    arr = np.array(value, dtype=float)  # a copy: the caller's array cannot change the model
    if arr.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {arr.shape}")
    bad = np.argwhere(~np.isfinite(arr))
    if len(bad):
        idx = tuple(int(i) for i in bad[0])
        raise ValueError(f"{name}{list(idx)} = {float(arr[idx])} is not finite")
    arr.setflags(write=False)
    return arr


def _check_stochastic(name: str, arr: FloatArray) -> None:
    """Every entry >= 0 and every row (last axis) sums to 1 within ``SUM_TOL``."""
    neg = np.argwhere(arr < 0.0)
    if len(neg):
        idx = tuple(int(i) for i in neg[0])
        raise ValueError(f"{name}{list(idx)} = {float(arr[idx])} is negative")
    sums = arr.sum(axis=-1)
    off = np.argwhere(np.abs(sums - 1.0) > SUM_TOL)
    if len(off):
        idx = tuple(int(i) for i in off[0])
        raise ValueError(
            f"{name}[{', '.join(map(str, idx))}, :] sums to {float(sums[idx])!r}, not 1 "
            f"(tolerance {SUM_TOL})"
        )


def _names(field: str, names: tuple[str, ...], n: int, prefix: str) -> tuple[str, ...]:
    if not names:
        return tuple(f"{prefix}{i}" for i in range(n))
    names = tuple(str(x) for x in names)
    if len(names) != n:
        raise ValueError(f"{field} has {len(names)} names for {n} entries")
    if len(set(names)) != n:
        dup = sorted({x for x in names if names.count(x) > 1})
        raise ValueError(f"{field} repeats names {dup}")
    return names


@dataclass(frozen=True, slots=True)
class DiscretePOMDP:
    """A validated finite POMDP; arrays are read-only copies.

    Names default to ``s0, s1, ...``, ``a0, ...``, ``o0, ...`` when left empty.
    """

    T: FloatArray
    O: FloatArray  # noqa: E741 (the POMDP literature's name; T, O, R read as a set)
    R: FloatArray
    discount: float
    state_names: tuple[str, ...] = ()
    action_names: tuple[str, ...] = ()
    observation_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        t = _frozen_array("T", self.T, 3)
        o = _frozen_array("O", self.O, 3)
        r = _frozen_array("R", self.R, 2)
        n_a, n_s, n_s2 = t.shape
        if n_s != n_s2 or n_a == 0 or n_s == 0:
            raise ValueError(f"T must be (A, S, S) with A, S > 0, got shape {t.shape}")
        if o.shape[:2] != (n_a, n_s) or o.shape[2] == 0:
            raise ValueError(f"O must be (A={n_a}, S={n_s}, O>0), got shape {o.shape}")
        if r.shape != (n_s, n_a):
            raise ValueError(f"R must be (S={n_s}, A={n_a}), got shape {r.shape}")
        _check_stochastic("T", t)
        _check_stochastic("O", o)
        g = float(self.discount)
        if not 0.0 < g < 1.0:  # also refuses NaN
            raise ValueError(f"discount = {self.discount!r} must lie in (0, 1)")
        _set(self, "T", t)
        _set(self, "O", o)
        _set(self, "R", r)
        _set(self, "discount", g)
        _set(self, "state_names", _names("state_names", self.state_names, n_s, "s"))
        _set(self, "action_names", _names("action_names", self.action_names, n_a, "a"))
        _set(self, "observation_names",
             _names("observation_names", self.observation_names, o.shape[2], "o"))

    @property
    def n_states(self) -> int:
        return int(self.T.shape[1])

    @property
    def n_actions(self) -> int:
        return int(self.T.shape[0])

    @property
    def n_observations(self) -> int:
        return int(self.O.shape[2])

    def action_index(self, action: int | str) -> int:
        """Index of an action given by index or name; ``ValueError`` naming it otherwise."""
        return _index("action", action, self.action_names)

    def observation_index(self, observation: int | str) -> int:
        """Index of an observation given by index or name."""
        return _index("observation", observation, self.observation_names)

    def state_index(self, state: int | str) -> int:
        """Index of a state given by index or name."""
        return _index("state", state, self.state_names)


def _index(kind: str, key: int | str, names: tuple[str, ...]) -> int:
    if isinstance(key, str):
        try:
            return names.index(key)
        except ValueError:
            raise ValueError(f"unknown {kind} {key!r}; known: {list(names)}") from None
    i = int(key)
    if not 0 <= i < len(names):
        raise ValueError(f"{kind} index {key!r} out of range [0, {len(names)})")
    return i


def check_belief(model: DiscretePOMDP, b: ArrayLike, name: str = "belief") -> FloatArray:
    """``b`` as a float vector of length S, non-negative, summing to 1 within ``SUM_TOL``."""
    v = np.asarray(b, dtype=float)
    if v.shape != (model.n_states,):
        raise ValueError(f"{name} must have shape ({model.n_states},), got {v.shape}")
    if not np.all(np.isfinite(v)) or np.any(v < 0.0) or abs(v.sum() - 1.0) > SUM_TOL:
        raise ValueError(f"{name} = {v.tolist()} is not a probability vector")
    return v


def belief_update(
    model: DiscretePOMDP, b: ArrayLike, a: int | str, o: int | str
) -> tuple[FloatArray, float]:
    """Bayes filter: ``b'(s') = O[a,s',o] sum_s T[a,s,s'] b(s) / p(o|b,a)``.

    Returns ``(b', p(o|b,a))`` with ``p(o|b,a) = sum_s' O[a,s',o] sum_s T[a,s,s'] b(s)``
    (Kaelbling, Littman & Cassandra 1998, eq. for the state estimator). An observation of
    probability zero under ``b`` raises ``ValueError``.
    """
    v = check_belief(model, b)
    ai = model.action_index(a)
    oi = model.observation_index(o)
    joint = (v @ model.T[ai]) * model.O[ai, :, oi]
    p = float(joint.sum())
    if p <= 0.0:
        raise ValueError(
            f"observation {model.observation_names[oi]!r} has probability 0 after action "
            f"{model.action_names[ai]!r} from belief {v.tolist()}"
        )
    return joint / p, p


def tiger(discount: float = 0.95) -> DiscretePOMDP:
    """The Tiger problem (Kaelbling, Littman & Cassandra 1998).

    Listening costs 1 and hears the tiger's side correctly with probability 0.85; opening the
    tiger's door costs 100, the other door pays 10; opening a door resets the tiger uniformly
    (and its observation is uninformative).
    """
    listen, open_left, open_right = 0, 1, 2
    t = np.empty((3, 2, 2))
    t[listen] = np.eye(2)
    t[open_left] = t[open_right] = 0.5
    o = np.empty((3, 2, 2))
    o[listen] = [[0.85, 0.15], [0.15, 0.85]]
    o[open_left] = o[open_right] = 0.5
    # States: tiger-left, tiger-right.
    r = np.array([[-1.0, -100.0, 10.0], [-1.0, 10.0, -100.0]])
    return DiscretePOMDP(
        T=t, O=o, R=r, discount=discount,
        state_names=("tiger-left", "tiger-right"),
        action_names=("listen", "open-left", "open-right"),
        observation_names=("hear-left", "hear-right"),
    )
