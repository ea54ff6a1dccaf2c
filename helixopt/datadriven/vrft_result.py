"""The result of a VRFT design: θ, the controller, the solve report and the certificate."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

from helixopt.convex.base import SolveReport

__all__ = ["VRFTCertificate", "VRFTResult"]


@dataclass(frozen=True)
class VRFTCertificate:
    """What the data say about the tuned loop.

    Attributes
    ----------
    delta_hinf : float or None
        ‖δ̂(θ)‖∞ of the FIR estimate on a dense grid (``DEFAULTS.dense_grid`` points); the
        small-gain condition asks for < 1. ``None`` when the data are too short for an FIR.
    delta_grid_max : float or None
        max_k |δ̂(e^{jω_k}, θ)| on the constraint grid.
    delta_n : float or None
        The imposed bound δ_N (``None`` without the stability constraint).
    fir_length : int or None
        ℓ, samples.
    fir_tail : float or None
        ‖last 10 % of δ̂'s coefficients‖ / ‖δ̂‖: large values mean ℓ is too short.
    grid : numpy.ndarray
        Grid frequencies in rad/s (empty without an FIR).
    delta_on_grid : numpy.ndarray
        |δ̂(e^{jω_k dt}, θ)| on the grid.
    binding : tuple of str
        Labels of the constraints that bind at the solution.
    binding_freqs : numpy.ndarray
        Grid frequencies (rad/s) where the stability constraint binds.
    small_gain : bool or None
        ``delta_hinf < 1``: the estimated small-gain condition holds (a data-based, not a
        worst-case, guarantee; it assumes a stable plant).
    cost : float
        The VRFT criterion ‖b − Φθ‖²/N at θ (plain least squares, also for IV designs).
    n_samples : int
        Rows of the fit.
    delay : int
        Samples by which target and regressors were delayed to keep F causal.
    prefilter : str
        Which prefilter was used.
    instrument : str
        ``"none"``, ``"second experiment"`` or ``"arx(na, nb, nk)"``.
    linear_loop_only : bool
        True in D²-OIC mode: the stability estimate concerns the linear loop (u, y) only.
    fir_rule : str or None
        How ℓ was chosen: ``"bic"`` (from the data) or ``"given"``.
    noise_band : float or None
        max over the grid of the FIR noise band b(ω, θ) at ``confidence``: with white
        Gaussian residuals, |δ̂ − δ_ℓ| ≤ b at each grid frequency with that probability
        (δ_ℓ the best ℓ-tap FIR; the truncation beyond ℓ is not covered, see ``fir_tail``).
    delta_upper : float or None
        max over the grid of |δ̂| + b: the upper confidence edge of ‖δ̂‖∞ on the grid.
    confidence : float or None
        Level of the band.
    robust : bool
        Whether the constraint included the band (``Stability(robust=True)``).
    small_gain_upper : bool or None
        The small-gain condition holds at the band's upper edge too (``delta_upper < 1``
        and ``delta_hinf < 1``).
    """

    delta_hinf: float | None
    delta_grid_max: float | None
    delta_n: float | None
    fir_length: int | None
    fir_tail: float | None
    grid: np.ndarray
    delta_on_grid: np.ndarray
    binding: tuple[str, ...]
    binding_freqs: np.ndarray
    small_gain: bool | None
    cost: float
    n_samples: int
    delay: int
    prefilter: str
    instrument: str
    linear_loop_only: bool = False
    fir_rule: str | None = None
    noise_band: float | None = None
    delta_upper: float | None = None
    confidence: float | None = None
    robust: bool = False
    small_gain_upper: bool | None = None

    def summary(self) -> str:
        """Printable multi-line summary."""

        def f(x: float | None) -> str:
            return "n/a" if x is None else f"{x:.4f}"

        return "\n".join(
            [
                f"VRFT cost J      {self.cost:.6e}",
                f"samples / delay  {self.n_samples} / {self.delay}",
                f"prefilter        {self.prefilter}",
                f"instrument       {self.instrument}",
                f"‖δ̂‖∞ (dense)     {f(self.delta_hinf)}",
                f"max |δ̂| on grid  {f(self.delta_grid_max)}",
                f"δ_N              {f(self.delta_n)}",
                f"FIR length ℓ     {self.fir_length}  ({self.fir_rule}, tail {f(self.fir_tail)})",
                f"noise band       ±{f(self.noise_band)} at {f(self.confidence)}"
                + (" (in the constraint)" if self.robust else ""),
                f"|δ̂| + band max   {f(self.delta_upper)}",
                f"grid             {self.grid.size} frequencies"
                + (f" up to {self.grid.max():.4g} rad/s" if self.grid.size else ""),
                f"small gain holds {self.small_gain}",
                f"binding          {', '.join(self.binding) or '-'}",
            ]
        )


@dataclass(frozen=True)
class VRFTResult:
    """A tuned controller.

    Attributes
    ----------
    theta : numpy.ndarray
        Parameters (for :class:`ExtendedPID`, χ₀ … χ_n).
    controller : control.TransferFunction
        C(z, θ) with the data's ``dt``.
    solve_report : SolveReport
        The cvxpy solve.
    certificate : VRFTCertificate
        Stability estimate and binding constraints.
    reference_model : control.TransferFunction
        The discrete reference model used.
    names : tuple of str
        Parameter names.
    """

    theta: np.ndarray
    controller: control.TransferFunction
    solve_report: SolveReport
    certificate: VRFTCertificate
    reference_model: control.TransferFunction
    names: tuple[str, ...]

    def __iter__(self) -> Iterator[Any]:
        """Unpack like a tuple: ``theta, controller = vrft(...)``."""
        return iter((self.theta, self.controller))
