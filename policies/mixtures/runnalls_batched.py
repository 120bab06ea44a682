"""Exact batched form of greedy Runnalls reduction, the core of ``reduce_mixture``.

Plain greedy Runnalls (A. R. Runnalls (2007), IEEE Trans. Aerospace and Electronic Systems
43(3); docs/equations.md, "Mixture reduction") merges the globally cheapest pair, one merge at a
time (policies.mixtures.reduction.reduce_greedy_runnalls). :func:`_greedy_batched` makes exactly
the same
merge sequence, so with pruning off ``reduce_mixture`` returns bit-for-bit the reference's
mixture, but commits a run of merges per round: the successive cheapest disjoint pairs
(:class:`_Walk`, driven by lazily repaired per-row minima of the cost matrix,
:class:`_RowMinima`) are accepted up to the first one whose cost is not strictly below every
cost that the run's earlier merges create (:func:`_round`, :class:`_Acceptance`, whose
docstrings give the argument). Ties are broken as in the reference: the pair ``(i, j)``,
``i < j``, first in row-major order of the cost matrix, merged into slot ``i``. Merges and
costs come from policies.mixtures.runnalls_kernels. Internal helpers only (no public API).
"""

from __future__ import annotations

import heapq

import numpy as np
from numpy.typing import NDArray

from policies.mixtures.gaussian import FloatArray
from policies.mixtures.runnalls_kernels import (
    IntArray,
    _cost_matrix,
    _merge_pairs,
    _Mixands,
    _pair_costs,
)


