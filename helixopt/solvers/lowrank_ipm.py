"""A structured interior point for the weighted ε-SVR with a low-rank kernel factor.

:func:`lowrank_ipm` solves the SVR primal (eq. 20) in features ``Z`` (``K = Z Zᵀ``) — the same
problem as :class:`helixopt.convex.svr.WeightedSVRPrimal` and, through its multipliers,
:class:`~helixopt.convex.svr.WeightedSVRDual` — by a Mehrotra predictor-corrector method that
reduces each Newton step to one (r+1)×(r+1) dense system. numpy and scipy only.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg as sla

from helixopt.core.exceptions import ConfigError
from helixopt.solvers.kernels import single_blas_thread

__all__ = ["LOWRANK_IPM", "lowrank_ipm"]

#: Name of helixopt's structured interior-point solver for low-rank factors (see
#: :func:`lowrank_ipm`); accepted by ``solve(solver=...)`` of both SVR problems.
LOWRANK_IPM = "LOWRANK_IPM"


def lowrank_ipm(
    Z: np.ndarray,
    y: np.ndarray,
    C: np.ndarray,
    epsilon: float,
    *,
    tol_feas: float = 1e-8,
    tol_mu: float = 1e-9,
    max_iter: int = 100,
) -> dict[str, Any]:
    """Mehrotra predictor-corrector interior point for the SVR primal (eq. 20) in features Z.

    The same problem as :class:`WeightedSVRPrimal` (and, through its multipliers, the dual):
    variables w (r), b, ξ, ξ* ≥ 0 with slacks s₁ = z_iᵀw + b + ξ_i − y_i + ε ≥ 0 and
    s₂ = y_i − z_iᵀw − b + ξ_i* + ε ≥ 0, multipliers α, α*, ν, ν*. Each Newton step eliminates
    the 8n sample-wise unknowns in closed form and solves one (r+1)×(r+1) system
    ``(E + Z̃ᵀΘZ̃) Δ(w, b) = ...`` with Z̃ = [Z, 1] and Θ_i the harmonic combinations of the
    barrier weights (Θ → 0 inside the tube and for bounded SVs, large only for free SVs). The
    cost per iteration is one n×r product Z̃ᵀΘZ̃ (BLAS), O(n r²), against a sparse LDLᵀ of the
    (6n+r)-dimensional KKT system in a general solver.

    Parameters
    ----------
    Z : numpy.ndarray, shape (n, r)
        Features (a factor of K).
    y : numpy.ndarray, shape (n,)
        Targets.
    C : numpy.ndarray, shape (n,)
        Per-sample bounds, all > 0 (drop zero-weight samples first).
    epsilon : float
        Tube half-width, ≥ 0.
    tol_feas : float, optional
        Stop when primal residuals / (1 + max|y|) and dual residuals / (1 + max C) fall below.
    tol_mu : float, optional
        ... and the mean complementarity below ``tol_mu·(1 + max C)``.
    max_iter : int, optional
        Iteration limit.

    Returns
    -------
    dict
        ``status`` ("optimal", "optimal_inaccurate" when the limit was hit with residuals
        < 1e-6, else "solver_error"), ``iterations``, ``objective``, ``w``, ``b``, ``xi``,
        ``xi_star``, ``alpha``, ``alpha_star``, ``nu``, ``nu_star``, ``mu``, ``primal_residual``,
        ``dual_residual``.
    """
    with single_blas_thread():
        return _lowrank_ipm(Z, y, C, epsilon, tol_feas, tol_mu, max_iter)


def _lowrank_ipm(
    Z: np.ndarray,
    y: np.ndarray,
    C: np.ndarray,
    epsilon: float,
    tol_feas: float,
    tol_mu: float,
    max_iter: int,
) -> dict[str, Any]:
    Z = np.asarray(Z, dtype=float)
    y = np.asarray(y, dtype=float)
    C = np.asarray(C, dtype=float)
    n, r = Z.shape
    if np.any(C <= 0):
        raise ConfigError(
            "LOWRANK_IPM needs C_i > 0 for every sample; drop samples of weight 0 first"
        )
    Zt = np.hstack([Z, np.ones((n, 1))])
    E = np.ones(r + 1)
    E[-1] = 0.0
    v = np.zeros(r + 1)
    ysc, csc = 1.0 + float(np.abs(y).max()), 1.0 + float(C.max())
    xi, xs, s1, s2 = (np.ones(n) for _ in range(4))
    a, as_, nu, nus = (C / 2 for _ in range(4))
    best: dict[str, Any] | None = None
    it = 0
    for it in range(max_iter + 1):
        f = Zt @ v
        r_v = E * v - Zt.T @ (a - as_)
        r_xi, r_xs = C - a - nu, C - as_ - nus
        r1 = s1 - f - xi + y - epsilon
        r2 = s2 + f - xs - y - epsilon
        mu = float(s1 @ a + s2 @ as_ + xi @ nu + xs @ nus) / (4 * n)
        pres = max(float(np.abs(r1).max()), float(np.abs(r2).max())) / ysc
        dres = (
            max(float(np.abs(r_v).max()), float(np.abs(r_xi).max()), float(np.abs(r_xs).max()))
            / csc
        )
        merit = max(pres, dres, mu / csc)
        if best is None or merit < best["merit"]:
            # the iterates are rebound, never changed in place: references, not copies
            best = {
                "merit": merit,
                "w": v[:r],
                "b": float(v[r]),
                "xi": xi,
                "xi_star": xs,
                "alpha": a,
                "alpha_star": as_,
                "nu": nu,
                "nu_star": nus,
                "s1": s1,
                "s2": s2,
                "mu": mu,
                "primal_residual": pres,
                "dual_residual": dres,
                "iterations": it,
            }
        if (pres < tol_feas and dres < tol_feas and mu < tol_mu * csc) or it == max_iter:
            break
        d1, e1, d2, e2 = a / s1, nu / xi, as_ / s2, nus / xs
        th1, th2 = d1 * e1 / (d1 + e1), d2 * e2 / (d2 + e2)
        # Schur complement Z̃ᵀΘZ̃: one symmetric rank-n update (BLAS-3 syrk, half a GEMM)
        W = np.sqrt(th1 + th2)[:, None] * Zt
        M = sla.blas.dsyrk(1.0, W, trans=1, lower=False)
        M = np.triu(M) + np.triu(M, 1).T
        M[np.diag_indices(r + 1)] += E
        try:
            lu = sla.lu_factor(M, check_finite=True)
        except (ValueError, np.linalg.LinAlgError):
            break

        state = (Zt, M, lu, r1, r2, r_xi, r_xs, r_v, a, as_, xi, xs, s1, s2, d1, e1, d2, e2)

        def newton(rc1, rc2, rc3, rc4, state=state):
            return _ipm_newton(state, rc1, rc2, rc3, rc4)

        max_step = _ipm_max_step
        point = (xi, xs, s1, s2, a, as_, nu, nus)
        aff = newton(s1 * a, s2 * as_, xi * nu, xs * nus)
        al = max_step(point, aff[1:])
        mu_aff = sum(
            float((p_ + al * d_) @ (q_ + al * e_))
            for p_, d_, q_, e_ in (
                (s1, aff[3], a, aff[5]),
                (s2, aff[4], as_, aff[6]),
                (xi, aff[1], nu, aff[7]),
                (xs, aff[2], nus, aff[8]),
            )
        ) / (4 * n)
        sm = (mu_aff / mu) ** 3 * mu
        cor = newton(
            s1 * a + aff[3] * aff[5] - sm,
            s2 * as_ + aff[4] * aff[6] - sm,
            xi * nu + aff[1] * aff[7] - sm,
            xs * nus + aff[2] * aff[8] - sm,
        )
        al = min(1.0, 0.99 * max_step(point, cor[1:]))
        v = v + al * cor[0]
        xi, xs, s1, s2 = xi + al * cor[1], xs + al * cor[2], s1 + al * cor[3], s2 + al * cor[4]
        a, as_, nu, nus = a + al * cor[5], as_ + al * cor[6], nu + al * cor[7], nus + al * cor[8]
    assert best is not None
    ok = best["primal_residual"] < tol_feas and best["dual_residual"] < tol_feas
    ok = ok and best["mu"] < tol_mu * csc
    best["polished"] = False
    if best["primal_residual"] < 1e-6 and best["dual_residual"] < 1e-6:
        polished = _ipm_polish(Z, y, C, epsilon, best)
        if polished is not None:
            best.update(polished)
            best["polished"] = True
            ok = True
    if ok:
        status = "optimal"
    elif max(best["primal_residual"], best["dual_residual"], best["mu"] / csc) < 1e-6:
        status = "optimal_inaccurate"
    else:
        status = "solver_error"
    best["status"] = status
    best["objective"] = 0.5 * float(best["w"] @ best["w"]) + float(
        C @ (best["xi"] + best["xi_star"])
    )
    for key in ("merit", "s1", "s2"):
        best.pop(key)
    return best


def _ipm_polish(
    Z: np.ndarray, y: np.ndarray, C: np.ndarray, epsilon: float, pt: dict[str, Any]
) -> dict[str, Any] | None:
    """Exact solution on the active set guessed from an interior point (as OSQP polishes).

    Each sample is classified by comparing multipliers with their slacks: α_i > s1_i means the
    upper tube constraint is active, and then ν_i > ξ_i means α_i < C_i (a free SV), else
    α_i = C_i. With β fixed at ±C_i on bounded SVs and 0 off the tube, the free coefficients
    and the bias solve the linear KKT system ``z_jᵀw + b = y_j ∓ ε`` (free j),
    ``Σβ = 0``, ``w = Zᵀβ``. The result is accepted only if it satisfies every KKT condition
    to 1e-9 (relative); otherwise None (the interior point stands).
    """
    a, s, nu, nus, xi, xs = (
        pt[k] for k in ("alpha", "alpha_star", "nu", "nu_star", "xi", "xi_star")
    )
    up = a > pt["s1"]
    lo = s > pt["s2"]
    if np.any(up & lo):
        return None
    free_up, bnd_up = up & (nu > xi), up & (nu <= xi)
    free_lo, bnd_lo = lo & (nus > xs), lo & (nus <= xs)
    beta = np.zeros(len(y))
    beta[bnd_up], beta[bnd_lo] = C[bnd_up], -C[bnd_lo]
    F = np.flatnonzero(free_up | free_lo)
    target = np.where(free_up, y - epsilon, y + epsilon)[F]
    wB = Z.T @ beta
    if F.size:
        ZF = Z[F]
        m = F.size
        Ksys = np.zeros((m + 1, m + 1))
        Ksys[:m, :m] = ZF @ ZF.T
        Ksys[:m, m] = 1.0
        Ksys[m, :m] = 1.0
        rhs = np.r_[target - ZF @ wB, -beta.sum()]
        sol, *_ = np.linalg.lstsq(Ksys, rhs, rcond=None)
        beta[F] = sol[:m]
        b = float(sol[m])
    else:
        b = float(pt["b"])
    w = Z.T @ beta
    f = Z @ w + b
    scale = 1.0 + float(np.abs(y).max())
    tol = 1e-9 * scale
    ctol = 1e-9 * (1.0 + float(C.max()))
    resid = y - f
    inside = ~(up | lo)
    checks = (
        np.all(np.abs(resid[inside]) <= epsilon + tol),
        np.all(resid[bnd_up] >= epsilon - tol),
        np.all(-resid[bnd_lo] >= epsilon - tol),
        np.all((beta[free_up] >= -ctol) & (beta[free_up] <= C[free_up] + ctol)),
        np.all((beta[free_lo] <= ctol) & (beta[free_lo] >= -C[free_lo] - ctol)),
        np.all(np.abs(resid[F] - np.where(free_up, epsilon, -epsilon)[F]) <= tol),
        abs(float(beta.sum())) <= ctol,
    )
    if not all(checks):
        return None
    alpha = np.clip(np.maximum(beta, 0.0), 0.0, C)
    alpha_star = np.clip(np.maximum(-beta, 0.0), 0.0, C)
    xi_new = np.maximum(resid - epsilon, 0.0)
    xs_new = np.maximum(-resid - epsilon, 0.0)
    return {
        "w": w,
        "b": b,
        "alpha": alpha,
        "alpha_star": alpha_star,
        "nu": C - alpha,
        "nu_star": C - alpha_star,
        "xi": xi_new,
        "xi_star": xs_new,
    }


def _ipm_newton(state: tuple, rc1, rc2, rc3, rc4) -> tuple:
    """One reduced Newton solve of :func:`lowrank_ipm` (see there for the elimination)."""
    Zt, M, lu, r1, r2, r_xi, r_xs, r_v, a, as_, xi, xs, s1, s2, d1, e1, d2, e2 = state
    th1, th2 = d1 * e1 / (d1 + e1), d2 * e2 / (d2 + e2)
    q1, q2 = r1 - rc1 / a, r2 - rc2 / as_
    t1, t2 = r_xi + rc3 / xi, r_xs + rc4 / xs
    p1 = t1 + e1 * (d1 * q1 - t1) / (d1 + e1)
    p2 = t2 + e2 * (d2 * q2 - t2) / (d2 + e2)
    rhs = Zt.T @ (p1 - p2) - r_v
    dv = sla.lu_solve(lu, rhs)
    dv = dv + sla.lu_solve(lu, rhs - M @ dv)  # one step of iterative refinement
    g = Zt @ dv
    dxi = (d1 * q1 - t1 - d1 * g) / (d1 + e1)
    dxs = (d2 * q2 - t2 + d2 * g) / (d2 + e2)
    da, das = p1 - th1 * g, p2 + th2 * g
    ds1, ds2 = (-rc1 - s1 * da) / a, (-rc2 - s2 * das) / as_
    return dv, dxi, dxs, ds1, ds2, da, das, r_xi - da, r_xs - das


def _ipm_max_step(point: tuple, direction: tuple) -> float:
    """Largest step in [0, 1] keeping every array of ``point`` non-negative."""
    steps = [1.0]
    for p_, d_ in zip(point, direction, strict=True):
        neg = d_ < 0
        if neg.any():
            steps.append(float(np.min(-p_[neg] / d_[neg])))
    return min(steps)
