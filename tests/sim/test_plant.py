"""Tests of helixopt.sim.plant: the averaged and rotation-resolved plant, disturbances, faults."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from helixopt.core.exceptions import ConfigError
from helixopt.hardware.coils import EightCoilSystem, in_plane_axis, rotating_field
from helixopt.hardware.robot import HS, TS, Robot
from helixopt.sim.plant import Disturbances, Plant
from helixopt.solvers.allocator import allocate

IDEAL = Disturbances.preset("ideal")
MAG = 10e-3


def _currents(plant: Plant, angle: float, f: float, seconds: float, rate: float = 1000.0):
    _, B = rotating_field(in_plane_axis(angle), f, MAG, rate=rate, n=int(round(seconds * rate)),
                          t0=plant.t)  # fmt: skip
    return allocate(plant.coils, B)


def _mean_speed(plant: Plant, f: float, seconds: float, skip: float = 0.5) -> float:
    """Mean speed along the commanded axis (+x) after a transient of ``skip`` s."""
    plant.reset(start=(0.0, 0.0, 0.0))
    plant.apply_currents(_currents(plant, 0.0, f, skip))
    x0, t0 = plant.state.x, plant.t
    plant.apply_currents(_currents(plant, 0.0, f, seconds))
    return (plant.state.x - x0) / (plant.t - t0)


def _wrap(a):
    return np.angle(np.exp(1j * np.asarray(a)))


def _open_loop_miss(robot: str, seed: int, angles: np.ndarray, f: float = 5.0) -> np.ndarray:
    """Field axis commanded straight at each angle; LS direction of the motion after 0.5 s."""
    p = Plant(robot, "bench", seed=seed)
    miss = []
    for a in angles:
        p.reset(start=(0.0, 0.0, a))
        tr = p.simulate(_currents(p, a, f, 3.5), sample_every=10)
        s = slice(50, None)
        vx = np.polyfit(tr.t[s], tr.x[s], 1)[0]
        vy = np.polyfit(tr.t[s], tr.y[s], 1)[0]
        miss.append(_wrap(math.atan2(vy, vx) - a))
    return np.array(miss)


def _fourier_design(a: np.ndarray, order: int) -> np.ndarray:
    cols = [np.ones_like(a)]
    for k in range(1, order + 1):
        cols += [np.cos(k * a), np.sin(k * a)]
    return np.stack(cols, axis=1)


# ---------------------------------------------------------------- speed law and 6-DOF checks
@pytest.mark.parametrize("robot", [TS, HS], ids=["TS", "HS"])
def test_averaged_plant_follows_the_step_out_law(robot: Robot) -> None:
    p = Plant(robot, IDEAL)
    for f in (2.0, 0.8 * robot.step_out_frequency, 1.5 * robot.step_out_frequency):
        assert _mean_speed(p, f, 1.0) == pytest.approx(float(robot.mean_speed(f)), rel=2e-3)


@pytest.mark.parametrize("robot", [TS, HS], ids=["TS", "HS"])
def test_averaged_speed_curve_agrees_with_rotation_resolved_within_3_percent(robot) -> None:
    f_so = robot.step_out_frequency
    # 1 Hz to twice step-out; only f = f_so itself is left out: there the Adler slip period is
    # infinite and the resolved body slips once in a while (about 6 % slower for TS)
    ratios = (0.5, 0.9, 0.98, 0.99, 1.01, 1.02, 1.05, 1.3, 1.6, 2.0)
    freqs = [1.0, 5.0] + [q * f_so for q in ratios]
    avg = Plant(robot, IDEAL)
    res = Plant(robot, IDEAL, mode="resolved")
    for f in freqs:
        v_avg = _mean_speed(avg, f, 2.0)
        v_res = _mean_speed(res, f, 2.0)
        assert v_res == pytest.approx(v_avg, rel=0.03), f"f = {f:.2f} Hz"
    # and the resolved model steps out where the calibration says (within 3 %)
    sweep = np.linspace(0.9 * f_so, 1.1 * f_so, 11)
    speeds = [_mean_speed(res, f, 1.0, skip=0.3) for f in sweep]
    assert sweep[int(np.argmax(speeds))] == pytest.approx(f_so, rel=0.03)
    assert max(speeds) == pytest.approx(robot.max_speed, rel=0.03)


def test_resolved_mode_matches_an_independent_ode_solve() -> None:
    """Peer: scipy solve_ivp on the 6-DOF equations with the full 6x6 mobility."""
    mob = np.linalg.inv(TS.resistance_6x6())
    m_body = np.array([0.0, TS.magnetic_moment, 0.0])
    for f in (10.0, 40.0):
        w = 2 * np.pi * f

        def rhs(t, s, w=w):
            Q = s[3:].reshape(3, 3)
            B = MAG * np.array([0.0, -np.sin(w * t), np.cos(w * t)])
            vw = mob @ np.concatenate([np.zeros(3), Q.T @ np.cross(Q @ m_body, B)])
            om = Q @ vw[3:]
            K = np.array([[0, -om[2], om[1]], [om[2], 0, -om[0]], [-om[1], om[0], 0]])
            return np.concatenate([Q @ vw[:3], (K @ Q).ravel()])

        Q0 = np.column_stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
        sol = solve_ivp(rhs, (0, 1.0), np.concatenate([np.zeros(3), Q0.ravel()]), rtol=1e-7,
                        atol=1e-13, max_step=1 / (40 * f), dense_output=True)  # fmt: skip
        v_peer = (sol.sol(1.0)[0] - sol.sol(0.25)[0]) / 0.75
        p = Plant(TS, IDEAL, mode="resolved", substeps=10)
        tr = p.simulate(_currents(p, 0.0, f, 1.0, rate=10000.0), dt_field=1e-4)
        i = np.searchsorted(tr.t, 0.25)
        v_ours = (tr.x[-1] - tr.x[i]) / (tr.t[-1] - tr.t[i])
        assert v_ours == pytest.approx(v_peer, rel=5e-3), f"f = {f} Hz"


def test_tilted_moment_wobbles_at_low_frequency() -> None:
    tilt = math.radians(10)
    d = IDEAL.replace(magnetisation_tilt=tilt)
    amp = {}
    for f in (2.0, 5.0, 10.0, 20.0, 28.0):
        p = Plant(TS, d, mode="resolved", substeps=10)
        tr = p.simulate(_currents(p, 0.0, f, 2.0, rate=2000.0), dt_field=5e-4)
        h = tr.heading[len(tr) // 2 :]
        amp[f] = math.sqrt(2) * float(np.std(h))
    vals = [amp[f] for f in sorted(amp)]
    assert all(a > b for a, b in zip(vals, vals[1:], strict=False))  # decreases with frequency
    assert amp[2.0] > tilt  # at low frequency the axis swings by more than the tilt
    # at high frequency the synchronous cone of Robot.wobble_angle is recovered
    assert amp[28.0] == pytest.approx(TS.wobble_angle(28.0, tilt), rel=0.15)
    # an untilted moment does not wobble
    p = Plant(TS, IDEAL, mode="resolved", substeps=10)
    tr = p.simulate(_currents(p, 0.0, 2.0, 1.0, rate=2000.0), dt_field=5e-4)
    assert np.max(np.abs(tr.heading)) < 1e-6


# ---------------------------------------------------------------- open loop under "bench"
ANGLES = np.linspace(-np.pi, np.pi, 25)[1:]


@pytest.fixture(scope="module")
def open_loop() -> dict[str, np.ndarray]:
    return {r: _open_loop_miss(r, 0, ANGLES) for r in ("TS", "HS")}


def test_open_loop_misses_by_tens_of_degrees_smoothly_and_robot_specific(open_loop) -> None:
    ts, hs = np.degrees(open_loop["TS"]), np.degrees(open_loop["HS"])
    # tens of degrees for some directions (the paper saw up to 57.6° for TS)
    assert 30.0 < np.max(np.abs(ts)) < 80.0
    assert 20.0 < np.max(np.abs(hs)) < 80.0
    for miss in (ts, hs):
        X = _fourier_design(ANGLES, 3)
        coef, *_ = np.linalg.lstsq(X, miss, rcond=None)
        resid = miss - X @ coef
        # a smooth function of the command angle (3 harmonics) plus a few degrees of noise
        assert np.std(resid) < 0.25 * np.std(miss) + 1.0
        assert np.std(resid) < 4.0
        # and invertible: motion angle increases monotonically with the command angle
        fine = np.linspace(-np.pi, np.pi, 721)
        slope = 1.0 + np.gradient(np.radians(_fourier_design(fine, 3) @ coef), fine)
        assert np.all(slope > 0.2)
    # different for TS and HS: a TS map must be re-learned for HS
    assert np.sqrt(np.mean((ts - hs) ** 2)) > 8.0


def test_open_loop_miss_comes_from_the_named_physical_causes() -> None:
    ideal = _open_loop_miss_with(IDEAL)
    assert np.max(np.abs(np.degrees(ideal))) < 0.5
    # bench without wall rolling, floor texture and convective flow: only coil errors, noise
    quiet = Disturbances.preset("bench").replace(
        wall_rolling=(), wall_rolling_default=0.0, flow_speed=0.0, drift_sigma=0.0
    )
    assert np.max(np.abs(np.degrees(_open_loop_miss_with(quiet)))) < 8.0


def _open_loop_miss_with(d: Disturbances) -> np.ndarray:
    p = Plant("TS", d, seed=0)
    out = []
    for a in ANGLES[::3]:
        p.reset(start=(0.0, 0.0, a))
        tr = p.simulate(_currents(p, a, 5.0, 2.5), sample_every=10)
        s = slice(50, None)
        ang = math.atan2(np.polyfit(tr.t[s], tr.y[s], 1)[0], np.polyfit(tr.t[s], tr.x[s], 1)[0])
        out.append(_wrap(ang - a))
    return np.array(out)


def test_true_coils_bend_the_axis_by_a_direction_dependent_amount() -> None:
    p = Plant("TS", "bench", seed=3)
    G, Gt = p.coils.field_matrix(), p._true_coils.field_matrix()
    assert not np.allclose(G, Gt)
    E = Gt @ np.linalg.pinv(G)
    errs = []
    for a in ANGLES:
        e = in_plane_axis(a)
        u = np.cross(e, [0.0, 0.0, 1.0])
        n = np.cross(E @ [0.0, 0.0, 1.0], E @ u)
        errs.append(_wrap(math.atan2(n[1], n[0]) - a))
    errs = np.degrees(errs)
    assert 0.2 < np.ptp(errs) < 15.0


# ---------------------------------------------------------------- faults and status
def test_field_magnitude_loss_steps_the_robot_out() -> None:
    p = Plant("TS", IDEAL)
    p.apply_currents(_currents(p, 0.0, 25.0, 0.5))
    assert not p.state.stepped_out
    v_full = p.state.speed
    weak = allocate(p.coils, rotating_field(in_plane_axis(0.0), 25.0, 5e-3, n=500, t0=p.t)[1])
    st = p.apply_currents(weak)  # 5 mT halves the step-out frequency to 15 Hz
    assert st.stepped_out
    assert st.speed < 0.6 * v_full
    kinds = [e.kind for e in p.events]
    assert "stepped_out" in kinds
    p.apply_currents(_currents(p, 0.0, 25.0, 0.3))
    assert not p.state.stepped_out and p.events[-1].kind == "resynchronised"


def test_dish_wall_stops_and_reports_the_robot() -> None:
    r_dish = 15e-3
    p = Plant("TS", IDEAL, start=(r_dish - 200e-6, 0.0, 0.0))
    tr = p.simulate(_currents(p, 0.0, 20.0, 2.0), sample_every=10)
    r = np.hypot(tr.x, tr.y)
    assert np.all(r <= r_dish - TS.radius + 1e-12)  # not through the wall, not wrapped
    assert not tr.in_dish[-1] and tr.in_dish[0]
    assert any(e.kind == "wall_contact" for e in p.events)
    assert not p.state.in_dish


def test_sticky_impurity_traps_then_releases_the_robot() -> None:
    d = IDEAL.replace(
        impurity_count=60,
        impurity_region=150e-6,
        impurity_radius=(8e-6, 12e-6),
        sticky_fraction=1.0,
        stick_probability=1.0,
        stick_time=0.3,
    )
    p = Plant("TS", d, seed=2)
    assert p.impurities.shape == (60, 3)
    tr = p.simulate(_currents(p, 0.0, 10.0, 5.0), sample_every=10)
    assert tr.stuck.any() and not tr.stuck.all()
    kinds = [e.kind for e in p.events]
    assert "stuck" in kinds and "released" in kinds
    assert np.median(tr.speed[tr.stuck]) < 0.2 * np.median(tr.speed[~tr.stuck])


def test_chirality_and_field_sense_pick_the_swim_direction() -> None:
    left = Robot.calibrated(30.0, 272e-6, name="left", filament_radius=5e-6, chirality=-1)
    for robot, sign in ((TS, 1.0), (left, -1.0)):
        p = Plant(robot, IDEAL)
        st = p.apply_currents(_currents(p, 0.0, 10.0, 1.0))
        assert np.sign(st.x) == sign
        assert abs(_wrap(st.heading - (0.0 if sign > 0 else np.pi))) < 1e-6
    # reversing the field axis reverses the swim without turning the body
    p = Plant(TS, IDEAL)
    p.apply_currents(_currents(p, 0.0, 10.0, 0.5))
    x1 = p.state.x
    st = p.apply_currents(_currents(p, np.pi, 10.0, 0.5))
    assert st.x < x1 and abs(_wrap(st.heading - np.pi)) < 1e-6


def test_dt_field_resampling_and_state_fields() -> None:
    v = []
    for rate in (500.0, 1000.0, 4000.0):
        p = Plant("TS", IDEAL)
        p.apply_currents(_currents(p, 0.3, 8.0, 1.0, rate=rate), dt_field=1 / rate)
        st = p.state
        assert st.t == pytest.approx(1.0)
        v.append(math.hypot(st.x, st.y))
        assert st.motion_heading == pytest.approx(0.3, abs=1e-6)
        assert st.heading == pytest.approx(0.3, abs=1e-6)
    np.testing.assert_allclose(v, v[1], rtol=0.02)


# ---------------------------------------------------------------- reproducibility, privacy
def test_seeded_reproducibility() -> None:
    runs = []
    for seed in (5, 5, 6):
        p = Plant("HS", "harsh", seed=seed)
        runs.append(p.simulate(_currents(p, 1.0, 5.0, 1.0), sample_every=10))
    np.testing.assert_array_equal(runs[0].x, runs[1].x)
    np.testing.assert_array_equal(runs[0].heading, runs[1].heading)
    assert not np.allclose(runs[0].x, runs[2].x)
    p = Plant("HS", "harsh", seed=6)
    p.apply_currents(_currents(p, 0.0, 5.0, 0.3))
    p.reset(seed=5)
    again = p.simulate(_currents(p, 1.0, 5.0, 1.0), sample_every=10)
    np.testing.assert_array_equal(again.y, runs[0].y)


def test_hidden_parameters_are_private() -> None:
    p = Plant("TS", "bench", seed=1)
    assert all(name.startswith("_") for name in vars(p))
    for name in Plant.MEASURABLE:
        getattr(p, name)
    assert isinstance(p.coils, EightCoilSystem)
    assert p.coils is not p._true_coils


def test_bad_input_raises_typed_errors() -> None:
    p = Plant("TS", "bench")
    good = np.zeros((10, 8))
    bad = good.copy()
    bad[3, 2] = np.nan
    with pytest.raises(ConfigError, match="NaN"):
        p.apply_currents(bad)
    with pytest.raises(ConfigError, match="shape"):
        p.apply_currents(np.zeros((10, 3)))
    with pytest.raises(ConfigError, match="dt_field"):
        p.apply_currents(good, dt_field=0.0)
    with pytest.raises(ConfigError, match="dt_field"):
        p.apply_currents(good, dt_field=-1e-3)
    with pytest.raises(ConfigError, match="outside the dish"):
        Plant("TS", start=(15e-3, 0.0, 0.0))
    with pytest.raises(ConfigError, match="outside the dish"):
        p.reset(start=(0.0, 20e-3, 0.0))
    with pytest.raises(ConfigError, match="unknown robot preset"):
        Plant("XS")
    with pytest.raises(ConfigError, match="unknown disturbance preset"):
        Plant("TS", "windy")
    with pytest.raises(ConfigError, match="mode"):
        Plant("TS", mode="exact")
    with pytest.raises(ConfigError, match="impurities"):
        Plant("TS", "harsh", mode="resolved")
    with pytest.raises(ConfigError, match="no field"):
        Disturbances().replace(gusts=1.0)
    with pytest.raises(ConfigError, match="≥ 0"):
        Disturbances(field_noise=-1.0)
    with pytest.raises(ConfigError, match="seed"):
        Plant("TS", seed=-1)
    with pytest.raises(TypeError):
        Plant("TS", colour="red")  # type: ignore[call-arg]
    assert p.t == 0.0  # nothing ran


def test_splitting_the_currents_into_calls_does_not_change_the_run() -> None:
    """The random streams are indexed by sample, so 1 call or 300 calls give the same run
    (up to the true field matrix being refreshed at call boundaries)."""
    a, b = Plant("TS", "harsh", seed=2), Plant("TS", "harsh", seed=2)
    cur = _currents(a, 0.7, 5.0, 3.0)
    sa = a.apply_currents(cur)
    for k in range(0, cur.shape[0], 10):
        sb = b.apply_currents(cur[k : k + 10])
    assert math.hypot(sa.x, sa.y) > 50e-6
    assert abs(sa.x - sb.x) < 0.05e-6 and abs(sa.y - sb.y) < 0.05e-6
    assert sa.t == pytest.approx(sb.t)


def test_switching_the_field_off_stops_the_robot_without_a_step_out() -> None:
    p = Plant("TS", IDEAL)
    p.apply_currents(_currents(p, 0.0, 10.0, 0.5))
    x = p.state.x
    st = p.apply_currents(np.zeros((500, 8)))
    assert not st.stepped_out
    assert st.speed < 1e-9 and abs(st.x - x) < 2e-6  # coasts for ≈ the 10 ms field filter


def test_field_lost_to_allocation_limits_steps_the_robot_out() -> None:
    """Weak drivers (1 A): the 'scale' policy keeps the direction but loses magnitude."""
    weak = EightCoilSystem(max_current=1.0)
    p = Plant("TS", IDEAL, coils=weak)
    _, B = rotating_field(in_plane_axis(0.0), 25.0, MAG, n=1000)
    cur = allocate(weak, B, policy="scale")
    assert np.max(np.abs(cur)) <= 1.0 + 1e-9
    lost = np.linalg.norm(cur @ weak.field_matrix().T, axis=1)
    assert np.max(lost) < 0.6 * MAG  # the coils reach only ≈ 4 mT
    st = p.apply_currents(cur)
    assert st.stepped_out  # f_so ∝ |B|: ≈ 12 Hz < 25 Hz
    full = Plant("TS", IDEAL)
    assert not full.apply_currents(_currents(full, 0.0, 25.0, 1.0)).stepped_out
