"""The plant's numba integrators: the averaged planar kinematics and the 6-DOF rigid body.

Both kernels advance a flat state vector ``S`` (layout ``_T`` … ``_NSTATE``) with a flat parameter
vector ``P`` (layout ``_P_HS`` … ``_NPARAM``) that :class:`helixopt.sim.plant.Plant` fills from the
robot and the disturbances; the random numbers come in as arrays, so the kernels are
deterministic functions of their inputs. They write one row per plant step into ``out`` (``t, x,
y, heading, vx_filtered, phase, vy_filtered`` and the status bits as a float).

:func:`averaged_step`, called once per control period, takes few arguments (each array argument
costs numba a fraction of a microsecond to unbox): ``S``, ``P`` and the impurities are views of
one buffer ``W`` (:func:`split_buffer`), and the random rows of all streams are side by side in
one array ``R`` (columns :data:`_R_NRM`, :data:`_R_UNI`, :data:`_R_IMP`; drawn by
:class:`_Pool`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Field rotation rates below this (rad/s) never count as a step-out.
_MIN_RATE = 0.1

# state vector layout (shared by both kernels where it makes sense); the first _NREPORT slots
# are what ``Plant.state`` reports, in its order (the heading wrapped and the motion heading are
# derived from _HEAD and the filtered velocity by _finish_report at the end of each call)
_T, _X, _Y, _HEADW, _MHEAD, _PHASE, _VXF, _VYF, _SO, _IND, _STUCKI = range(11)
_NREPORT = 11
_HEAD = 11  # heading, not wrapped
_ALPHA = 12
_NF = 13  # 13, 14, 15 filtered normalised B_{k-1} x B_k
_WF, _MF = 16, 17
_BP = 18  # 18, 19, 20 previous field sample
_HASPREV = 21
_DX, _DY, _DR = 22, 23, 24
_STUCKT = 25
_SENSE = 26  # rotation sense of the field axis relative to the body axis
_E = 27  # 27, 28, 29 last valid field axis
_BETA = 30
_AXF = 31  # resolved: filtered axial rotation rate
_Q = 32  # resolved: 32..40 rotation matrix (row-major)
_STEP = 41
_NC = 42  # averaged: global step counter for the noise blocks
_NC0 = 43  # averaged: noise block index of row 0 of the random rows R
_NSAMP = 44  # global field-sample counter (advanced by _averaged_kernel; resolved: by Plant)
_NOISE0 = 45  # averaged: sample index of row 0 of the field noise array
_GNEAR = 46  # 1 if the robot is surely within _P_GDIST of (_P_GX, _P_GY), set by _finish_report
_NSTATE = 47

# columns of the random rows R: 7 normals, then (with impurities) 2 uniforms and 2 normals per
# impurity (impurity i in columns _R_IMP + 2 i, _R_IMP + 2 i + 1)
_R_NRM, _R_UNI, _R_IMP = 0, 7, 9


class _Pool:
    """Rows of random numbers addressed by a global index, drawn in batches of ≥ 4096 rows.

    Several streams share one index (``(generator, row shape, uniform)`` each); one row holds
    the streams' rows flattened and side by side, in the order of the streams (so the kernels
    get one array). :meth:`cover` returns the whole buffer, whose row ``i`` is global row
    :attr:`base` ``+ i``, so a call passes it to the kernels with an offset instead of slicing.
    """

    def __init__(self, *streams: tuple[np.random.Generator, tuple[int, ...], bool]) -> None:
        self._streams = streams
        self.base = 0
        self._end = 0
        self._buf = np.empty((0, sum(math.prod(shape) for _, shape, _ in streams)))

    def cover(self, start: int, count: int) -> np.ndarray:
        """The buffer, holding at least global rows ``start … start + count − 1``."""
        if start >= self.base and start + count <= self._end:
            return self._buf
        if start < self.base:
            raise RuntimeError("random rows were already discarded")  # pragma: no cover
        keep = start - self.base
        need = count - max(0, self._end - start)
        buf = self._buf[keep:]
        if need > 0:
            n, old = max(need, 4096), buf
            buf = np.empty((old.shape[0] + n, old.shape[1]))
            buf[: old.shape[0]] = old
            col = 0
            for rng, shape, uniform in self._streams:  # each stream's draw as it always was
                size, width = (n, *shape), math.prod(shape)
                rows = rng.uniform(size=size) if uniform else rng.standard_normal(size)
                buf[old.shape[0] :, col : col + width] = rows.reshape(n, width)
                col += width
        self._buf = buf
        self.base = start
        self._end = start + buf.shape[0]
        return buf


# parameter vector layout
(
    _P_HS,
    _P_TAUF,
    _P_DPR,
    _P_WSO_PER_T,
    _P_CHI,
    _P_R,
    _P_KAPPA,
    _P_ANISO,
    _P_TEX,
    _P_TAU0,
    _P_BREF,
    _P_TILT,
    _P_KW,
    _P_DST,
    _P_FLOWX,
    _P_FLOWY,
    _P_OUS,
    _P_OUTAU,
    _P_DRS,
    _P_DRTAU,
    _P_DPAR,
    _P_DPERP,
    _P_DROT,
    _P_RMAX,
    _P_PSTICK,
    _P_TSTICK,
    _P_DIMP,
    _P_REGION,
    _P_X0,
    _P_Y0,
    _P_TAUV,
    _P_A,
    _P_B,
    _P_C,
    _P_APERP,
    _P_CPERP,
    _P_M,
    _P_NOISE,
    _P_NSUB,
    _P_GX,
    _P_GY,
    _P_GDIST,
) = range(42)
_NPARAM = 42
#: Offset of the impurities (m rows of 6) in the buffer W = S | P | impurities.
_W_IMP = _NSTATE + _NPARAM


# inline="always" (numba IR inlining into averaged_step, the same operations): fewer reference
# counts per call
@njit(cache=True, inline="always")
def split_buffer(W):  # pragma: no cover - numba
    """The views ``S``, ``P`` and impurities ``(m, 6)`` of one buffer ``W``."""
    m = (W.shape[0] - _W_IMP) // 6
    return W[:_NSTATE], W[_NSTATE:_W_IMP], W[_W_IMP:].reshape((m, 6))


@njit(cache=True)
def _field_update(S, P, bx, by, bz):  # pragma: no cover - numba
    """Update the robot's filtered view of the field with one sample."""
    hs = P[_P_HS]
    af = hs / P[_P_TAUF]
    if af > 1.0:
        af = 1.0
    bm = math.sqrt(bx * bx + by * by + bz * bz)
    if S[_HASPREV] > 0.5:
        px, py, pz = S[_BP], S[_BP + 1], S[_BP + 2]
        nx = py * bz - pz * by
        ny = pz * bx - px * bz
        nz = px * by - py * bx
        d = px * bx + py * by + pz * bz
        den = math.sqrt(px * px + py * py + pz * pz) * bm
        if den > 0.0:
            S[_NF] += af * (nx / den - S[_NF])
            S[_NF + 1] += af * (ny / den - S[_NF + 1])
            S[_NF + 2] += af * (nz / den - S[_NF + 2])
        else:
            S[_NF] -= af * S[_NF]
            S[_NF + 1] -= af * S[_NF + 1]
            S[_NF + 2] -= af * S[_NF + 2]
        nn = math.sqrt(S[_NF] ** 2 + S[_NF + 1] ** 2 + S[_NF + 2] ** 2)
        if nn > 1e-9:
            S[_E] = S[_NF] / nn
            S[_E + 1] = S[_NF + 1] / nn
            S[_E + 2] = S[_NF + 2] / nn
        if den > 0.0:
            dphi = math.atan2(nx * S[_E] + ny * S[_E + 1] + nz * S[_E + 2], d)
        else:
            dphi = 0.0
        S[_WF] += af * (dphi / hs - S[_WF])
        S[_MF] += af * (bm - S[_MF])
    else:
        S[_MF] = bm
        S[_HASPREV] = 1.0
    S[_BP] = bx
    S[_BP + 1] = by
    S[_BP + 2] = bz


