"""Heading controllers of the inner loop: open loop, PID, SVR feedforward and D²-OIC (Fig. 5).

Every controller maps, once per control period ``dt`` (the paper's 0.01 s),

``command_angle = controller(t, desired_heading, measured_heading)``

where ``desired_heading`` is the guidance output ``θ_r`` (rad), ``measured_heading`` the measured
motion direction (rad, or ``nan`` when no measurement is available yet) and ``command_angle``
the in-plane angle of the field's rotation axis (rad). All angle arithmetic wraps to (−π, π]:
the heading error is ``e = wrap(θ_r − θ_measured)`` and the output is wrapped.

* :class:`OpenLoop` — ``u = θ_r``.
* :class:`PID` — a hand-tuned baseline ``u = θ_r + PID(e)`` (the identity feedforward is what
  open loop does; ``feedforward=False`` gives a pure PID whose integrator carries the command).
* :class:`SVRFeedforward` — ``u = C_nl(θ_r)``, a fitted inverse map (``.predict``) or a callable.
* :class:`D2OIC` — ``u = C_nl(θ_r) + C_lin(e)`` (Fig. 5), ``C_lin`` a discrete linear controller
  (e.g. the VRFT-tuned extended PID, eq. 23) run as a difference equation with state.

When ``measured_heading`` is ``nan`` the feedback parts neither update nor integrate (their
last output is held) and the feedforward still acts; this is how a lost camera frame is
handled, and it is counted in :attr:`HeadingController.missing`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from bisect import bisect_right
from collections.abc import Callable
from typing import Any

import numpy as np

from helixopt.core.checks import finite, positive, wrap_angle
from helixopt.core.exceptions import ConfigError, TimebaseError

__all__ = [
    "HeadingController",
    "OpenLoop",
    "PID",
    "SVRFeedforward",
    "LinearController",
    "D2OIC",
]


class HeadingController(ABC):
    """Base class of the inner-loop heading controllers.

    Parameters
    ----------
    dt : float
        Control period in s (the rate at which ``__call__`` is invoked).

    Attributes
    ----------
    last : dict
        Components of the last command (``"u_nl"``, ``"u_lin"``, ``"error"``), rad.
    missing : int
        Number of calls since :meth:`reset` without a measured heading.
    """

    name = "controller"

    def __init__(self, dt: float = 0.01) -> None:
        self.dt = positive(dt, "dt")
        self.last: dict[str, float] = {}
        self.missing = 0
        self._t_last: float | None = None

    def reset(self) -> None:
        """Clear all internal state (integrators, filters, history)."""
        self.last = {}
        self.missing = 0
        self._t_last = None
        self._reset()

    def _reset(self) -> None:  # noqa: B027 - optional hook
        """Subclass hook for :meth:`reset`."""

    def __call__(self, t: float, desired_heading: float, measured_heading: float) -> float:
        """One control tick.

        Parameters
        ----------
        t : float
            Time in s (must not decrease).
        desired_heading : float
            ``θ_r`` in rad (any real; wrapped).
        measured_heading : float
            Measured motion direction in rad, or ``nan`` when unavailable.

        Returns
        -------
        float
            Field rotation-axis angle in rad, in (−π, π].
        """
        if not math.isfinite(desired_heading):
            raise ConfigError(f"desired_heading must be finite (rad), got {desired_heading!r}")
        if self._t_last is not None and t < self._t_last:
            raise ConfigError(f"time went backwards: t={t!r} s after {self._t_last!r} s")
        self._t_last = t
        ref = wrap_angle(float(desired_heading))
        if math.isfinite(measured_heading):
            err: float | None = wrap_angle(ref - float(measured_heading))
        else:
            err = None
            self.missing += 1
        return wrap_angle(self._step(ref, err))

    @abstractmethod
    def _step(self, ref: float, err: float | None) -> float:
        """Command (rad, unwrapped) from the wrapped reference and error (``None``: missing)."""

    def __repr__(self) -> str:
        return f"<{type(self).__name__} dt={self.dt}>"


class OpenLoop(HeadingController):
    """Open loop: command the field rotation axis straight at the desired heading."""

    name = "open loop"

    def _step(self, ref: float, err: float | None) -> float:
        self.last = {"u_nl": ref, "u_lin": 0.0, "error": math.nan if err is None else err}
        return ref


class PID(HeadingController):
    """A hand-tuned PID on the wrapped heading error: ``u = θ_r + kp e + ki ∫e + kd ė``.

    Parameters
    ----------
    kp : float
        Proportional gain (rad/rad).
    ki : float
        Integral gain (1/s).
    kd : float
        Derivative gain (s).
    dt : float, optional
        Control period, s.
    derivative_tau : float, optional
        Time constant of the first-order filter on the derivative, s (0: raw difference).
    integral_limit : float, optional
        Anti-windup: the integral term ``ki ∫e`` is kept within ± this many rad.
    output_limit : float or None, optional
        The correction ``u − θ_r`` is kept within ± this many rad (default 1.2 rad ≈ 69°), and
        the integral is frozen while it would push further into the limit. A field axis turned
        more than 90° from the robot's axis makes a helical robot reverse instead of turn, so a
        correction near or beyond 90° destabilises the loop; the paper's largest open-loop miss
        is 57.6°.
    feedforward : bool, optional
        Add the reference ``θ_r`` to the output (default). With ``False`` the PID output alone is
        the command.

    Notes
    -----
    The integral uses the rectangle rule, the derivative acts on the error with a first-order
    filter ``D_t = (τ D_{t−1} + kd (e_t − e_{t−1})) / (τ + dt)``. The derivative is zero on the
    first tick and after a missing measurement (no previous error to difference).
    """

    name = "PID"

    def __init__(
        self,
        kp: float = 0.3,
        ki: float = 3.0,
        kd: float = 0.0,
        *,
        dt: float = 0.01,
        derivative_tau: float = 0.05,
        integral_limit: float = 1.0,
        output_limit: float | None = 1.2,
        feedforward: bool = True,
    ) -> None:
        super().__init__(dt)
        self.kp = finite(kp, "kp")
        self.ki = finite(ki, "ki")
        self.kd = finite(kd, "kd")
        tau = finite(derivative_tau, "derivative_tau")
        if tau < 0:
            raise ConfigError(f"derivative_tau must be >= 0 s, got {derivative_tau!r}")
        self.derivative_tau = tau
        self.integral_limit = positive(integral_limit, "integral_limit")
        self.output_limit = None if output_limit is None else positive(output_limit, "output_limit")
        self.feedforward = bool(feedforward)
        self._reset()

    def _reset(self) -> None:
        self._integral = 0.0
        self._d = 0.0
        self._e_prev: float | None = None
        self._u_fb = 0.0

    def _step(self, ref: float, err: float | None) -> float:
        if err is not None:
            lim = self.integral_limit
            integral = min(max(self._integral + self.ki * err * self.dt, -lim), lim)
            if self._e_prev is None:
                self._d = 0.0
            else:
                de = wrap_angle(err - self._e_prev)
                self._d = (self.derivative_tau * self._d + self.kd * de) / (
                    self.derivative_tau + self.dt
                )
            self._e_prev = err
            u_fb = self.kp * err + integral + self._d
            olim = self.output_limit
            if olim is not None and abs(u_fb) > olim:
                # saturated: clamp, and integrate only if that moves the output off the limit
                if (integral - self._integral) * u_fb > 0:
                    integral = self._integral
                u_fb = math.copysign(olim, u_fb)
            self._integral = integral
            self._u_fb = u_fb
        else:
            self._e_prev = None
        base = ref if self.feedforward else 0.0
        self.last = {"u_nl": base, "u_lin": self._u_fb, "error": math.nan if err is None else err}
        return base + self._u_fb


class SVRFeedforward(HeadingController):
    """Nonlinear feedforward ``u = C_nl(θ_r)``: a fitted inverse map from motion to command.

    Parameters
    ----------
    inverse_map : object
        Anything with ``.predict(angles) -> command_angles`` (e.g.
        :class:`helixopt.datadriven.svr.DirectionInverseMap`), or a callable ``f(angles)``; angles
        in rad, array in, array out.
    dt : float, optional
        Control period, s.
    table_size : int or None, optional
        Tabulate the map once at this many angles over one turn and interpolate periodically
        (on the unwrapped output) at run time — a per-tick call to a kernel model would dominate
        the loop's cost. ``None`` calls the map on every tick. The largest table error, measured
        at the midpoints between nodes, is in :attr:`table_error_` (rad).
    """

    name = "SVR feedforward"

    def __init__(
        self, inverse_map: Any, *, dt: float = 0.01, table_size: int | None = 4096
    ) -> None:
        super().__init__(dt)
        self._fn = _as_map(inverse_map)
        self.inverse_map = inverse_map
        self.table_size = table_size
        self.table_error_ = 0.0
        if table_size is not None:
            if isinstance(table_size, bool) or not isinstance(table_size, int) or table_size < 16:
                raise ConfigError(f"table_size must be an int >= 16 or None, got {table_size!r}")
            grid = np.linspace(-math.pi, math.pi, table_size + 1)
            vals = np.unwrap(self._eval(grid))
            # periodic: end value must equal the start modulo 2π
            self._grid, self._vals = grid, vals
            self._grid_list, self._vals_list = grid.tolist(), vals.tolist()
            mids = 0.5 * (grid[1:] + grid[:-1])
            exact = self._eval(mids)
            approx = np.interp(mids, grid, vals)
            self.table_error_ = float(np.max(np.abs(wrap_angle(exact - approx))))

    def _eval(self, angles: np.ndarray) -> np.ndarray:
        out = np.asarray(self._fn(np.asarray(angles, dtype=float)), dtype=float).reshape(-1)
        if out.shape[0] != np.size(angles):
            raise ConfigError(
                f"inverse_map returned {out.shape[0]} values for {np.size(angles)} angles"
            )
        if not np.all(np.isfinite(out)):
            raise ConfigError("inverse_map returned NaN or Inf")
        return out

    def feedforward(self, ref: float) -> float:
        """``C_nl(θ_r)`` in rad (unwrapped; from the table when tabulated)."""
        if self.table_size is None:
            return float(self._eval(np.array([ref]))[0])
        grid = self._grid_list
        x = float(ref)
        if grid[0] < x < grid[-1]:
            # np.interp's own steps in plain floats: the node at or below x, that node's value
            # if x is on it, else slope * (x - x_j) + y_j (NaN there: numpy decides)
            j = bisect_right(grid, x) - 1
            vals = self._vals_list
            xj = grid[j]
            if xj == x:
                return vals[j]
            y = (vals[j + 1] - vals[j]) / (grid[j + 1] - xj) * (x - xj) + vals[j]
            if y == y:
                return y
        return float(np.interp(ref, self._grid, self._vals))

    def _step(self, ref: float, err: float | None) -> float:
        u = self.feedforward(ref)
        self.last = {"u_nl": u, "u_lin": 0.0, "error": math.nan if err is None else err}
        return u


def _as_map(inverse_map: Any) -> Callable[[np.ndarray], Any]:
    predict = getattr(inverse_map, "predict", None)
    if callable(predict):
        return predict
    if callable(inverse_map):
        return inverse_map
    raise ConfigError(
        "inverse_map must have a .predict(angles) method (e.g. DirectionInverseMap) or be "
        f"callable; got {type(inverse_map).__name__}"
    )


class LinearController:
    """A discrete SISO transfer function run as a difference equation with state.

    Parameters
    ----------
    system : control.TransferFunction or object
        A discrete transfer function ``C(z) = num(z)/den(z)`` with ``dt`` (python-control), an
        object with a ``.controller`` attribute that is one (e.g. a ``VRFTResult``), or any
        object with SISO ``num``, ``den`` (python-control nesting or flat coefficient lists,
        descending powers of z) and ``dt``.
    dt : float, optional
        Expected sampling time, s; a mismatch with ``system.dt`` raises :class:`TimebaseError`.
    limit : float, optional
        If given, the output is kept within ± ``limit`` and the limited value is what the
        difference equation remembers (anti-windup for integrating controllers such as eq. 23).

    Notes
    -----
    With ``C(z) = Σ_{i=0..m} b_i z^{m−i} / Σ_{i=0..n} a_i z^{n−i}`` (``m ≤ n``), the output is
    ``y_t = (Σ_i b'_i e_{t−i} − Σ_{i≥1} a_i y_{t−i}) / a_0`` with ``b'`` the numerator padded by
    ``n − m`` leading zeros (the delay of a strictly proper ``C``).
    """

    def __init__(self, system: Any, *, dt: float | None = None, limit: float | None = None) -> None:
        inner = getattr(system, "controller", None)
        if inner is not None and hasattr(inner, "den"):
            system = inner
        try:
            num = np.atleast_1d(np.squeeze(np.asarray(_siso(system.num), dtype=float)))
            den = np.atleast_1d(np.squeeze(np.asarray(_siso(system.den), dtype=float)))
            sys_dt = system.dt
        except AttributeError as exc:
            raise ConfigError(
                "system must be a discrete control.TransferFunction (num, den, dt), got "
                f"{type(system).__name__}"
            ) from exc
        if sys_dt is None or sys_dt is True or sys_dt == 0:
            raise TimebaseError(
                f"the linear controller must be discrete with a numeric dt, got dt={sys_dt!r}; "
                "discretise it (control.sample_system) first"
            )
        sys_dt = float(sys_dt)
        if dt is not None and not math.isclose(sys_dt, dt, rel_tol=1e-9):
            raise TimebaseError(
                f"controller dt={sys_dt!r} s differs from the control period dt={dt!r} s"
            )
        num = np.trim_zeros(num, "f")
        den = np.trim_zeros(den, "f")
        if den.size == 0 or den[0] == 0:
            raise ConfigError("transfer function denominator is zero")
        if num.size == 0:
            num = np.zeros(1)
        if num.size > den.size:
            raise ConfigError(
                "transfer function is improper (numerator degree > denominator degree); "
                "a causal controller needs deg num <= deg den"
            )
        if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
            raise ConfigError("transfer function coefficients contain NaN or Inf")
        b = np.concatenate([np.zeros(den.size - num.size), num]) / den[0]
        a = den / den[0]
        self.dt = sys_dt
        self.b = b
        self.a = a
        self._bl = [float(v) for v in b]
        self._al = [float(v) for v in a[1:]]
        if limit is not None:
            limit = positive(limit, "limit")
        self.limit = limit
        self.reset()

    def reset(self) -> None:
        """Zero the input and output history."""
        self._e = [0.0] * len(self._bl)
        self._y = [0.0] * len(self._al)
        self.output = 0.0

    def step(self, e: float) -> float:
        """Advance one sample with input ``e`` and return the output."""
        ehist = self._e
        ehist.pop()
        ehist.insert(0, e)
        acc = 0.0
        for bi, ei in zip(self._bl, ehist, strict=True):
            acc += bi * ei
        for ai, yi in zip(self._al, self._y, strict=True):
            acc -= ai * yi
        limit = self.limit
        if limit is not None:  # = min(max(acc, -limit), limit), NaN kept
            if acc > limit:
                acc = limit
            elif acc < -limit:
                acc = -limit
        if self._y:
            self._y.pop()
            self._y.insert(0, acc)
        self.output = acc
        return acc

    def hold(self) -> float:
        """The last output, without advancing (for a missing measurement)."""
        return self.output


def _siso(coeffs: Any) -> Any:
    # python-control nests num/den as [[array]]; accept flat sequences too
    while (
        isinstance(coeffs, list | tuple)
        and len(coeffs) == 1
        and isinstance(coeffs[0], list | tuple | np.ndarray)
    ):
        coeffs = coeffs[0]
    return coeffs


class D2OIC(HeadingController):
    """D²-OIC (Fig. 5): SVR feedforward in parallel with a linear feedback.

    ``u = C_nl(θ_r) + C_lin(e)``, ``e = wrap(θ_r − θ_measured)``.

    Parameters
    ----------
    inverse_map : object
        The feedforward's inverse map (see :class:`SVRFeedforward`), or an
        :class:`SVRFeedforward` instance.
    feedback : control.TransferFunction or object
        The linear part (see :class:`LinearController`), e.g. the VRFT-tuned extended PID
        (eq. 23) as a discrete ``control.TransferFunction`` with ``dt`` equal to ``dt``, or the
        ``VRFTResult`` holding it.
    dt : float, optional
        Control period, s.
    table_size : int or None, optional
        Passed to :class:`SVRFeedforward`.
    feedback_limit : float or None, optional
        Passed to :class:`LinearController` as ``limit`` (rad): the feedback correction is kept
        within ± this value (default 1.2 rad ≈ 69°; see :class:`PID` ``output_limit`` for why),
        with the limited value remembered (anti-windup). ``None``: purely linear.
    """

    name = "D2-OIC"

    def __init__(
        self,
        inverse_map: Any,
        feedback: Any,
        *,
        dt: float = 0.01,
        table_size: int | None = 4096,
        feedback_limit: float | None = 1.2,
    ) -> None:
        super().__init__(dt)
        if isinstance(inverse_map, SVRFeedforward):
            self.nonlinear = inverse_map
        else:
            self.nonlinear = SVRFeedforward(inverse_map, dt=dt, table_size=table_size)
        self.linear = (
            feedback
            if isinstance(feedback, LinearController)
            else LinearController(feedback, dt=dt, limit=feedback_limit)
        )
        if not math.isclose(self.linear.dt, self.dt, rel_tol=1e-9):
            raise TimebaseError(
                f"feedback dt={self.linear.dt!r} s differs from the control period {self.dt!r} s"
            )

    def _reset(self) -> None:
        self.linear.reset()
        self.nonlinear.reset()

    def _step(self, ref: float, err: float | None) -> float:
        u_nl = self.nonlinear.feedforward(ref)
        u_lin = self.linear.hold() if err is None else self.linear.step(err)
        self.last = {"u_nl": u_nl, "u_lin": u_lin, "error": math.nan if err is None else err}
        return u_nl + u_lin
