"""Point-based value iteration (Pineau, Gordon & Thrun 2003) and exact value iteration.

A value function is a set of alpha vectors, ``V(b) = max_n alpha_n . b``, each tagged with the
action of its first step. The point-based backup at belief ``b`` (Pineau 2003, eq. 10-12) is

    G[a,o,n,s] = sum_s' T[a,s,s'] O[a,s',o] alpha_n(s')
    alpha_{a,b} = R[:,a] + gamma * sum_o G[a,o, argmax_n G[a,o,n,:].b, :]
    backup(b)   = alpha_{a*,b},  a* = argmax_a alpha_{a,b} . b

with the reward counted once per backup (not once per observation). Exact value iteration
(``exact_value_iteration``) enumerates the same cross sums and prunes dominated vectors with
linear programs (Monahan 1982; Lark's filter, White 1991), for ground truth on small problems.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linprog

from policies.planning.discrete_pomdp import DiscretePOMDP, FloatArray

IntArray = NDArray[np.int64]
Progress = Callable[[int, float], None]

#: Elements of the (actions x observations x alphas x beliefs) score block held at once
#: (about 32 MB of float64): bounds memory whatever the model size.
_CHUNK_ELEMENTS = 4_000_000
#: An expanded belief closer than this (L1) to the set adds nothing worth a backup.
_NEW_POINT_L1 = 1e-6
#: LP margin below which a vector counts as dominated: above HiGHS' 1e-7 feasibility noise
#: relative to unit-scale values; a vector useful by less changes values by less.
_PRUNE_TOL = 1e-7


@dataclass(frozen=True, slots=True)
class AlphaPolicy:
    """``alphas (N, S)`` with first actions ``actions (N,)``; ``beliefs (M, S)`` are the points
    a point-based solver backed up (empty for exact value iteration)."""

    alphas: FloatArray
    actions: IntArray
    n_actions: int
    beliefs: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))

    def __post_init__(self) -> None:
        al = np.array(self.alphas, dtype=float)
        ac = np.array(self.actions, dtype=np.int64)
        if al.ndim != 2 or al.shape[0] == 0 or ac.shape != (al.shape[0],):
            raise ValueError(f"alphas (N>0, S) and actions (N,) needed, got {al.shape}, "
                             f"{ac.shape}")
        if np.any(ac < 0) or np.any(ac >= self.n_actions):
            raise ValueError(f"actions must lie in [0, {self.n_actions}), got {ac.tolist()}")
        be = np.array(self.beliefs, dtype=float).reshape(-1, al.shape[1])
        for name, arr in (("alphas", al), ("actions", ac), ("beliefs", be)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def value(self, b: ArrayLike) -> float:
        """``V(b) = max_n alpha_n . b`` for one belief ``(S,)``."""
        return float(np.max(self.alphas @ np.asarray(b, dtype=float)))

    def values(self, beliefs: ArrayLike) -> FloatArray:
        """``V`` at each row of ``beliefs (M, S)``."""
        return np.max(np.asarray(beliefs, dtype=float) @ self.alphas.T, axis=1)

    def action(self, b: ArrayLike) -> int:
        """First action of the alpha vector maximal at ``b``."""
        return int(self.actions[int(np.argmax(self.alphas @ np.asarray(b, dtype=float)))])

    def action_values(self, b: ArrayLike) -> FloatArray:
        """Best alpha value per action at ``b`` (``-inf`` for actions owning no alpha): the
        ranking of the paper's Algorithm 1 (top-N distinct actions)."""
        vals = self.alphas @ np.asarray(b, dtype=float)
        out = np.full(self.n_actions, -np.inf)
        np.maximum.at(out, self.actions, vals)
        return out


def lookahead_q(model: DiscretePOMDP, policy: AlphaPolicy, b: ArrayLike) -> FloatArray:
    """One-step lookahead ``Q(b,a) = R(b,a) + gamma sum_o p(o|b,a) V(b_{a,o})`` for every
    action, ``V`` from ``policy`` (Pineau 2003, eq. 3): unlike ``action_values`` it ranks
    actions that own no alpha vector (most question choices of a factored action space)."""
    v = np.asarray(b, dtype=float)
    joint = (v @ model.T)[:, :, None] * model.O  # (A, S', O): p(s', o | b, a)
    # p(o|b,a) V(b_ao) = max_n sum_s' joint[a,s',o] alpha_n(s'): no normalisation needed.
    # As a batched matmul (a, o, s') @ (s', n): ten times faster than the equivalent einsum.
    future = (np.swapaxes(joint, 1, 2) @ policy.alphas.T).max(axis=2).sum(axis=1)
    return v @ model.R + model.discount * future