@njit(cache=True)
def _common_drifts(S, P, h, nrm_row):  # pragma: no cover - numba
    """OU updates of D_x, D_y, D_r (exact discretisation)."""
    if P[_P_OUS] > 0.0:
        r = math.exp(-h / P[_P_OUTAU])
        q = P[_P_OUS] * math.sqrt(1.0 - r * r)
        S[_DX] = S[_DX] * r + q * nrm_row[3]
        S[_DY] = S[_DY] * r + q * nrm_row[4]
    if P[_P_DRS] > 0.0:
        r = math.exp(-h / P[_P_DRTAU])
        S[_DR] = S[_DR] * r + P[_P_DRS] * math.sqrt(1.0 - r * r) * nrm_row[5]


#: Share of a steric overlap taken up by the robot (the rest displaces the lighter impurity).
_ROBOT_SHARE = 0.3


@njit(cache=True)
def _impurities(S, P, h, vx, vy, imp, R, row, hn):  # pragma: no cover - numba
    """Move impurities, apply steric contact / trapping; return the position before the wall.

    ``R[row]`` is this noise block's row of random numbers (uniforms at :data:`_R_UNI`, the
    impurities' normals from :data:`_R_IMP` on) and ``hn`` its random-walk step (m), zero on
    steps without a noise update.
    """
    m = imp.shape[0]
    rr = P[_P_R]
    fx = P[_P_FLOWX] + S[_DX]
    fy = P[_P_FLOWY] + S[_DY]
    reg = P[_P_REGION]
    cx, cy = S[_X], S[_Y]  # the medium is homogeneous: impurities wrap around the robot
    stuck_i = int(S[_STUCKI])
    dxs, dys = 0.0, 0.0
    for i in range(m):
        ox, oy = imp[i, 0], imp[i, 1]
        imp[i, 0] += fx * h + hn * R[row, _R_IMP + 2 * i]
        imp[i, 1] += fy * h + hn * R[row, _R_IMP + 2 * i + 1]
        # leaving the square around the robot, an impurity re-enters on the other side
        if i != stuck_i:
            if imp[i, 0] - cx > reg:
                imp[i, 0] -= 2 * reg
            elif imp[i, 0] - cx < -reg:
                imp[i, 0] += 2 * reg
            if imp[i, 1] - cy > reg:
                imp[i, 1] -= 2 * reg
            elif imp[i, 1] - cy < -reg:
                imp[i, 1] += 2 * reg
        if imp[i, 5] > 0.0:
            imp[i, 5] -= h
        if i == stuck_i:
            dxs = imp[i, 0] - ox
            dys = imp[i, 1] - oy
    x, y = S[_X], S[_Y]
    if stuck_i >= 0:
        S[_STUCKT] -= h
        x += dxs
        y += dys
        if S[_STUCKT] <= 0.0:
            imp[stuck_i, 5] = P[_P_TSTICK]
            S[_STUCKI] = -1.0
            S[_STUCKT] = 0.0
    else:
        x += vx * h
        y += vy * h
        for i in range(m):
            ddx = x - imp[i, 0]
            ddy = y - imp[i, 1]
            d = math.sqrt(ddx * ddx + ddy * ddy)
            lim = imp[i, 2] + rr
            if d < lim:
                if imp[i, 4] < 0.5:  # a new contact
                    imp[i, 4] = 1.0
                    if imp[i, 3] > 0.5 and imp[i, 5] <= 0.0 and R[row, _R_UNI] < P[_P_PSTICK]:
                        S[_STUCKI] = float(i)
                        S[_STUCKT] = -P[_P_TSTICK] * math.log(max(R[row, _R_UNI + 1], 1e-300))
                        break
                if d > 1e-12:  # steric: the robot shoves the impurity aside and is deflected
                    ov = lim - d
                    x += _ROBOT_SHARE * ov * ddx / d
                    y += _ROBOT_SHARE * ov * ddy / d
                    imp[i, 0] -= (1.0 - _ROBOT_SHARE) * ov * ddx / d
                    imp[i, 1] -= (1.0 - _ROBOT_SHARE) * ov * ddy / d
            else:
                imp[i, 4] = 0.0
    return x, y