def _greedy_batched(m: _Mixands, target: int) -> _Mixands:
    """Exactly the greedy Runnalls sequence of :func:`reduce_greedy_runnalls`, in batches.

    State: the full cost matrix ``C`` and the per-row minima (:class:`_RowMinima`). Dead rows
    and columns are left stale (writing ``inf`` down a column is a strided write, ~3 us each);
    every row read adds ``dead``, a 0/inf penalty vector (a broadcast add is SIMD-fast; a
    broadcast ``np.where`` was measured 10x slower).

    A round (:func:`_round`) finds a run of merges that greedy would make next, in that order;
    the run is then committed: merged mixands go to the lower slot, their rows and columns are
    written, and the row minima are repaired. Each cost is computed with the same kernel call
    orientation as in the reference (new mixand as the row; the later of two new mixands as the
    row), so the result is bit-identical to :func:`reduce_greedy_runnalls`. The first pair of a
    round is always accepted, so this terminates; a round typically commits tens of merges.
    When half the slots are dead the state is compacted (order-preserving, so ties are still
    broken identically).
    """
    m = m.take(np.arange(m.w.shape[0]))  # own copy (fancy indexing copies): slots are rewritten
    cost = _cost_matrix(m)
    n = m.w.shape[0]
    alive = np.ones(n, dtype=bool)
    dead = np.zeros(n)
    minima = _RowMinima(cost, dead)
    k = n
    chunk = 8
    while k > target:
        if 2 * k <= n and n > 64:
            # Compact: drop dead slots, keeping the slot order (and so the tie-break).
            live = np.flatnonzero(alive)
            cost = cost[live][:, live]
            m = m.take(live)
            n = k
            alive = np.ones(n, dtype=bool)
            dead = np.zeros(n)
            minima.compact(live, cost, dead)
        live = np.flatnonzero(alive)
        # Rows near the front of the queue get exact minima in one vectorised pass.
        minima.prefetch(live, 4 * chunk + 16)
        a, b, vs_live, vs_new, merged = _round(m, cost, live, minima, k - target, chunk)
        n_acc = a.shape[0]
        # Start the next round's walk at about half this run (runs vary by ~2x round to round).
        chunk = max(8, n_acc // 2)

        # Commit the accepted run, in slot order (the repair's tie-break needs it).
        order = np.argsort(np.minimum(a, b))
        a, b, vs_live, vs_new = a[order], b[order], vs_live[order], vs_new[np.ix_(order, order)]
        merged = merged.take(order)
        keep_slot, dead_slot = np.minimum(a, b), np.maximum(a, b)
        m.put(keep_slot, merged)
        alive[dead_slot] = False
        dead[dead_slot] = np.inf
        new_rows = np.full((n_acc, n), np.inf)
        new_rows[:, live] = vs_live
        new_rows[:, keep_slot] = vs_new
        new_rows[:, dead_slot] = np.inf
        cost[keep_slot, :] = new_rows
        cost[:, keep_slot] = new_rows.T
        k -= n_acc
        if k > target:
            minima.repair(new_rows, keep_slot, dead_slot, alive)
    return m.take(np.flatnonzero(alive))


class _RowMinima:
    """Per-row minima of the cost matrix, repaired lazily.

    For a *fresh* row ``x``: ``key[x]`` is its exact minimum, at column ``nn[x]`` (lowest index
    on ties), and ``sb[x]`` is a lower bound of its other entries (the exact second-best right
    after a full scan). For a *stale* row, ``key[x]`` is only a lower bound of its minimum.

    After a commit, each row is repaired from the new columns alone when that is exact (a new
    column beats the bound of everything else); otherwise it turns stale with key
    ``min(sb, best new column)``. A row that pointed at a merged mixand usually has a second
    best far above the current merge costs, so most stale rows are not needed for many rounds
    and are rescanned only if the queue reaches them: full rescans after every round were a
    sixth of the run time.
    """

    def __init__(self, cost: FloatArray, dead: FloatArray) -> None:
        self.cost, self.dead = cost, dead
        n = cost.shape[0]
        self.nn = np.zeros(n, dtype=np.intp)
        self.key = np.zeros(n)
        self.sb = np.zeros(n)
        self.fresh = np.zeros(n, dtype=bool)
        self.scan(np.arange(n))

    def scan(self, rows: IntArray) -> None:
        """Exact minimum, its column and the second-best of ``rows`` (one vectorised pass)."""
        if rows.size == 0:
            return
        vals = self.cost[rows]
        vals += self.dead
        idx = np.arange(rows.size)
        col = np.argmin(vals, axis=1)
        self.nn[rows], self.key[rows] = col, vals[idx, col]
        vals[idx, col] = np.inf
        self.sb[rows] = vals.min(axis=1)
        self.fresh[rows] = True

    def scan_one(self, x: int) -> None:
        """:meth:`scan` for one row, without the array-of-rows overhead."""
        vals = self.cost[x] + self.dead
        col = int(vals.argmin())
        key = vals[col]
        vals[col] = np.inf
        self.nn[x], self.key[x], self.sb[x], self.fresh[x] = col, key, vals.min(), True

    def prefetch(self, live: IntArray, count: int) -> None:
        """Scan the stale rows among the ``count`` live rows with the smallest keys."""
        keys = self.key[live]
        if count < live.size:
            front = live[np.argpartition(keys, count)[:count]]
        else:
            front = live
        self.scan(front[~self.fresh[front]])

    def compact(self, live: IntArray, cost: FloatArray, dead: FloatArray) -> None:
        new_index = np.cumsum(np.isin(np.arange(self.nn.size), live)) - 1
        self.cost, self.dead = cost, dead
        self.nn = new_index[self.nn[live]]  # stale rows may point at dead slots: unused
        self.key, self.sb, self.fresh = self.key[live], self.sb[live], self.fresh[live]

    def repair(
        self,
        new_rows: FloatArray,
        keep_slot: IntArray,
        dead_slot: IntArray,
        alive: NDArray[np.bool_],
    ) -> None:
        """Update after the merged mixands ``keep_slot`` (rows ``new_rows``, slot-sorted)."""
        n_new = keep_slot.size
        # The new rows are exact.
        idx = np.arange(n_new)
        col = np.argmin(new_rows, axis=1)
        key = new_rows[idx, col]
        vals = new_rows.copy()
        vals[idx, col] = np.inf
        self.nn[keep_slot], self.key[keep_slot] = col, key
        self.sb[keep_slot] = vals.min(axis=1)
        self.fresh[keep_slot] = True
        # Best and second-best new column of every row (lowest slot on ties: rows are sorted).
        j1 = np.argmin(new_rows, axis=0)
        cols = np.arange(new_rows.shape[1])
        v1 = new_rows[j1, cols]
        c1 = keep_slot[j1]
        vals = new_rows.copy()
        vals[j1, cols] = np.inf
        v2 = vals.min(axis=0)
        changed = np.zeros(alive.size, dtype=bool)
        changed[keep_slot] = True
        changed[dead_slot] = True
        x = np.flatnonzero(alive & ~changed)
        v1, c1, v2 = v1[x], c1[x], v2[x]
        nn, key, sb, fresh = self.nn[x], self.key[x], self.sb[x], self.fresh[x]
        valid = fresh & ~changed[nn]
        # Fresh row whose minimum survives: a new column wins iff it is smaller (or equal at
        # a lower index); the loser joins the "other entries" bound.
        beat = valid & ((v1 < key) | ((v1 == key) & (c1 < nn)))
        keep = valid & ~beat
        # Stale rows, and fresh rows whose minimum was merged: everything old is >= the bound
        # (sb, resp. the stale key), so a new column strictly below it is the exact minimum.
        bound = np.where(fresh, sb, key)
        won = ~valid & (v1 < bound)
        lost = ~valid & ~won
        new_sb = np.where(beat, np.minimum(np.minimum(sb, key), v2),
                          np.where(keep, np.minimum(sb, v1), np.minimum(bound, v2)))
        self.nn[x] = np.where(beat | won, c1, nn)
        self.key[x] = np.where(beat | won, v1, np.where(lost, np.minimum(bound, v1), key))
        self.sb[x] = new_sb
        self.fresh[x] = fresh & ~lost | won


class _Walk:
    """The successive cheapest disjoint pairs among a round's original mixands.

    Rows are visited by increasing ``(key, index)``: used rows are skipped; a stale row is
    scanned and re-queued with its exact key; ``(x, nn[x])`` is taken if ``nn[x]`` is unused;
    otherwise the row's minimum over the unused columns is recomputed and the row re-queued
    with that key. Keys are lower bounds of each row's true minimum over unused columns (they
    can only grow as columns get used), so each taken pair is the cheapest pair disjoint from
    the earlier ones, and on ties it is the pair ``(i, j)``, ``i < j``, first in row-major
    order (the reference's tie-break). Two merged streams: live rows sorted by key (static
    keys) and a heap of re-keyed rows.
    """

    def __init__(self, cost: FloatArray, live: IntArray, minima: _RowMinima) -> None:
        self.cost, self.minima = cost, minima
        keys = minima.key
        self.order = live[np.argsort(keys[live], kind="stable")].tolist()
        self.keys = keys.tolist()
        self.used = bytearray(cost.shape[0])
        self.penalty = minima.dead.copy()  # 0 / inf per column: dead or used this round
        self.heap: list[tuple[float, int, int]] = []  # (key, row, column of the key)
        self.pos = 0

    def take(self, limit: int) -> tuple[list[int], list[int]]:
        """Up to ``limit`` more pairs (fewer only when no unused pair is left)."""
        order, keys, heap, used = self.order, self.keys, self.heap, self.used
        cost, penalty, minima = self.cost, self.penalty, self.minima
        fresh, nn = minima.fresh, minima.nn
        n_order = len(order)
        pos = self.pos
        first: list[int] = []
        second: list[int] = []
        while len(first) < limit:
            if pos < n_order and not (heap and heap[0][:2] < (keys[order[pos]], order[pos])):
                x = order[pos]
                pos += 1
                if used[x]:
                    continue
                if not fresh[x]:
                    minima.scan_one(x)
                    heapq.heappush(heap, (float(minima.key[x]), x, int(nn[x])))
                    continue
                y = int(nn[x])
            elif heap:
                _, x, y = heapq.heappop(heap)
            else:
                break
            if used[x]:
                continue
            if used[y]:
                row = cost[x] + penalty
                y = int(row.argmin())
                key = float(row[y])
                if key < np.inf:  # else every live partner of x is used: x is done
                    heapq.heappush(heap, (key, x, y))
                continue
            used[x] = used[y] = 1
            penalty[x] = penalty[y] = np.inf
            first.append(x)
            second.append(y)
        self.pos = pos
        return first, second


def _round(
    m: _Mixands,
    cost: FloatArray,
    live: IntArray,
    minima: _RowMinima,
    need: int,
    chunk: int,
) -> tuple[IntArray, IntArray, FloatArray, FloatArray, _Mixands]:
    """The next run of greedy merges: walked pairs ``p_0, p_1, ...`` (:class:`_Walk`), checked.

    After the merges ``m_0 .. m_{i-1}`` of the pairs before ``p_i``, the live pairs not among
    the round's originals are ``(m_j, x)`` for ``x`` an original still unmerged at step ``i``
    (its *death step* ``delta(x) >= i``; ``delta = inf`` if no walked pair uses it) and
    ``(m_j, m_l)`` with ``j, l < i``. Greedy takes ``p_i`` iff ``B(p_i)`` is below all of them:

        B(p_i) < min_{j<i} min( min_{x: delta(x) >= i} B(m_j, x), min_{l<i, l!=j} B(m_j, m_l) ).

    Strict ``<``: on an exact tie the round stops and the next one, with full information,
    breaks the tie as the reference does. Pairs are walked and their ``B(m_j, .)`` rows
    evaluated in growing chunks, and the round ends at the first rejection, so at most one
    chunk of work is thrown away. (Deciding ``p_i`` needs only the pairs before it: a column
    used by a pair walked later has ``delta >= i`` either way.)

    Returns the accepted pairs ``(a, b)``, the merged mixands' costs against the round's live
    slots and against each other (the later mixand as the kernel's row, as in the reference),
    and the merged mixands.
    """
    n_live = live.shape[0]
    cap = min(need, n_live // 2)
    walk = _Walk(cost, live, minima)
    live_m = m.take(live)
    a = np.empty(cap, dtype=np.intp)
    b = np.empty(cap, dtype=np.intp)
    vs_live = np.empty((cap, n_live))
    vs_new = np.empty((cap, cap))  # only the lower triangle [l, j] = B(m_l, m_j), l > j, is set
    merged = _Mixands.empty(cap, m.mu.shape[1])
    check = _Acceptance(live, cap)
    n_try = 0
    with np.errstate(divide="ignore"):
        while True:
            first, second = walk.take(min(chunk, cap - n_try))
            lo, hi = n_try, n_try + len(first)
            exhausted = hi == cap or len(first) < min(chunk, cap - n_try)
            if hi > lo:
                a[lo:hi], b[lo:hi] = first, second
                part = _merge_pairs(m, a[lo:hi], b[lo:hi])
                merged.put(slice(lo, hi), part)
                vs_live[lo:hi] = _pair_costs(part, live_m)
                vs_new[lo:hi, :hi] = _pair_costs(part, merged.take(slice(0, hi)))
                n_try = hi
            n_acc = check.update(a, b, vs_live, vs_new, cost[a[lo:hi], b[lo:hi]], lo, hi)
            if n_acc < n_try or exhausted:
                break
            chunk *= 2
    low = np.tril(vs_new[:n_acc, :n_acc], -1)
    sym = low + low.T  # x + 0 is exact: (j, l) holds the cost with the later mixand as row
    np.fill_diagonal(sym, np.inf)
    return a[:n_acc], b[:n_acc], vs_live[:n_acc], sym, merged.take(slice(0, n_acc))


class _Acceptance:
    """The acceptance test of :func:`_round`, evaluated as pairs are walked.

    For pair ``i`` the bound is the minimum of three terms over the merged mixands ``m_j``,
    ``j < i``: against columns no walked pair uses (``free_min``), against the columns of pairs
    ``l >= i`` (``by_death[j, l]``, the cheaper of the pair's two columns) and against the
    other ``m_l``, ``l < i`` (``new_min``). Each is a prefix/suffix minimum over small arrays.
    """

    def __init__(self, live: IntArray, cap: int) -> None:
        self.live = live
        self.pos_a = np.empty(cap, dtype=np.intp)
        self.pos_b = np.empty(cap, dtype=np.intp)
        self.consumed = np.zeros(live.shape[0])  # 0 / inf per live column
        self.pair_cost = np.empty(cap)
        self.new_min = np.empty(cap)  # [l] = min_{j<l} B(m_l, m_j)

    def update(
        self,
        a: IntArray,
        b: IntArray,
        vs_live: FloatArray,
        vs_new: FloatArray,
        pair_cost: FloatArray,
        lo: int,
        hi: int,
    ) -> int:
        """Record pairs ``lo:hi``; return the accepted count (``hi`` if all are so far)."""
        if hi == lo:
            return hi
        pos_a, pos_b = self.pos_a, self.pos_b
        pos_a[lo:hi] = np.searchsorted(self.live, a[lo:hi])
        pos_b[lo:hi] = np.searchsorted(self.live, b[lo:hi])
        self.consumed[pos_a[lo:hi]] = np.inf
        self.consumed[pos_b[lo:hi]] = np.inf
        self.pair_cost[lo:hi] = pair_cost
        block = vs_new[lo:hi, :hi]
        tri = np.tri(hi - lo, hi, k=lo - 1, dtype=bool)  # j < l
        self.new_min[lo:hi] = np.where(tri, block, np.inf).min(axis=1)
        if hi == 1:
            return 1
        rows = vs_live[: hi - 1]
        free_min = (rows + self.consumed).min(axis=1)
        by_death = np.minimum(rows[:, pos_a[:hi]], rows[:, pos_b[:hi]])  # [j, l]
        # rect[i-1] = min_{j<i, l>=i} by_death[j, l]
        acc = np.minimum.accumulate(by_death, axis=0)
        suf = np.minimum.accumulate(acc[:, ::-1], axis=1)[:, ::-1]
        rect = np.diagonal(suf, offset=1)
        bound = np.minimum(rect, np.minimum.accumulate(free_min))
        np.minimum(bound, np.minimum.accumulate(self.new_min[: hi - 1]), out=bound)
        start = max(lo, 1)
        ok = self.pair_cost[start:hi] < bound[start - 1 : hi - 1]
        return hi if ok.all() else start + int(np.argmin(ok))
