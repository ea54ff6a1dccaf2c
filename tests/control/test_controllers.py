"""Tests of helixopt.control.controllers: open loop, PID, SVR feedforward, D²-OIC, the TF runner."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from helixopt.control.controllers import D2OIC, PID, LinearController, OpenLoop, SVRFeedforward
from helixopt.core.checks import wrap_angle
from helixopt.core.exceptions import ConfigError, TimebaseError

DT = 0.01


def _bias(a):
    """A smooth, direction-dependent open-loop miss (like the bench's), rad."""
    return 0.4 * np.sin(np.asarray(a) + 0.3) + 0.15


class InverseMapStandIn:
    """Stand-in for datadriven.inverse_model.DirectionInverseMap: exact inverse of _bias.

    The plant maps a command u to a heading u + _bias(u); the inverse is found by fixed-point
    iteration (a contraction because |_bias'| < 1).
    """

    def predict(self, desired):
        d = np.asarray(desired, dtype=float)
        u = d.copy()
        for _ in range(200):
            u = d - _bias(u)
        return u


def _first_order_plant(controller, ref, n, tau=0.15, bias=_bias, theta0=0.0):
    """theta_{t+1} = theta_t + dt/tau * wrap(u + bias(u) − theta_t): a lagging heading plant."""
    theta = theta0
    out = []
    for i in range(n):
        r = ref(i * DT) if callable(ref) else ref
        u = controller(i * DT, r, theta)
        target = u + float(bias(u))
        theta = wrap_angle(theta + DT / tau * wrap_angle(target - theta))
        out.append(theta)
    return np.array(out)


def test_open_loop_wraps_and_misses_by_the_bias() -> None:
    c = OpenLoop(dt=DT)
    assert c(0.0, 3 * math.pi, 0.0) == pytest.approx(math.pi)
    assert c(0.01, -math.pi, 0.0) == pytest.approx(math.pi)
    theta = _first_order_plant(OpenLoop(dt=DT), 1.0, 300)
    assert wrap_angle(1.0 - theta[-1]) == pytest.approx(-float(_bias(1.0)), abs=1e-4)


def test_pid_removes_the_bias_on_a_first_order_plant() -> None:
    pid = PID(kp=0.5, ki=2.0, kd=0.0, dt=DT)
    theta = _first_order_plant(pid, 1.0, 1000)
    assert abs(wrap_angle(1.0 - theta[-1])) < 1e-3
    ol = _first_order_plant(OpenLoop(dt=DT), 1.0, 1000)
    assert abs(wrap_angle(1.0 - ol[-1])) > 0.3


def test_pid_wraps_the_error_across_pi() -> None:
    # desired just below +pi, measured just above -pi: the error is small, not ~2π
    pid = PID(kp=1.0, ki=0.0, kd=0.0, dt=DT)
    u = pid(0.0, math.pi - 0.05, -math.pi + 0.05)
    assert pid.last["error"] == pytest.approx(-0.1)
    assert u == pytest.approx(wrap_angle(math.pi - 0.05 - 0.1))
    theta = _first_order_plant(PID(kp=0.5, ki=2.0, dt=DT), math.pi - 0.02, 800, theta0=-3.0)
    assert abs(wrap_angle(math.pi - 0.02 - theta[-1])) < 1e-3


def test_pid_feedback_equals_its_transfer_function_in_python_control() -> None:
    kp, ki, kd, tau = 0.7, 1.5, 0.02, 0.05
    pid = PID(
        kp=kp, ki=ki, kd=kd, dt=DT, derivative_tau=tau, integral_limit=100.0, output_limit=None
    )
    rng = np.random.default_rng(0)
    e = 0.3 * rng.standard_normal(200)
    fb = []
    for i, ei in enumerate(e):
        pid(i * DT, 0.0, -ei)  # error = 0 − (−e) = e
        fb.append(pid.last["u_lin"])
    z = control.tf([1, 0], [1], DT)
    # rectangle-rule integral ki·dt·z/(z−1); filtered derivative kd (1 − z⁻¹)/(τ + dt − τ z⁻¹)
    c = kp + ki * DT * z / (z - 1) + kd * (z - 1) / ((tau + DT) * z - tau)
    ref = control.forced_response(c, T=np.arange(200) * DT, U=e).outputs
    # the PID's derivative is zero on the first tick (no previous error) where the TF assumes
    # e_{-1} = 0; that initial difference then decays through the filter pole τ/(τ + dt)
    delta0 = kd * e[0] / (tau + DT)
    decay = delta0 * (tau / (tau + DT)) ** np.arange(200)
    np.testing.assert_allclose(np.array(fb), ref - decay, atol=1e-12)
    pid0 = PID(kp=kp, ki=ki, kd=0.0, dt=DT, integral_limit=100.0, output_limit=None)
    fb0 = []
    for i, ei in enumerate(e):
        pid0(i * DT, 0.0, -ei)
        fb0.append(pid0.last["u_lin"])
    c0 = kp + ki * DT * z / (z - 1)
    ref0 = control.forced_response(c0, T=np.arange(200) * DT, U=e).outputs
    np.testing.assert_allclose(fb0, ref0, atol=1e-12)


def test_linear_controller_matches_forced_response() -> None:
    rng = np.random.default_rng(1)
    e = rng.standard_normal(120)
    t = np.arange(120) * DT
    systems = [
        control.tf([0.5, -0.3], [1, -1], DT),  # eq. 23, n = 1: (χ0 + χ1 z⁻¹)/(1 − z⁻¹)
        control.tf([0.4, -0.5, 0.2, 0.01], [1, -1, 0, 0], DT),  # eq. 23, n = 3
        control.tf([0.2], [1, -1.5, 0.7], DT),  # strictly proper
        control.tf([2.0, 1.0], [4.0, -1.0], DT),  # den not monic
    ]
    for sys in systems:
        lc = LinearController(sys, dt=DT)
        y = [lc.step(v) for v in e]
        np.testing.assert_allclose(y, control.forced_response(sys, T=t, U=e).outputs, atol=1e-12)

    # a result object holding the TF in .controller (like VRFTResult) is accepted
    class Result:
        controller = systems[0]

    assert LinearController(Result()).step(1.0) == pytest.approx(0.5)


def test_linear_controller_rejects_bad_systems() -> None:
    with pytest.raises(TimebaseError, match="discrete"):
        LinearController(control.tf([1], [1, 1]))
    with pytest.raises(TimebaseError, match="differs"):
        LinearController(control.tf([1], [1, -1], 0.02), dt=DT)
    with pytest.raises(ConfigError, match="improper"):
        LinearController(control.tf([1, 0, 0], [1, -1], DT))
    with pytest.raises(ConfigError):
        LinearController(object())


def test_linear_controller_limit_is_anti_windup() -> None:
    lc = LinearController(control.tf([0.1, 0.0], [1, -1], DT), limit=0.5)
    y = [lc.step(1.0) for _ in range(20)]
    assert max(y) == pytest.approx(0.5)
    # the integrator remembers the limited value, so it leaves the limit at once
    assert lc.step(-1.0) == pytest.approx(0.4)


def test_pid_output_limit_and_conditional_integration() -> None:
    pid = PID(kp=0.5, ki=10.0, dt=DT, output_limit=0.6, integral_limit=5.0)
    for i in range(100):  # a large persistent error: the correction saturates at the limit
        u = pid(i * DT, 0.0, -2.0)
    assert u == pytest.approx(0.6)
    # the integral froze at the limit instead of winding up towards 5 rad ...
    assert pid._integral < 0.6
    # ... so the correction leaves the limit as soon as the error reverses
    u = pid(1.0, 0.0, 0.5)
    assert u < 0.6 - 0.25


def test_d2oic_default_feedback_limit() -> None:
    d2 = D2OIC(lambda a: a, control.tf([1.0, 0.0], [1, -1], DT), dt=DT)
    for i in range(50):
        u = d2(i * DT, 0.0, -1.0)
    assert u == pytest.approx(1.2)  # u_nl = 0, u_lin limited to 1.2 rad


def test_svr_feedforward_table_matches_the_map() -> None:
    m = InverseMapStandIn()
    exact = SVRFeedforward(m, dt=DT, table_size=None)
    table = SVRFeedforward(m, dt=DT, table_size=4096)
    assert table.table_error_ < 1e-6
    for a in np.linspace(-math.pi + 1e-9, math.pi, 37):
        assert table(0.0, a, math.nan) == pytest.approx(exact(0.0, a, math.nan), abs=1e-6)
        assert exact(0.0, a, math.nan) == pytest.approx(wrap_angle(m.predict([a])[0]))
    # a plain callable works too
    f = SVRFeedforward(lambda a: a + 0.1, dt=DT)
    assert f(0.0, 0.3, math.nan) == pytest.approx(0.4, abs=1e-9)
    with pytest.raises(ConfigError, match="predict"):
        SVRFeedforward(42)
    with pytest.raises(ConfigError, match="values"):
        SVRFeedforward(lambda a: np.zeros(3), table_size=None)(0.0, 0.0, 0.0)


def test_svr_feedforward_cancels_a_known_bias() -> None:
    theta = _first_order_plant(SVRFeedforward(InverseMapStandIn(), dt=DT), 1.0, 300)
    assert abs(wrap_angle(1.0 - theta[-1])) < 1e-4


def test_d2oic_equals_the_sum_of_its_parts() -> None:
    m = InverseMapStandIn()
    fb = control.tf([0.35, -0.25], [1, -1], DT)
    d2 = D2OIC(m, fb, dt=DT, table_size=None, feedback_limit=None)
    ff = SVRFeedforward(m, dt=DT, table_size=None)
    rng = np.random.default_rng(2)
    refs = wrap_angle(np.cumsum(0.05 * rng.standard_normal(150)) + 2.8)
    meas = wrap_angle(refs + 0.4 * rng.standard_normal(150))
    out = np.array([d2(i * DT, r, y) for i, (r, y) in enumerate(zip(refs, meas, strict=True))])
    err = wrap_angle(refs - meas)
    u_lin = control.forced_response(fb, T=np.arange(150) * DT, U=err).outputs
    u_nl = np.array([ff.feedforward(r) for r in refs])
    np.testing.assert_allclose(wrap_angle(out - (u_nl + u_lin)), 0.0, atol=1e-12)
    assert np.all(out > -math.pi) and np.all(out <= math.pi)


def test_d2oic_beats_its_parts_when_the_map_is_imperfect() -> None:
    # the inverse map was learnt for a slightly different plant (bias off by 0.1 rad)
    class Off(InverseMapStandIn):
        def predict(self, desired):
            return super().predict(desired) - 0.1

    fb = control.tf([0.3, -0.2], [1, -1], DT)
    ff_only = _first_order_plant(SVRFeedforward(Off(), dt=DT), 1.0, 800)
    both = _first_order_plant(D2OIC(Off(), fb, dt=DT), 1.0, 800)
    assert abs(wrap_angle(1.0 - ff_only[-1])) > 0.05
    assert abs(wrap_angle(1.0 - both[-1])) < 1e-3


def test_missing_measurement_holds_feedback_and_is_counted() -> None:
    fb = control.tf([0.5, 0.0], [1, -1], DT)
    d2 = D2OIC(lambda a: a, fb, dt=DT)
    u1 = d2(0.0, 0.0, -0.2)  # e = 0.2: u_lin = 0.1
    assert u1 == pytest.approx(0.1, abs=1e-9)
    u2 = d2(0.01, 0.0, math.nan)  # held
    assert u2 == pytest.approx(0.1, abs=1e-9) and d2.missing == 1
    pid = PID(dt=DT)
    pid(0.0, 0.5, 0.0)
    held = pid.last["u_lin"]
    pid(0.01, 0.5, math.nan)
    assert pid.last["u_lin"] == held
    d2.reset()
    assert d2.missing == 0 and d2(0.0, 0.0, 0.0) == pytest.approx(0.0, abs=1e-9)


def test_controller_input_checks() -> None:
    c = OpenLoop(dt=DT)
    c(1.0, 0.0, 0.0)
    with pytest.raises(ConfigError, match="backwards"):
        c(0.5, 0.0, 0.0)
    with pytest.raises(ConfigError, match="finite"):
        c(2.0, math.nan, 0.0)
    with pytest.raises(ConfigError):
        PID(dt=0.0)
    with pytest.raises(TimebaseError):
        D2OIC(lambda a: a, control.tf([1, 0], [1, -1], 0.02), dt=DT)
    with pytest.raises(TypeError):
        PID(gain=1.0)  # unknown keyword


def test_d2oic_accepts_a_vrft_result() -> None:
    tuning = pytest.importorskip("helixopt.datadriven.vrft")
    rng = np.random.default_rng(0)
    u = np.repeat(rng.uniform(-1, 1, 40), 25)
    plant = control.tf([0.1], [1, -0.9], DT)
    y = control.forced_response(plant, T=np.arange(u.size) * DT, U=u).outputs
    res = tuning.vrft(u, y, control.tf([1], [0.2, 1]), tuning.ExtendedPID(order=1), dt=DT)
    d2 = D2OIC(lambda a: a, res, dt=DT, feedback_limit=None)
    e = 0.1 * rng.standard_normal(100)
    out = [d2.linear.step(v) for v in e]
    ref = control.forced_response(res.controller, T=np.arange(100) * DT, U=e).outputs
    np.testing.assert_allclose(out, ref, atol=1e-12)