@njit(cache=True)
def _wall(rmax, x, y, ind):  # pragma: no cover - numba
    """The dish wall: the position held inside ``rmax`` and the in-dish flag ``ind`` (scalars
    only, so that numba counts no references on every step)."""
    r = math.sqrt(x * x + y * y)
    if r > rmax:
        x *= rmax / r
        y *= rmax / r
        ind = 0.0
    elif r < rmax - 1e-7:
        ind = 1.0
    return x, y, ind


@njit(cache=True)
def _status_bits(S):  # pragma: no cover - numba
    """The status flags of ``S``: 1 stepped out, 2 in the dish, 4 stuck (column 7 of ``out``)."""
    fl = 0
    if S[_SO] > 0.5:
        fl |= 1
    if S[_IND] > 0.5:
        fl |= 2
    if S[_STUCKI] >= 0.0:
        fl |= 4
    return fl


@njit(cache=True)
def _record(S, P, h, x, y, out, idx):  # pragma: no cover - numba
    """Velocity filter, position/time update and one output row (raw; finished in NumPy)."""
    av = h / P[_P_TAUV]
    if av > 1.0:
        av = 1.0
    S[_VXF] += av * ((x - S[_X]) / h - S[_VXF])
    S[_VYF] += av * ((y - S[_Y]) / h - S[_VYF])
    S[_X] = x
    S[_Y] = y
    S[_T] += h
    out[idx, 0] = S[_T]
    out[idx, 1] = x
    out[idx, 2] = y
    out[idx, 3] = S[_HEAD]
    out[idx, 4] = S[_VXF]
    out[idx, 5] = S[_PHASE]
    out[idx, 6] = S[_VYF]
    out[idx, 7] = _status_bits(S)


