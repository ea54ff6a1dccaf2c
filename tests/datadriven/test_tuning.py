"""Tests of the VRFT front end (datadriven.vrft): known answers, pyvrft, python-control, IV."""

from __future__ import annotations

import dataclasses

import control as ct
import numpy as np
import pytest
import scipy.optimize
from scipy import signal

from helixopt.core.exceptions import (
    ConfigError,
    ExcitationError,
    InfeasibleError,
    TimebaseError,
)
from helixopt.datadriven.vrft import (
    DEFAULTS,
    ARXInstrument,
    AutoPrefilter,
    ExtendedPID,
    LinearBasis,
    Stability,
    VRFTBounds,
    delta_response,
    virtual_reference,
    vrft,
)
from helixopt.datadriven.vrft_signals import ar_inverse_spectral_factor

# The published PythonVRFT / pyvrft example: P = 0.5/(z - 0.9), M = 0.6/(z - 0.4); the ideal
# controller C* = M / ((1 - M) P) = 1.2 (z - 0.9)/(z - 1) is a PI: chi = (1.2, -1.08).
P = ct.tf([0.5], [1, -0.9], 1.0)
M = ct.tf([0.6], [1, -0.4], 1.0)
THETA_STAR = np.array([1.2, -1.08])


def simulate(G: ct.TransferFunction, u: np.ndarray) -> np.ndarray:
    return ct.forced_response(G, U=u).outputs


def spectral_radius(C: ct.TransferFunction, G: ct.TransferFunction) -> float:
    return float(np.abs(ct.feedback(C * G, 1).poles()).max())


# ---------------------------------------------------------------- known answers
def test_exact_recovery_noise_free_pi(rng: np.random.Generator) -> None:
    u = rng.normal(size=1000)
    res = vrft(u, simulate(P, u), M, ExtendedPID(order=1))
    np.testing.assert_allclose(res.theta, THETA_STAR, atol=1e-10)
    C = res.controller
    assert C.dt == 1.0
    ideal = ct.tf([1.2, -1.08], [1, -1], 1.0)
    w = np.linspace(0.05, 3.0, 20)
    np.testing.assert_allclose(C(np.exp(1j * w)), ideal(np.exp(1j * w)), rtol=1e-9)
    assert res.certificate.cost < 1e-20
    assert res.solve_report.ok


@pytest.mark.parametrize("order", [2, 3, 5])
def test_exact_recovery_higher_order_class(order: int, rng: np.random.Generator) -> None:
    u = rng.normal(size=1500)
    res = vrft(u, simulate(P, u), M, ExtendedPID(order=order))
    np.testing.assert_allclose(res.theta, np.r_[THETA_STAR, np.zeros(order - 1)], atol=1e-9)


def test_extended_pid_equals_linear_basis_of_its_elements(rng: np.random.Generator) -> None:
    u = rng.normal(size=800)
    y = simulate(P, u) + 0.05 * rng.normal(size=800)
    pid = ExtendedPID(order=2)
    a = vrft(u, y, M, pid)
    b = vrft(u, y, M, LinearBasis(pid.elements(1.0)))
    c = vrft(u, y, M, pid.elements(1.0))
    np.testing.assert_allclose(a.theta, b.theta, atol=1e-9)
    np.testing.assert_allclose(a.theta, c.theta, atol=1e-9)
    # eq. 23: u_t = u_{t-1} + sum chi_i e_{t-i}
    e = rng.normal(size=50)
    chi = a.theta
    u_rec = np.zeros(50)
    for t in range(50):
        acc = sum(chi[i] * e[t - i] for i in range(3) if t - i >= 0)
        u_rec[t] = (u_rec[t - 1] if t else 0.0) + acc
    np.testing.assert_allclose(simulate(a.controller, e), u_rec, atol=1e-10)


def test_continuous_reference_model_is_discretised_at_dt(rng: np.random.Generator) -> None:
    dt = 0.01
    Pc = ct.c2d(ct.tf([1.0], [0.5, 1.0]), dt)
    Mc = ct.tf([1.0], [0.05, 1.0])  # M_r(s) = 1/(T s + 1), T = 50 ms
    u = rng.normal(size=3000)
    res = vrft(u, simulate(Pc, u), Mc, ExtendedPID(1), dt=dt)
    assert res.reference_model.dt == dt and res.controller.dt == dt
    Md = ct.c2d(Mc, dt)
    # the ZOH discretisation of a first-order M over a first-order plant: C* is a PI, exact
    ideal = ct.minreal(Md / ((1 - Md) * Pc), verbose=False)
    w = np.linspace(0.1, 3.0, 10)
    np.testing.assert_allclose(res.controller(np.exp(1j * w)), ideal(np.exp(1j * w)), rtol=1e-7)


