"""The independent peer of every allocation test: the allocation QP written out in cvxpy.

min Σ R I² s.t. G I + B_off = B, |I| ≤ I_max, failed coils = 0, Σ R I² ≤ P_max, solved by
Clarabel in mT and A, written here from the problem statement (not from helixopt's problem).
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np


def cvxpy_allocation(system, B: np.ndarray, p: np.ndarray | None, *, tol: float = 1e-10):
    """The currents (A) of the QP above, or None when Clarabel finds it infeasible."""
    cur = cp.Variable(system.n_coils)
    G = system.field_matrix(p) * 1e3  # mT/A
    off = system.offset_field(p) * 1e3
    R = np.asarray(system.resistance)
    cons = [G @ cur + off == np.asarray(B) * 1e3, cp.abs(cur) <= system.max_current]
    if system.failed:
        cons.append(cur[list(system.failed)] == 0)
    if system.max_power is not None:
        cons.append(cp.sum(cp.multiply(R, cp.square(cur))) <= system.max_power)
    prob = cp.Problem(cp.Minimize(cp.sum(cp.multiply(R, cp.square(cur)))), cons)
    prob.solve(solver="CLARABEL", tol_gap_abs=tol, tol_gap_rel=tol, tol_feas=tol)
    return None if prob.status not in ("optimal", "optimal_inaccurate") else cur.value