_TWO_PI = 2.0 * math.pi


#: Relative margin of the test behind ``S[_GNEAR]``: ``math.hypot`` (CPython's, used by the
#: plant's exact test) and ``sqrt(dx² + dy²)`` differ by a few 1e-16 relative at most.
_NEAR_MARGIN = 1e-9


@njit(cache=True)
def _finish_report(S, P):  # pragma: no cover - numba
    """The slots derived from the state at the end of a call: the heading wrapped to (−π, π]
    with the same operations as :func:`helixopt.core.checks.wrap_angle`, the motion heading, and
    ``S[_GNEAR]`` = 1 if the robot is surely nearer than ``P[_P_GDIST]`` to where the field
    matrix was evaluated (else 0: the plant then decides with its exact test)."""
    S[_HEADW] = math.pi - (math.pi - S[_HEAD]) % _TWO_PI
    S[_MHEAD] = math.atan2(S[_VYF], S[_VXF])
    dx, dy = S[_X] - P[_P_GX], S[_Y] - P[_P_GY]
    near = math.sqrt(dx * dx + dy * dy) < P[_P_GDIST] * (1.0 - _NEAR_MARGIN)
    S[_GNEAR] = 1.0 if near else 0.0


#: The slow and white-noise disturbances are updated every this many plant steps (exactly
#: discretised over the longer interval), which keeps the random-number cost low.
NOISE_EVERY = 10