def blind_lower_bound(model: DiscretePOMDP) -> AlphaPolicy:
    """One constant alpha ``max_a min_s R[s,a] / (1 - gamma)``: the worst-case return of
    repeating the best fixed action forever (>= the cruder ``min R / (1 - gamma)``), a lower
    bound on ``V*`` everywhere (Hauskrecht 2000)."""
    worst = model.R.min(axis=0)
    a = int(np.argmax(worst))
    alpha = np.full((1, model.n_states), worst[a] / (1.0 - model.discount))
    return AlphaPolicy(alpha, np.array([a]), model.n_actions)


def blind_policy_bound(model: DiscretePOMDP) -> AlphaPolicy:
    """One alpha per action, ``alpha_a = (I - gamma T_a)^-1 R_a``: the value of repeating ``a``
    forever (Hauskrecht 2000, the blind policy method). Each is a lower bound on ``V*``, so
    their upper surface is one too, and much tighter than :func:`blind_lower_bound` when some
    repeated action ends the problem (a cop that keeps searching one room)."""
    n = model.n_states
    eye = np.eye(n)
    alphas = np.stack([np.linalg.solve(eye - model.discount * model.T[a], model.R[:, a])
                       for a in range(model.n_actions)])
    vecs, first = np.unique(alphas, axis=0, return_index=True)
    return AlphaPolicy(vecs, np.arange(model.n_actions)[first], model.n_actions)


def _projections(model: DiscretePOMDP, alphas: FloatArray) -> FloatArray:
    """``G[a,o,n,s] = sum_s' T[a,s,s'] O[a,s',o] alpha_n(s')``."""
    return np.einsum("ast,ato,nt->aons", model.T, model.O, alphas, optimize=True)


