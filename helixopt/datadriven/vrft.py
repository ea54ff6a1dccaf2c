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
from u to ε (affine in θ), and ``|δ̂(e^{jω_k}, θ)|`` ≤ δ_N < 1 is imposed on a frequency grid.
The fit uses every row (the data start from rest, so u is known to be 0 before it) and ℓ is
chosen from the data by the Bayesian information criterion, up to min(N/2, 512). The
certificate's headline is ``certified``: a calibrated upper bound on the true ‖δ(θ̂)‖∞
(:mod:`~helixopt.datadriven.vrft_bound`: the noise simulated from a repeat or the residuals,
uniform over ω and θ so that it holds at the θ̂ chosen from the same data, plus a bound on
the FIR's truncated tail) is ≤ δ_N at the stated confidence; a design that meets δ_N only in
its point estimate is "not certified". ``Stability(robust=True)`` imposes that bound in the
constraint. An infeasible design names its dominant cause
(:mod:`~helixopt.datadriven.vrft_diagnosis`). The estimate is consistent for open-loop data
(noise uncorrelated with u) as N → ∞; closed-loop data are outside the bound's assumptions.

The design runs in three steps, each a function a test can call: :func:`prepare` (checks,
equilibrium, instruments, filters, regressors and their compression), :func:`assemble` (the FIR
estimate of δ, the frequency grid, the bounds, the :class:`~helixopt.convex.vrft.VRFTProblem`
and its Parameter values) and :func:`certify` (the solve's status, θ and the
:class:`VRFTCertificate`). :func:`vrft` chains them. The controller classes live in
:mod:`helixopt.datadriven.vrft_basis`, the options in :mod:`helixopt.datadriven.vrft_config`,
the filters in :mod:`helixopt.datadriven.vrft_signals` and the FIR estimate of δ in
:mod:`helixopt.datadriven.vrft_delta`; their public names are re-exported here.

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
import functools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import control
import numpy as np
from numpy.typing import ArrayLike

from helixopt.convex.base import SolveReport
from helixopt.convex.vrft import VRFTProblem, compress_least_squares
from helixopt.core.exceptions import ConfigError, InfeasibleError
from helixopt.datadriven.vrft_basis import Basis, ExtendedPID, LinearBasis, as_basis
from helixopt.datadriven.vrft_bound import bound_grid, delta_bound, robust_terms
from helixopt.datadriven.vrft_config import (
    DEFAULTS,
    ARXInstrument,
    AutoPrefilter,
    Stability,
    VRFTBounds,
    VRFTDefaults,
    bound_vector,
    equilibrium_point,
    grid_size,
    magnitude_limits,
)
from helixopt.datadriven.vrft_delta import DeltaModel, delta_model, delta_response, max_fir_length
from helixopt.datadriven.vrft_diagnosis import diagnose, fir_tail
from helixopt.datadriven.vrft_result import VRFTCertificate, VRFTResult
from helixopt.datadriven.vrft_signals import (
    Filters,
    arx_simulate,
    check_excitation,
    check_regressor_rank,
    discrete_model,
    filters,
    lfilter,
    signal,
    virtual_reference,
)

__all__ = [
    "DEFAULTS",
    "ARXInstrument",
    "AutoPrefilter",
    "ExtendedPID",
    "LinearBasis",
    "Stability",
    "VRFTAssembly",
    "VRFTBounds",
    "VRFTCertificate",
    "VRFTData",
    "VRFTDefaults",
    "VRFTResult",
    "assemble",
    "certify",
    "delta_response",
    "prepare",
    "virtual_reference",
    "vrft",
]


# --------------------------------------------------------------------------------------------
# step 1: prepare the data
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class VRFTData:
    """The data of a VRFT design, checked, filtered and compressed (output of :func:`prepare`).

    Attributes
    ----------
    u, y : numpy.ndarray, shape (N,)
        Input and output in deviation from the equilibrium (trimmed to the rows of the fit).
    reference_model : control.TransferFunction
        The discrete M.
    dt : float
        Sampling time, s.
    basis : Basis
        The controller class.
    filters : Filters
        Target and regressor filters.
    b : numpy.ndarray, shape (N,)
        The filtered target L(u − u_nl).
    Phi : numpy.ndarray, shape (N, p)
        The regressors β_i F y.
    instruments : numpy.ndarray or None, shape (N, p)
        The regressors built on the instrument, when there is one.
    R, c, r2
        The compressed criterion (:func:`~helixopt.convex.vrft.compress_least_squares`).
    instrument : str
        ``"none"``, ``"second experiment"`` or ``"arx(na, nb, nk)"``.
    linear_loop_only : bool
        True in D²-OIC mode (``u_nl`` given).
    y_repeat : numpy.ndarray or None
        The repeat of the experiment (``iv`` given as samples), deviation from y_eq: the
        certificate's noise sample.
    """

    u: np.ndarray
    y: np.ndarray
    reference_model: control.TransferFunction
    dt: float
    basis: Basis
    filters: Filters
    b: np.ndarray
    Phi: np.ndarray
    instruments: np.ndarray | None
    R: np.ndarray
    c: np.ndarray
    r2: float
    instrument: str
    linear_loop_only: bool
    y_repeat: np.ndarray | None = None

    @property
    def n_samples(self) -> int:
        """int: rows of the fit, N."""
        return int(self.u.size)


def prepare(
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
) -> VRFTData:
    """Check the data, remove the equilibrium, build the instruments, filter and compress.

    The arguments are those of :func:`vrft`.

    Returns
    -------
    VRFTData
        Everything :func:`assemble` needs.

    Raises
    ------
    ConfigError, TimebaseError
        As :func:`vrft`.
    """
    u = signal(u, "u")
    y = signal(y, "y")
    if u.size != y.size:
        raise ConfigError(
            f"u and y must have the same length (one sample each per instant), got "
            f"{u.size} and {y.size}"
        )
    basis = as_basis(controller)
    p = basis.n_params
    u_raw = u
    M, dt = discrete_model(reference_model, dt)
    basis.check_dt(dt)
    y_iv, instrument, iv = _instrument_signal(iv, u.size)
    u_eq, y_eq = equilibrium_point(equilibrium, u, y)
    u, y = u - u_eq, y - y_eq
    if y_iv is not None:
        y_iv = y_iv - y_eq
    u, y, y_iv, target = _target(u, y, y_iv, u_nl, M, u_eq, y_eq)
    n = u.size
    if n < max(10 * p, 20):
        raise ConfigError(f"too few samples for VRFT: N = {n}, need at least {max(10 * p, 20)}")
    check_excitation(u_raw, u, p)
    y_repeat = y_iv
    if isinstance(iv, ARXInstrument):
        y_iv = arx_simulate(u, y, iv)
        instrument = f"arx({iv.na}, {iv.nb}, {iv.nk})"
    filt = filters(prefilter, M, dt, u)
    b = lfilter(filt.t_num, filt.t_den, target)
    polys = basis.polys()
    fy = lfilter(filt.f_num, filt.f_den, y)
    Phi = np.column_stack([lfilter(nb_, db_, fy) for nb_, db_ in polys])
    Z = None
    if y_iv is not None:
        fz = lfilter(filt.f_num, filt.f_den, y_iv)
        Z = np.column_stack([lfilter(nb_, db_, fz) for nb_, db_ in polys])
    R, c, r2 = compress_least_squares(Phi, b, instruments=Z)
    check_regressor_rank(R, Z)
    return VRFTData(
        u=u,
        y=y,
        reference_model=M,
        dt=dt,
        basis=basis,
        filters=filt,
        b=b,
        Phi=Phi,
        instruments=Z,
        R=R,
        c=c,
        r2=r2,
        instrument=instrument,
        linear_loop_only=u_nl is not None,
        y_repeat=y_repeat,
    )


def _instrument_signal(iv: Any, n: int) -> tuple[np.ndarray | None, str, Any]:
    """The second experiment's output (or None), its description and the normalised spec."""
    if isinstance(iv, str) and iv == "arx":
        iv = ARXInstrument()
    if iv is None or isinstance(iv, ARXInstrument):
        return None, "none", iv
    if isinstance(iv, str):
        raise ConfigError(f"iv must be an array (second experiment), 'arx' or None, got {iv!r}")
    y_iv = signal(iv, "iv")
    if y_iv.size != n:
        raise ConfigError(
            f"iv (the second experiment's output) must have N = {n} samples, got {y_iv.size}"
        )
    return y_iv, "second experiment", iv


def _target(
    u: np.ndarray,
    y: np.ndarray,
    y_iv: np.ndarray | None,
    u_nl: Any,
    M: control.TransferFunction,
    u_eq: float,
    y_eq: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """The fit's target u − u_nl (D²-OIC mode, eq. 25) and the rows it keeps."""
    if u_nl is None:
        return u, y, y_iv, u
    if callable(u_nl):
        rv, _ = virtual_reference(y, M)
        vals = signal(u_nl(rv + y_eq), "u_nl(r_v)") - u_eq
        if vals.size != rv.size:
            raise ConfigError(f"u_nl(r_v) must return {rv.size} samples, got {vals.size}")
        n_keep = rv.size
        u, y = u[:n_keep], y[:n_keep]
        y_iv = None if y_iv is None else y_iv[:n_keep]
        return u, y, y_iv, u - vals
    vals = signal(u_nl, "u_nl") - u_eq
    if vals.size != u.size:
        raise ConfigError(f"u_nl must have N = {u.size} samples, got {vals.size}")
    return u, y, y_iv, u - vals


# --------------------------------------------------------------------------------------------
# step 2: assemble the problem
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class VRFTAssembly:
    """The convex problem of a design and its Parameter values (output of :func:`assemble`).

    Attributes
    ----------
    problem : VRFTProblem
        The cvxpy problem.
    values : Mapping[str, numpy.ndarray | float]
        Its Parameter values, by name.
    stability : Stability or None
        The stability constraint, if imposed.
    delta : DeltaModel or None
        The FIR estimate of δ(θ) (None when the data are too short for one).
    fir_length : int
        ℓ, samples.
    grid : numpy.ndarray
        The constraint (or certificate) grid in rad/sample.
    """

    problem: VRFTProblem
    values: Mapping[str, Any]
    stability: Stability | None
    delta: DeltaModel | None
    fir_length: int
    grid: np.ndarray


def assemble(
    data: VRFTData,
    stability: float | Stability | None = None,
    bounds: VRFTBounds | None = None,
) -> VRFTAssembly:
    """Estimate δ̂(θ), build the frequency grid and the bounds, and the VRFT problem.

    Parameters
    ----------
    data : VRFTData
        From :func:`prepare`.
    stability, bounds
        As in :func:`vrft`.

    Returns
    -------
    VRFTAssembly
        The problem and its Parameter values.

    Raises
    ------
    ConfigError
        As :func:`vrft`.
    """
    stab = _as_stability(stability)
    basis, dt = data.basis, data.dt
    p = basis.n_params
    dmodel = _stability_model(data, stab)
    ell = 0 if dmodel is None else dmodel.ell
    if stab is not None and stab.robust and stab.freqs is None:
        grid = bound_grid(ell)  # the certificate's grid: a robust design it can certify
    elif stab is not None:
        grid = stab.grid(dt, ell)
    elif dmodel is not None:
        grid = np.linspace(0.0, np.pi, grid_size(ell))
    else:
        grid = np.zeros(0)
    bnd = bounds if bounds is not None else VRFTBounds()
    if not isinstance(bnd, VRFTBounds):
        raise ConfigError(f"bounds must be a VRFTBounds(...), got {type(bounds).__name__}")
    lo = bound_vector(bnd.lower, p, "lower", -np.inf)
    hi = bound_vector(bnd.upper, p, "upper", np.inf)
    if np.any(lo > hi):
        raise ConfigError(f"bounds: lower {lo} exceeds upper {hi}")
    lo_idx, hi_idx = np.flatnonzero(np.isfinite(lo)), np.flatnonzero(np.isfinite(hi))
    if bnd.zero_radius is not None and not basis.supports_zero_location:
        raise ConfigError("bounds.zero_radius applies to the ExtendedPID class only")
    mag_w, mag_c = magnitude_limits(bnd, basis, dt)
    robust = stab is not None and stab.robust
    prob = _problem(
        p,
        grid.size if stab is not None else 0,
        tuple(lo_idx.tolist()),
        tuple(hi_idx.tolist()),
        bnd.zero_radius,
        bnd.gain_sign,
        mag_w.size,
        robust,
    )
    values: dict[str, Any] = {"R": data.R, "c": data.c, "r2": data.r2}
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
    if mag_w.size:
        resp = basis.frequency_response(mag_w)
        values.update(cmag_re=resp.real, cmag_im=resp.imag, cmag_max=mag_c)
    if robust:
        pilot = _pilot(prob.n_freq, values, lo_idx, hi_idx, mag_w.size, bnd, p)
        factor, tail = robust_terms(
            data.u, data.y, data.reference_model, basis, ell, grid, pilot,
            confidence=stab.confidence, y_repeat=data.y_repeat, draws=DEFAULTS.draws,
        )  # fmt: skip
        if not math.isfinite(tail):
            raise ConfigError(
                "Stability(robust=True): the FIR taps of δ̂ do not decay within the data, "
                "so the truncation cannot be bounded; collect a longer experiment"
            )
        values.update(band_factor=factor, band_tail=tail)
    return VRFTAssembly(prob, MappingProxyType(values), stab, dmodel, ell, grid)


def _pilot(
    n_freq: int,
    values: dict[str, Any],
    lo: np.ndarray,
    hi: np.ndarray,
    n_mag: int,
    bnd: Any,
    p: int,
) -> np.ndarray:
    """θ of the non-robust design (the robust constraint's tail is taken there); the
    unconstrained fit when that design is infeasible."""
    prob = _problem(
        p, n_freq, tuple(lo.tolist()), tuple(hi.tolist()), bnd.zero_radius, bnd.gain_sign, n_mag,
        False,
    )  # fmt: skip
    rep = prob.solve("CLARABEL", warm_start=False, **values)  # cold: see vrft()
    if rep.status == "optimal":
        return np.asarray(rep.primal["theta"], dtype=float)
    return np.linalg.lstsq(values["R"], values["c"], rcond=None)[0]


def _as_stability(stability: Any) -> Stability | None:
    if isinstance(stability, int | float) and not isinstance(stability, bool):
        return Stability(float(stability))
    if stability is not None and not isinstance(stability, Stability):
        raise ConfigError(f"stability must be δ_N in (0, 1) or a Stability(...), got {stability!r}")
    return stability


@functools.lru_cache(maxsize=32)
def _problem(
    p: int,
    n_freq: int,
    lower: tuple[int, ...],
    upper: tuple[int, ...],
    zero_radius: float | None,
    gain_sign: int,
    n_magnitude: int,
    robust: bool,
) -> VRFTProblem:
    """The VRFT problem of one structure, built once and re-used (its data are Parameters)."""
    return VRFTProblem(
        p,
        n_freq=n_freq,
        lower=lower,
        upper=upper,
        zero_radius=zero_radius,
        gain_sign=gain_sign,
        n_magnitude=n_magnitude,
        robust=robust,
    )


def _stability_model(data: VRFTData, stab: Stability | None) -> DeltaModel | None:
    """The FIR estimate of δ(θ), ℓ given or chosen from the data, with the constraint's checks."""
    n, M = data.n_samples, data.reference_model
    ell = None if stab is None else stab.fir_length
    if stab is not None and data.basis.integrator:
        dc = complex(M(1.0))
        if abs(dc - 1.0) > 1e-6:
            raise ConfigError(
                f"the stability constraint with an integrating controller class needs a "
                f"reference model with unit DC gain, M(1) = 1 (got {dc.real:.6g}): otherwise "
                "δ = M − C(1 − M)G has a pole at z = 1 and no controller meets ‖δ‖∞ < 1"
            )
    if ell is not None and n < 2 * ell:
        raise ConfigError(
            f"the stability constraint needs N >= 2 ℓ samples (ℓ = {ell}), got N = {n}; "
            "collect more data or give a shorter Stability(fir_length=...), or leave "
            "fir_length unset to choose it from the data"
        )
    dmodel, rcond = delta_model(data.u, data.y, M, data.basis, ell)
    if dmodel is None and stab is not None:
        raise ConfigError(
            f"u is not exciting enough to estimate an FIR of length "
            f"{ell or max_fir_length(n)} for the stability constraint (reciprocal condition "
            f"{rcond:.2e}); excite the plant with a broadband input or give a shorter "
            "Stability(fir_length=...)"
        )
    return dmodel


# --------------------------------------------------------------------------------------------
# step 3: certify the solution
# --------------------------------------------------------------------------------------------
def certify(
    data: VRFTData, assembly: VRFTAssembly, report: SolveReport, *, solver: str = "CLARABEL"
) -> VRFTResult:
    """Turn a solve of the assembled problem into θ, the controller and the certificate.

    Parameters
    ----------
    data : VRFTData
        From :func:`prepare`.
    assembly : VRFTAssembly
        From :func:`assemble`.
    report : SolveReport
        ``assembly.problem.solve(...)``.
    solver : str, optional
        Solver for the re-solves of the infeasibility diagnosis.

    Returns
    -------
    VRFTResult
        θ, the controller, the solve report and the certificate.

    Raises
    ------
    InfeasibleError
        No controller in the class meets the constraints. With the stability constraint, its
        message names the dominant cause and its ``diagnosis`` attribute holds the
        :class:`~helixopt.datadriven.vrft_diagnosis.InfeasibilityDiagnosis`.
    InaccurateSolutionError, SolverError
        The solver failed.
    """
    prob, stab, basis = assembly.problem, assembly.stability, data.basis
    if report.status.startswith("infeasible"):
        _raise_infeasible(data, assembly, solver)
    report.raise_for_status()
    theta = np.array(report.primal["theta"], dtype=float)
    theta.setflags(write=False)
    binding = _binding(prob, stab)
    cert_kw = _delta_figures(data, assembly, theta)
    if stab is not None and "stability" in binding:
        tol = DEFAULTS.binding_tol * max(stab.delta_n, 1.0)
        level = cert_kw["delta_on_grid"]
        if stab.robust:
            v = assembly.values
            fk = (v["band_factor"] @ theta).reshape(level.size, -1)
            level = level + np.linalg.norm(fk, axis=1) + v["band_tail"]
        bind_f = cert_kw["grid"][level >= stab.delta_n - 1e3 * tol]
    else:
        bind_f = np.zeros(0)
    for key in ("grid", "delta_on_grid"):
        cert_kw[key] = _readonly(cert_kw[key])
    cert = VRFTCertificate(
        delta_n=None if stab is None else stab.delta_n,
        binding=binding,
        binding_freqs=_readonly(bind_f),
        cost=float(np.mean((data.b - data.Phi @ theta) ** 2)),
        n_samples=data.n_samples,
        delay=data.filters.delay,
        prefilter=data.filters.description,
        instrument=data.instrument,
        linear_loop_only=data.linear_loop_only,
        **cert_kw,
    )
    info = dict(report.info)
    info.update(
        compressed=True,
        n_samples=data.n_samples,
        n_params=basis.n_params,
        regressor_filter_delay=data.filters.delay,
    )
    report = dataclasses.replace(report, info=MappingProxyType(info))
    return VRFTResult(
        theta=theta,
        controller=basis.controller(theta, data.dt),
        solve_report=report,
        certificate=cert,
        reference_model=data.reference_model,
        names=basis.names,
    )


def _raise_infeasible(data: VRFTData, assembly: VRFTAssembly, solver: str) -> None:
    """Raise InfeasibleError, with the diagnosis of :mod:`~helixopt.datadriven.vrft_diagnosis`
    when the stability constraint is imposed."""
    prob, stab, basis = assembly.problem, assembly.stability, data.basis
    head = (
        f"VRFT: no controller in the class ({type(basis).__name__}, {basis.n_params} "
        f"parameters) meets the constraints {', '.join(prob.constraints)}"
    )
    if stab is None or assembly.delta is None:
        raise InfeasibleError(
            head + ". Try a larger controller class (higher order) or looser bounds."
        )
    diag = diagnose(
        prob,
        dict(assembly.values),
        assembly.delta,
        assembly.grid,
        stab.delta_n,
        stab.confidence,
        data.n_samples,
        solver,
    )
    err = InfeasibleError(f"{head} (δ_N = {stab.delta_n}). Dominant cause: {diag.suggestion}.")
    err.diagnosis = diag  # type: ignore[attr-defined]
    raise err


def _delta_figures(data: VRFTData, assembly: VRFTAssembly, theta: np.ndarray) -> dict[str, Any]:
    """The certificate's figures of δ̂(θ) (all None / empty without an FIR), with the
    calibrated bound when the stability constraint asks for it."""
    dmodel, grid, ell, dt = assembly.delta, assembly.grid, assembly.fir_length, data.dt
    if dmodel is None:
        return dict(
            delta_hinf=None,
            delta_grid_max=None,
            fir_length=None,
            fir_tail=None,
            grid=np.zeros(0),
            delta_on_grid=np.zeros(0),
            small_gain=None,
        )
    stab = assembly.stability
    confidence = DEFAULTS.confidence if stab is None else stab.confidence
    h = dmodel.h(theta)
    dense = np.abs(np.fft.rfft(h, 2 * DEFAULTS.dense_grid))
    a0, A = dmodel.response(grid)
    on_grid = np.abs(a0 - A @ theta)
    band = dmodel.band_scale(grid, confidence) * dmodel.noise_level(theta)
    delta_hinf = float(dense.max())
    upper = float(np.max(on_grid + band))
    bound, tol, note = None, 0.0, None
    if stab is not None and stab.calibrated:
        tol = DEFAULTS.binding_tol * max(stab.delta_n, 1.0)  # the solver's tolerance
        try:
            bound = delta_bound(
                data.u, data.y, data.reference_model, data.basis, theta, ell,
                confidence=confidence, y_repeat=data.y_repeat, draws=DEFAULTS.draws,
            )  # fmt: skip
        except ConfigError as exc:  # the design stands; the certificate says why it cannot
            note = str(exc)
    return dict(
        delta_hinf=delta_hinf,
        delta_grid_max=float(on_grid.max()),
        fir_length=ell,
        fir_tail=fir_tail(h),
        grid=grid / dt,
        delta_on_grid=on_grid,
        small_gain=bool(delta_hinf < 1.0),
        fir_rule=dmodel.rule,
        noise_band=float(band.max()),
        delta_upper=upper,
        confidence=confidence,
        robust=bool(stab is not None and stab.robust),
        small_gain_upper=bool(max(upper, delta_hinf) < 1.0),
        bound=bound,
        upper_bound=None if bound is None else bound.upper,
        certified=(False if note else None)
        if bound is None
        else bool(bound.upper <= stab.delta_n + tol),  # type: ignore[union-attr]
        bound_note=note,
    )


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
        small-gain constraint ``|δ̂(e^{jω}, θ)|`` ≤ δ_N.
    bounds : VRFTBounds, optional
        Gain boxes, controller-zero radius and ``|C(e^{jω})|`` limits.
    solver : str, optional
        cvxpy solver (default ``"CLARABEL"``; ``"OSQP"`` works without cone constraints).

    Returns
    -------
    VRFTResult
        θ, the controller, the solve report and the certificate.

    Raises
    ------
    ExcitationError
        The input is not persistently exciting (a subclass of ConfigError): it is constant,
        its length-p windows span fewer than p directions, or the regressor matrix is
        rank deficient (:func:`~helixopt.datadriven.vrft_signals.check_excitation`).
    ConfigError
        NaN/Inf or mismatched data, δ_N outside (0, 1), an unstable reference model, invalid
        bounds.
    TimebaseError
        Reference model, basis or prefilter at another sampling time.
    InfeasibleError
        No controller in the class meets the constraints.
    InaccurateSolutionError, SolverError
        The solver failed.
    """
    data = prepare(
        u,
        y,
        reference_model,
        controller,
        dt=dt,
        prefilter=prefilter,
        iv=iv,
        u_nl=u_nl,
        equilibrium=equilibrium,
    )
    assembly = assemble(data, stability, bounds)
    # cold: _problem is shared; warm, a design's last digits hung on the designs before it
    report = assembly.problem.solve(solver, warm_start=False, **assembly.values)
    return certify(data, assembly, report, solver=solver)


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


def _binding(prob: VRFTProblem, stab: Stability | None) -> tuple[str, ...]:
    out = []
    for label, con in prob.constraints.items():
        expr = con.expr.value  # <= 0 when satisfied
        if expr is None:
            continue
        scale = 1.0
        if label == "stability" and stab is not None:
            scale = max(stab.delta_n, 1.0)
        if np.max(expr) >= -DEFAULTS.binding_tol * scale:
            out.append(label)
    return tuple(out)