# inline="always": see split_buffer
@njit(cache=True, inline="always")
def _averaged_kernel(B, nsub, S, P, imp, R, out):  # pragma: no cover - numba
    h = P[_P_HS] / nsub
    hn = NOISE_EVERY * h
    r_ou = math.exp(-hn / P[_P_OUTAU])
    q_ou = P[_P_OUS] * math.sqrt(1.0 - r_ou * r_ou)
    r_dr = math.exp(-hn / P[_P_DRTAU])
    q_dr = P[_P_DRS] * math.sqrt(1.0 - r_dr * r_dr)
    s_par = math.sqrt(2.0 * P[_P_DPAR] * hn)
    s_perp = math.sqrt(2.0 * P[_P_DPERP] * hn)
    s_imp = math.sqrt(2.0 * P[_P_DIMP] * hn)
    psi = P[_P_TILT]
    chi = P[_P_CHI]
    step = 0
    for k in range(B.shape[0]):
        _field_update(S, P, B[k, 0], B[k, 1], B[k, 2])
        S[_NSAMP] += 1.0
        for _ in range(nsub):
            omega = S[_WF]
            if omega < 0.0:
                omega = 0.0
            mf = S[_MF]
            wso = P[_P_WSO_PER_T] * mf
            if omega <= wso:
                wr = omega
                S[_SO] = 0.0
            else:
                wr = omega - math.sqrt(omega * omega - wso * wso)
                # a field that has (nearly) stopped rotating does not step the robot out
                S[_SO] = 1.0 if omega > _MIN_RATE else 0.0
            ex, ey = S[_E], S[_E + 1]
            ce = math.sqrt(ex * ex + ey * ey)
            alpha = S[_ALPHA]
            if ce > 1e-9 and omega > 0.0:
                thf = math.atan2(ey, ex)
                diff = thf - alpha
                # the body axis is a line: turn the short way, to within ±π/2 (a wrap modulo π,
                # not an angle wrap; headings are wrapped to (−π, π] by core.checks.wrap_angle)
                turns = math.floor(diff / math.pi + 0.5)
                diff = diff - math.pi * turns
                if P[_P_TAU0] <= 0.0:
                    alpha += diff
                elif mf > 0.0:
                    g = h * ce * mf / (P[_P_TAU0] * P[_P_BREF])
                    if g > 1.0:
                        g = 1.0
                    alpha += diff * g
                # field axis along the body axis (even number of half turns) or against it
                sense = 1.0 if (abs(int(turns)) % 2) == 0 else -1.0
                S[_SENSE] = sense
            else:
                sense = S[_SENSE]
            noisy = int(S[_NC]) % NOISE_EVERY == 0
            row = int(S[_NC]) // NOISE_EVERY - int(S[_NC0])
            hn_imp = 0.0
            if noisy:
                # OU drifts D_x, D_y, D_r; spin-top jitter and rotational Brownian as one kick
                S[_DX] = S[_DX] * r_ou + q_ou * R[row, _R_NRM + 3]
                S[_DY] = S[_DY] * r_ou + q_ou * R[row, _R_NRM + 4]
                S[_DR] = S[_DR] * r_dr + q_dr * R[row, _R_NRM + 5]
                var = P[_P_DROT]
                if P[_P_DST] > 0.0 and wso > 0.0:
                    q = wr / wso
                    if q > 1.0:
                        q = 1.0
                    var += P[_P_DST] * q
                alpha += math.sqrt(2.0 * var * hn) * R[row, _R_NRM + 2]
                hn_imp = s_imp
            S[_NC] += 1.0
            alpha += S[_DR] * h
            S[_ALPHA] = alpha
            # wobble cone: one Newton step per plant step on the transverse torque balance
            beta = 0.0
            if psi > 0.0 and mf > 0.0:
                beta = S[_BETA]
                qk = omega * P[_P_KW]
                sb, cb = math.sin(beta), math.cos(beta)
                sp_, cp_ = math.sin(psi - beta), math.cos(psi - beta)
                gb = mf * sp_ - qk * sb * cb
                dg = -mf * cp_ - qk * (cb * cb - sb * sb)
                if dg != 0.0:
                    beta -= gb / dg
                if beta < 0.0:
                    beta = 0.0
                elif beta > psi:
                    beta = psi
                S[_BETA] = beta
            S[_PHASE] += wr * h
            # swim direction: body axis oriented by the rotation sense and chirality
            ca, sa = math.cos(alpha), math.sin(alpha)
            ux, uy = sense * ca, sense * sa  # field axis direction (with its sense)
            sw = sense * chi
            hd = alpha + (0.0 if sw > 0 else math.pi)
            wob = beta * math.sin(S[_PHASE])
            hd += wob
            S[_HEAD] = hd
            vf = P[_P_DPR] * wr * ce * math.cos(beta)
            # swim velocity along (sw·u) rotated by the wobble (small-angle form)
            dxs, dys = sw * ca, sw * sa
            vx = vf * (dxs - wob * dys)
            vy = vf * (dys + wob * dxs)
            c2 = math.cos(2.0 * (alpha - P[_P_TEX]))
            vl = P[_P_KAPPA] * (1.0 + P[_P_ANISO] * c2) * wr * P[_P_R] * ce
            vx += vl * uy
            vy -= vl * ux
            vx += P[_P_FLOWX] + S[_DX]
            vy += P[_P_FLOWY] + S[_DY]
            if noisy and s_par > 0.0:
                bp = s_par * R[row, _R_NRM + 0]
                bn = s_perp * R[row, _R_NRM + 1]
                vx += (bp * ca - bn * sa) / h
                vy += (bp * sa + bn * ca) / h
            # (inline, not in a helper taking the arrays: numba would count references to
            # them with atomic operations on every step)
            if imp.shape[0] > 0:
                x, y = _impurities(S, P, h, vx, vy, imp, R, row, hn_imp)
            else:  # never stuck: the free motion of _impurities
                x, y = S[_X] + vx * h, S[_Y] + vy * h
            x, y, S[_IND] = _wall(P[_P_RMAX], x, y, S[_IND])
            _record(S, P, h, x, y, out, step)
            step += 1


