"""Tests of helixopt.hardware.robot: propulsion matrix, step-out law, calibration of TS and HS."""

from __future__ import annotations

import math

import numpy as np
import pytest

from helixopt.core.exceptions import ConfigError
from helixopt.hardware.robot import HS, TS, Robot, mean_rotation_rate

# The paper, §V-A: step-out frequency (Hz) and maximum speed (m/s) in DI water (4.9 cP).
PAPER = {"TS": (30.0, 272e-6), "HS": (25.0, 144.6e-6)}


def _rft_by_quadrature(robot: Robot, n: int = 20000) -> np.ndarray:
    """Axial resistance (a, b, c) by summing resistive-force theory along a discretised helix.

    Independent of the closed form: each filament element of length ds with tangent t feels
    dF = -(ξ∥ t tᵀ + ξ⊥ (I − t tᵀ)) u ds for a local velocity u = V + ω × r.
    """
    xi_par, xi_perp = robot.drag_coefficients
    s = np.linspace(0.0, 2 * np.pi * robot.turns, n, endpoint=False) + np.pi * robot.turns / n
    R, lam = robot.radius, robot.pitch
    chi = robot.chirality
    # helix along x: r = (λ s / 2π, R cos s, χ R sin s)
    r = np.stack([lam * s / (2 * np.pi), R * np.cos(s), chi * R * np.sin(s)], axis=1)
    dr = np.stack([np.full_like(s, lam / (2 * np.pi)), -R * np.sin(s), chi * R * np.cos(s)], axis=1)
    ds = np.linalg.norm(dr, axis=1) * (s[1] - s[0])
    t = dr / np.linalg.norm(dr, axis=1, keepdims=True)

    def force_torque(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ut = np.sum(u * t, axis=1, keepdims=True)
        f = -(xi_par * ut * t + xi_perp * (u - ut * t)) * ds[:, None]
        return f.sum(axis=0), np.cross(r, f).sum(axis=0)

    ex = np.array([1.0, 0.0, 0.0])
    F_v, T_v = force_torque(np.tile(ex, (n, 1)))
    F_w, T_w = force_torque(np.cross(ex, r))
    # resistance: (F, T) = -[[a, b], [b, c]] (V, ω) along the axis
    return np.array([-F_v[0], -F_w[0], -T_v[0], -T_w[0]])


@pytest.mark.parametrize("robot", [TS, HS, Robot(chirality=-1)], ids=["TS", "HS", "left"])
def test_propulsion_matrix_matches_rft_quadrature(robot: Robot) -> None:
    a_q, b_q, b2_q, c_q = _rft_by_quadrature(robot)
    res = robot.resistance_matrix()
    a = res[0, 0] / robot.wall_drag_factor  # the closed form before the floor factor
    assert b_q == pytest.approx(b2_q, rel=1e-3)  # the matrix is symmetric
    assert a_q == pytest.approx(a, rel=2e-3)
    assert b_q == pytest.approx(res[0, 1], rel=2e-3)
    assert c_q == pytest.approx(res[1, 1], rel=2e-3)
    # chirality flips the sign of the coupling and thus the swim direction
    assert np.sign(res[0, 1]) == -robot.chirality
    np.testing.assert_allclose(robot.mobility_matrix() @ res, np.eye(2), atol=1e-9)


@pytest.mark.parametrize("robot", [TS, HS], ids=["TS", "HS"])
def test_calibrated_to_the_paper_within_3_percent(robot: Robot) -> None:
    f_so, v_max = PAPER[robot.name]
    assert robot.step_out_frequency == pytest.approx(f_so, rel=0.03)
    assert robot.max_speed == pytest.approx(v_max, rel=0.03)
    # the paper's geometry, §V-A
    assert robot.length == pytest.approx(75e-6)
    assert robot.radius == pytest.approx(15.75e-6)
    assert robot.pitch == pytest.approx(30e-6)
    assert robot.turns == 2.5
    assert robot.viscosity == pytest.approx(4.9e-3)
    assert robot.helix_angle == pytest.approx(math.atan(2 * math.pi * 15.75 / 30))
    # the floor can only slow the robot down
    assert robot.wall_drag_factor >= 1.0


def test_step_out_law_shape() -> None:
    f_so, v_max = TS.step_out_frequency, TS.max_speed
    f = np.linspace(0.0, 3 * f_so, 601)
    v = TS.mean_speed(f)
    below, above = f <= f_so, f > f_so
    np.testing.assert_allclose(v[below], v_max * f[below] / f_so, rtol=1e-12)
    r = f[above] / f_so
    np.testing.assert_allclose(v[above], v_max * (r - np.sqrt(r * r - 1)), rtol=1e-12)
    assert np.max(v) == pytest.approx(v_max, rel=1e-3)
    assert np.all(np.diff(v[above]) < 0)
    # step-out scales with the field: half the field, half the step-out frequency
    assert TS.step_out_rate(5e-3) == pytest.approx(0.5 * TS.step_out_rate(10e-3))
    assert mean_rotation_rate(5.0, 3.0) == pytest.approx(5.0 - 4.0)


def test_calibrated_user_robot_and_round_trip() -> None:
    r = Robot.calibrated(12.0, 60e-6, name="mine", filament_radius=2e-6, reference_field=5e-3)
    assert r.step_out_frequency == pytest.approx(12.0, rel=1e-12)
    assert r.max_speed == pytest.approx(60e-6, rel=1e-12)
    assert Robot.from_dict(r.to_dict()) == r
    assert "mine" in r.summary()


def test_wobble_angle_limits() -> None:
    tilt = math.radians(10)
    w = [TS.wobble_angle(f, tilt) for f in (0.0, 2.0, 10.0, 30.0)]
    assert w[0] == pytest.approx(tilt, rel=1e-9)
    assert all(a > b for a, b in zip(w, w[1:], strict=False))
    assert TS.wobble_angle(5.0, 0.0) == 0.0


def test_brownian_diffusion_is_tiny_but_real() -> None:
    d_par, d_perp, d_rot = TS.diffusion()
    # DESIGN §5: D_t ≈ 2e-3 µm²/s; the RFT mobility gives the same order of magnitude
    assert 1e-4 < d_par * 1e12 < 1e-2
    assert 1e-4 < d_perp * 1e12 < 1e-2
    assert 0 < d_rot < 1e-3


def test_bad_input_raises_typed_errors() -> None:
    with pytest.raises(ConfigError, match="unknown robot preset"):
        Robot.preset("XS")
    assert Robot.preset("ts") is TS
    with pytest.raises(ConfigError, match="radius"):
        Robot(radius=-1.0)
    with pytest.raises(ConfigError, match="filament_radius"):
        Robot(filament_radius=20e-6)
    with pytest.raises(ConfigError, match="chirality"):
        Robot(chirality=0)
    with pytest.raises(ConfigError, match="frequency"):
        TS.mean_speed([1.0, float("nan")])
    with pytest.raises(ConfigError, match="frequency"):
        TS.mean_speed(-1.0)
    with pytest.raises(ConfigError, match="floor can only slow"):
        Robot.calibrated(30.0, 1e-3)  # 33 µm/rev: faster than the bulk helix can swim
    with pytest.raises(ConfigError, match="solved by"):
        Robot.calibrated(30.0, 272e-6, magnetic_moment=1e-11)
    with pytest.raises(ConfigError, match="unknown"):
        Robot.from_dict({"length": 1e-4, "colour": "red"})
    with pytest.raises(TypeError):
        Robot(colour="red")  # type: ignore[call-arg]


def test_numbers_given_as_strings_are_refused() -> None:
    """A string such as "3" is a user error, never converted (core.checks)."""
    with pytest.raises(ConfigError, match="turns must be a real number"):
        Robot(turns="3")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="step_out_frequency"):
        Robot.calibrated("12", 60e-6)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="temperature"):
        TS.diffusion("300")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="field"):
        TS.step_out_rate("0.01")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="tilt"):
        TS.wobble_angle(5.0, "0.1")  # type: ignore[arg-type]
