"""Compiled integrators of the 3-D bench (:mod:`helixopt.sim.plant3d`): layout and kernels.

``S`` holds the state, ``P`` the parameters (the index constants below). :func:`kernels`
compiles the averaged and the rotation-resolved kernel with numba on first use, and
:func:`drive_kernel` the 3-D loop's tick in one call (the field samples of
:class:`~helixopt.runtime.field3d.RotatingField3D`, their zero-gradient currents and the averaged
model); the functions stay plain Python for readers and tests.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from helixopt.runtime.field3d import _samples_kernel

__all__ = ["STALE_FIELD", "STALE_MAP", "drive_kernel", "kernels"]

# ---------------------------------------------------------------- state and parameter layout
_T, _P, _E, _WF, _BF, _BP, _HAVE, _PH, _VF, _OU, _SO, _FL, _CE, _WM = (
    0, 1, 4, 7, 10, 11, 14, 15, 16, 19, 22, 23, 24, 25,
)  # fmt: skip
_Q = 26  # resolved: rotation matrix body -> world, row-major (9)
_WOB = 35  # the wobble angle's cache: rate, field, angle
_NS = 38
(
    _H, _TAUF, _A, _B, _C, _AP, _LAG, _M, _CEFF, _TILT, _FG, _DPAR, _DPERP, _DROT, _ZF, _ZC,
    _RC, _KAP, _FLOW, _OUS, _OUT, _TAUV, _KW, _NSUB, _CP,
) = (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 13, 14, 15, 16, 17, 18, 19, 20, 23, 24, 25, 26, 27, 28)  # noqa: E501  # fmt: skip
_NP = 29


def _wobble(omega: Any, bf: Any, P: Any, start: Any) -> Any:  # pragma: no cover - numba
    """Cone half-angle of the axis precession (:meth:`Robot.wobble_angle`), rad.

    The root β ∈ [0, ψ] of ``m B sin(ψ − β) = ω (c⊥ − c_eff) sin β cos β`` (decreasing in β):
    Newton from ``start`` (the last angle) while it stays in the bracket, else bisection.
    """
    psi = P[_TILT]
    if psi <= 0.0 or bf <= 0.0:
        return 0.0
    k = omega * P[_KW] * P[_M]
    mb = P[_M] * bf
    b = start if 0.0 < start < psi else 0.5 * psi
    for _ in range(6):
        g = mb * math.sin(psi - b) - 0.5 * k * math.sin(2.0 * b)
        dg = -mb * math.cos(psi - b) - k * math.cos(2.0 * b)
        nb = b - g / dg
        if not 0.0 <= nb <= psi:
            break
        if abs(nb - b) < 1e-12:
            return nb
        b = nb
    lo, hi = 0.0, psi
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if mb * math.sin(psi - mid) - k * math.sin(mid) * math.cos(mid) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _filter_sample(
    S: Any, bx: Any, by: Any, bz: Any, hs: Any, al: Any
) -> Any:  # pragma: no cover - numba
    """The felt rotation (rate vector from ``B_{k-1} × B_k``) and magnitude, low-passed."""
    bn = math.sqrt(bx * bx + by * by + bz * bz)
    wix = wiy = wiz = 0.0
    if S[_HAVE] > 0.5:
        px, py, pz = S[_BP], S[_BP + 1], S[_BP + 2]
        cx, cy, cz = py * bz - pz * by, pz * bx - px * bz, px * by - py * bx
        cn = math.sqrt(cx * cx + cy * cy + cz * cz)
        if cn > 0.0:
            ang = math.atan2(cn, px * bx + py * by + pz * bz) / hs
            wix, wiy, wiz = cx / cn * ang, cy / cn * ang, cz / cn * ang
    S[_BP], S[_BP + 1], S[_BP + 2], S[_HAVE] = bx, by, bz, 1.0
    S[_WF] += al * (wix - S[_WF])
    S[_WF + 1] += al * (wiy - S[_WF + 1])
    S[_WF + 2] += al * (wiz - S[_WF + 2])
    S[_BF] += al * (bn - S[_BF])
    om = math.sqrt(S[_WF] ** 2 + S[_WF + 1] ** 2 + S[_WF + 2] ** 2)
    return bn, S[_BF], om


def _turn_axis(
    ex: Any, ey: Any, ez: Any, tx: Any, ty: Any, tz: Any, frac: Any
) -> Any:  # pragma: no cover - numba
    """Rotate ``e`` towards the unit target ``t`` by the fraction ``frac`` of their angle."""
    c = ex * tx + ey * ty + ez * tz
    c = 1.0 if c > 1.0 else c
    ang = math.acos(c)
    if ang <= 1e-12:
        return ex, ey, ez
    frac = frac if frac < 1.0 else 1.0
    ux, uy, uz = tx - c * ex, ty - c * ey, tz - c * ez
    un = math.sqrt(ux * ux + uy * uy + uz * uz)
    ct, st = math.cos(frac * ang), math.sin(frac * ang)
    return ct * ex + st * ux / un, ct * ey + st * uy / un, ct * ez + st * uz / un


def _field_at(cur: Any, F: Any, kk: Any, nc: Any, J: Any) -> Any:  # pragma: no cover - numba
    """The field (returned) and its gradient (into ``J``) of the currents ``cur[kk]``."""
    bx, by, bz = F[nc, 0], F[nc, 1], F[nc, 2]
    for i in range(9):
        J[i] = F[nc, 3 + i]
    for c in range(nc):
        cc = cur[kk, c]
        bx += cc * F[c, 0]
        by += cc * F[c, 1]
        bz += cc * F[c, 2]
        for i in range(9):
            J[i] += cc * F[c, 3 + i]
    return bx, by, bz


def _averaged_kernel(
    cur: Any, F: Any, N: Any, n0: Any, sigma: Any, S: Any, P: Any
) -> Any:  # pragma: no cover - numba
    """Integrate the averaged 3-D model over the currents ``cur`` (k, n).

    ``F`` (n + 1, 12) holds per coil the field per ampere (3) and its gradient ∂B_i/∂x_j
    (9, row-major), and in its last row the background field and gradient: the field at the
    robot is ``cur @ F[:n, :3] + F[n, :3]`` plus ``sigma`` times the normals ``N[n0 + k, 9:12]``;
    the other columns of ``N`` drive the drift and the Brownian motion.
    """
    hs = P[_H]
    nsub = int(P[_NSUB])
    h = hs / nsub
    al = hs / P[_TAUF]
    al = al if al < 1.0 else 1.0
    av = h / P[_TAUV]
    av = av if av < 1.0 else 1.0
    det = P[_A] * P[_C] - P[_B] * P[_B]
    nc = cur.shape[1]
    J = np.empty(9)
    for kk in range(cur.shape[0]):
        k = n0 + kk
        bx, by, bz = _field_at(cur, F, kk, nc, J)
        bx += sigma * N[k, 9]
        by += sigma * N[k, 10]
        bz += sigma * N[k, 11]
        bn, bf, om = _filter_sample(S, bx, by, bz, hs, al)
        ex, ey, ez = S[_E], S[_E + 1], S[_E + 2]
        if om > 1e-6:
            nx, ny, nz = S[_WF] / om, S[_WF + 1] / om, S[_WF + 2] / om
        else:
            nx, ny, nz = ex, ey, ez
        # the slow disturbances once per sample: OU drift, rotational Brownian kick
        a_ou = hs / P[_OUT]
        sq = P[_OUS] * math.sqrt(2.0 * a_ou)
        for i in range(3):
            S[_OU + i] += -a_ou * S[_OU + i] + sq * N[k, 3 + i]
        for sub in range(nsub):
            s = 1.0 if ex * nx + ey * ny + ez * nz >= 0.0 else -1.0
            tx, ty, tz = s * nx, s * ny, s * nz
            if bf > 0.0 and om > 1e-6:
                ex, ey, ez = _turn_axis(ex, ey, ez, tx, ty, tz, h * bf / P[_LAG])
            if sub == 0 and P[_DROT] > 0.0:
                sr = math.sqrt(2.0 * P[_DROT] * hs)
                ex += sr * N[k, 6]
                ey += sr * N[k, 7]
                ez += sr * N[k, 8]
            en = math.sqrt(ex * ex + ey * ey + ez * ez)
            ex, ey, ez = ex / en, ey / en, ez / en
            # a frame (u, w) perpendicular to e
            if abs(ez) < 0.9:
                ux, uy, uz = -ey, ex, 0.0
            else:
                ux, uy, uz = 0.0, -ez, ey
            un = math.sqrt(ux * ux + uy * uy + uz * uz)
            ux, uy, uz = ux / un, uy / un, uz / un
            wx, wy, wz = ey * uz - ez * uy, ez * ux - ex * uz, ex * uy - ey * ux
            # synchronous lag and the gradient force on the lagging moment
            wso = P[_M] * bf * math.cos(P[_TILT]) / P[_CEFF]
            fx, fy, fz = 0.0, 0.0, P[_FG + 2]
            fx += P[_FG]
            fy += P[_FG + 1]
            omega_e = s * om
            if bn > 0.0 and wso > 0.0:
                q = om / wso
                q = q if q < 1.0 else 1.0
                cd, sd = math.sqrt(1.0 - q * q), q
                bhx, bhy, bhz = bx / bn, by / bn, bz / bn
                qx, qy, qz = ny * bhz - nz * bhy, nz * bhx - nx * bhz, nx * bhy - ny * bhx
                mx = P[_M] * (cd * bhx - sd * qx)
                my = P[_M] * (cd * bhy - sd * qy)
                mz = P[_M] * (cd * bhz - sd * qz)
                fx += mx * J[0] + my * J[3] + mz * J[6]
                fy += mx * J[1] + my * J[4] + mz * J[7]
                fz += mx * J[2] + my * J[5] + mz * J[8]
            fax = fx * ex + fy * ey + fz * ez
            x = omega_e + P[_B] * fax / det
            if abs(x) <= wso:
                wm = omega_e
                S[_SO] = 0.0
            else:
                wm = omega_e - math.copysign(math.sqrt(x * x - wso * wso), x)
                S[_SO] = 1.0 if om > 1.0 else 0.0
            S[_WM] = wm
            S[_PH] += omega_e * h
            if abs(om - S[_WOB]) > 0.03 * om or abs(bf - S[_WOB + 1]) > 0.03 * bf:
                S[_WOB], S[_WOB + 1], S[_WOB + 2] = om, bf, _wobble(om, bf, P, S[_WOB + 2])
            bw = S[_WOB + 2]
            cb, sb = math.cos(bw), math.sin(bw)
            cp, sp = math.cos(S[_PH]), math.sin(S[_PH])
            dx = cb * ex + sb * (cp * ux + sp * wx)
            dy = cb * ey + sb * (cp * uy + sp * wy)
            dz = cb * ez + sb * (cp * uz + sp * wz)
            vp = -P[_B] * wm / P[_A]
            vx = fax / P[_A] * ex + (fx - fax * ex) / P[_AP] + vp * dx
            vy = fax / P[_A] * ey + (fy - fax * ey) / P[_AP] + vp * dy
            vz = fax / P[_A] * ez + (fz - fax * ez) / P[_AP] + vp * dz
            vx += P[_FLOW] + S[_OU]
            vy += P[_FLOW + 1] + S[_OU + 1]
            vz += P[_FLOW + 2] + S[_OU + 2]
            if sub == 0 and P[_DPAR] > 0.0:
                a1 = math.sqrt(2.0 * P[_DPAR] / hs) * N[k, 0] * nsub
                a2 = math.sqrt(2.0 * P[_DPERP] / hs) * N[k, 1] * nsub
                a3 = math.sqrt(2.0 * P[_DPERP] / hs) * N[k, 2] * nsub
                vx += a1 * ex + a2 * ux + a3 * wx
                vy += a1 * ey + a2 * uy + a3 * wy
                vz += a1 * ez + a2 * uz + a3 * wz
            zf, zc = P[_ZF] + P[_RC], P[_ZC] - P[_RC]
            if S[_P + 2] <= zf + 1e-12:
                # on the floor: rolling to the right of the axis, no penetration
                kr = P[_KAP] * wm * P[_RC]
                vx += kr * ey
                vy -= kr * ex
                vz = vz if vz > 0.0 else 0.0
            S[_P] += vx * h
            S[_P + 1] += vy * h
            S[_P + 2] += vz * h
            S[_FL] = 1.0 if S[_P + 2] <= zf else 0.0
            S[_CE] = 1.0 if S[_P + 2] >= zc else 0.0
            S[_P + 2] = zf if S[_P + 2] < zf else (zc if S[_P + 2] > zc else S[_P + 2])
            S[_VF] += av * (vx - S[_VF])
            S[_VF + 1] += av * (vy - S[_VF + 1])
            S[_VF + 2] += av * (vz - S[_VF + 2])
        S[_E], S[_E + 1], S[_E + 2] = ex, ey, ez
        S[_T] += hs


def _rates(
    Q: Any, mb: Any, bx: Any, by: Any, bz: Any, Jk: Any, P: Any, Minv: Any, out: Any
) -> Any:  # pragma: no cover - numba
    """World velocity and angular velocity of the 6-DOF body at orientation ``Q``."""
    mwx = Q[0] * mb[0] + Q[1] * mb[1] + Q[2] * mb[2]
    mwy = Q[3] * mb[0] + Q[4] * mb[1] + Q[5] * mb[2]
    mwz = Q[6] * mb[0] + Q[7] * mb[1] + Q[8] * mb[2]
    fw = np.empty(3)
    fw[0] = P[_FG] + mwx * Jk[0] + mwy * Jk[3] + mwz * Jk[6]
    fw[1] = P[_FG + 1] + mwx * Jk[1] + mwy * Jk[4] + mwz * Jk[7]
    fw[2] = P[_FG + 2] + mwx * Jk[2] + mwy * Jk[5] + mwz * Jk[8]
    tw = np.empty(3)
    tw[0] = mwy * bz - mwz * by
    tw[1] = mwz * bx - mwx * bz
    tw[2] = mwx * by - mwy * bx
    wr = np.empty(6)
    for i in range(3):  # body frame = Q^T world
        wr[i] = Q[i] * fw[0] + Q[3 + i] * fw[1] + Q[6 + i] * fw[2]
        wr[3 + i] = Q[i] * tw[0] + Q[3 + i] * tw[1] + Q[6 + i] * tw[2]
    vb = Minv @ wr
    for i in range(3):
        out[i] = Q[3 * i] * vb[0] + Q[3 * i + 1] * vb[1] + Q[3 * i + 2] * vb[2]
        out[3 + i] = Q[3 * i] * vb[3] + Q[3 * i + 1] * vb[4] + Q[3 * i + 2] * vb[5]


def _rotate(Q: Any, wx: Any, wy: Any, wz: Any, h: Any, out: Any) -> Any:  # pragma: no cover - numba
    """``out = exp([ω]× h) Q`` (Rodrigues)."""
    th = math.sqrt(wx * wx + wy * wy + wz * wz) * h
    if th < 1e-15:
        for i in range(9):
            out[i] = Q[i]
        return
    kx, ky, kz = wx * h / th, wy * h / th, wz * h / th
    c, s, v = math.cos(th), math.sin(th), 1.0 - math.cos(th)
    R = np.array(
        [
            c + kx * kx * v, kx * ky * v - kz * s, kx * kz * v + ky * s,
            ky * kx * v + kz * s, c + ky * ky * v, ky * kz * v - kx * s,
            kz * kx * v - ky * s, kz * ky * v + kx * s, c + kz * kz * v,
        ]
    )  # fmt: skip
    for i in range(3):
        for j in range(3):
            out[3 * i + j] = R[3 * i] * Q[j] + R[3 * i + 1] * Q[3 + j] + R[3 * i + 2] * Q[6 + j]


def _resolved_kernel(
    B: Any, J: Any, S: Any, P: Any, Minv: Any, mb: Any
) -> Any:  # pragma: no cover - numba
    """The 6-DOF model over the field samples ``B`` (k, 3) (midpoint rule, ``nsub`` steps)."""
    hs = P[_H]
    nsub = int(P[_NSUB])
    h = hs / nsub
    Q = S[_Q : _Q + 9].copy()
    Qh = np.empty(9)
    r = np.empty(6)
    av = hs / P[_TAUV]
    av = av if av < 1.0 else 1.0
    zf, zc = P[_ZF] + P[_RC], P[_ZC] - P[_RC]
    for k in range(B.shape[0]):
        bx, by, bz = B[k, 0], B[k, 1], B[k, 2]
        Jk = J[k]
        p0 = S[_P : _P + 3].copy()
        for _ in range(nsub):
            _rates(Q, mb, bx, by, bz, Jk, P, Minv, r)
            _rotate(Q, r[3], r[4], r[5], 0.5 * h, Qh)
            _rates(Qh, mb, bx, by, bz, Jk, P, Minv, r)
            _rotate(Q, r[3], r[4], r[5], h, Qh)
            for i in range(9):
                Q[i] = Qh[i]
            for i in range(3):
                S[_P + i] += r[i] * h
            z = S[_P + 2]
            S[_FL] = 1.0 if z <= zf else 0.0
            S[_CE] = 1.0 if z >= zc else 0.0
            S[_P + 2] = zf if z < zf else (zc if z > zc else z)
        for i in range(3):
            S[_VF + i] += av * ((S[_P + i] - p0[i]) / hs - S[_VF + i])
        S[_E], S[_E + 1], S[_E + 2] = Q[0], Q[3], Q[6]
        S[_T] += hs
    for i in range(9):
        S[_Q + i] = Q[i]


def _far(x: Any, y: Any, z: Any, at: Any, reach: Any) -> Any:  # pragma: no cover - numba
    """``(x, y, z)`` lies more than ``reach`` from ``at`` (or ``at`` is NaN: never set)."""
    dx, dy, dz = x - at[0], y - at[1], z - at[2]
    return not math.sqrt(dx * dx + dy * dy + dz * dz) <= reach


def _drive_kernel(
    b: Any,
    ax: Any,
    ay: Any,
    az: Any,
    cycles: Any,
    magnitude: Any,
    px: Any,
    py: Any,
    pz: Any,
    map_at: Any,
    map_reach: Any,
    cmap: Any,
    limit: Any,
    field_at: Any,
    field_reach: Any,
    B: Any,
    cur: Any,
    F: Any,
    N: Any,
    n0: Any,
    sigma: Any,
    S: Any,
    P: Any,
) -> Any:  # pragma: no cover - numba
    """One tick of the 3-D loop: field samples, their currents, the averaged model.

    First the two caches: :data:`STALE_MAP` is returned (nothing done) when the measured
    position ``(px, py, pz)`` lies more than ``map_reach`` from ``map_at``, where the allocation
    map was built, and :data:`STALE_FIELD` when the robot lies more than ``field_reach`` from
    ``field_at``, where ``F`` was evaluated. Then the samples ``B`` (k, 3) rotating about
    ``(ax, ay, az)`` from the last field direction ``b``
    (:func:`~helixopt.runtime.field3d._samples_kernel`, ``b`` updated), their currents
    ``cur = B @ cmap`` (k, n) by the allocation map ``cmap`` (3, n), and, when every current is
    within its ``limit`` (n,), the averaged model over them (:func:`_averaged_kernel`).

    Returns the index ``k · n + c`` of the first current beyond its limit or NaN (nothing
    integrated; ``B`` and ``b`` are updated), or −1.
    """
    if _far(px, py, pz, map_at, map_reach):
        return STALE_MAP
    if _far(S[_P], S[_P + 1], S[_P + 2], field_at, field_reach):
        return STALE_FIELD
    _samples_kernel(b, ax, ay, az, cycles, magnitude, B)
    nc = cmap.shape[1]
    for k in range(B.shape[0]):
        b0, b1, b2 = B[k, 0], B[k, 1], B[k, 2]
        for c in range(nc):
            cur[k, c] = b0 * cmap[0, c] + b1 * cmap[1, c] + b2 * cmap[2, c]
    for k in range(B.shape[0]):
        for c in range(nc):
            if not abs(cur[k, c]) <= limit[c]:  # beyond the limit, or NaN
                return k * nc + c
    _averaged_kernel(cur, F, N, n0, sigma, S, P)
    return -1


#: :func:`_drive_kernel`'s codes: the allocation map, or the true field, must be rebuilt.
STALE_MAP, STALE_FIELD = -2, -3

_HELPERS = ("_wobble", "_filter_sample", "_turn_axis", "_field_at", "_rates", "_rotate")


@functools.cache
def kernels() -> tuple[Any, Any]:
    """The two kernels compiled by numba (first call), their helpers first."""
    from numba import njit

    g = globals()
    for name in _HELPERS:
        g[name] = njit(cache=True, nogil=True)(g[name])
    g["_averaged_kernel"] = avg = njit(cache=True, nogil=True)(g["_averaged_kernel"])
    res = njit(cache=True, nogil=True)(_resolved_kernel)
    return avg, res


@functools.cache
def drive_kernel() -> Any:
    """:func:`_drive_kernel` compiled by numba (first call; compiles :func:`kernels` first)."""
    from numba import njit

    kernels()
    g = globals()
    for name in ("_samples_kernel", "_far"):
        g[name] = njit(cache=True, nogil=True)(g[name])
    return njit(cache=True, nogil=True)(_drive_kernel)
