"""Point-based VB-POMDP value iteration (Perseus) with Gaussian-mixture alpha functions.

Sources: J. Porta, N. Vlassis, M. Spaan, P. Poupart (2006), "Point-based value iteration for
continuous POMDPs" (GM alphas, closed-form backups); L. Burks, N. Ahmed (2017), "Optimal
continuous state POMDP planning with semantic observations" (VB for softmax observations);
M. Spaan, N. Vlassis (2005), "Perseus" (randomised point-based backups).

Backup (docs/equations.md, "Room-level VB-POMDP"). For an alpha ``alpha(s')`` and an
observation with likelihood ``P(o|s')``,

    alpha_{a,o}(s) = integral p(s'|s,a) P(o|s') alpha(s') ds',

each mixand ``w_k N(mu_k, S_k)`` times a softmax class probability becomes ``w_k z_k
N(mu_hat_k, S_hat_k)`` by the fusion core's corrected VB (``policies.belief.vb_mixture.
corrected_update``: full-KL VB then importance-sampling correction of the evidence and
moments), and the dynamics ``N(s'; A s + delta_a, Q)`` map it to
``(w_k z_k / |det A|) N(s; A^-1 (mu_hat_k - delta_a), A^-1 (S_hat_k + Q) A^-T)``.

The four observations are built from four PIECES per alpha, with ``D = p_d P(in view)`` and
``Y = e + c Q_q`` (``c = 1 - 2e``, ``Q_q = P(inside region q)``):

    (det, yes)  = e aD + c aDQ               (det, no)  = (1-e) aD - c aDQ
    (none, yes) = e a + c aQ - e aD - c aDQ  (none, no) = (1-e)(a - aD) - c aQ + c aDQ

using ``1 - D`` and ``1 - Y`` exactly (which is why alphas have negative weights). Only the
"inside" class of each softmax is ever fused, so a piece has as many mixands as its alpha, and
the pieces do not depend on the move: fusion work per alpha is ``K (1 + 2 n_questions)`` VB
rows, shared by all moves. The viewcone enters every backup.

Values ``<alpha_{a,o}, b>`` are inner products of the pieces with the belief predicted
through the move (the same number, by the Gaussian product rule), cached per alpha since the
belief set is fixed during a solve.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from policies.belief.softmax import Softmax
from policies.belief.vb_mixture import corrected_update
from policies.mixtures.gaussian import FloatArray, GaussianMixture
from policies.mixtures.signed import SignedMixture, concatenate_signed, log_overlaps
from policies.planning.room_policy import AlphaFunction, RoomPolicy
from policies.planning.room_pomdp import STATE_DIM, RoomPOMDP, params_record

__all__ = [
    "SOLVER",
    "Backup",
    "SolveProgress",
    "backup_alpha",
    "backup_beliefs",
    "observation_alpha",
    "sample_beliefs",
    "solve_room",
]

IntArray = NDArray[np.intp]
#: Which solver made a policy (a label: policy files are keyed by a digest of the code).
SOLVER = "vbpomdp-perseus"
OBSERVATIONS = (("det", "yes"), ("det", "no"), ("none", "yes"), ("none", "no"))
# Pieces below this fraction of their alpha's total |weight| are dropped (mixands that the
# observation region does not reach: their contribution to any value is below 1e-6 relative).
_PIECE_PRUNE = 1e-6
# Before Runnalls reduction, mixands below 1e-3 of the alpha's total |weight| (both signs
# together) are dropped (SignedMixture.pruned): on kitchen backups (~200 mixands) this halved
# the reduction time and did not change its error (which the cap dominates).
_REDUCE_PRUNE = 1e-3


def _coefficients(e: float) -> FloatArray:
    """Rows: observations; columns: pieces (a, aD, aQ, aDQ). See the module docstring."""
    c = 1.0 - 2.0 * e
    return np.array(
        [[0.0, e, 0.0, c], [0.0, 1 - e, 0.0, -c], [e, -e, c, -c], [1 - e, -(1 - e), -c, c]]
    )


@dataclass(frozen=True, slots=True)
class SolveProgress:
    """Reported after each Perseus iteration."""

    iteration: int
    max_iterations: int
    n_alphas: int
    max_value_change: float
    values: FloatArray  # V_n(b) on the belief set, (B,)


class _Pieces:
    """The pieces ``[a, aD, aQ_0.., aDQ_0..]`` of one alpha (in ``s'`` space), and their
    inner products with the predicted belief set ``I (moves, pieces, beliefs)``."""

    def __init__(self, model: RoomPOMDP, alpha: SignedMixture) -> None:
        mass = float(np.abs(alpha.weights).sum()) or 1.0
        a_d = _fuse(alpha, model.viewcone_model, model.detect_prob)
        pieces = [alpha, a_d]
        for source in (alpha, a_d):
            for qm in model.question_models:
                pieces.append(source.scaled(0.5) if qm is None else _fuse(source, qm, 1.0))
        self.list = [_prune_abs(p, _PIECE_PRUNE * mass) for p in pieces]
        self.inner: FloatArray | None = None


def _fuse(alpha: SignedMixture, model: Softmax, scale: float) -> SignedMixture:
    """``scale * alpha(s) P(inside | s)``: each mixand fused by corrected VB (signs kept)."""
    if alpha.size == 0:
        return alpha
    log_z, mu, cov = corrected_update(alpha.means, alpha.covs, model, 0)
    return SignedMixture(scale * alpha.weights * np.exp(log_z), mu, cov)


def _prune_abs(alpha: SignedMixture, cut: float) -> SignedMixture:
    keep = np.abs(alpha.weights) >= cut
    return SignedMixture(alpha.weights[keep], alpha.means[keep], alpha.covs[keep])


class _BeliefSet:
    """Beliefs stacked (mixand-level arrays) and predicted once for every move."""

    def __init__(self, model: RoomPOMDP, beliefs: list[GaussianMixture]) -> None:
        a = model.params.transition_matrix
        self.n = len(beliefs)
        self.means = np.concatenate([b.means for b in beliefs])
        self.covs = np.concatenate([b.covs for b in beliefs])
        self.w = np.concatenate([b.normalized().weights for b in beliefs])
        self.owner = np.repeat(np.arange(self.n), [b.size for b in beliefs])
        # Prediction N(A m + delta, A P A^T + Q): the covariance is shared by all moves.
        self.pred_means = self.means @ a.T
        self.pred_covs = np.einsum("ij,kjl,ml->kim", a, self.covs, a) + model.params.process_cov
        self.shifts = np.stack([model.move_offset(m) for m in model.moves])

    def values(self, alpha: SignedMixture) -> FloatArray:
        """``<alpha, b>`` for every belief (no prediction): ``(n,)``."""
        if alpha.size == 0:
            return np.zeros(self.n)
        lo = log_overlaps(alpha.means, alpha.covs, self.means, self.covs)[0]
        per = alpha.weights @ np.exp(lo) * self.w
        return np.asarray(np.bincount(self.owner, weights=per, minlength=self.n), dtype=float)

    def predicted_inner(self, pieces: list[SignedMixture]) -> FloatArray:
        """``<piece_p, predict_m(b)>``: ``(moves, pieces, beliefs)``."""
        stack = concatenate_signed(pieces, STATE_DIM)
        n_m = self.shifts.shape[0]
        out = np.zeros((n_m, len(pieces), self.n))
        if stack.size == 0:
            return out
        lo = log_overlaps(stack.means, stack.covs, self.pred_means, self.pred_covs, self.shifts)
        per = np.exp(lo) * self.w  # (M, K, mixands of beliefs)
        per_b = np.zeros((n_m, stack.size, self.n))
        for m in range(n_m):
            per_b[m] = np.add.reduceat(per[m], _starts(self.owner), axis=1)
        owner = np.repeat(np.arange(len(pieces)), [p.size for p in pieces])
        weighted = per_b * stack.weights[None, :, None]
        for p in np.unique(owner):
            out[:, p] = weighted[:, owner == p].sum(axis=1)
        return out


def _starts(owner: IntArray) -> IntArray:
    """First index of each run of equal owners (for ``np.add.reduceat``)."""
    return np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])


@dataclass(frozen=True, slots=True)
class Backup:
    """The best backup of every belief: action indices, chosen alphas per observation, value."""

    move: IntArray  # (B,) move index
    question: IntArray  # (B,) question index
    chosen: IntArray  # (B, 4) alpha index per observation
    value: FloatArray  # (B,) backed-up value R + gamma sum_o max_j <alpha_{a,o}^j, b>


def backup_beliefs(model: RoomPOMDP, inner: FloatArray, reward: FloatArray) -> Backup:
    """Vectorised point-based backup for all beliefs.

    ``inner (J, M, P, B)`` are the pieces' predicted inner products of ``J`` alphas,
    ``reward (M, B)`` is ``<R_m, b>``. For each move ``m``, question ``q`` and observation
    ``o``: ``v_o^j = sum_p C[o,p] I[j, m, p(q), b]``; the backup value is
    ``R_m(b) + gamma sum_o max_j v_o^j`` and the best ``(m, q)`` is kept.
    """
    n_q = len(model.questions)
    coef = _coefficients(model.human_error)
    a, a_d = inner[:, :, 0:1], inner[:, :, 1:2]  # (J,M,1,B)
    a_q, a_dq = inner[:, :, 2 : 2 + n_q], inner[:, :, 2 + n_q :]  # (J,M,Q,B)
    vals = np.stack([c[0] * a + c[1] * a_d + c[2] * a_q + c[3] * a_dq for c in coef])  # (O,J,M,Q,B)
    best_j = np.argmax(vals, axis=1)  # (O,M,Q,B)
    future = np.take_along_axis(vals, best_j[:, None], axis=1)[:, 0].sum(axis=0)  # (M,Q,B)
    total = reward[:, None, :] + model.params.discount * future
    flat = total.reshape(-1, total.shape[-1])
    idx = np.argmax(flat, axis=0)
    m_idx, q_idx = np.divmod(idx, n_q)
    cols = np.arange(flat.shape[1])
    chosen = best_j[:, m_idx, q_idx, cols].T  # (B, O)
    return Backup(m_idx, q_idx, chosen, flat[idx, cols])


def observation_alpha(
    model: RoomPOMDP, pieces: list[SignedMixture], move: int, question: int, obs: int
) -> SignedMixture:
    """``alpha_{a,o}(s)`` of one alpha for action (move, question) and observation ``obs``
    (index into ``OBSERVATIONS``), pushed back through the dynamics."""
    coef = _coefficients(model.human_error)[obs]
    n_q = len(model.questions)
    parts = [pieces[0].scaled(coef[0]), pieces[1].scaled(coef[1]),
             pieces[2 + question].scaled(coef[2]), pieces[2 + n_q + question].scaled(coef[3])]
    return _pushback(model, concatenate_signed(parts, STATE_DIM), move)


def _pushback(model: RoomPOMDP, alpha: SignedMixture, move: int) -> SignedMixture:
    """``integral N(s'; A s + delta, Q) N(s'; mu, S) ds'
    = |det A|^-1 N(s; A^-1 (mu - delta), A^-1 (S + Q) A^-T)``."""
    a = model.params.transition_matrix
    a_inv = np.linalg.inv(a)
    delta = model.move_offset(model.moves[move])
    means = (alpha.means - delta) @ a_inv.T
    covs = np.einsum("ij,kjl,ml->kim", a_inv, alpha.covs + model.params.process_cov, a_inv)
    covs = 0.5 * (covs + covs.transpose(0, 2, 1))  # exact symmetry for the Cholesky kernels
    return SignedMixture(alpha.weights / abs(np.linalg.det(a)), means, covs)


def backup_alpha(
    model: RoomPOMDP, pieces_of: list[list[SignedMixture]], move: int, question: int,
    chosen: IntArray,
) -> SignedMixture:
    """Unreduced ``R_m + gamma sum_o alpha^{j_o}_{a,o}``; equal pieces of one alpha chosen
    for several observations are merged by summing coefficients (they cancel exactly when
    one alpha is chosen for all four observations)."""
    coef = _coefficients(model.human_error)
    n_q = len(model.questions)
    acc: dict[tuple[int, int], float] = {}
    for o, j in enumerate(int(c) for c in chosen):
        for slot, p in enumerate((0, 1, 2 + question, 2 + n_q + question)):
            acc[(j, p)] = acc.get((j, p), 0.0) + float(coef[o, slot])
    parts = [pieces_of[j][p].scaled(c) for (j, p), c in acc.items() if abs(c) > 1e-12]
    future = _pushback(model, concatenate_signed(parts, STATE_DIM), move)
    return concatenate_signed(
        [model.rewards[move], future.scaled(model.params.discount)], STATE_DIM
    )


def sample_beliefs(model: RoomPOMDP, n: int, rng: np.random.Generator) -> list[GaussianMixture]:
    """Belief points: cop known to ~0.1 m, robber a 1-2 mixand GM, means uniform in the room,
    per-axis variances log-uniform in [0.03, 1] m^2 (from a near-fix to the room's width)."""
    min_x, min_y, max_x, max_y = model.bounds
    out = []
    for _ in range(n):
        k = int(rng.integers(1, 3))
        cop = rng.uniform([min_x, min_y], [max_x, max_y])
        rob = rng.uniform([min_x, min_y], [max_x, max_y], size=(k, 2))
        var = np.exp(rng.uniform(np.log(0.03), np.log(1.0), size=(k, 2)))
        means = np.column_stack([np.repeat(cop[None], k, axis=0), rob])
        covs = np.zeros((k, 4, 4))
        covs[:, 0, 0] = covs[:, 1, 1] = 0.01
        covs[:, 2, 2], covs[:, 3, 3] = var[:, 0], var[:, 1]
        out.append(GaussianMixture(np.full(k, -np.log(k)), means, covs))
    return out


def solve_room(
    model: RoomPOMDP,
    *,
    n_beliefs: int = 80,
    max_iterations: int = 30,
    tol: float = 0.05,
    rng: np.random.Generator,
    progress: Callable[[SolveProgress], None] | None = None,
    beliefs: list[GaussianMixture] | None = None,
) -> RoomPolicy:
    """Perseus on sampled beliefs; stops when ``max_b |V_n(b) - V_{n-1}(b)| < tol``.

    Starts from the zero alpha (a lower bound: rewards are non-negative). Each iteration
    backs up randomly chosen beliefs not yet improved, keeping a belief's old best alpha when
    the (reduced) new one does not improve it, so ``V_n(b) >= V_{n-1}(b)`` at every belief.
    """
    if n_beliefs < 1 or max_iterations < 1 or not tol > 0:
        raise ValueError(
            f"need n_beliefs >= 1, max_iterations >= 1, tol > 0; got {n_beliefs}, "
            f"{max_iterations}, {tol}"
        )
    pts = beliefs if beliefs is not None else sample_beliefs(model, n_beliefs, rng)
    bset = _BeliefSet(model, pts)
    reward = np.stack([bset.values(r) for r in model.rewards])  # (M, B)
    cap = model.params.max_mixands_per_alpha
    zero = AlphaFunction(SignedMixture.zero(STATE_DIM), model.actions[0])
    gamma: list[AlphaFunction] = [zero]
    cache: dict[int, tuple[_Pieces, FloatArray]] = {}

    def entry(alpha: AlphaFunction) -> tuple[_Pieces, FloatArray]:
        key = id(alpha)
        if key not in cache:
            pieces = _Pieces(model, alpha.mixture)
            pieces.inner = bset.predicted_inner(pieces.list)
            cache[key] = (pieces, bset.values(alpha.mixture))
        return cache[key]

    history: list[FloatArray] = []
    change = np.inf
    it = 0
    for it in range(1, max_iterations + 1):
        entries = [entry(a) for a in gamma]
        values = np.stack([e[1] for e in entries])  # (J, B)
        v_old = values.max(axis=0)
        inner = np.stack([e[0].inner for e in entries if e[0].inner is not None])
        bk = backup_beliefs(model, inner, reward)
        new: list[AlphaFunction] = []
        v_new = np.full(bset.n, -np.inf)
        while True:
            todo = np.flatnonzero(v_new < v_old)
            if todo.size == 0:
                break
            b = int(rng.choice(todo))
            mix = backup_alpha(model, [e[0].list for e in entries], int(bk.move[b]),
                               int(bk.question[b]), bk.chosen[b]).reduced(cap, _REDUCE_PRUNE)
            cand = AlphaFunction(mix, model.actions[int(bk.move[b]) * len(model.questions)
                                                    + int(bk.question[b])])
            cand_vals = bset.values(mix)
            if cand_vals[b] < v_old[b]:
                j = int(np.argmax(values[:, b]))
                cand, cand_vals = gamma[j], values[j]
            if any(c is cand for c in new):
                v_new[b] = max(v_new[b], v_old[b])  # already kept: b cannot do better
                continue
            new.append(cand)
            cache[id(cand)] = cache.get(id(cand)) or (_Pieces(model, cand.mixture), cand_vals)
            if cache[id(cand)][0].inner is None:
                cache[id(cand)][0].inner = bset.predicted_inner(cache[id(cand)][0].list)
            v_new = np.maximum(v_new, cand_vals)
        live = {id(a) for a in new}
        cache = {k: v for k, v in cache.items() if k in live}
        gamma = new
        change = float(np.max(np.abs(v_new - v_old)))
        history.append(v_new)
        if progress is not None:
            progress(SolveProgress(it, max_iterations, len(gamma), change, v_new.copy()))
        if change < tol:
            break
    gamma = [a for a in gamma if a.mixture.size > 0] or gamma
    info = {
        "iterations": it, "converged": bool(change < tol), "max_value_change": change,
        "n_beliefs": bset.n, "mean_value": float(np.mean(history[-1])) if history else 0.0,
    }
    return RoomPolicy(model.map_name, model.map_digest, model.room,
                      params_record(model.params, model.fusion), SOLVER,
                      tuple(gamma), info)
