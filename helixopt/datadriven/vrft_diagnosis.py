"""Why a constrained VRFT design is infeasible: the estimate of δ, or the controller class.

When no θ meets |δ̂(e^{jω}, θ)| ≤ δ_N, :func:`diagnose` re-solves the same (compiled) problem
to find the smallest bound the class reaches on these data, δ*, and compares the gap
δ* − δ_N with what the FIR estimate itself can be wrong by:

* **tail** — the FIR δ̂ at the best θ still carries ≥ :data:`TAIL_LIMIT` of its energy in its
  last 10 % of taps: ℓ is too short; a longer FIR (or more samples, ℓ ≤ N/2) would help;
* **noise** — δ* − δ_N is within the FIR noise band b (at the certificate's confidence): the
  data cannot tell whether the class meets δ_N; ≈ N (b / (δ* − δ_N))² samples would;
* **class** — otherwise: even allowing for the band, no controller of the class reaches δ_N;
  a larger δ_N, a slower reference model or a larger class would;
* **bounds** — the other constraints (gain boxes, zero radius, |C| limits) are infeasible
  with any δ_N.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from helixopt.datadriven.vrft_delta import DeltaModel, max_fir_length

__all__ = ["TAIL_LIMIT", "InfeasibilityDiagnosis", "diagnose"]

#: Fraction of the FIR's energy in its last 10 % of taps above which ℓ counts as too short.
TAIL_LIMIT = 0.05
#: Largest δ_N tried when searching for the smallest feasible bound.
_DELTA_MAX = 64.0
#: Bisection steps on δ_N (relative precision ~ 2⁻¹⁴ of the bracket).
_BISECTION_STEPS = 14


@dataclass(frozen=True)
class InfeasibilityDiagnosis:
    """The dominant cause of an infeasible constrained design.

    Attributes
    ----------
    cause : str
        ``"tail"``, ``"noise"``, ``"class"`` or ``"bounds"`` (see the module docstring).
    delta_min : float or None
        δ*: the smallest δ_N for which the constraints are feasible on these data (None for
        ``"bounds"``).
    noise_band : float or None
        The FIR noise band max_ω b(ω, θ*) at θ* (the design at δ*).
    fir_tail : float or None
        Energy fraction of δ̂(θ*) in its last 10 % of taps.
    fir_length : int
        ℓ used.
    suggestion : str
        What would help, with numbers.
    """

    cause: str
    delta_min: float | None
    noise_band: float | None
    fir_tail: float | None
    fir_length: int
    suggestion: str


def fir_tail(h: np.ndarray) -> float:
    """Fraction of ‖h‖ in the last 10 % of the taps (at least one)."""
    tail = h[-max(1, h.size // 10) :]
    return float(np.linalg.norm(tail) / max(np.linalg.norm(h), 1e-300))


def diagnose(
    problem: Any,
    values: dict[str, Any],
    delta: DeltaModel,
    grid: np.ndarray,
    delta_n: float,
    confidence: float,
    n_samples: int,
    solver: str,
) -> InfeasibilityDiagnosis:
    """Find δ* by bisection on the compiled problem and name the dominant cause.

    Parameters
    ----------
    problem : VRFTProblem
        The infeasible problem (re-solved with other ``delta_n``).
    values : dict
        Its Parameter values.
    delta : DeltaModel
        The FIR estimate.
    grid : numpy.ndarray
        Constraint grid, rad/sample.
    delta_n : float
        The requested bound.
    confidence : float
        Level of the noise band.
    n_samples : int
        N.
    solver : str
        cvxpy solver.

    Returns
    -------
    InfeasibilityDiagnosis
    """

    def solve(dn: float) -> np.ndarray | None:
        rep = problem.solve(solver, warm_start=False, **{**values, "delta_n": dn})
        return np.asarray(rep.primal["theta"]) if rep.status == "optimal" else None

    ell = delta.ell
    if solve(_DELTA_MAX) is None:
        return InfeasibilityDiagnosis(
            "bounds", None, None, None, ell,
            "the gain, zero-location or |C| bounds are infeasible for any δ_N: loosen them",
        )  # fmt: skip
    lo, hi = delta_n, _DELTA_MAX
    theta = solve(hi)
    for _ in range(_BISECTION_STEPS):
        mid = math.sqrt(lo * hi) if hi > 2 * lo else 0.5 * (lo + hi)
        t = solve(mid)
        if t is None:
            lo = mid
        else:
            hi, theta = mid, t
    assert theta is not None
    band = float(np.max(delta.band_scale(grid, confidence)) * delta.noise_level(theta))
    tail = fir_tail(delta.h(theta))
    gap = hi - delta_n
    cap = max_fir_length(n_samples)
    if tail >= TAIL_LIMIT:
        if ell < cap:
            hint = f"a longer FIR, e.g. Stability(fir_length={min(2 * ell, cap)}), would help"
        else:
            hint = (
                f"ℓ is at its cap ({cap} = min(N/2, DEFAULTS.max_fir_length)); "
                f"N ≥ {4 * ell} samples would allow ℓ = {2 * ell}"
            )
        cause, text = "tail", f"estimation: the FIR δ̂ is truncated (tail {tail:.3f}); {hint}"
    elif gap <= band:
        need = math.ceil(n_samples * (band / max(gap, 1e-12)) ** 2)
        cause = "noise"
        text = (
            f"estimation: noise — δ* − δ_N = {gap:.3g} is within the FIR noise band ±{band:.3g} "
            f"({confidence:.0%}); the data cannot tell whether the class meets δ_N. About "
            f"N = {need} samples (now {n_samples}) would"
        )
    else:
        cause = "class"
        text = (
            f"controller class / δ_N: the smallest bound reached is δ* = {hi:.4g} > δ_N = "
            f"{delta_n:.4g} by more than the FIR noise band ±{band:.3g}; use δ_N ≥ "
            f"{hi + band:.3g}, a slower reference model or a larger controller class"
        )
    return InfeasibilityDiagnosis(cause, hi, band, tail, ell, text)
