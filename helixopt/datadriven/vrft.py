"""VRFT front end: logged data → a linear-in-θ feedback controller with a stability certificate.

Virtual reference feedback tuning (paper eqs. 23–25; Campi, Lecchini & Savaresi 2002) fits a
controller C(z, θ) = Σ θ_i β_i(z) so that the loop (C, G) behaves like a reference model M,
using one open- or closed-loop experiment {u, y} and no plant model. The classical criterion is

    J(θ) = ‖L (u − u_nl − C(θ) e_v)‖² / N,   e_v = (M⁻¹ − 1) y,

with prefilter L (and u_nl the D²-OIC nonlinear controller's share of the input, eq. 25; zero
for plain VRFT). helixopt never inverts M on the data. Since all operators are SISO and LTI,

    L C(θ) (M⁻¹ − 1) y = C(θ) F y,   F = L (1 − M)/M,

and F is formed as a rational function with M's denominator cancelled exactly. For the standard
prefilter L = (1 − M) M this gives F = (1 − M)² and the regressors are β_i (1 − M)² y, the
target (1 − M) M u: both are causal filters started from rest, so no initial conditions are
needed and delayed or non-minimum-phase reference models work. When F would be improper (e.g.
``prefilter=None`` with a strictly proper M) target and regressors are delayed by the missing
relative degree — the same rows as a non-causal inversion, shifted in time.

The fit, with its constraints, is a :class:`helixopt.convex.vrft.VRFTProblem` (Clarabel by
default). The ``stability`` option adds the data-driven small-gain condition of van Heusden,
Karimi & Bonvin (2011): with ε(θ) = M u − C(θ)(1 − M) y = δ(θ) u (noise aside), where
δ(θ) = M − C(θ)(1 − M) G, the closed-loop sensitivity is S = (1 − M)/(1 − δ); for a stable
plant and ‖δ‖∞ < 1 the loop is stable. δ̂(θ) is an FIR of length ℓ fitted by least squares
from u to ε (affine in θ), and |δ̂(e^{jω_k}, θ)| ≤ δ_N < 1 is imposed on a frequency grid.
The estimate is consistent for open-loop data (noise uncorrelated with u) as N → ∞; with
finite data 1 − δ_N is the margin left for its error, so the certificate is a data-based
estimate, not a worst-case bound.

Examples
--------
The published pyvrft example (P = 0.5/(z − 0.9), M = 0.6/(z − 0.4)): the ideal controller
1.2 (z − 0.9)/(z − 1) is a PI and is recovered exactly from noise-free data.

>>> import control as ct, numpy as np
>>> P = ct.tf([0.5], [1, -0.9], 1.0); M = ct.tf([0.6], [1, -0.4], 1.0)
>>> u = np.random.default_rng(0).normal(size=500)
>>> y = ct.forced_response(P, U=u).outputs
>>> res = vrft(u, y, M, ExtendedPID(order=1))
>>> np.round(res.theta, 8).tolist()
[1.2, -1.08]
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import control
import numpy as np
import scipy.linalg
import scipy.signal
from numpy.typing import ArrayLike

from helixopt.convex.base import SolveReport
from helixopt.convex.vrft import VRFTProblem, compress_least_squares
from helixopt.core.exceptions import ConfigError, InfeasibleError, TimebaseError

__all__ = [
    "ARXInstrument",
    "AutoPrefilter",
    "ExtendedPID",
    "LinearBasis",
    "Stability",
    "VRFTBounds",
    "VRFTCertificate",
    "VRFTResult",
    "delta_response",
    "virtual_reference",
    "vrft",
]

#: Documented defaults of the VRFT front end.
DEFAULTS: dict[str, Any] = {
    "fir_length": 100,  # samples of the FIR estimate δ̂ (capped at N // 10)
    "n_freq": 200,  # frequencies of the stability grid, linear in [0, π] rad/sample
    "dense_grid": 8192,  # FFT points used to report ‖δ̂‖∞ in the certificate
    "ar_order": 8,  # AR order of the input-spectrum model for prefilter="auto"
    "arx_order": (2, 2, 1),  # (na, nb, nk) of the ARX model for iv="arx"
    "rank_tol": 1e-10,  # relative singular-value threshold for rank-deficient regressors
    "binding_tol": 1e-6,  # relative slack below which a constraint counts as binding
}

_Poly = np.ndarray


# --------------------------------------------------------------------------------------------
# configuration objects
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Stability:
    """The data-driven small-gain stability constraint.

    Parameters
    ----------
    delta_n : float
        Bound δ_N ∈ (0, 1) on |δ̂(e^{jω}, θ)| over the grid; 1 − δ_N is the robustness margin
        left for the FIR estimation error.
    fir_length : int, optional
        Length ℓ (samples) of the FIR estimate δ̂; default ``min(100, N // 10)``. It must cover
        the settling of δ(θ) = M − C(θ)(1 − M) G, i.e. of the plant and the reference model.
    n_freq : int, optional
        Number K of grid frequencies, linearly spaced over [0, π/dt] rad/s (default 200).
        K ≥ 2ℓ resolves the FIR's frequency response well.
    freqs : array_like, optional
        Explicit grid in rad/s (in [0, π/dt]); overrides ``n_freq``.
    """

    delta_n: float
    fir_length: int | None = None
    n_freq: int = DEFAULTS["n_freq"]
    freqs: ArrayLike | None = None

    def __post_init__(self) -> None:
        d = self.delta_n
        if (
            isinstance(d, bool)
            or not isinstance(d, int | float | np.floating)
            or not (math.isfinite(d) and 0.0 < d < 1.0)
        ):
            raise ConfigError(
                f"stability delta_n must be a number in (0, 1) (the small-gain bound "
                f"‖δ‖∞ ≤ δ_N < 1), got {d!r}"
            )
        if self.fir_length is not None and (
            isinstance(self.fir_length, bool)
            or not isinstance(self.fir_length, int | np.integer)
            or self.fir_length < 2
        ):
            raise ConfigError(f"fir_length must be an integer >= 2, got {self.fir_length!r}")
        if self.freqs is None and (
            not isinstance(self.n_freq, int | np.integer) or self.n_freq < 1
        ):
            raise ConfigError(f"n_freq must be a positive integer, got {self.n_freq!r}")


@dataclass(frozen=True)
class VRFTBounds:
    """Gain boxes, controller-zero location and controller-magnitude limits.

    Parameters
    ----------
    lower, upper : float or array_like, optional
        Bounds on θ (scalar → all parameters); ±inf entries mean no bound. Units: those of
        the controller gains (input units per output unit).
    zero_radius : float, optional
        Extended PID class only: all controller zeros in |z| ≤ ``zero_radius`` (≤ 1). Exact
        for order 1 and 2 (the stability triangle), a sufficient (Rouché) condition for
        order ≥ 3.
    gain_sign : {1, -1}, optional
        Sign of the leading gain χ₀ assumed by ``zero_radius`` (default +1).
    magnitude : sequence of (float, float), optional
        Pairs (ω in rad/s, c): |C(e^{jω dt})| ≤ c. ω must lie in (0, π/dt] when the class
        contains an integrator.
    """

    lower: float | ArrayLike | None = None
    upper: float | ArrayLike | None = None
    zero_radius: float | None = None
    gain_sign: int = 1
    magnitude: Sequence[tuple[float, float]] = ()


@dataclass(frozen=True)
class AutoPrefilter:
    """The prefilter L = (1 − M) M / S, S the spectral factor of an AR model of the input.

    Parameters
    ----------
    ar_order : int, optional
        Order of the Yule–Walker AR model of u (default 8). 1/S = A(q⁻¹)/σ is then an FIR.
    """

    ar_order: int = DEFAULTS["ar_order"]


@dataclass(frozen=True)
class ARXInstrument:
    """Instrumental variables from an identified ARX model simulated on the input.

    Parameters
    ----------
    na, nb, nk : int, optional
        Orders of A(q⁻¹) y = B(q⁻¹) q^{-nk} u + e (default 2, 2, 1).
    """

    na: int = DEFAULTS["arx_order"][0]
    nb: int = DEFAULTS["arx_order"][1]
    nk: int = DEFAULTS["arx_order"][2]


# --------------------------------------------------------------------------------------------
# controller classes
# --------------------------------------------------------------------------------------------
class _Basis:
    """Common behaviour of controller classes linear in θ."""

    names: tuple[str, ...]
    integrator: bool = False
    supports_zero_location: bool = False

    @property
    def n_params(self) -> int:
        """int: number of parameters θ."""
        return len(self.names)

    def polys(self) -> list[tuple[_Poly, _Poly]]:  # pragma: no cover - abstract
        raise NotImplementedError

    def check_dt(self, dt: float) -> None:
        """Raise :class:`TimebaseError` if an element's timebase differs from ``dt``."""

    def frequency_response(self, w: np.ndarray) -> np.ndarray:
        """β_i(e^{jw}) at normalised frequencies ``w`` (rad/sample), shape (len(w), p)."""
        z = np.exp(1j * np.asarray(w, dtype=float))
        return np.column_stack([np.polyval(n, z) / np.polyval(d, z) for n, d in self.polys()])

    def controller(self, theta: ArrayLike, dt: float) -> control.TransferFunction:
        """C(z, θ) = Σ θ_i β_i(z) as a discrete ``control.TransferFunction``.

        Parameters
        ----------
        theta : array_like, shape (p,)
            Parameters.
        dt : float
            Sampling time in s.

        Returns
        -------
        control.TransferFunction
        """
        theta = np.asarray(theta, dtype=float).reshape(-1)
        if theta.size != self.n_params:
            raise ConfigError(f"theta needs {self.n_params} entries, got {theta.size}")
        polys = self.polys()
        # common denominator: product of the distinct denominators
        dens: list[_Poly] = []
        for _, d in polys:
            if not any(_poly_equal(d, e) for e in dens):
                dens.append(d)
        den = np.array([1.0])
        for d in dens:
            den = np.polymul(den, d)
        num = np.zeros(1)
        for th, (n, d) in zip(theta, polys, strict=True):
            rest = np.array([1.0])
            for e in dens:
                if not _poly_equal(d, e):
                    rest = np.polymul(rest, e)
            num = np.polyadd(num, th * np.polymul(n, rest))
        return control.tf(num, den, dt)


@dataclass(frozen=True)
class ExtendedPID(_Basis):
    """The extended PID class of eq. 23: C(z) = Σ_{i=0..n} χ_i z⁻ⁱ / (1 − z⁻¹).

    Equivalently u_t = u_{t−1} + Σ χ_i e_{t−i}; θ = (χ₀, …, χ_n). Order 1 is a PI, order 2 a
    PID with filtered-free derivative.

    Parameters
    ----------
    order : int, optional
        n ≥ 1 (default 1).
    """

    order: int = 1
    names: tuple[str, ...] = field(init=False)
    integrator: bool = field(default=True, init=False)
    supports_zero_location: bool = field(default=True, init=False)

    def __post_init__(self) -> None:
        n = self.order
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ConfigError(f"ExtendedPID order must be an integer >= 1, got {n!r}")
        object.__setattr__(self, "names", tuple(f"chi_{i}" for i in range(n + 1)))

    def polys(self) -> list[tuple[_Poly, _Poly]]:
        """Basis elements z^{n−i} / (z^{n−1}(z − 1)) as (num, den) in powers of z."""
        n = self.order
        den = np.polymul([1.0, -1.0], np.r_[1.0, np.zeros(n - 1)])
        return [(np.r_[1.0, np.zeros(n - i)], den) for i in range(n + 1)]

    def elements(self, dt: float | bool = True) -> list[control.TransferFunction]:
        """The basis as ``control.TransferFunction`` objects with timebase ``dt``."""
        return [control.tf(n, d, dt) for n, d in self.polys()]


class LinearBasis(_Basis):
    """A general controller class C(z, θ) = Σ θ_i β_i(z) from discrete transfer functions.

    Parameters
    ----------
    elements : sequence of control.TransferFunction
        Proper, SISO, discrete basis elements (all with the data's ``dt``, or ``dt=True``).
    names : sequence of str, optional
        Parameter names (default ``theta_0``, …).
    """

    def __init__(
        self,
        elements: Sequence[control.TransferFunction],
        names: Sequence[str] | None = None,
    ) -> None:
        elements = list(elements)
        if not elements:
            raise ConfigError("controller basis must contain at least one transfer function")
        self._elements = tuple(elements)
        self._polys = []
        for k, g in enumerate(elements):
            if not isinstance(g, control.TransferFunction):
                raise ConfigError(
                    f"controller basis element {k} must be a control.TransferFunction, "
                    f"got {type(g).__name__}"
                )
            if g.ninputs != 1 or g.noutputs != 1:
                raise ConfigError(f"controller basis element {k} must be SISO")
            if not control.isdtime(g, strict=True) and g.dt is not True:
                raise TimebaseError(
                    f"controller basis element {k} is continuous-time; give discrete elements"
                )
            num, den = _tf_polys(g)
            if len(num) > len(den):
                raise ConfigError(f"controller basis element {k} is improper (non-causal)")
            self._polys.append((num, den))
        self.names = (
            tuple(names) if names is not None else tuple(f"theta_{i}" for i in range(len(elements)))
        )
        if len(self.names) != len(elements):
            raise ConfigError("names must have one entry per basis element")
        self.integrator = all(np.isclose(np.polyval(d, 1.0), 0.0) for _, d in self._polys)

    def polys(self) -> list[tuple[_Poly, _Poly]]:
        """Basis elements as (num, den) in powers of z."""
        return list(self._polys)

    def check_dt(self, dt: float) -> None:
        """Raise :class:`TimebaseError` if an element's timebase differs from ``dt``."""
        for k, g in enumerate(self._elements):
            if g.dt is not True and not math.isclose(float(g.dt), dt, rel_tol=1e-9):
                raise TimebaseError(
                    f"controller basis element {k} has dt={g.dt} s but the data have dt={dt} s"
                )

    def __repr__(self) -> str:
        return f"LinearBasis({len(self._elements)} elements, names={self.names})"


def _as_basis(controller: Any) -> _Basis:
    if isinstance(controller, _Basis):
        return controller
    if isinstance(controller, control.TransferFunction):
        return LinearBasis([controller])
    if isinstance(controller, Sequence) and not isinstance(controller, str):
        return LinearBasis(controller)
    raise ConfigError(
        "controller must be ExtendedPID(order=n), a LinearBasis or a list of "
        f"control.TransferFunction basis elements, got {type(controller).__name__}"
    )


# --------------------------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VRFTCertificate:
    """What the data say about the tuned loop.

    Attributes
    ----------
    delta_hinf : float or None
        ‖δ̂(θ)‖∞ of the FIR estimate on a dense grid (``DEFAULTS["dense_grid"]`` points); the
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
                f"FIR length ℓ     {self.fir_length}  (tail {f(self.fir_tail)})",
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


# --------------------------------------------------------------------------------------------
# polynomial helpers (powers of z, highest first)
# --------------------------------------------------------------------------------------------
def _trim(p: ArrayLike) -> _Poly:
    p = np.atleast_1d(np.asarray(p, dtype=float))
    nz = np.flatnonzero(p != 0.0)
    return p[nz[0] :] if nz.size else np.zeros(1)


def _poly_equal(a: _Poly, b: _Poly) -> bool:
    return a.shape == b.shape and bool(np.allclose(a, b, rtol=1e-12, atol=1e-14))


def _tf_polys(g: control.TransferFunction) -> tuple[_Poly, _Poly]:
    num, den = control.tfdata(g)
    return _trim(num[0][0]), _trim(den[0][0])


def _zpow(k: int) -> _Poly:
    return np.r_[1.0, np.zeros(k)]


def _cancel(num: _Poly, den: _Poly, tol: float = 1e-7) -> tuple[_Poly, _Poly]:
    """Cancel numerically common roots of num and den."""
    rn, rd = list(np.roots(num)), list(np.roots(den))
    keep_d = []
    for r in rd:
        j = next((i for i, s in enumerate(rn) if abs(s - r) <= tol * max(1.0, abs(r))), None)
        if j is None:
            keep_d.append(r)
        else:
            rn.pop(j)
    gain = num[0] / den[0]
    return np.real(gain * np.poly(rn)) if rn else np.array([gain]), np.real(np.poly(keep_d))


def _lfilter(num: _Poly, den: _Poly, x: np.ndarray) -> np.ndarray:
    """Filter x (axis 0) by the proper num/den (powers of z) from rest."""
    num, den = _trim(num), _trim(den)
    if len(num) > len(den):
        raise ConfigError("internal: improper filter")  # pragma: no cover
    b = np.r_[np.zeros(len(den) - len(num)), num]
    return scipy.signal.lfilter(b / den[0], den / den[0], x, axis=0)


def _is_stable(den: _Poly, margin: float = 1e-9) -> bool:
    den = _trim(den)
    return len(den) == 1 or bool(np.all(np.abs(np.roots(den)) < 1.0 - margin))


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------
def _signal(x: Any, name: str) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a 1-D array of numbers: {exc}") from exc
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.reshape(-1)
    if arr.ndim != 1:
        raise ConfigError(f"{name} must be 1-D (SISO data), got shape {arr.shape}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ConfigError(
            f"{name} contains {bad.size} NaN/Inf samples (first at index {bad[0]}); "
            "remove or interpolate them before tuning"
        )
    return arr


def _reference_model(
    reference_model: Any, dt: float | None
) -> tuple[control.TransferFunction, float]:
    M = reference_model
    if isinstance(M, control.StateSpace):
        M = control.ss2tf(M)
    if not isinstance(M, control.TransferFunction):
        raise ConfigError(
            f"reference_model must be a control.TransferFunction, got {type(M).__name__}"
        )
    if M.ninputs != 1 or M.noutputs != 1:
        raise ConfigError("reference_model must be SISO")
    if dt is not None:
        if isinstance(dt, bool) or not (
            isinstance(dt, int | float) and math.isfinite(dt) and dt > 0
        ):
            raise ConfigError(f"dt must be a positive sampling time in s, got {dt!r}")
        dt = float(dt)
    if control.isctime(M, strict=True):
        if dt is None:
            raise ConfigError(
                "reference_model is continuous-time: give the data's sampling time dt (s) "
                "so it can be discretised"
            )
        M = control.c2d(M, dt, method="zoh")
    elif M.dt is True:
        if dt is None:
            raise ConfigError("reference_model has an unspecified timebase: give dt (s)")
        num, den = _tf_polys(M)
        M = control.tf(num, den, dt)
    else:
        if dt is None:
            dt = float(M.dt)
        elif not math.isclose(float(M.dt), dt, rel_tol=1e-9):
            raise TimebaseError(
                f"reference_model has dt={M.dt} s but the data have dt={dt} s; discretise "
                "it at the data's rate or pass a continuous-time model"
            )
    num, den = _tf_polys(M)
    if len(num) > len(den):
        raise ConfigError("reference_model is improper (non-causal)")
    if np.allclose(num, 0.0):
        raise ConfigError("reference_model is zero")
    if not _is_stable(den):
        poles = np.roots(den)
        raise ConfigError(
            "reference_model must be asymptotically stable; it has poles at |z| = "
            f"{np.abs(poles).max():.4g} >= 1. Choose a stable M (e.g. 1/(T s + 1))"
        )
    return M, float(dt)


# --------------------------------------------------------------------------------------------
# filters
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Filters:
    t_num: _Poly  # target filter T = L (times z^-delay)
    t_den: _Poly
    f_num: _Poly  # regressor filter F = L (1 - M)/M (times z^-delay)
    f_den: _Poly
    delay: int
    description: str


def _ar_inverse_spectral_factor(u: np.ndarray, order: int) -> tuple[_Poly, float]:
    """Yule–Walker AR(order) model of u: returns A(z) (monic, z^order leading) and σ."""
    n = u.size
    if not isinstance(order, int | np.integer) or order < 1 or order >= n // 4:
        raise ConfigError(f"AutoPrefilter ar_order must be an integer in [1, N/4), got {order!r}")
    uc = u - u.mean()
    spec = np.fft.rfft(uc, 2 * n)
    r = np.fft.irfft(np.abs(spec) ** 2)[: order + 1] / n  # biased autocorrelation
    if r[0] <= 0:
        raise ConfigError("u has no variance: too little excitation for VRFT")
    a = scipy.linalg.solve_toeplitz(r[:order], -r[1 : order + 1])
    sigma2 = float(r[0] + a @ r[1 : order + 1])
    if sigma2 <= 0:
        raise ConfigError("prefilter='auto': the AR model of u is degenerate; use 'standard'")
    return np.r_[1.0, a], math.sqrt(sigma2)


def _filters(prefilter: Any, M: control.TransferFunction, dt: float, u: np.ndarray) -> _Filters:
    bm, am = _tf_polys(M)
    one_minus = np.polysub(am, bm)  # (1 - M) = (am - bm)/am
    if isinstance(prefilter, str) and prefilter == "standard":
        t_num, t_den = np.polymul(one_minus, bm), np.polymul(am, am)
        f_num, f_den = np.polymul(one_minus, one_minus), np.polymul(am, am)
        desc = "standard (1-M)M"
    elif isinstance(prefilter, AutoPrefilter) or (
        isinstance(prefilter, str) and prefilter == "auto"
    ):
        order = prefilter.ar_order if isinstance(prefilter, AutoPrefilter) else DEFAULTS["ar_order"]
        a_ar, sigma = _ar_inverse_spectral_factor(u, order)
        # 1/S = A(z)/(sigma z^order)
        w_den = _zpow(len(a_ar) - 1) * sigma
        t_num = np.polymul(np.polymul(one_minus, bm), a_ar)
        t_den = np.polymul(np.polymul(am, am), w_den)
        f_num = np.polymul(np.polymul(one_minus, one_minus), a_ar)
        f_den = t_den
        desc = f"auto (1-M)M/S, AR({len(a_ar) - 1}) input spectrum"
    elif prefilter is None:
        t_num, t_den = np.array([1.0]), np.array([1.0])
        f_num, f_den = one_minus, bm
        desc = "none (L = 1)"
    elif isinstance(prefilter, control.TransferFunction):
        if prefilter.ninputs != 1 or prefilter.noutputs != 1:
            raise ConfigError("prefilter must be SISO")
        if control.isctime(prefilter, strict=True):
            raise TimebaseError("prefilter is continuous-time; give a discrete filter")
        if prefilter.dt is not True and not math.isclose(float(prefilter.dt), dt, rel_tol=1e-9):
            raise TimebaseError(f"prefilter has dt={prefilter.dt} s but the data have dt={dt} s")
        t_num, t_den = _tf_polys(prefilter)
        if len(t_num) > len(t_den):
            raise ConfigError("prefilter must be proper (causal)")
        if not _is_stable(t_den):
            raise ConfigError("prefilter must be stable")
        f_num, f_den = _cancel(np.polymul(t_num, one_minus), np.polymul(t_den, bm))
        desc = "user transfer function"
    else:
        raise ConfigError(
            "prefilter must be 'standard', 'auto', AutoPrefilter(...), a discrete "
            f"control.TransferFunction or None, got {prefilter!r}"
        )
    f_num, f_den, t_num, t_den = _trim(f_num), _trim(f_den), _trim(t_num), _trim(t_den)
    delay = max(0, len(f_num) - len(f_den), len(t_num) - len(t_den))
    if delay:
        f_den = np.polymul(f_den, _zpow(delay))
        t_den = np.polymul(t_den, _zpow(delay))
    if not _is_stable(f_den):
        raise ConfigError(
            "the regressor filter L(1 - M)/M is unstable: the reference model has zeros on or "
            "outside the unit circle that the prefilter does not cancel; use "
            "prefilter='standard' (L = (1 - M) M cancels them)"
        )
    return _Filters(t_num, t_den, f_num, f_den, delay, desc)


def virtual_reference(
    y: ArrayLike, reference_model: control.TransferFunction, *, dt: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The virtual reference r_v = M⁻¹ y and virtual error e_v = r_v − y, computed causally.

    y is filtered by z^{−d} M⁻¹ (d the relative degree of M; proper and, for a minimum-phase
    M, stable) from rest, so r_v is available for the first N − d samples.

    Parameters
    ----------
    y : array_like, shape (N,)
        Measured output, starting from rest.
    reference_model : control.TransferFunction
        M, continuous (discretised at ``dt``) or discrete.
    dt : float, optional
        Sampling time in s (default: that of a discrete M).

    Returns
    -------
    r_v, e_v : numpy.ndarray, shape (N − d,)

    Raises
    ------
    ConfigError
        M is not minimum phase (its inverse is unstable), or invalid input.
    """
    y = _signal(y, "y")
    M, _ = _reference_model(reference_model, dt)
    bm, am = _tf_polys(M)
    d = len(am) - len(bm)
    if not _is_stable(bm):
        raise ConfigError(
            "the reference model has zeros on or outside the unit circle, so M⁻¹ is unstable "
            "and r_v = M⁻¹ y does not exist as a causal signal; pass u_nl as an array instead"
        )
    w = _lfilter(am, np.polymul(bm, _zpow(d)), y)
    rv = w[d:]
    return rv, rv - y[: rv.size]


def _arx_simulate(u: np.ndarray, y: np.ndarray, spec: ARXInstrument) -> np.ndarray:
    na, nb, nk = spec.na, spec.nb, spec.nk
    for name, v, lo in (("na", na, 0), ("nb", nb, 1), ("nk", nk, 0)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
            raise ConfigError(f"ARXInstrument {name} must be an integer >= {lo}, got {v!r}")
    n = u.size
    start = max(na, nk + nb - 1)
    if n - start < 4 * (na + nb):
        raise ConfigError("too few samples to identify the ARX model for iv='arx'")
    cols = [-y[start - i : n - i] for i in range(1, na + 1)]
    cols += [u[start - nk - j : n - nk - j] for j in range(nb)]
    X = np.column_stack(cols)
    par, *_ = np.linalg.lstsq(X, y[start:], rcond=None)
    a = np.r_[1.0, par[:na]]
    b = np.r_[np.zeros(nk), par[na:]]
    if na and not np.all(np.abs(np.roots(a)) < 1.0):
        raise ConfigError(
            "iv='arx': the identified ARX model is unstable, so its simulated output is no "
            "instrument; give a second experiment (iv=y2) or other ARXInstrument orders"
        )
    return scipy.signal.lfilter(b, a, u)


# --------------------------------------------------------------------------------------------
# FIR estimate of δ(θ)
# --------------------------------------------------------------------------------------------
def _xcorr(x: np.ndarray, u: np.ndarray, ell: int, nfft: int, uf: np.ndarray) -> np.ndarray:
    """Σ_t x[t] u[t − l] for l = 0..ell−1, all columns of x."""
    xf = np.fft.rfft(x, nfft, axis=0)
    c = np.fft.irfft(xf * np.conj(uf)[:, None], nfft, axis=0)
    return c[:ell]


def _fir_regression(u: np.ndarray, targets: np.ndarray, ell: int) -> tuple[np.ndarray, float]:
    """Least-squares FIR of length ell from u to each column of targets (zero pre-history).

    Solves the normal equations UᵀU h = Uᵀx with the exact Gram matrix of the Toeplitz
    regressor U[t, l] = u[t − l] (computed from the autocorrelation with edge corrections) and
    FFT cross-correlations. Returns (h (ell, m), reciprocal condition number of UᵀU).
    """
    n = u.size
    nfft = int(2 ** math.ceil(math.log2(n + ell)))
    uf = np.fft.rfft(u, nfft)
    r = np.fft.irfft(np.abs(uf) ** 2, nfft)[:ell]
    # G[i, i+k] = r[k] - sum_{m<i} w[m] w[m+k], w = u reversed
    w = u[::-1][: 2 * ell]
    w = np.r_[w, np.zeros(2 * ell - w.size)]
    prod = w[:ell, None] * np.lib.stride_tricks.sliding_window_view(w, ell)[:ell]
    corr = np.vstack([np.zeros((1, ell)), np.cumsum(prod, axis=0)[:-1]])  # (i, k)
    G = np.empty((ell, ell))
    for i in range(ell):
        G[i, i:] = r[: ell - i] - corr[i, : ell - i]
    G = np.triu(G) + np.triu(G, 1).T
    rhs = _xcorr(targets, u, ell, nfft, uf)
    evals = np.linalg.eigvalsh(G)
    rcond = float(evals[0] / evals[-1]) if evals[-1] > 0 else 0.0
    if rcond < DEFAULTS["rank_tol"]:
        return np.full((ell, targets.shape[1]), np.nan), rcond
    cho = scipy.linalg.cho_factor(G)
    return scipy.linalg.cho_solve(cho, rhs), rcond


@dataclass(frozen=True)
class _DeltaModel:
    h0: np.ndarray  # (ell,)
    H: np.ndarray  # (ell, p): h(θ) = h0 − H θ
    ell: int

    def h(self, theta: np.ndarray) -> np.ndarray:
        return self.h0 - self.H @ theta

    def response(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        E = np.exp(-1j * np.outer(w, np.arange(self.ell)))
        return E @ self.h0, E @ self.H


def _delta_model(
    u: np.ndarray, y: np.ndarray, M: control.TransferFunction, basis: _Basis, ell: int
) -> tuple[_DeltaModel | None, float]:
    bm, am = _tf_polys(M)
    x0 = _lfilter(bm, am, u)
    y1 = _lfilter(np.polysub(am, bm), am, y)
    X = np.column_stack([_lfilter(n, d, y1) for n, d in basis.polys()])
    h, rcond = _fir_regression(u, np.column_stack([x0, X]), ell)
    if not np.all(np.isfinite(h)):
        return None, rcond
    return _DeltaModel(h[:, 0], h[:, 1:], ell), rcond


def delta_response(
    u: ArrayLike,
    y: ArrayLike,
    reference_model: control.TransferFunction,
    controller: Any,
    theta: ArrayLike,
    *,
    dt: float | None = None,
    fir_length: int | None = None,
    n_points: int = DEFAULTS["dense_grid"],
) -> tuple[np.ndarray, np.ndarray]:
    """The FIR estimate δ̂(e^{jω}, θ) of δ(θ) = M − C(θ)(1 − M)G from data.

    Parameters
    ----------
    u, y : array_like, shape (N,)
        Experiment data.
    reference_model : control.TransferFunction
        M.
    controller : ExtendedPID, LinearBasis or list of control.TransferFunction
        The class.
    theta : array_like, shape (p,)
        Parameters.
    dt : float, optional
        Sampling time in s.
    fir_length : int, optional
        ℓ (default ``min(100, N // 10)``).
    n_points : int, optional
        Frequencies on [0, π/dt].

    Returns
    -------
    omega : numpy.ndarray
        Frequencies in rad/s.
    delta : numpy.ndarray of complex
        δ̂(e^{jω dt}, θ).
    """
    u, y = _signal(u, "u"), _signal(y, "y")
    if u.size != y.size:
        raise ConfigError(f"u and y must have the same length, got {u.size} and {y.size}")
    M, dt = _reference_model(reference_model, dt)
    basis = _as_basis(controller)
    ell = fir_length or min(DEFAULTS["fir_length"], u.size // 10)
    model, rcond = _delta_model(u, y, M, basis, ell)
    if model is None:
        raise ConfigError(
            f"u is not exciting enough for an FIR of length {ell} (rcond {rcond:.2e})"
        )
    w = np.linspace(0.0, np.pi, n_points)
    a0, A = model.response(w)
    return w / dt, a0 - A @ np.asarray(theta, dtype=float)


# --------------------------------------------------------------------------------------------
# the front end
# --------------------------------------------------------------------------------------------
def vrft(
    u: ArrayLike,
    y: ArrayLike,
    reference_model: control.TransferFunction,
    controller: ExtendedPID | LinearBasis | Sequence[control.TransferFunction],
    *,
    dt: float | None = None,
    prefilter: str | AutoPrefilter | control.TransferFunction | None = "standard",
    iv: ArrayLike | str | ARXInstrument | None = None,
    u_nl: ArrayLike | Callable[[np.ndarray], ArrayLike] | None = None,
    equilibrium: str | tuple[float, float] | None = None,
    stability: float | Stability | None = None,
    bounds: VRFTBounds | None = None,
    solver: str = "CLARABEL",
) -> VRFTResult:
    """Tune a linear-in-θ controller by virtual reference feedback tuning.

    Parameters
    ----------
    u : array_like, shape (N,)
        Plant input samples (for D²-OIC: the total command ũ), starting from rest.
    y : array_like, shape (N,)
        Plant output samples ỹ.
    reference_model : control.TransferFunction
        Desired closed loop M: continuous (discretised at ``dt`` by zero-order hold) or
        discrete; asymptotically stable. Delays and non-minimum-phase zeros are allowed.
    controller : ExtendedPID, LinearBasis or list of control.TransferFunction
        The controller class, linear in θ.
    dt : float, optional
        Sampling time in s; default that of a discrete ``reference_model``. A discrete M with
        another dt raises :class:`TimebaseError`.
    prefilter : {"standard", "auto"}, AutoPrefilter, control.TransferFunction or None
        L of the classical criterion. ``"standard"``: (1 − M) M (white input); ``"auto"``:
        (1 − M) M / S with S the spectral factor of an AR model of u; a discrete transfer
        function; ``None``: L = 1 (needs a minimum-phase M).
    iv : array_like, "arx", ARXInstrument or None, optional
        Instrumental variables for noisy data: the output y₂ (N,) of a second experiment with
        the same input, or ``"arx"`` to simulate an identified ARX model on u. The fit is then
        the two-stage least squares onto the instruments (= the IV estimate when
        unconstrained).
    u_nl : array_like or callable, optional
        D²-OIC mode (eq. 25): the nonlinear controller's output on the virtual reference,
        either as samples (N,) or as a function f(r_v) → u_nl applied to
        r_v = :func:`virtual_reference` (then the last d samples, d the relative degree of M,
        are dropped). The fit targets ũ − ũ_nl.
    equilibrium : "initial" or (float, float), optional
        VRFT filters the data from rest, so it needs deviation variables. If the log starts at
        a nonzero operating point (a robot heading of −2 rad, say), give the equilibrium
        ``(u_eq, y_eq)`` or ``"initial"`` for ``(u[0], y[0])``: u − u_eq and y − y_eq (and the
        instrument − y_eq) are used, and a callable ``u_nl`` still sees absolute values,
        ``u_nl(r_v + y_eq)``. Without it, a large initial level makes r_v = M⁻¹ y start with a
        spike that can dominate the fit.
    stability : float or Stability, optional
        δ_N ∈ (0, 1) (or a :class:`Stability` with ℓ and the grid): impose the data-driven
        small-gain constraint |δ̂(e^{jω}, θ)| ≤ δ_N.
    bounds : VRFTBounds, optional
        Gain boxes, controller-zero radius and |C(e^{jω})| limits.
    solver : str, optional
        cvxpy solver (default ``"CLARABEL"``; ``"OSQP"`` works without cone constraints).

    Returns
    -------
    VRFTResult
        θ, the controller, the solve report and the certificate.

    Raises
    ------
    ConfigError
        NaN/Inf or mismatched data, too little excitation (rank-deficient regressors),
        δ_N outside (0, 1), an unstable reference model, invalid bounds.
    TimebaseError
        Reference model, basis or prefilter at another sampling time.
    InfeasibleError
        No controller in the class meets the constraints.
    InaccurateSolutionError, SolverError
        The solver failed.
    """
    u = _signal(u, "u")
    y = _signal(y, "y")
    if u.size != y.size:
        raise ConfigError(
            f"u and y must have the same length (one sample each per instant), got "
            f"{u.size} and {y.size}"
        )
    basis = _as_basis(controller)
    p = basis.n_params
    M, dt = _reference_model(reference_model, dt)
    basis.check_dt(dt)

    y_iv: np.ndarray | None = None
    instrument = "none"
    if isinstance(iv, str) and iv == "arx":
        iv = ARXInstrument()
    if iv is not None and not isinstance(iv, ARXInstrument):
        if isinstance(iv, str):
            raise ConfigError(f"iv must be an array (second experiment), 'arx' or None, got {iv!r}")
        y_iv = _signal(iv, "iv")
        if y_iv.size != u.size:
            raise ConfigError(
                f"iv (the second experiment's output) must have N = {u.size} samples, "
                f"got {y_iv.size}"
            )
        instrument = "second experiment"

    u_eq, y_eq = _equilibrium(equilibrium, u, y)
    u = u - u_eq
    y = y - y_eq
    if y_iv is not None:
        y_iv = y_iv - y_eq

    linear_only = u_nl is not None
    if u_nl is None:
        target = u
    elif callable(u_nl):
        rv, _ = virtual_reference(y, M)
        vals = _signal(u_nl(rv + y_eq), "u_nl(r_v)") - u_eq
        if vals.size != rv.size:
            raise ConfigError(f"u_nl(r_v) must return {rv.size} samples, got {vals.size}")
        n_keep = rv.size
        u, y = u[:n_keep], y[:n_keep]
        y_iv = None if y_iv is None else y_iv[:n_keep]
        target = u - vals
    else:
        vals = _signal(u_nl, "u_nl") - u_eq
        if vals.size != u.size:
            raise ConfigError(f"u_nl must have N = {u.size} samples, got {vals.size}")
        target = u - vals
    n = u.size
    if n < max(10 * p, 20):
        raise ConfigError(f"too few samples for VRFT: N = {n}, need at least {max(10 * p, 20)}")

    if isinstance(iv, ARXInstrument):
        y_iv = _arx_simulate(u, y, iv)
        instrument = f"arx({iv.na}, {iv.nb}, {iv.nk})"

    filt = _filters(prefilter, M, dt, u)
    b = _lfilter(filt.t_num, filt.t_den, target)
    fy = _lfilter(filt.f_num, filt.f_den, y)
    polys = basis.polys()
    Phi = np.column_stack([_lfilter(nb_, db_, fy) for nb_, db_ in polys])
    Z = None
    if y_iv is not None:
        fz = _lfilter(filt.f_num, filt.f_den, y_iv)
        Z = np.column_stack([_lfilter(nb_, db_, fz) for nb_, db_ in polys])
    R, c, r2 = compress_least_squares(Phi, b, instruments=Z)
    _check_rank(R, Phi, Z)

    # stability / certificate FIR
    stab = (
        Stability(float(stability))
        if isinstance(stability, int | float) and not isinstance(stability, bool)
        else stability
    )
    if stab is not None and not isinstance(stab, Stability):
        raise ConfigError(f"stability must be δ_N in (0, 1) or a Stability(...), got {stability!r}")
    ell = (
        stab.fir_length
        if (stab is not None and stab.fir_length)
        else min(DEFAULTS["fir_length"], n // 10)
    )
    if stab is not None and basis.integrator:
        dc = complex(M(1.0))
        if abs(dc - 1.0) > 1e-6:
            raise ConfigError(
                f"the stability constraint with an integrating controller class needs a "
                f"reference model with unit DC gain, M(1) = 1 (got {dc.real:.6g}): otherwise "
                "δ = M − C(1 − M)G has a pole at z = 1 and no controller meets ‖δ‖∞ < 1"
            )
    if stab is not None and n < 4 * ell:
        raise ConfigError(
            f"the stability constraint needs N >= 4 ℓ samples (ℓ = {ell}), got N = {n}; "
            "collect more data or give a shorter Stability(fir_length=...)"
        )
    dmodel: _DeltaModel | None = None
    if ell >= 2:
        dmodel, rcond = _delta_model(u, y, M, basis, ell)
        if dmodel is None and stab is not None:
            raise ConfigError(
                f"u is not exciting enough to estimate an FIR of length {ell} for the "
                f"stability constraint (reciprocal condition {rcond:.2e}); excite the plant "
                "with a broadband input or shorten fir_length"
            )
    if stab is not None:
        if stab.freqs is not None:
            grid = np.asarray(stab.freqs, dtype=float).reshape(-1) * dt
            if (
                grid.size == 0
                or np.any(~np.isfinite(grid))
                or grid.min() < 0
                or grid.max() > np.pi * (1 + 1e-12)
            ):
                raise ConfigError(
                    f"Stability freqs must be finite and in [0, π/dt] = [0, {np.pi / dt:.6g}] rad/s"
                )
        else:
            grid = np.linspace(0.0, np.pi, int(stab.n_freq))
    else:
        grid = np.linspace(0.0, np.pi, DEFAULTS["n_freq"]) if dmodel is not None else np.zeros(0)

    # bounds
    bnd = bounds if bounds is not None else VRFTBounds()
    if not isinstance(bnd, VRFTBounds):
        raise ConfigError(f"bounds must be a VRFTBounds(...), got {type(bounds).__name__}")
    lo = _bound_vector(bnd.lower, p, "lower", -np.inf)
    hi = _bound_vector(bnd.upper, p, "upper", np.inf)
    if np.any(lo > hi):
        raise ConfigError(f"bounds: lower {lo} exceeds upper {hi}")
    lo_idx, hi_idx = np.flatnonzero(np.isfinite(lo)), np.flatnonzero(np.isfinite(hi))
    if bnd.zero_radius is not None and not basis.supports_zero_location:
        raise ConfigError("bounds.zero_radius applies to the ExtendedPID class only")
    mag = list(bnd.magnitude)
    mag_w = np.array([float(m[0]) for m in mag]) * dt if mag else np.zeros(0)
    mag_c = np.array([float(m[1]) for m in mag]) if mag else np.zeros(0)
    if mag:
        if np.any(~np.isfinite(mag_w)) or np.any(mag_w < 0) or np.any(mag_w > np.pi * (1 + 1e-12)):
            raise ConfigError(
                f"bounds.magnitude frequencies must lie in [0, π/dt] = [0, {np.pi / dt:.6g}] rad/s"
            )
        if np.any(~np.isfinite(mag_c)) or np.any(mag_c <= 0):
            raise ConfigError("bounds.magnitude limits must be positive and finite")
        if basis.integrator and np.any(mag_w == 0):
            raise ConfigError("bounds.magnitude at ω = 0: the class has an integrator (|C| = ∞)")

    prob = VRFTProblem(
        p,
        n_freq=grid.size if stab is not None else 0,
        lower=lo_idx,
        upper=hi_idx,
        zero_radius=bnd.zero_radius,
        gain_sign=bnd.gain_sign,
        n_magnitude=len(mag),
    )
    values: dict[str, Any] = {"R": R, "c": c, "r2": r2}
    if stab is not None:
        a0, A = dmodel.response(grid)  # type: ignore[union-attr]
        values.update(
            delta_re0=a0.real,
            delta_im0=a0.imag,
            delta_re=A.real,
            delta_im=A.imag,
            delta_n=stab.delta_n,
        )
    if lo_idx.size:
        values["theta_lower"] = lo[lo_idx]
    if hi_idx.size:
        values["theta_upper"] = hi[hi_idx]
    if mag:
        resp = basis.frequency_response(mag_w)
        values.update(cmag_re=resp.real, cmag_im=resp.imag, cmag_max=mag_c)
    report = prob.solve(solver, **values)
    if report.status.startswith("infeasible"):
        raise InfeasibleError(
            f"VRFT: no controller in the class ({type(basis).__name__}, {p} parameters) meets "
            f"the constraints {', '.join(prob.constraints)}"
            + (f" (δ_N = {stab.delta_n})" if stab is not None else "")
            + ". Try a slower reference model (larger time constant), a larger controller "
            "class (higher order), a larger δ_N or looser bounds."
        )
    report.raise_for_status()
    theta = np.array(report.primal["theta"], dtype=float)
    theta.setflags(write=False)

    # certificate
    binding = _binding(prob, stab)
    cost = float(np.mean((b - Phi @ theta) ** 2))
    if dmodel is not None:
        h = dmodel.h(theta)
        dense = np.abs(np.fft.rfft(h, 2 * DEFAULTS["dense_grid"]))
        a0, A = dmodel.response(grid)
        on_grid = np.abs(a0 - A @ theta)
        tail = h[-max(1, ell // 10) :]
        delta_hinf = float(dense.max())
        cert_kw = dict(
            delta_hinf=delta_hinf,
            delta_grid_max=float(on_grid.max()),
            fir_length=ell,
            fir_tail=float(np.linalg.norm(tail) / max(np.linalg.norm(h), 1e-300)),
            grid=grid / dt,
            delta_on_grid=on_grid,
            small_gain=bool(delta_hinf < 1.0),
        )
    else:
        cert_kw = dict(
            delta_hinf=None,
            delta_grid_max=None,
            fir_length=None,
            fir_tail=None,
            grid=np.zeros(0),
            delta_on_grid=np.zeros(0),
            small_gain=None,
        )
    if stab is not None and "stability" in binding:
        tol = DEFAULTS["binding_tol"] * max(stab.delta_n, 1.0)
        bind_f = cert_kw["grid"][cert_kw["delta_on_grid"] >= stab.delta_n - 1e3 * tol]
    else:
        bind_f = np.zeros(0)
    for key in ("grid", "delta_on_grid"):
        cert_kw[key] = _readonly(cert_kw[key])
    cert = VRFTCertificate(
        delta_n=None if stab is None else stab.delta_n,
        binding=binding,
        binding_freqs=_readonly(bind_f),
        cost=cost,
        n_samples=n,
        delay=filt.delay,
        prefilter=filt.description,
        instrument=instrument,
        linear_loop_only=linear_only,
        **cert_kw,
    )
    info = dict(report.info)
    info.update(compressed=True, n_samples=n, n_params=p, regressor_filter_delay=filt.delay)
    report = dataclasses.replace(report, info=MappingProxyType(info))
    return VRFTResult(
        theta=theta,
        controller=basis.controller(theta, dt),
        solve_report=report,
        certificate=cert,
        reference_model=M,
        names=basis.names,
    )


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


def _equilibrium(spec: Any, u: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """The operating point ``(u_eq, y_eq)`` subtracted from the data (see ``vrft``)."""
    if spec is None:
        return 0.0, 0.0
    if isinstance(spec, str):
        if spec != "initial":
            raise ConfigError(f"equilibrium must be 'initial' or (u_eq, y_eq), got {spec!r}")
        return float(u[0]), float(y[0])
    try:
        u_eq, y_eq = (float(v) for v in spec)
    except (TypeError, ValueError):
        raise ConfigError(
            f"equilibrium must be 'initial' or a pair (u_eq, y_eq), got {spec!r}"
        ) from None
    if not (math.isfinite(u_eq) and math.isfinite(y_eq)):
        raise ConfigError(f"equilibrium must be finite, got {spec!r}")
    return u_eq, y_eq


def _bound_vector(v: Any, p: int, name: str, default: float) -> np.ndarray:
    if v is None:
        return np.full(p, default)
    arr = np.asarray(v, dtype=float)
    if arr.ndim == 0:
        arr = np.full(p, float(arr))
    if arr.shape != (p,):
        raise ConfigError(f"bounds.{name} must be a scalar or have {p} entries, got {arr.shape}")
    if np.any(np.isnan(arr)):
        raise ConfigError(f"bounds.{name} contains NaN; use ±inf for 'no bound'")
    return arr


def _check_rank(R: np.ndarray, Phi: np.ndarray, Z: np.ndarray | None) -> None:
    s = np.linalg.svd(R, compute_uv=False)
    if s[0] == 0 or s[-1] / s[0] < DEFAULTS["rank_tol"]:
        which = "Zᵀ Φ (instruments × regressors)" if Z is not None else "the regressor matrix Φ"
        raise ConfigError(
            f"VRFT: {which} is rank deficient (singular values {s[0]:.3e} … {s[-1]:.3e}): "
            "too little excitation in the data for this controller class. Excite the plant "
            "with a richer input (e.g. a PRBS or noise) or use fewer parameters"
        )


def _binding(prob: VRFTProblem, stab: Stability | None) -> tuple[str, ...]:
    out = []
    for label, con in prob.constraints.items():
        expr = con.expr.value  # <= 0 when satisfied
        if expr is None:
            continue
        scale = 1.0
        if label == "stability" and stab is not None:
            scale = max(stab.delta_n, 1.0)
        if np.max(expr) >= -DEFAULTS["binding_tol"] * scale:
            out.append(label)
    return tuple(out)