@njit(cache=True)
def _rot_apply(Q, wx, wy, wz, h, Qn):  # pragma: no cover - numba
    """Qn = exp([w]× h) Q (Rodrigues), Q and Qn row-major 3x3 in flat arrays."""
    th = math.sqrt(wx * wx + wy * wy + wz * wz) * h
    if th < 1e-300:
        for i in range(9):
            Qn[i] = Q[i]
        return
    kx, ky, kz = wx * h / th, wy * h / th, wz * h / th
    c, s = math.cos(th), math.sin(th)
    t = 1.0 - c
    R00 = c + kx * kx * t
    R01 = kx * ky * t - kz * s
    R02 = kx * kz * t + ky * s
    R10 = ky * kx * t + kz * s
    R11 = c + ky * ky * t
    R12 = ky * kz * t - kx * s
    R20 = kz * kx * t - ky * s
    R21 = kz * ky * t + kx * s
    R22 = c + kz * kz * t
    for j in range(3):
        q0, q1, q2 = Q[j], Q[3 + j], Q[6 + j]
        Qn[j] = R00 * q0 + R01 * q1 + R02 * q2
        Qn[3 + j] = R10 * q0 + R11 * q1 + R12 * q2
        Qn[6 + j] = R20 * q0 + R21 * q1 + R22 * q2


@njit(cache=True)
def _body_rates(Q, P, mb0, mb1, mb2, bx, by, bz, cperp):  # pragma: no cover - numba
    """World angular velocity and axial speed of the overdamped body under m × B."""
    # moment in world = Q mb
    mx = Q[0] * mb0 + Q[1] * mb1 + Q[2] * mb2
    my = Q[3] * mb0 + Q[4] * mb1 + Q[5] * mb2
    mz = Q[6] * mb0 + Q[7] * mb1 + Q[8] * mb2
    tx = my * bz - mz * by
    ty = mz * bx - mx * bz
    tz = mx * by - my * bx
    # body-frame torque = Q^T T
    t0 = Q[0] * tx + Q[3] * ty + Q[6] * tz
    t1 = Q[1] * tx + Q[4] * ty + Q[7] * tz
    t2 = Q[2] * tx + Q[5] * ty + Q[8] * tz
    a, b, c = P[_P_A], P[_P_B], P[_P_C]
    det = a * c - b * b
    vax = -b / det * t0
    wax = a / det * t0
    w1 = t1 / cperp
    w2 = t2 / cperp
    wx = Q[0] * wax + Q[1] * w1 + Q[2] * w2
    wy = Q[3] * wax + Q[4] * w1 + Q[5] * w2
    wz = Q[6] * wax + Q[7] * w1 + Q[8] * w2
    return wx, wy, wz, vax, wax