def test_delayed_and_non_minimum_phase_reference_models(rng: np.random.Generator) -> None:
    # plant with a two-sample delay and a zero outside the unit circle; M = C* G/(1 + C* G)
    # inherits both, and the causal regressors recover C* exactly (no M^-1 needed).
    G = ct.tf([0.1, -0.15], [1, -1.5, 0.56, 0, 0], 1.0)  # zero at 1.5, delay 2
    Cstar = ct.tf([-0.2, 0.14], [1, -1], 1.0)  # negative gain: G(1) < 0
    Mnmp = ct.feedback(Cstar * G, 1)
    assert np.abs(Mnmp.zeros()).max() > 1.0 and np.abs(Mnmp.poles()).max() < 1.0
    u = rng.normal(size=2000)
    res = vrft(u, simulate(G, u), Mnmp, ExtendedPID(1))
    np.testing.assert_allclose(res.theta, [-0.2, 0.14], atol=1e-8)
    # L = 1 would need the unstable M^-1: refused with a typed error naming the fix
    with pytest.raises(ConfigError, match="prefilter='standard'"):
        vrft(u, simulate(G, u), Mnmp, ExtendedPID(1), prefilter=None)


def test_auto_prefilter_ar_model_and_exact_recovery(rng: np.random.Generator) -> None:
    e = rng.normal(size=4000)
    u = signal.lfilter([1.0], [1.0, -0.8], e)  # coloured input, AR(1) with pole 0.8
    res = vrft(u, simulate(P, u), M, ExtendedPID(1), prefilter="auto")
    np.testing.assert_allclose(res.theta, THETA_STAR, atol=1e-8)
    assert "auto" in res.certificate.prefilter
    a, sigma = ar_inverse_spectral_factor(u, 8)
    # Yule-Walker coefficients have standard errors ≈ 1/sqrt(N) ≈ 0.016: allow 5 of them
    np.testing.assert_allclose(a[:2], [1.0, -0.8], atol=0.08)
    np.testing.assert_allclose(a[2:], 0.0, atol=0.08)
    assert sigma == pytest.approx(1.0, rel=0.05)


def test_user_prefilter_transfer_function(rng: np.random.Generator) -> None:
    u = rng.normal(size=1000)
    y = simulate(P, u) + 0.1 * rng.normal(size=1000)
    L = (1 - M) * M
    a = vrft(u, y, M, ExtendedPID(1), prefilter=L)
    b = vrft(u, y, M, ExtendedPID(1), prefilter="standard")
    np.testing.assert_allclose(a.theta, b.theta, atol=1e-8)
    # a reference model with a zero (at -0.5): L = (1 - M) M must cancel it numerically
    M2 = ct.tf([0.2, 0.1], [1.0, -0.9, 0.2], 1.0)
    assert M2(1.0) == pytest.approx(1.0)
    a = vrft(u, y, M2, ExtendedPID(2), prefilter=(1 - M2) * M2)
    b = vrft(u, y, M2, ExtendedPID(2), prefilter="standard")
    np.testing.assert_allclose(a.theta, b.theta, rtol=1e-6, atol=1e-8)


# ---------------------------------------------------------------- peers: pyvrft, python-control
def _pyvrft(u, y, y_iv, L_num, L_den):
    vrft_peer = pytest.importorskip("vrft")
    Td = signal.TransferFunction([0.6], [1, -0.4], dt=1)
    C = [
        [signal.TransferFunction([1, 0], [1, -1], dt=1)],
        [signal.TransferFunction([1], [1, -1], dt=1)],
    ]
    L = signal.TransferFunction(L_num, L_den, dt=1)
    return vrft_peer.design(u[:, None], y[:, None], y_iv[:, None], Td, C, L).ravel()


