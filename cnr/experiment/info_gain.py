"""Which yes/no question most reduces the entropy of the robber's room: the Cops and Robots 1.x
question rule, with the fusion's own model of the operator.

Room distribution ``p_r`` (the belief's exact mass in room ``r``, normalised over the rooms). A
question ``q`` ("is the robber <relation> <reference>?") is answered yes or no; the fusion
(policies.belief.codebook) models the operator as wrong with probability ``e``
(``FusionParams.human_error``)::

    P(yes | x) = e + (1 - 2e) s_q(x),        P(no | x) = 1 - P(yes | x),

with ``s_q(x)`` the softmax probability that ``x`` is in the question's region (the codebook's
``floor + (1 - floor) s_q`` with ``floor = e / (1 - e)`` is this times ``1 / (1 - e)``). Per room
the answer's likelihood is the belief's average of it over the room::

    l_r = P(yes | room r) = e + (1 - 2e) f_r,      f_r = integral_r p(x) s_q(x) dx / p_r,

and the room posteriors after either answer and the expected posterior entropy are::

    P(yes) = sum_r p_r l_r,     P(r | yes) = p_r l_r / P(yes),
                                 P(r | no)  = p_r (1 - l_r) / P(no),
    E_a[H(room | a)] = P(yes) H(P(. | yes)) + P(no) H(P(. | no)),     H(p) = -sum_r p_r ln p_r,
    gain(q) = H(p) - E_a[H(room | a)]    [nats]
            = h(P(yes)) - sum_r p_r h(l_r),   h(t) = -t ln t - (1-t) ln(1-t)

(the second form: the gain is the mutual information ``I(room; answer)``).

A room question with the room taken as a sharp region (``f_r = 1`` for the room asked about, 0
elsewhere) is closed form in ``p`` alone (``room_question_gain``); the fusion's room model is a
softmax (``FusionParams.room_steepness_per_m``) whose edge is soft, so ``QuestionRanker`` by
default integrates it like an object's region. ``f_r`` is integrated per (room, mixand) by a
product Gauss-Legendre rule in the coordinates that make the room's Gaussian mass uniform (the
construction of ``policies.belief.room_probability.polygon_mass``, with the inner integral by
quadrature too): exact to the rule's order, not to the VB fusion's approximation of the update.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import ndtr, ndtri

from maps.model import Map
from policies.belief.codebook import (
    SIDE_RELATIONS,
    Codebook,
    CodebookError,
    Statement,
    StatementSource,
    make_statement,
)
from policies.belief.params import FusionParams
from policies.belief.room_probability import _vertical_extent, polygon_mass
from policies.mixtures.gaussian import FloatArray, GaussianMixture

RoomModel = Literal["softmax", "indicator"]

#: Questions whose expected gain is below this [nats] are not asked: under 2% of the most one
#: answer can tell at e = 0.15 (h(1/2) - h(0.15) = 0.27 nats); with a sharp room, a room
#: question about a room of probability below 0.0041 or above 0.9959 (of two rooms).
MIN_GAIN_NATS = 0.005
#: Gauss-Legendre points per axis of the (room, mixand) quadrature.
QUAD_ORDER = 10
#: (room, mixand) pairs holding less belief mass than this are integrated at the room's centroid.
PAIR_MASS_MIN = 1e-6


def entropy(p: ArrayLike) -> float:
    """``H(p) = -sum p ln p`` [nats] of a normalised distribution (``0 ln 0 = 0``)."""
    q = np.asarray(p, dtype=float)
    q = q[q > 0]
    return float(-(q * np.log(q)).sum())


def _entropy_rows(p: FloatArray) -> FloatArray:
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(p > 0, p * np.log(np.where(p > 0, p, 1.0)), 0.0)
    return np.asarray(-t.sum(axis=-1))


def expected_posterior_entropies(p_rooms: ArrayLike, like_yes: ArrayLike) -> FloatArray:
    """``E_a[H(room | a)]`` for each row of ``like_yes`` (``l_r = P(yes | room r)``, shape
    ``(Q, R)`` or ``(R,)``), from the room distribution ``p_rooms`` (normalised here)."""
    p = np.asarray(p_rooms, dtype=float)
    p = p / p.sum()
    ell = np.atleast_2d(np.asarray(like_yes, dtype=float))
    joint_yes = ell * p  # P(r, yes)
    joint_no = (1.0 - ell) * p
    p_yes = joint_yes.sum(axis=1)
    p_no = joint_no.sum(axis=1)
    out = np.zeros(len(ell))
    for joint, pa in ((joint_yes, p_yes), (joint_no, p_no)):
        ok = pa > 0
        out[ok] += pa[ok] * _entropy_rows(joint[ok] / pa[ok, None])
    return out


def information_gains(p_rooms: ArrayLike, like_yes: ArrayLike) -> FloatArray:
    """``H(p) - E_a[H(room | a)]`` [nats] for each row of ``like_yes`` (module docstring);
    clipped at 0 (it is a mutual information: negative only by rounding)."""
    p = np.asarray(p_rooms, dtype=float)
    h = entropy(p / p.sum())
    return np.maximum(h - expected_posterior_entropies(p, like_yes), 0.0)


def information_gain(p_rooms: ArrayLike, like_yes: ArrayLike) -> float:
    """The gain of one question with answer likelihoods ``like_yes[r] = P(yes | room r)``."""
    return float(information_gains(p_rooms, np.asarray(like_yes, dtype=float)[None])[0])


def room_question_likelihood(n_rooms: int, room: int, error: float) -> FloatArray:
    """``P(yes | room r)`` of "is the robber inside room ``room``?" with the room as a sharp
    region: ``1 - e`` for that room, ``e`` for the others."""
    ell = np.full(n_rooms, float(error))
    ell[room] = 1.0 - error
    return ell


def room_question_gain(p_rooms: ArrayLike, room: int, error: float) -> float:
    """Closed-form gain of asking about room index ``room`` (sharp room):
    ``h(e + (1 - 2e) p_room) - h(e)``, computed through the general formula."""
    p = np.asarray(p_rooms, dtype=float)
    return information_gain(p, room_question_likelihood(len(p), room, error))


# ------------------------------------------------------------------ region mass per room


@lru_cache(maxsize=8)
def _gauss_legendre(order: int) -> tuple[FloatArray, FloatArray]:
    """Gauss-Legendre on [0, 1] through ``t = 3 s^2 - 2 s^3``: points crowd the ends, where
    ``Phi^-1`` makes the integrand in ``u`` (or ``v``) non-smooth when a wall lies deep in a
    mixand's tail. On map A's beliefs this takes the gain's error at 10 points from 6e-5 to
    7e-6 nats (against 48 points)."""
    s, w = np.polynomial.legendre.leggauss(order)
    s, w = 0.5 * (s + 1.0), 0.5 * w
    t, tw = s * s * (3.0 - 2.0 * s), w * 6.0 * s * (1.0 - s)
    t.setflags(write=False)
    tw.setflags(write=False)
    return t, tw


def room_nodes(belief: GaussianMixture, poly: FloatArray, mass: FloatArray,
               order: int = QUAD_ORDER, pair_mass_min: float = PAIR_MASS_MIN,
               ) -> tuple[FloatArray, FloatArray]:
    """Quadrature for ``integral_room p(x) g(x) dx = sum_j weights_j g(points_j)`` (any smooth
    ``g``) over one convex room, given ``mass[k] = integral_room N_k`` (``polygon_mass``).

    Per mixand, ``x = mu_x + s_x Phi^-1(u)`` between the polygon's vertex abscissae, then
    ``y = m(x) + s Phi^-1(v)`` between the room's walls at ``x`` (the conditional Gaussian of
    ``polygon_mass``), ``order`` Gauss-Legendre points on each of ``u`` and ``v``. The weights are
    rescaled so that each mixand's sum is ``w_k mass[k]`` exactly (the rule then only has to
    get the average of ``g``). Pairs below ``pair_mass_min`` go to one point at the centroid.
    """
    w = np.exp(belief.log_w - belief.log_total) * mass
    keep = w >= pair_mass_min
    pts: list[FloatArray] = []
    wts: list[FloatArray] = []
    rest = float(w[~keep].sum())
    if keep.any():
        t, tw = _gauss_legendre(order)
        mu, cov = belief.means[keep], belief.covs[keep]
        mx, my = mu[:, 0], mu[:, 1]
        sxx, sxy, syy = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]
        sx = np.sqrt(sxx)
        s = np.sqrt(np.maximum(syy - sxy * sxy / sxx, 1e-300))
        xs, ys, ws = [], [], []
        for x0, x1 in itertools.pairwise(np.unique(poly[:, 0])):
            u0, u1 = ndtr((x0 - mx) / sx), ndtr((x1 - mx) / sx)
            u = np.clip(u0[:, None] + (u1 - u0)[:, None] * t, 1e-300, 1 - 1e-16)
            x = np.clip(mx[:, None] + sx[:, None] * ndtri(u), x0, x1)  # (K, n)
            lo, hi = _vertical_extent(poly, x)
            m = my[:, None] + (sxy / sxx)[:, None] * (x - mx[:, None])
            a, b = ndtr((lo - m) / s[:, None]), ndtr((hi - m) / s[:, None])
            v = np.clip(a[..., None] + (b - a)[..., None] * t, 1e-300, 1 - 1e-16)  # (K, n, n)
            y = m[..., None] + s[:, None, None] * ndtri(v)
            y = np.clip(y, lo[..., None], hi[..., None])
            xs.append(np.broadcast_to(x[..., None], y.shape))
            ys.append(y)
            ws.append((u1 - u0)[:, None, None] * tw[None, :, None]
                      * (b - a)[..., None] * tw[None, None, :])
        xk, yk, wk = (np.concatenate([z.reshape(len(mx), -1) for z in zs], axis=1)
                      for zs in (xs, ys, ws))
        total = wk.sum(axis=1)
        ok = total > 0
        rest += float(w[keep][~ok].sum())
        wk = wk[ok] * (w[keep][ok] / total[ok])[:, None]
        pts.append(np.column_stack([xk[ok].ravel(), yk[ok].ravel()]))
        wts.append(wk.ravel())
    if rest > 0:
        c = poly.mean(axis=0) if len(poly) else np.zeros(2)
        pts.append(c[None, :])
        wts.append(np.array([rest]))
    if not pts:
        return np.zeros((0, 2)), np.zeros(0)
    return np.concatenate(pts), np.concatenate(wts)


@dataclass(frozen=True, slots=True)
class _Regions:
    """Questions' region models in a factorised form.

    A region's softmax gives ``s_q(x) = 1 / (1 + sum_f exp(g_f . x + c_f))`` (face logits
    minus the region's own). Faces of all the map's regions share few directions ``g`` (a
    steepness times a face normal: the map's walls and the objects' axes and diagonals), so
    with ``x = o + z`` (``o`` the map's centre) ``exp(g_f . x + c_f) = exp(g_d . z) C[q, d]``,
    ``C[q, d] = sum_{f of q with g_f = g_d} exp(c_f + g_f . o)``, and all questions at all
    points cost one ``exp`` per (point, direction) and a matrix product.
    """

    statements: tuple[Statement, ...]
    origin: FloatArray  # (2,)
    directions_t: FloatArray  # (2, D)
    coef: FloatArray  # (Q, D)

    def fractions(self, idx: Sequence[int], nodes: Sequence[tuple[FloatArray, FloatArray]],
                  p_raw: FloatArray) -> FloatArray:
        """``f[q, r] = integral_r p s_q / p_r`` for the questions ``idx``, ``(len(idx), R)``."""
        out = np.zeros((len(idx), len(nodes)))
        live = [r for r, (_, wts) in enumerate(nodes) if len(wts) and p_raw[r] > 0]
        if not live or not len(idx):
            return out
        pts = np.concatenate([nodes[r][0] for r in live]) - self.origin
        # Each room's weights in its own row: the sums per room are one matrix product.
        sizes = [len(nodes[r][1]) for r in live]
        wts = np.zeros((len(live), sum(sizes)))
        for i, (r, lo) in enumerate(zip(live, np.cumsum([0, *sizes[:-1]]), strict=True)):
            wts[i, lo : lo + sizes[i]] = nodes[r][1]
        # einsum, not BLAS, for the two products: OpenBLAS threads them, and on cores that are
        # busy (the experiment's workers) a call then takes 10-100x its usual ~0.1 ms.
        e = np.exp(np.einsum("nk,kd->nd", pts, self.directions_t))  # (N, D)
        den = np.einsum("nd,qd->nq", e, self.coef[list(idx)])
        den += 1.0
        s = np.reciprocal(den, out=den)  # s_q at every point, (N, q)
        m = np.einsum("rn,nq->rq", wts, s)  # (live rooms, q)
        out[:, live] = (m / p_raw[live][:, None]).T
        return np.clip(out, 0.0, 1.0)


#: Face directions closer than this (1/m) are one direction of the factorised form: a
#: relative change of ``exp`` by at most this times the map's half-diagonal.
_DIRECTION_TOL = 1e-9


def _regions(world: Map, codebook: Codebook, statements: Sequence[Statement]) -> _Regions:
    x0, y0, x1, y1 = world.bounds
    origin = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    radius = float(np.hypot(x1 - x0, y1 - y0)) / 2
    kept: list[Statement] = []
    dirs: list[FloatArray] = []
    terms: list[list[tuple[int, float]]] = []
    for st in statements:
        try:
            lik = codebook.likelihood(st)
        except CodebookError:  # a side that lies outside its room: not a question
            continue
        (inside,) = lik.classes
        w, b = lik.model.weights, lik.model.biases
        row: list[tuple[int, float]] = []
        for f in range(lik.model.n_classes):
            if f == inside:
                continue
            g, c = w[f] - w[inside], float(b[f] - b[inside])
            if float(np.linalg.norm(g)) * radius > 300 or abs(c + g @ origin) > 300:
                raise ValueError(f"map {world.name!r} is too large for the factorised "
                                 "softmax of cnr.experiment.info_gain (exp would overflow)")
            d = next((i for i, h in enumerate(dirs) if np.abs(h - g).max() <= _DIRECTION_TOL),
                     None)
            if d is None:
                d = len(dirs)
                dirs.append(g)
            row.append((d, c + float(g @ origin)))
        kept.append(st)
        terms.append(row)
    coef = np.zeros((len(kept), max(len(dirs), 1)))
    for q, row in enumerate(terms):
        for d, c in row:
            coef[q, d] += np.exp(c)
    directions_t = np.ascontiguousarray((np.array(dirs) if dirs else np.zeros((1, 2))).T)
    return _Regions(tuple(kept), origin, directions_t, coef)


class QuestionRanker:
    """Ranks the robot's yes/no questions by information gain about the robber's room.

    Candidates: "inside <room>" for every room, and the four sides (those whose region is not
    empty) of the objects in every room whose own room question gains at least ``min_gain``
    (optionally only the ``object_rooms`` best of those rooms). Why those rooms: an object's
    region lies in its room, so with sharp regions its answer is the room question's answer
    passed through a further noisy channel (a true "yes" stays yes with probability
    ``e + (1 - e) f``, a true "no" turns yes with ``e (1 - f)``, ``f`` the share of the room's
    mass in the region; these reproduce ``e + (1 - 2e) f`` and ``e``). By the data-processing
    inequality an object question then never tells more about the room than its room's
    question: where that is negligible (a room the robber is almost surely in, or almost
    surely not in) so are all its objects' questions. With the fusion's soft regions this
    holds up to the softmax's leak through the walls.

    The region models are built once per map; per call, each room's quadrature points
    (``room_nodes``) and one ``exp`` per (point, face direction) for all questions.

    ``room_model``: "softmax" (default) integrates the fusion's soft room model like an object's
    region, so that room and object questions are valued with the model the fusion will apply
    to their answers; "indicator" takes the room as sharp, the closed form of
    ``room_question_gain`` (on map A's beliefs it values room questions up to ~2.5 times higher
    than the fusion's update bears out: the room model's edge is soft at 4 /m).
    """

    def __init__(self, world: Map, params: FusionParams | None = None, *,
                 room_model: RoomModel = "softmax", object_rooms: int | None = None,
                 min_gain: float = MIN_GAIN_NATS, order: int = QUAD_ORDER) -> None:
        if room_model not in ("softmax", "indicator"):
            raise ValueError(f"room_model must be 'softmax' or 'indicator', got {room_model!r}")
        if object_rooms is not None and object_rooms < 0:
            raise ValueError(f"object_rooms must be >= 0 or None, got {object_rooms!r}")
        if not min_gain >= 0:
            raise ValueError(f"min_gain must be >= 0, got {min_gain!r}")
        self.world = world
        self.params = params if params is not None else FusionParams()
        self.error = self.params.human_error
        self.room_model = room_model
        self.object_rooms = object_rooms
        self.min_gain = min_gain
        self.order = order
        self.rooms = world.room_names()
        self._polys = [np.asarray(r.polygon_xy, dtype=float) for r in world.rooms]
        codebook = Codebook(world, self.params)
        self._room_questions = _regions(world, codebook, [
            make_statement(world, True, "inside", r, StatementSource.PULL) for r in self.rooms])
        side = [make_statement(world, True, rel, o.name, StatementSource.PULL)
                for o in world.objects for rel in SIDE_RELATIONS]
        self._objects = _regions(world, codebook, side)
        by_room: dict[str, list[int]] = {r: [] for r in self.rooms}
        for i, st in enumerate(self._objects.statements):
            by_room[world.object(st.reference).room].append(i)
        self._object_index = by_room

    def room_probabilities(self, belief: GaussianMixture) -> tuple[FloatArray, FloatArray]:
        """Per-room masses ``(R, K)`` of each mixand, and ``p_r`` unnormalised (the belief's
        mass in each room, as ``exact_mass`` computes it)."""
        w = np.exp(belief.log_w - belief.log_total)
        mass = np.stack([polygon_mass(belief.means, belief.covs, p) for p in self._polys])
        return mass, np.array([float(w @ m) for m in mass])

    def rank(self, belief: GaussianMixture) -> list[tuple[Statement, float]]:
        """Candidate questions with gain at least ``min_gain``, best first, as ``(statement,
        gain [nats])``; ties keep rooms first, in map order, then objects in map order."""
        mass, p_raw = self.room_probabilities(belief)
        if not p_raw.sum() > 1e-12:
            return []
        p = p_raw / p_raw.sum()
        n = len(self.rooms)
        nodes: list[tuple[FloatArray, FloatArray]] | None = None
        if self.room_model == "indicator":
            ell_rooms = np.stack([room_question_likelihood(n, r, self.error) for r in range(n)])
        else:
            nodes = [room_nodes(belief, poly, m, self.order)
                     for poly, m in zip(self._polys, mass, strict=True)]
            f = self._room_questions.fractions(range(n), nodes, p_raw)
            ell_rooms = self.error + (1.0 - 2.0 * self.error) * f
        room_gain = information_gains(p, ell_rooms)
        ranked = [(self._room_questions.statements[r], float(room_gain[r])) for r in range(n)]
        worth = [r for r in np.argsort(-room_gain, kind="stable") if room_gain[r] >= self.min_gain]
        if self.object_rooms is not None:
            worth = worth[: self.object_rooms]
        idx = sorted(i for r in worth for i in self._object_index[self.rooms[r]])
        if idx:
            if nodes is None:
                nodes = [room_nodes(belief, poly, m, self.order)
                         for poly, m in zip(self._polys, mass, strict=True)]
            f = self._objects.fractions(idx, nodes, p_raw)
            gains = information_gains(p, self.error + (1.0 - 2.0 * self.error) * f)
            ranked += [(self._objects.statements[i], float(g))
                       for i, g in zip(idx, gains, strict=True)]
        ranked = [(st, g) for st, g in ranked if g >= self.min_gain]
        return sorted(ranked, key=lambda sg: -sg[1])  # stable


__all__ = [
    "MIN_GAIN_NATS",
    "QuestionRanker",
    "entropy",
    "expected_posterior_entropies",
    "information_gain",
    "information_gains",
    "room_nodes",
    "room_question_gain",
    "room_question_likelihood",
]
