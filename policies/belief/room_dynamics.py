"""The robber's random walk inside a building: walls hold it, doors let it through.

A free random walk ``x' = x + w, w ~ N(0, q I)`` (docs/equations.md, "Target dynamics") spreads
each mixand through walls. Here, after the free prediction, each mixand (assigned to the room
that holds its mean) is split by where its predicted mass lies:

* beyond a door of its room: that mass passes to the next room. The flux of mixand ``k``
  through the door on face ``n.x = c`` spanning ``[s0, s1]`` along the face tangent ``t`` is

      f_k = P(n.x > c) * P(s0 <= t.x <= s1 | n.x = c)
          = Phi(-a) * [Phi((s1 - m_t) / s_t) - Phi((s0 - m_t) / s_t)],

  with ``a = (c - n.mu) / sqrt(n^T S n)`` and ``m_t, s_t`` the Gaussian conditional of
  ``t.x`` on the wall (the mass crossing near the wall line is what enters the door). The
  fluxes of all mixands through one door in one direction form one new mixand in the other
  room, just past the door: weight ``sum_k w_k f_k``, along the door at the weighted mean
  crossing point, across it at the mean overshoot of a half-normal step, ``sqrt(2 q / pi)``.
* beyond a wall elsewhere: the robber bounces back, so that mass stays with the mixand, which
  becomes the moment-matched reflected density (folded-normal moments, :func:`_reflect_2d`).
  Conditioning on "inside" instead would take mass from every mixand near a wall at every
  step; truncating and renormalising would push each mixand's mean inward at every step
  (the reflected mass sits just inside the wall, not spread over the whole mixand).

Between rooms this is what the walls do to the real robber; within a room it is the free walk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.special import ndtr

from maps.model import Map
from policies.mixtures.gaussian import FloatArray, GaussianMixture

# Door mixands lighter than this fraction of the belief are not created: their mass stays
# (reflected) with the source mixands, a relative error below the rest of the filter's.
_MIN_FLUX = 1e-4
# A mixand with less than this fraction of its mass beyond a wall is left as it is.
_OUTSIDE_TOL = 1e-4
_ON_FACE_M = 1e-3


@dataclass(frozen=True, slots=True)
class _Faces:
    normals: FloatArray  # (R+1, F, 2) outward unit normals (last row: the map's box)
    offsets: FloatArray  # (R+1, F): inside is n.x <= offset; padding faces at +inf
    # One row per (door, direction A -> B):
    src: np.ndarray  # (D,) room index A
    dst: np.ndarray  # (D,) room index B
    n: FloatArray  # (D, 2) outward normal of A's face holding the door
    c: FloatArray  # (D,) that face's offset
    t: FloatArray  # (D, 2) unit tangent along the door
    s0: FloatArray  # (D,) door span along t
    s1: FloatArray
    mid: FloatArray  # (D, 2) door midpoint


# Faces per map, by content digest: hashing the whole frozen Map on every step (as an
# lru_cache key would) costs more than the lookup saves.
_FACES: dict[str, _Faces] = {}


def _faces(world: Map) -> _Faces:
    faces = _FACES.get(world.digest)
    if faces is None:
        if len(_FACES) >= 8:
            _FACES.clear()
        faces = _FACES[world.digest] = _build_faces(world)
    return faces


def _build_faces(world: Map) -> _Faces:
    min_x, min_y, max_x, max_y = world.bounds
    planes = [room.halfplanes() for room in world.rooms]
    box_n = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    planes.append((box_n, np.array([-max_x, min_x, -max_y, min_y])))
    f_max = max(len(o) for _, o in planes)
    normals = np.tile(np.array([1.0, 0.0]), (len(planes), f_max, 1))
    offsets = np.full((len(planes), f_max), np.inf)
    for i, (nn, oo) in enumerate(planes):
        normals[i, : len(oo)] = nn
        offsets[i, : len(oo)] = -np.asarray(oo)
    index = {room.name: i for i, room in enumerate(world.rooms)}
    rows: list[tuple[int, int, FloatArray, float, FloatArray, float, float, FloatArray]] = []
    for door in world.doors:
        a, b = np.asarray(door.a_xy, float), np.asarray(door.b_xy, float)
        mid = 0.5 * (a + b)
        t = (b - a) / max(float(np.linalg.norm(b - a)), 1e-12)
        for src, dst in (door.rooms, door.rooms[::-1]):
            i = index[src]
            nn, oo = planes[i]
            on = np.abs(nn @ mid + oo)
            face = int(np.argmin(on))
            if on[face] > _ON_FACE_M:  # a door point inside a room's face: not on its boundary
                continue
            s0, s1 = sorted((float(t @ a), float(t @ b)))
            rows.append((i, index[dst], nn[face], float(-oo[face]), t, s0, s1, mid))
    src_, dst_, n_, c_, t_, s0_, s1_, mid_ = zip(*rows, strict=True) if rows else ((),) * 8
    return _Faces(
        normals,
        offsets,
        np.array(src_, dtype=np.int64),
        np.array(dst_, dtype=np.int64),
        np.array(n_, dtype=float).reshape(-1, 2),
        np.array(c_, dtype=float),
        np.array(t_, dtype=float).reshape(-1, 2),
        np.array(s0_, dtype=float),
        np.array(s1_, dtype=float),
        np.array(mid_, dtype=float).reshape(-1, 2),
    )


def room_of_points(world: Map, xy: FloatArray) -> np.ndarray:
    """Index of the room holding each point ``(K, 2)``; ``len(world.rooms)`` where none does."""
    f = _faces(world)
    proj = np.tensordot(xy, f.normals[:-1], axes=([1], [2]))  # (K, R, F): n.x
    inside = np.all(proj <= f.offsets[None, :-1] + 1e-9, axis=2)  # (K, R)
    return np.where(inside.any(axis=1), np.argmax(inside, axis=1), len(world.rooms))


def predict_in_rooms(
    gm: GaussianMixture, world: Map, process_var_m2: float, *, interior_walls: bool = True
) -> GaussianMixture:
    """Random walk held by the walls and passed through doors (see the module docstring).

    ``interior_walls=False``: only the map's outer edge holds it (a free walk reflected at the
    edge, the model of the fine grid filter in policies.belief.grid_filter).

    Written on the 2-D components (``x, y`` and the covariance entries ``a, b, c``) because it
    runs at every step on ~20 mixands, where each NumPy call costs more than its arithmetic.
    """
    if gm.dim != 2:
        raise ValueError(f"predict_in_rooms is for 2-D robber beliefs, got dimension {gm.dim}")
    f = _faces(world)
    if interior_walls:
        which = room_of_points(world, gm.means)  # rooms before the step: where it was
    else:
        which = np.full(gm.size, len(world.rooms))  # the map's box, which has no doors
    q = process_var_m2
    x, y = gm.means[:, 0], gm.means[:, 1]
    a, b, c = gm.covs[:, 0, 0] + q, gm.covs[:, 0, 1], gm.covs[:, 1, 1] + q
    log_w = gm.log_w
    new_w: list[FloatArray] = []
    new_mu: list[FloatArray] = []
    new_cov: list[FloatArray] = []
    # (mixand, door) pairs whose door belongs to the mixand's room.
    k_idx, d_idx = np.nonzero(which[:, None] == f.src[None, :])
    if k_idx.size:
        nx, ny, tx, ty = f.n[d_idx, 0], f.n[d_idx, 1], f.t[d_idx, 0], f.t[d_idx, 1]
        ak, bk, ck, xk, yk = a[k_idx], b[k_idx], c[k_idx], x[k_idx], y[k_idx]
        snx, sny = ak * nx + bk * ny, bk * nx + ck * ny  # S n
        snn = snx * nx + sny * ny
        stn = snx * tx + sny * ty
        stt = ak * tx * tx + 2.0 * bk * tx * ty + ck * ty * ty
        gap = f.c[d_idx] - (xk * nx + yk * ny)  # c - n.mu
        p_out = ndtr(-gap / np.sqrt(snn))
        m_t = xk * tx + yk * ty + stn / snn * gap
        s_t = np.sqrt(np.maximum(stt - stn * stn / snn, 1e-12))
        s0, s1 = f.s0[d_idx], f.s1[d_idx]
        flux = p_out * (ndtr((s1 - m_t) / s_t) - ndtr((s0 - m_t) / s_t))  # (P,)
        top = float(log_w.max())
        w = np.exp(log_w - top)
        wf = w[k_idx] * flux
        n_doors = f.src.size
        door_w = np.bincount(d_idx, weights=wf, minlength=n_doors)
        live = np.flatnonzero(door_w > _MIN_FLUX * w.sum())
        if live.size:
            used = np.isin(d_idx, live)
            out = np.bincount(k_idx[used], weights=flux[used], minlength=gm.size)
            log_w = log_w + np.log1p(-np.minimum(out, 1.0 - 1e-12))
            # Where along each door the mass crosses (weighted mean of the clipped crossings).
            along_sum = np.bincount(d_idx, weights=wf * np.clip(m_t, s0, s1), minlength=n_doors)
            along = along_sum[live] / door_w[live]
            width = f.s1[live] - f.s0[live]
            n_l, t_l, mid = f.n[live], f.t[live], f.mid[live]
            shift = along - (mid * t_l).sum(axis=1)
            centre = mid + t_l * shift[:, None] + n_l * np.sqrt(2.0 * q / np.pi)
            var_t = np.minimum(width**2 / 12.0, q)
            covs = (var_t[:, None, None] * t_l[:, :, None] * t_l[:, None, :]
                    + q * n_l[:, :, None] * n_l[:, None, :])
            new_w.append(np.log(door_w[live]) + top)
            new_mu.append(centre)
            new_cov.append(covs)
    x, y, a, b, c = x.copy(), y.copy(), a.copy(), b.copy(), c.copy()
    for e in range(f.normals.shape[1]):
        _reflect_2d(x, y, a, b, c, f.normals[which, e], f.offsets[which, e])
    held_mu = np.stack([x, y], axis=1)
    held_cov = np.stack([np.stack([a, b], -1), np.stack([b, c], -1)], -2)
    return GaussianMixture(
        np.concatenate([log_w, *new_w]),
        np.concatenate([held_mu, *new_mu]),
        np.concatenate([held_cov, *new_cov]),
    )


@njit(cache=True)
def _reflect_2d(
    x: FloatArray, y: FloatArray, a: FloatArray, b: FloatArray, c: FloatArray,
    n: FloatArray, offset: FloatArray,
) -> None:
    """In place: each mixand replaced by the moment-matched density reflected at ``n.x = offset``.

    In wall coordinates ``u = n.x - offset`` (beyond the wall where ``u > 0``) and ``tau = t.x``,
    the reflection maps ``u -> v = -|u|`` and keeps ``tau``. For ``u ~ N(m, s^2)`` (folded
    normal moments, Leone, Nelson & Nottingham 1961; ``r = m / s``):

        E|u| = m (1 - 2 Phi(-r)) + 2 s phi(r),          E[u^2] = m^2 + s^2,
        E[u|u|] = (m^2 + s^2)(1 - 2 Phi(-r)) + 2 m s phi(r),

    so ``E[v] = -E|u|``, ``Var v = E[u^2] - E|u|^2``, ``Cov(u, v) = -E[u|u|] + m E|u|``, and with
    ``tau = beta u + e`` (``beta = Cov(tau, u) / s^2``, ``e`` independent of ``u``),
    ``Cov(tau, v) = beta Cov(u, v)``; ``tau``'s own moments are unchanged. The weight stays.
    Compiled (Numba): four calls per step on ~20 mixands, where NumPy's call overhead was
    most of the prediction's time.
    """
    inv_sqrt2 = 1.0 / math.sqrt(2.0)
    inv_sqrt2pi = 1.0 / math.sqrt(2.0 * math.pi)
    for k in range(x.shape[0]):
        nx, ny = n[k, 0], n[k, 1]
        snx, sny = a[k] * nx + b[k] * ny, b[k] * nx + c[k] * ny  # S n
        s2 = snx * nx + sny * ny
        s = math.sqrt(s2)
        m = x[k] * nx + y[k] * ny - offset[k]
        r = m / s
        if 0.5 * math.erfc(-r * inv_sqrt2) <= _OUTSIDE_TOL:  # mass beyond the wall: none
            continue
        tx, ty = -ny, nx
        s_tu = (a[k] * tx + b[k] * ty) * nx + (b[k] * tx + c[k] * ty) * ny  # Cov(tau, u)
        s_tt = a[k] * tx * tx + 2.0 * b[k] * tx * ty + c[k] * ty * ty
        tail = 1.0 - math.erfc(r * inv_sqrt2)  # 1 - 2 Phi(-r)
        pdf = math.exp(-0.5 * r * r) * inv_sqrt2pi
        e_abs = m * tail + 2.0 * s * pdf
        e_sq = m * m + s2
        e_uabs = e_sq * tail + 2.0 * m * s * pdf
        mean_v = -e_abs
        var_v = max(e_sq - e_abs * e_abs, 1e-12 * s2)
        cov_tv = s_tu / s2 * (-e_uabs + m * e_abs)
        tau = x[k] * tx + y[k] * ty
        # Back to map coordinates: x = (offset + v) n + tau t.
        x[k] = (offset[k] + mean_v) * nx + tau * tx
        y[k] = (offset[k] + mean_v) * ny + tau * ty
        a[k] = var_v * nx * nx + 2.0 * cov_tv * nx * tx + s_tt * tx * tx
        b[k] = var_v * nx * ny + cov_tv * (nx * ty + ny * tx) + s_tt * tx * ty
        c[k] = var_v * ny * ny + 2.0 * cov_tv * ny * ty + s_tt * ty * ty
