"""Compiled moving-point kernels of an MPEM calibration: ``G(p)`` and the allocation in one call.

:func:`mpem_field` is the multipole sum of :func:`helixopt.hardware.mpem.multipole_field` at one
point, written out per source and evaluating only the orders whose coefficient is non-zero;
:func:`alloc_mpem` checks the workspace, evaluates ``G(p)`` and the background field and
allocates (:func:`helixopt.solvers.active_set._moving_one`) without leaving the compiled code.
Imports numba.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from helixopt.solvers.active_set import _JIT, OUTSIDE, SCALED, _moving_one, _views

__all__ = ["pack_sources", "mpem_field", "alloc_mpem", "alloc_mpem_batch"]


def pack_sources(
    position: np.ndarray,
    direction: np.ndarray,
    b_coeff: np.ndarray,
    a_coeff: np.ndarray,
    coil: np.ndarray,
) -> np.ndarray:
    """An MPEM calibration's sources packed for :func:`mpem_field` (coil ``-1``: the offset)."""
    K, L = b_coeff.shape
    return np.ascontiguousarray(
        np.concatenate(
            [
                [float(K), float(L)],
                np.asarray(position, dtype=float).ravel(),
                np.asarray(direction, dtype=float).ravel(),
                np.asarray(b_coeff, dtype=float).ravel(),
                np.asarray(a_coeff, dtype=float).ravel(),
                np.asarray(coil, dtype=float),
            ]
        )
    )


@njit(**_JIT)
def _mpem_eval(p0, p1, p2, S, G, off):  # pragma: no cover - numba
    """``G(p)`` (3, N, T/A) and the background field (3, T) of packed MPEM sources ``S``.

    The same multipole sum as :func:`helixopt.hardware.mpem.multipole_field` at one point,
    evaluating only the orders whose coefficient is non-zero for each source.
    """
    K, L = int(S[0]), int(S[1])
    o = 2
    pos = S[o : o + 3 * K].reshape((K, 3))
    o += 3 * K
    dirs = S[o : o + 3 * K].reshape((K, 3))
    o += 3 * K
    bco = S[o : o + K * L].reshape((K, L))
    o += K * L
    aco = S[o : o + K * L].reshape((K, L))
    o += K * L
    coil = S[o : o + K]
    for i in range(3):
        off[i] = 0.0
        for j in range(G.shape[1]):
            G[i, j] = 0.0
    for k in range(K):
        d0, d1, d2 = p0 - pos[k, 0], p1 - pos[k, 1], p2 - pos[k, 2]
        r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        ir = 1.0 / r
        u0, u1, u2 = d0 * ir, d1 * ir, d2 * ir
        z0, z1, z2 = dirs[k, 0], dirs[k, 1], dirs[k, 2]
        c = min(max(u0 * z0 + u1 * z1 + u2 * z2, -1.0), 1.0)
        alpha = beta = 0.0
        p_prev, p, d_prev, dp = 1.0, c, 0.0, 1.0
        for n in range(1, L + 1):
            bc, ac = bco[k, n - 1], aco[k, n - 1]
            if bc != 0.0:
                kk = bc * ir ** (n + 2)
                alpha += kk * (c * dp + (n + 1) * p)
                beta -= kk * dp
            if ac != 0.0:
                kk = ac * r ** (n - 1)
                alpha += kk * (c * dp - n * p)
                beta -= kk * dp
            p_next = ((2 * n + 1) * c * p - n * p_prev) / (n + 1)
            d_next = d_prev + (2 * n + 1) * p
            p_prev, p, d_prev, dp = p, p_next, dp, d_next
        f0, f1, f2 = alpha * u0 + beta * z0, alpha * u1 + beta * z1, alpha * u2 + beta * z2
        ci = int(coil[k])
        if ci >= 0:
            G[0, ci] += f0
            G[1, ci] += f1
            G[2, ci] += f2
        else:
            off[0] += f0
            off[1] += f1
            off[2] += f2


@njit(**_JIT)
def mpem_field(p, S, G, off):  # pragma: no cover - numba
    """:func:`_mpem_eval` at ``p`` (3,) into ``G`` (3, N) and ``off`` (3,)."""
    _mpem_eval(p[0], p[1], p[2], S, G, off)


@njit(**_JIT)
def _mpem_one(p0, p1, p2, b0, b1, b2, S, W, out):  # pragma: no cover - numba
    if not (math.isfinite(p0) and math.isfinite(p1) and math.isfinite(p2)):
        return OUTSIDE
    if p0 * p0 + p1 * p1 + p2 * p2 > W[12]:
        return OUTSIDE
    if W[13] != 0.0:
        if not (W[14] <= p0 <= W[15] and W[16] <= p1 <= W[17] and W[18] <= p2 <= W[19]):
            return OUTSIDE
    views = _views(W)
    G, off = views[8], views[4]
    _mpem_eval(p0, p1, p2, S, G, off)
    if W[3] == 0.0:
        off[0] = off[1] = off[2] = 0.0
    return _moving_one(b0, b1, b2, G, W, out)


@njit(**_JIT)
def alloc_mpem(p, b, S, W, out):  # pragma: no cover - numba
    """Currents for ``b`` (T) at ``p`` (m) of an MPEM system: ``G(p)`` evaluated in the call."""
    W[11] = 1.0
    return _mpem_one(p[0], p[1], p[2], b[0], b[1], b[2], S, W, out)


@njit(**_JIT)
def alloc_mpem_batch(P, B, S, W, out, status):  # pragma: no cover - numba
    """:func:`alloc_mpem` per row of ``P``, ``B`` (n, 3); returns how many are not settled."""
    unsettled = 0
    for i in range(B.shape[0]):
        st = _mpem_one(P[i, 0], P[i, 1], P[i, 2], B[i, 0], B[i, 1], B[i, 2], S, W, out[i])
        status[i] = st
        if st > SCALED:
            unsettled += 1
    return unsettled