@njit(cache=True)
def _resolved_kernel(B, nsub, S, P, R, out, cperp):  # pragma: no cover - numba
    hs = P[_P_HS]
    h = hs / nsub
    psi = P[_P_TILT]
    mm = P[_P_M]
    mb0, mb1, mb2 = mm * math.sin(psi), mm * math.cos(psi), 0.0
    Q = S[_Q : _Q + 9].copy()
    Qh = np.empty(9)
    Qn = np.empty(9)
    step = 0
    sub = 0
    for k in range(B.shape[0]):
        _field_update(S, P, B[k, 0], B[k, 1], B[k, 2])
        bx, by, bz = B[k, 0], B[k, 1], B[k, 2]
        xs, ys = S[_X], S[_Y]
        for _ in range(nsub):
            wx, wy, wz, vax, wax = _body_rates(Q, P, mb0, mb1, mb2, bx, by, bz, cperp)
            _rot_apply(Q, wx, wy, wz, 0.5 * h, Qh)
            wx, wy, wz, vax, wax = _body_rates(Qh, P, mb0, mb1, mb2, bx, by, bz, cperp)
            _rot_apply(Q, wx, wy, wz, h, Qn)
            for i in range(9):
                Q[i] = Qn[i]
            sub += 1
            if sub % 64 == 0:  # re-orthonormalise (Gram-Schmidt on the columns)
                c0 = math.sqrt(Q[0] ** 2 + Q[3] ** 2 + Q[6] ** 2)
                Q[0] /= c0
                Q[3] /= c0
                Q[6] /= c0
                d = Q[0] * Q[1] + Q[3] * Q[4] + Q[6] * Q[7]
                Q[1] -= d * Q[0]
                Q[4] -= d * Q[3]
                Q[7] -= d * Q[6]
                c1 = math.sqrt(Q[1] ** 2 + Q[4] ** 2 + Q[7] ** 2)
                Q[1] /= c1
                Q[4] /= c1
                Q[7] /= c1
                Q[2] = Q[3] * Q[7] - Q[6] * Q[4]
                Q[5] = Q[6] * Q[1] - Q[0] * Q[7]
                Q[8] = Q[0] * Q[4] - Q[3] * Q[1]
            S[_PHASE] += wax * h
            at = h / 0.05
            S[_AXF] += (at if at < 1.0 else 1.0) * (wax - S[_AXF])
            e1x, e1y = Q[0], Q[3]
            vx = vax * e1x
            vy = vax * e1y
            # wall rolling: κ ω_axial R to the right of the (signed) rotation axis
            alpha = math.atan2(e1y, e1x)
            kap = P[_P_KAPPA] * (1.0 + P[_P_ANISO] * math.cos(2.0 * (alpha - P[_P_TEX])))
            vx += kap * wax * P[_P_R] * e1y
            vy -= kap * wax * P[_P_R] * e1x
            if sub % nsub == 0:
                # slow disturbances and the record once per field sample
                _common_drifts(S, P, hs, R[step])
            vx += P[_P_FLOWX] + S[_DX]
            vy += P[_P_FLOWY] + S[_DY]
            if sub % nsub == 0:
                if P[_P_DPAR] > 0.0:
                    sp = math.sqrt(2.0 * P[_P_DPAR] / hs) * R[step, _R_NRM + 0]
                    sn = math.sqrt(2.0 * P[_P_DPERP] / hs) * R[step, _R_NRM + 1]
                    ca, sa = math.cos(alpha), math.sin(alpha)
                    # the kick is applied over this sub-step only, so scale to the sample
                    vx += (sp * ca - sn * sa) * nsub
                    vy += (sp * sa + sn * ca) * nsub
                if P[_P_DROT] > 0.0 or S[_DR] != 0.0:
                    dth = S[_DR] * hs + math.sqrt(2.0 * P[_P_DROT] * hs) * R[step, _R_NRM + 2]
                    _rot_apply(Q, 0.0, 0.0, dth, 1.0, Qn)
                    for i in range(9):
                        Q[i] = Qn[i]
            omega = S[_WF]
            S[_SO] = 1.0 if (omega > _MIN_RATE and abs(S[_AXF]) < 0.95 * omega) else 0.0
            sgn = 1.0 if S[_AXF] * P[_P_CHI] >= 0.0 else -1.0
            S[_HEAD] = alpha if sgn > 0 else alpha + math.pi
            xs, ys, S[_IND] = _wall(P[_P_RMAX], xs + vx * h, ys + vy * h, S[_IND])
        _record(S, P, hs, xs, ys, out, step)
        step += 1
    for i in range(9):
        S[_Q + i] = Q[i]
    _finish_report(S, P)


