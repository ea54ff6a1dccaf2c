"""``helixopt export-c BUNDLE --out DIR``: C code for the bundle's allocation QP (CVXPYgen).

The allocation a rig solves per field sample is the QP

    minimise    Σ_k R_k I_k²          (the coils' power)
    subject to  G I + B_offset = B    (the requested field, T)
                |I_k| ≤ I_max,k       (the current limits, A)

with ``G`` the bundle's calibrated field matrix at the workspace centre and ``B`` the parameter.
CVXPYgen (the cvxpy project's code generator; ``pip install helixopt[codegen]``) writes a C
solver for it (OSQP, tolerances 1e-12) and, where a C compiler is present, a Python wrapper
that this command builds and checks: its currents must equal the Python real-time path
(:class:`helixopt.solvers.allocator.Allocator`) to 1e-6 A on free and saturated requests, and
its solve time is reported beside the Python path's. Fields beyond reach are the runtime's
``allocation_policy`` (scaling) and are not part of the generated QP.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from helixopt.core.atomic import write_text_atomic
from helixopt.core.exceptions import ConfigError
from helixopt.core.jsonio import dumps
from helixopt.runtime.bundle import load_bundle
from helixopt.runtime.runtime import in_plane_field
from helixopt.solvers.allocator import Allocator

__all__ = ["allocation_problem", "export_c"]

#: Agreement required between the generated solver and the Python real-time path, A.
CURRENT_TOL_A = 1e-6
#: OSQP settings of the generated solver; the C code gets a setter for each
#: (``helixopt_alloc_cpg_set_solver_eps_abs`` …), which a rig must call: the generated
#: defaults (1e-3) leave currents ~1e-3 A from the optimum.
SETTINGS = {"eps_abs": 1e-12, "eps_rel": 1e-12, "max_iter": 100000}


def allocation_problem(coils: Any) -> tuple[Any, Any, Any, Any]:
    """The allocation QP of ``coils`` as a DPP cvxpy problem.

    Returns (problem, field parameter in mT, current-limit parameter in A, currents). The field
    is scaled to mT (``G`` in mT/A) so that the equality rows and the bounds have comparable
    magnitudes for the first-order solver; the limits are a parameter (initialised to the
    bundle's) so that a rig can derate its coils without regenerating the code.
    """
    import cvxpy as cp  # the code-generation extra: optional, imported when used

    G = np.asarray(coils.field_matrix(), dtype=float) * 1e3
    off = np.asarray(coils.offset_field(), dtype=float) * 1e3
    h = np.asarray(coils.healthy, dtype=bool)
    n = G.shape[1]
    current = cp.Variable(n, name="currents")
    field_mT = cp.Parameter(3, name="field_mT")
    r = np.sqrt(np.asarray(coils.resistance, dtype=float))
    imax = np.asarray(coils.max_current, dtype=float)
    limit = cp.Parameter(n, name="max_current_A", nonneg=True)
    limit.value = np.where(h, imax, 0.0)
    cons = [G @ current + off == field_mT, cp.abs(current) <= limit]
    prob = cp.Problem(cp.Minimize(cp.sum_squares(cp.multiply(r, current))), cons)
    return prob, field_mT, limit, current


def _requests(coils: Any) -> dict[str, tuple[Any, np.ndarray]]:
    """Free requests (no limit binds) and saturated ones (current limits bind, within reach).

    The saturated ones are the same rotating 10 mT field on the coils derated to 60 % of the
    field's largest least-norm current (checked to be within the derated coils' reach).
    """
    t = np.arange(40) / 1000.0
    B = in_plane_field(0.3, 4.25, 10e-3, t)
    free = Allocator(coils)
    peak = float(np.abs(B @ free.pinv.T).max())
    for factor in (0.6, 0.7, 0.8, 0.9):
        tight = coils.replace(max_current=factor * peak)
        alloc = Allocator(tight)
        if np.all(alloc.reach(B) >= np.linalg.norm(B, axis=1) * 1.001):
            return {"free": (coils, B), "saturated": (tight, B)}
    raise ConfigError("could not derate the coils into saturation within reach")


def export_c(bundle: str | Path, out_dir: str | Path, *, build: bool = True) -> dict[str, Any]:
    """Generate the C solver of the bundle's allocation QP and (with ``build``) check it.

    Returns
    -------
    dict
        What was generated, and with a build: the largest current difference to the Python
        real-time path per request kind (A), and the median solve times of both (µs).

    Raises
    ------
    ConfigError
        CVXPYgen is not installed (``pip install helixopt[codegen]``), or the generated
        solver's currents differ from the Python path by more than 1e-6 A.
    """
    if importlib.util.find_spec("cvxpygen") is None:
        raise ConfigError("export-c needs CVXPYgen: pip install 'helixopt[codegen]' (cvxpygen)")
    from cvxpygen import cpg

    b = load_bundle(bundle)
    coils = b.coils()
    prob, field_mT, limit, current = allocation_problem(coils)
    out = Path(out_dir).resolve()
    code = out / "allocation_qp"
    if code.exists():
        shutil.rmtree(code)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    cwd = os.getcwd()
    os.chdir(out)  # CVXPYgen imports the wrapper as the package "<code_dir>.cpg_solver"
    try:
        cpg.generate_code(
            prob, code_dir=code.name, solver="OSQP", prefix="helixopt_alloc", wrapper=build,
            solver_opts=SETTINGS, enable_settings=list(SETTINGS),
        )  # fmt: skip
    finally:
        os.chdir(cwd)
    report: dict[str, Any] = {
        "bundle": str(bundle),
        "code_dir": str(code),
        "n_coils": coils.n_coils,
        "solver": "OSQP (CVXPYgen)",
        "generate_and_build_s": round(time.perf_counter() - t0, 2),
        "built": bool(build),
    }
    if build:
        report.update(_check(code, prob, field_mT, limit, current, coils))
    write_text_atomic(out / "export_c.json", dumps(report, indent=2) + "\n")
    return report


def _check(
    code: Path, prob: Any, field_mT: Any, limit: Any, current: Any, coils: Any
) -> dict[str, Any]:
    """Solve free and saturated requests with the generated solver and the Python path."""
    sys.path.insert(0, str(code.parent))
    try:  # the package CVXPYgen just generated and built
        cpg_solve = importlib.import_module(f"{code.name}.cpg_solver").cpg_solve
    finally:
        sys.path.pop(0)
    prob.register_solve("CPG", cpg_solve)
    out: dict[str, Any] = {}
    for kind, (system, B) in _requests(coils).items():
        alloc = Allocator(system)
        limit.value = np.where(system.healthy, system.max_current, 0.0)
        worst, t_c, t_py = 0.0, [], []
        for k, row in enumerate(B):
            field_mT.value = row * 1e3
            t0 = time.perf_counter()
            updated = ["field_mT"] + (["max_current_A"] if k == 0 else [])
            prob.solve(method="CPG", updated_params=updated, **SETTINGS)
            t_c.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            ref = alloc(row)
            t_py.append(time.perf_counter() - t0)
            worst = max(worst, float(np.max(np.abs(current.value - ref))))
        out[f"max_current_diff_A_{kind}"] = worst
        out[f"limit_binds_{kind}"] = bool(
            np.any(np.abs(alloc(B)) >= 0.999 * np.asarray(system.max_current))
        )
        out[f"solve_median_us_generated_{kind}"] = round(float(np.median(t_c)) * 1e6, 2)
        out[f"solve_median_us_python_{kind}"] = round(float(np.median(t_py)) * 1e6, 2)
        if worst > CURRENT_TOL_A:
            raise ConfigError(
                f"the generated solver's currents differ from the Python real-time path by "
                f"{worst:.3g} A on {kind} requests (> {CURRENT_TOL_A} A)"
            )
    return out