@pytest.mark.peer
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_unconstrained_equals_pyvrft(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 1500
    u = rng.normal(size=n + 1)
    y = simulate(P, u) + 0.2 * rng.normal(size=n + 1)
    y[0] = 0.0  # data from rest (y[0] = 0 for a strictly proper plant)
    y2 = simulate(P, u) + 0.2 * rng.normal(size=n + 1)
    y2[0] = 0.0
    # pyvrft inverts M non-causally and drops the last sample: same rows as our causal fit on
    # the first n samples.
    L_num, L_den = np.polymul([1, -1], [0.6]), np.polymul([1, -0.4], [1, -0.4])
    peer = _pyvrft(u, y, y, L_num, L_den)
    ours = vrft(u[:n], y[:n], M, ExtendedPID(1))
    np.testing.assert_allclose(ours.theta, peer, rtol=1e-9, atol=1e-10)
    # instrumental variables from a second experiment
    peer_iv = _pyvrft(u, y, y2, L_num, L_den)
    ours_iv = vrft(u[:n], y[:n], M, ExtendedPID(1), iv=y2[:n])
    np.testing.assert_allclose(ours_iv.theta, peer_iv, rtol=1e-8, atol=1e-9)
    # no prefilter: ours delays target and regressors by the relative degree instead
    peer_l1 = _pyvrft(u[:n], y[:n], y[:n], [1.0], [1.0])
    ours_l1 = vrft(u[:n], y[:n], M, ExtendedPID(1), prefilter=None)
    assert ours_l1.certificate.delay == 1
    np.testing.assert_allclose(ours_l1.theta, peer_l1, rtol=1e-9, atol=1e-10)


def test_regressors_match_python_control_filtering_with_bounds(
    rng: np.random.Generator,
) -> None:
    # independent regressors from python-control + scipy's bounded least squares
    n = 600
    u = rng.normal(size=n)
    y = simulate(P, u) + 0.1 * rng.normal(size=n)
    pid = ExtendedPID(2)
    L = (1 - M) * M
    b = simulate(L, u)
    Phi = np.column_stack([simulate(beta * (1 - M) * (1 - M), y) for beta in pid.elements(1.0)])
    lo, hi = np.array([-np.inf, -1.0, -0.01]), np.array([1.0, np.inf, 0.01])
    peer = scipy.optimize.lsq_linear(Phi, b, bounds=(lo, hi), tol=1e-13).x
    res = vrft(u, y, M, pid, bounds=VRFTBounds(lower=lo, upper=hi))
    np.testing.assert_allclose(res.theta, peer, atol=1e-6)
    assert "gain_upper" in res.certificate.binding
    assert res.certificate.cost == pytest.approx(np.mean((b - Phi @ res.theta) ** 2), rel=1e-9)


def test_virtual_reference_reproduces_y_through_m(rng: np.random.Generator) -> None:
    u = rng.normal(size=300)
    y = simulate(P, u)
    rv, ev = virtual_reference(y, M)
    assert rv.size == 299
    np.testing.assert_allclose(simulate(M, rv), y[:299], atol=1e-10)
    np.testing.assert_allclose(ev, rv - y[:299])


# ---------------------------------------------------------------- D²-OIC mode (eq. 25)
def test_d2oic_mode_fits_the_linear_part(rng: np.random.Generator) -> None:
    # nonlinear-controller stand-in u_nl = k r: the ideal linear part is
    # C* - k/(1 - M) = ((1.2 - k) z - 1.08 + 0.4 k)/(z - 1), again a PI.
    k = 0.5
    u = rng.normal(size=1200)
    y = simulate(P, u)
    expected = [1.2 - k, -1.08 + 0.4 * k]
    res = vrft(u, y, M, ExtendedPID(1), u_nl=lambda rv: k * rv)
    np.testing.assert_allclose(res.theta, expected, atol=1e-9)
    assert res.certificate.n_samples == 1199 and res.certificate.linear_loop_only
    rv, _ = virtual_reference(y, M)
    arr = vrft(u[:-1], y[:-1], M, ExtendedPID(1), u_nl=k * rv)
    np.testing.assert_allclose(arr.theta, expected, atol=1e-9)


# ---------------------------------------------------------------- noise: IV removes the bias
def test_iv_removes_the_least_squares_bias_over_many_seeds() -> None:
    n, seeds = 1500, 30
    ls, iv, arx = [], [], []
    for seed in range(seeds):
        rng = np.random.default_rng(1000 + seed)
        u = rng.normal(size=n)
        y0 = simulate(P, u)
        s = 0.5 * np.std(y0)
        y, y2 = y0 + s * rng.normal(size=n), y0 + s * rng.normal(size=n)
        ls.append(vrft(u, y, M, ExtendedPID(1)).theta)
        iv.append(vrft(u, y, M, ExtendedPID(1), iv=y2).theta)
        arx.append(vrft(u, y, M, ExtendedPID(1), iv=ARXInstrument(1, 1, 1)).theta)
    for est, biased in ((ls, True), (iv, False), (arx, False)):
        est = np.array(est)
        err = est.mean(axis=0) - THETA_STAR
        se = est.std(axis=0, ddof=1) / np.sqrt(seeds)
        if biased:
            assert np.all(np.abs(err) > 10 * se) and np.all(np.abs(err) > 0.1)
        else:
            assert np.all(np.abs(err) < 4 * se)
    assert vrft(u, y, M, ExtendedPID(1), iv="arx").certificate.instrument == "arx(2, 2, 1)"


# ---------------------------------------------------------------- stability constraint
G_DELAY = ct.tf([0.2], [1, -0.8, 0], 1.0)  # a one-sample-delayed first-order lag
M_FAST = ct.tf([0.3], [1, -0.7], 1.0)  # too fast for the PI class with that delay


def test_stability_constraint_removes_unstable_designs_on_noisy_seeds() -> None:
    n, seeds = 1000, 24
    unstable_plain, unstable_constrained, certificates_agree = 0, 0, 0
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        u = rng.normal(size=n)
        y0 = simulate(G_DELAY, u)
        y = y0 + 0.3 * np.std(y0) * rng.normal(size=n)
        plain = vrft(u, y, M_FAST, ExtendedPID(1))
        cons = vrft(u, y, M_FAST, ExtendedPID(1), stability=0.85)
        r_plain = spectral_radius(plain.controller, G_DELAY)
        r_cons = spectral_radius(cons.controller, G_DELAY)
        unstable_plain += r_plain >= 1.0
        unstable_constrained += r_cons >= 1.0
        certificates_agree += (r_plain < 1.0) == plain.certificate.small_gain
        assert cons.certificate.delta_grid_max <= 0.85 + 1e-6
        assert cons.certificate.small_gain
        # the cones hold on the grid; between grid points the FIR's response may exceed δ_N
        # slightly, which the certificate reports on a dense grid
        assert cons.certificate.delta_hinf <= 0.85 + 0.01
    assert unstable_plain >= 3, "the example should destabilise plain VRFT on some seeds"
    assert unstable_constrained == 0
    assert certificates_agree >= seeds - 2


def test_delta_estimate_matches_true_delta_from_the_plant(rng: np.random.Generator) -> None:
    n = 4000
    u = rng.normal(size=n)
    y = simulate(G_DELAY, u) + 0.05 * rng.normal(size=n)
    res = vrft(u, y, M_FAST, ExtendedPID(1), stability=Stability(0.9, fir_length=60))
    cert = res.certificate
    assert "stability" in cert.binding and cert.binding_freqs.size >= 1
    C = res.controller
    true_delta = M_FAST - C * (1 - M_FAST) * G_DELAY
    w, est = delta_response(u, y, M_FAST, ExtendedPID(1), res.theta, fir_length=60, n_points=256)
    w, est = w[1:], est[1:]  # python-control cannot evaluate the (1 - M) C cancellation at z = 1
    truth = true_delta(np.exp(1j * w))
    np.testing.assert_allclose(np.abs(est), np.abs(truth), atol=0.03)
    assert np.abs(truth).max() < 1.0  # the small-gain condition holds on the true plant
    assert spectral_radius(C, G_DELAY) < 1.0


def test_infeasible_stability_raises_with_advice(rng: np.random.Generator) -> None:
    u = rng.normal(size=1000)
    G = ct.tf([0.02, 0.02], np.polymul([1, -0.9], [1, -0.8]), 1.0)
    M_vfast = ct.tf([0.7], [1, -0.3], 1.0)
    with pytest.raises(InfeasibleError, match="slower reference model.*larger controller class"):
        vrft(u, simulate(G, u), M_vfast, ExtendedPID(1), stability=0.5)


def test_zero_radius_and_magnitude_bounds(rng: np.random.Generator) -> None:
    u = rng.normal(size=1500)
    y = simulate(G_DELAY, u) + 0.05 * rng.normal(size=1500)
    free = vrft(u, y, M_FAST, ExtendedPID(2))
    w_lim = 2.0  # rad/s at dt = 1 s
    cmax = 0.7 * abs(free.controller(np.exp(1j * w_lim)))
    res = vrft(
        u, y, M_FAST, ExtendedPID(2), bounds=VRFTBounds(zero_radius=0.5, magnitude=[(w_lim, cmax)])
    )
    num = ct.tfdata(res.controller)[0][0][0]
    assert np.abs(np.roots(num)).max() <= 0.5 + 1e-5
    assert abs(res.controller(np.exp(1j * w_lim))) <= cmax * (1 + 1e-6)
    assert res.certificate.cost >= free.certificate.cost


# ---------------------------------------------------------------- bad input -> typed errors
def test_bad_inputs_raise_typed_errors(rng: np.random.Generator) -> None:
    u = rng.normal(size=500)
    y = simulate(P, u)
    pid = ExtendedPID(1)
    bad = u.copy()
    bad[17] = np.nan
    with pytest.raises(ConfigError, match="NaN"):
        vrft(bad, y, M, pid)
    with pytest.raises(ConfigError, match="same length"):
        vrft(u, y[:-1], M, pid)
    with pytest.raises(ExcitationError, match="not persistently exciting: u is constant"):
        vrft(np.zeros(500), np.zeros(500), M, pid)
    with pytest.raises(ExcitationError, match="rank deficient"):
        vrft(u, y, M, [pid.elements(1.0)[0], pid.elements(1.0)[0]])
    for dn in (1.0, 1.5, 0.0, -0.2):
        with pytest.raises(ConfigError, match=r"\(0, 1\)"):
            vrft(u, y, M, pid, stability=dn)
    with pytest.raises(ConfigError, match="stable"):
        vrft(u, y, ct.tf([0.6], [1, -1.2], 1.0), pid)
    with pytest.raises(TimebaseError):
        vrft(u, y, ct.tf([0.6], [1, -0.4], 0.5), pid, dt=1.0)
    with pytest.raises(TimebaseError):
        vrft(u, y, M, ExtendedPID(1).elements(0.1))
    with pytest.raises(ConfigError, match="continuous"):
        vrft(u, y, ct.tf([1], [1, 1]), pid)
    with pytest.raises(ConfigError):
        ExtendedPID(order=0)
    with pytest.raises(ConfigError, match="iv"):
        vrft(u, y, M, pid, iv=y[:-3])
    with pytest.raises(ConfigError, match="prefilter"):
        vrft(u, y, M, pid, prefilter="white")
    with pytest.raises(ConfigError, match="ExtendedPID"):
        vrft(u, y, M, LinearBasis(pid.elements(1.0)), bounds=VRFTBounds(zero_radius=0.5))
    with pytest.raises(TypeError):
        vrft(u, y, M, pid, stabilty=0.5)  # misspelt keyword


def test_more_typed_errors_and_options(rng: np.random.Generator) -> None:
    u = rng.normal(size=400)
    y = simulate(P, u)
    pid = ExtendedPID(1)
    with pytest.raises(TimebaseError, match="continuous"):
        vrft(u, y, M, [ct.tf([1.0], [1.0, 1.0])])
    with pytest.raises(TimebaseError, match="prefilter"):
        vrft(u, y, M, pid, prefilter=ct.tf([1.0], [1.0, -0.5], 0.1))
    with pytest.raises(ConfigError, match="2 ℓ"):
        vrft(u[:100], y[:100], M, pid, stability=Stability(0.5, fir_length=60))
    with pytest.raises(ConfigError, match=r"\[0, π/dt\]"):
        vrft(u, y, M, pid, stability=Stability(0.5, freqs=[0.1, 4.0]))
    with pytest.raises(ConfigError, match="unit DC gain"):
        vrft(u, y, ct.tf([0.5], [1.0, -0.4], 1.0), pid, stability=0.5)
    nmp = ct.tf([-0.5, 0.8], [1.0, -0.4], 1.0)  # zero at 1.6
    with pytest.raises(ConfigError, match="M⁻¹ is unstable"):
        vrft(u, y, nmp, pid, u_nl=lambda rv: 0.1 * rv)
    # explicit grid in rad/s; the result unpacks like a tuple
    grid = np.linspace(0.0, np.pi, 37)
    theta, C = vrft(u, y, M, pid, stability=Stability(0.5, fir_length=30, freqs=grid))
    res = vrft(u, y, M, pid, stability=Stability(0.5, fir_length=30, freqs=grid))
    np.testing.assert_allclose(res.certificate.grid, grid)
    np.testing.assert_allclose(theta, THETA_STAR, atol=1e-8)  # noise-free: δ = 0 at C*
    assert C.dt == 1.0
    assert not res.certificate.grid.flags.writeable


def test_defaults_are_one_immutable_source() -> None:
    assert DEFAULTS.max_fir_length == 512 and DEFAULTS.n_freq == 200
    with pytest.raises(dataclasses.FrozenInstanceError):
        DEFAULTS.n_freq = 10  # type: ignore[misc]
    # the options take their defaults from it
    assert Stability(0.5).confidence == DEFAULTS.confidence
    assert AutoPrefilter().ar_order == DEFAULTS.ar_order
    assert (ARXInstrument().na, ARXInstrument().nb, ARXInstrument().nk) == DEFAULTS.arx_order