#: Returned by :func:`averaged_step` when the field samples are not all finite (nothing ran).
NOT_FINITE = -2
#: Returned by :func:`averaged_step` when the random-number arrays do not hold the rows that
#: the call needs (nothing ran; draw more and call again).
NEED_ROWS = -3


@njit(cache=True)
def averaged_step(B, noise, W, R, out):  # pragma: no cover - numba
    """One call of the averaged plant: checks, field noise, the kernel, the first status change.

    Parameters
    ----------
    B : ndarray (k, 3)
        Noiseless field samples, T; the noise ``P[_P_NOISE] · noise[n0 : n0 + k]`` (T), with
        ``n0 = S[_NSAMP] − S[_NOISE0]``, is added in place with the same two roundings as ``B
        += scale * noise`` in NumPy (none if the scale is 0; ``noise`` may then have 0 rows).
    noise : ndarray (n, 3)
        Pre-drawn standard normals of the field noise, row ``i`` for sample ``S[_NOISE0] + i``.
    W : ndarray
        ``S``, ``P`` (with ``P[_P_NSUB]`` plant steps per field sample) and the impurities in
        one buffer (:func:`split_buffer`).
    R : ndarray (rows, 7 + …)
        The random rows of ``_averaged_kernel``, row ``i`` for noise block ``S[_NC0] + i``. The
        caller passes whole arrays of pre-drawn random numbers with these offsets in ``S``, not
        per-call slices.
    out : ndarray (k · P[_P_NSUB], 8)
        One row per plant step, written by the kernel.

    Returns
    -------
    int
        :data:`NEED_ROWS` if ``noise`` or ``R`` end before the rows this call needs,
        :data:`NOT_FINITE` if a field sample is NaN or infinite (in both cases S is untouched);
        else the index of the first step whose status flags differ from those before the call,
        or -1. The step counter ``S[_STEP]`` has advanced by the number of steps.
    """
    S, P, imp = split_buffer(W)
    k = B.shape[0]
    nsub = int(P[_P_NSUB])
    scale = P[_P_NOISE]
    add = scale > 0.0
    n0 = int(S[_NSAMP]) - int(S[_NOISE0])
    nc, row0 = int(S[_NC]), int(S[_NC0])
    first, last = nc // NOISE_EVERY - row0, (nc + k * nsub - 1) // NOISE_EVERY - row0
    if (add and (n0 < 0 or n0 + k > noise.shape[0])) or first < 0 or last >= R.shape[0]:
        return NEED_ROWS
    for i in range(k):
        for j in range(3):
            b = B[i, j]
            if add:
                b = b + scale * noise[n0 + i, j]
            if not math.isfinite(b):
                return NOT_FINITE
            B[i, j] = b
    prev = _status_bits(S)
    nsteps = k * nsub
    _averaged_kernel(B, nsub, S, P, imp, R, out)
    S[_STEP] += nsteps
    _finish_report(S, P)
    for i in range(nsteps):
        if out[i, 7] != prev:
            return i
    return -1