def point_backup(
    model: DiscretePOMDP, beliefs: FloatArray, policy: AlphaPolicy, *, keep_improving: bool = True
) -> AlphaPolicy:
    """One PBVI backup of ``policy`` at every belief of ``beliefs (M, S)`` (module docstring).

    With ``keep_improving`` a point whose backed-up value is below its current value keeps its
    current best alpha (Spaan & Vlassis 2005, Perseus), so values on the set never decrease.
    Identical vectors are stored once.
    """
    g = _projections(model, policy.alphas)  # (A, O, N, S)
    n_a, n_o, n_al, _ = g.shape
    m = len(beliefs)
    chunk = max(1, _CHUNK_ELEMENTS // max(1, n_o * n_al * m))
    summed = np.empty((n_a, m, model.n_states))
    o_idx = np.arange(n_o)[None, :, None]
    for lo in range(0, n_a, chunk):
        gc = g[lo:lo + chunk]
        # Batched BLAS products (M, S) @ (S, N) with the alpha axis last, so the argmax runs
        # over contiguous memory (einsum over a strided axis was ten times slower).
        best = np.argmax(beliefs @ gc.transpose(0, 1, 3, 2), axis=3)  # (a, O, M)
        a_idx = np.arange(len(gc))[:, None, None]
        summed[lo:lo + chunk] = gc[a_idx, o_idx, best].sum(axis=1)  # (a, M, S)
    cand = model.R.T[:, None, :] + model.discount * summed  # (A, M, S)
    vals = np.einsum("ams,ms->am", cand, beliefs)
    best_a = np.argmax(vals, axis=0)
    alphas = cand[best_a, np.arange(m)]
    actions = best_a.astype(np.int64)
    if keep_improving:
        old = beliefs @ policy.alphas.T  # (M, N)
        worse = old.max(axis=1) > vals[best_a, np.arange(m)]
        keep = np.argmax(old[worse], axis=1)
        alphas[worse] = policy.alphas[keep]
        actions[worse] = policy.actions[keep]
    rows, first = np.unique(np.column_stack([alphas, actions]), axis=0, return_index=True)
    del rows
    return AlphaPolicy(alphas[first], actions[first], model.n_actions, beliefs)


def expand_beliefs(
    model: DiscretePOMDP, beliefs: FloatArray, max_size: int, rng: np.random.Generator
) -> FloatArray:
    """Stochastic simulation with explorative action (Pineau 2003, sec. 3.2, SSEA).

    For each ``b`` in the set and each action ``a``: draw ``s ~ b``, ``s' ~ T[a,s,:]``,
    ``o ~ O[a,s',:]`` and form ``b_a = tau(b, a, o)``; add the ``b_a`` farthest (L1) from the
    set, if it is new. The set at most doubles and never exceeds ``max_size``.
    """
    n_a, n_s = model.n_actions, model.n_states
    pts = list(beliefs)
    ar = np.arange(n_a)
    for b in beliefs:
        if len(pts) >= max_size:
            break
        s = rng.choice(n_s, size=n_a, p=b)
        sp = _draw(np.cumsum(model.T[ar, s], axis=1), rng)
        o = _draw(np.cumsum(model.O[ar, sp], axis=1), rng)
        joint = np.einsum("s,ast->at", b, model.T) * model.O[ar, :, o]
        cands = joint / joint.sum(axis=1, keepdims=True)
        dist = np.abs(cands[:, None, :] - np.asarray(pts)[None]).sum(axis=2).min(axis=1)
        k = int(np.argmax(dist))
        if dist[k] > _NEW_POINT_L1:
            pts.append(cands[k])
    return np.asarray(pts)


def _draw(cdf: FloatArray, rng: np.random.Generator) -> IntArray:
    """One index per row of the cumulative distributions ``cdf (K, n)``."""
    u = rng.random(len(cdf))
    return np.minimum((cdf <= u[:, None]).sum(axis=1), cdf.shape[1] - 1)


def default_beliefs(model: DiscretePOMDP) -> FloatArray:
    """Uniform belief plus the simplex corners (every state known): cheap, always relevant."""
    n = model.n_states
    return np.vstack([np.full(n, 1.0 / n), np.eye(n)])


def solve_pbvi(
    model: DiscretePOMDP,
    *,
    n_beliefs: int,
    max_iterations: int,
    tol: float,
    rng: np.random.Generator,
    progress: Progress | None = None,
    initial_beliefs: ArrayLike | None = None,
    expand_every: int = 10,
    initial_policy: AlphaPolicy | None = None,
) -> AlphaPolicy:
    """PBVI from the blind lower bound (or from ``initial_policy``, which must be a lower
    bound on ``V*`` for the values to stay one, e.g. :func:`blind_policy_bound`).

    Backs up on the belief set each iteration; expands it (``expand_beliefs``) once the values
    settle (max change ``< tol``) or every ``expand_every`` iterations, until it holds
    ``n_beliefs`` points or stops growing. Stops when the set is full and the largest value
    change on it is below ``tol``, or after ``max_iterations``. ``progress(iteration,
    max_change)`` is called after each backup.
    """
    if n_beliefs < 1 or max_iterations < 1 or expand_every < 1:
        raise ValueError(f"n_beliefs={n_beliefs}, max_iterations={max_iterations}, "
                         f"expand_every={expand_every} must all be >= 1")
    if not tol >= 0.0:
        raise ValueError(f"tol = {tol!r} must be >= 0")
    b = default_beliefs(model) if initial_beliefs is None else np.asarray(initial_beliefs, float)
    if b.ndim != 2 or b.shape[1] != model.n_states:
        raise ValueError(f"initial_beliefs must be (M, {model.n_states}), got {b.shape}")
    b = b[:n_beliefs]
    policy = blind_lower_bound(model) if initial_policy is None else initial_policy
    full = len(b) >= n_beliefs
    since = 0
    for it in range(1, max_iterations + 1):
        old = policy.values(b)
        policy = point_backup(model, b, policy)
        change = float(np.max(np.abs(policy.values(b) - old)))
        if progress is not None:
            progress(it, change)
        since += 1
        if full and change < tol:
            break
        if not full and (change < tol or since >= expand_every):
            grown = expand_beliefs(model, b, n_beliefs, rng)
            full = len(grown) >= n_beliefs or len(grown) == len(b)
            b, since = grown, 0
    return AlphaPolicy(policy.alphas, policy.actions, model.n_actions, b)


# ---- exact value iteration (ground truth for small problems) -------------------------------


def _witness(alpha: FloatArray, others: FloatArray) -> tuple[float, FloatArray]:
    """LP ``max_{b in simplex} min_w (alpha - w).b``: the margin and the belief achieving it."""
    n = len(alpha)
    a_ub = np.hstack([-(alpha[None, :] - others), np.ones((len(others), 1))])
    res = linprog(
        c=np.r_[np.zeros(n), -1.0], A_ub=a_ub, b_ub=np.zeros(len(others)),
        A_eq=np.r_[np.ones(n), 0.0][None, :], b_eq=[1.0],
        bounds=[(0.0, None)] * n + [(None, None)], method="highs",
    )
    if res.status != 0:
        raise RuntimeError(f"witness LP failed: {res.message}")
    return float(-res.fun), np.asarray(res.x[:n])


def _best_at(vecs: FloatArray, b: FloatArray) -> int:
    """Index of the vector maximal at ``b``, ties broken lexicographically (Littman 1996) so
    the chosen vector is part of the parsimonious set."""
    v = vecs @ b
    ties = np.flatnonzero(v >= v.max() - 1e-12)
    return int(ties[np.lexsort(vecs[ties].T[::-1])[-1]])


def prune(vecs: FloatArray, labels: IntArray) -> tuple[FloatArray, IntArray]:
    """Parsimonious subset of ``vecs (K, S)``: pointwise-dominated vectors dropped, then Lark's
    filter (White 1991): each remaining vector either has an LP witness belief where it beats
    the kept set, or is dominated by the upper surface."""
    vecs, idx = np.unique(vecs, axis=0, return_index=True)
    labels = labels[idx]
    ge = np.all(vecs[:, None, :] >= vecs[None, :, :], axis=2)  # ge[i, j]: i >= j everywhere
    keep = ~np.any(ge.T & ~np.eye(len(vecs), dtype=bool), axis=1)
    vecs, labels = vecs[keep], labels[keep]
    n = vecs.shape[1]
    probes = np.vstack([np.eye(n), np.full(n, 1.0 / n)])
    kept = sorted({_best_at(vecs, p) for p in probes})
    todo = [i for i in range(len(vecs)) if i not in kept]
    while todo:
        i = todo.pop()
        margin, b = _witness(vecs[i], vecs[kept])
        if margin > _PRUNE_TOL:
            rest = [*todo, i]
            j = rest[_best_at(vecs[rest], b)]
            kept.append(j)
            if j != i:
                todo = [k for k in rest if k != j]
    return vecs[kept], labels[kept]


def _exact_backup(model: DiscretePOMDP, policy: AlphaPolicy) -> AlphaPolicy:
    """``V' = prune(U_a (R_a + gamma (+)_o G_{a,o}))`` with incremental pruning of the cross
    sums (Cassandra, Littman & Zhang 1997)."""
    g = model.discount * _projections(model, policy.alphas)
    out, acts = [], []
    for a in range(model.n_actions):
        acc, _ = prune(g[a, 0], np.zeros(len(g[a, 0]), np.int64))
        for o in range(1, model.n_observations):
            nxt, _ = prune(g[a, o], np.zeros(len(g[a, o]), np.int64))
            cross = (acc[:, None, :] + nxt[None, :, :]).reshape(-1, model.n_states)
            acc, _ = prune(cross, np.zeros(len(cross), np.int64))
        out.append(acc + model.R[:, a])
        acts.append(np.full(len(acc), a, np.int64))
    vecs, labels = prune(np.vstack(out), np.concatenate(acts))
    return AlphaPolicy(vecs, labels, model.n_actions)


def sup_distance(p: AlphaPolicy, q: AlphaPolicy) -> float:
    """``max_b |V_p(b) - V_q(b)|`` over the simplex, exactly: the largest LP witness margin of
    any vector of one set against the other set, both ways."""
    d = max(_witness(a, q.alphas)[0] for a in p.alphas)
    e = max(_witness(a, p.alphas)[0] for a in q.alphas)
    return max(d, e, 0.0)


def exact_value_iteration(
    model: DiscretePOMDP,
    *,
    horizon: int | None = None,
    tol: float | None = None,
    max_iterations: int = 1000,
    progress: Progress | None = None,
) -> AlphaPolicy:
    """Exact value iteration on alpha vectors.

    ``horizon=H``: the optimal H-step value (H backups of ``V_0 = 0``). ``tol``: iterate from
    the blind lower bound until ``sup_b |V_n - V_{n-1}| < tol``; then ``0 <= V* - V_n <=
    gamma tol / (1 - gamma)`` (Puterman 1994, thm 6.3.1, with a monotone lower-bound start).
    """
    if (horizon is None) == (tol is None):
        raise ValueError("give exactly one of horizon or tol")
    if horizon is not None:
        if horizon < 1:
            raise ValueError(f"horizon = {horizon} must be >= 1")
        policy = AlphaPolicy(np.zeros((1, model.n_states)), np.zeros(1, np.int64),
                             model.n_actions)
        for it in range(1, horizon + 1):
            policy = _exact_backup(model, policy)
            if progress is not None:
                progress(it, float("nan"))
        return policy
    assert tol is not None
    if not tol > 0.0:
        raise ValueError(f"tol = {tol!r} must be > 0")
    policy = blind_lower_bound(model)
    for it in range(1, max_iterations + 1):
        new = _exact_backup(model, policy)
        # From a lower bound the iterates increase (H is monotone and H V_0 >= V_0), so the sup
        # distance is the largest margin of a new vector over the old surface: one LP each.
        change = max(max(_witness(a, policy.alphas)[0] for a in new.alphas), 0.0)
        policy = new
        if progress is not None:
            progress(it, change)
        if change < tol:
            break
    return policy
