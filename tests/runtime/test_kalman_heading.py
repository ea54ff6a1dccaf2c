"""The constant-velocity Kalman heading: its gain against scipy's DARE, its noise identification
on synthetic tracks of known noise, and its settings through the runtime config and bundle."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from helixopt.core.exceptions import ConfigError
from helixopt.hardware.coils import EightCoilSystem
from helixopt.hardware.robot import TS
from helixopt.runtime.bundle import Bundle, load_bundle
from helixopt.runtime.feedforward import KernelDirectionMap
from helixopt.runtime.heading import (
    KalmanHeading,
    MotionEstimator,
    cv_model,
    identify_position_noise,
)
from helixopt.runtime.runtime import RuntimeConfig

SIGMA_M = 0.5e-6
#: Acceleration PSD of the synthetic tracks, m²/s³ (the order the bench's feedforward runs give).
Q_M2_PER_S3 = 1e-9


def _cv_track(times: np.ndarray, sigma: float, q: float, seed: int) -> np.ndarray:
    """Positions (2, n) of a constant-velocity track with white acceleration, sampled exactly
    (process noise drawn from the discretised Q of each step) plus white position noise."""
    rng = np.random.default_rng(seed)
    out = np.empty((2, times.size))
    state = np.array([[0.0, 0.0], [30e-6, 20e-6]])  # (position, velocity) × (x, y)
    out[:, 0] = state[0]
    for i, h in enumerate(np.diff(times), start=1):
        F, Q = cv_model(h, q)
        L = np.linalg.cholesky(Q)
        state = F @ state + L @ rng.standard_normal((2, 2))
        out[:, i] = state[0]
    return out + sigma * rng.standard_normal(out.shape)


def test_steady_state_gain_equals_the_dare_solution():
    dt = 1.0 / 30.0
    F, Q = cv_model(dt, Q_M2_PER_S3)
    H = np.array([[1.0, 0.0]])
    R = np.array([[SIGMA_M**2]])
    P = solve_discrete_are(F.T, H.T, Q, R)  # the steady prior covariance
    k_ref = (P @ H.T / (H @ P @ H.T + R)).ravel()
    kf = KalmanHeading(SIGMA_M, Q_M2_PER_S3)
    for i in range(400):
        kf.update(i * dt, 1e-6 * i, 0.0)
    np.testing.assert_allclose(kf.gain, k_ref, rtol=1e-8)


def test_heading_is_the_direction_of_a_noiseless_line():
    kf = KalmanHeading(SIGMA_M, Q_M2_PER_S3)
    direction = math.radians(117.0)
    for i in range(60):
        t = i / 30.0
        h = kf.update(t, 38.5e-6 * t * math.cos(direction), 38.5e-6 * t * math.sin(direction))
    assert h == pytest.approx(direction, abs=1e-9)
    assert math.hypot(*kf.velocity) == pytest.approx(38.5e-6, rel=1e-6)


@pytest.mark.parametrize("uneven", [False, True])
def test_identification_recovers_known_noise(uneven):
    if uneven:  # 30 fps frames on a 100 Hz clock: steps of 0.03 and 0.04 s
        times = np.round(np.arange(12000) / 30.0, 2)
    else:
        times = np.arange(12000) / 30.0
    p = _cv_track(times, SIGMA_M, Q_M2_PER_S3, seed=3)
    sigma, q = identify_position_noise(times, p[0], p[1])
    # over seeds 0-5 the errors stay within 1.1 % (σ) and 4.8 % (q)
    assert sigma == pytest.approx(SIGMA_M, rel=0.03)
    assert q == pytest.approx(Q_M2_PER_S3, rel=0.08)


def test_identification_respects_segments_and_rejects_bad_data():
    times = np.arange(3000) / 30.0
    a = _cv_track(times, SIGMA_M, Q_M2_PER_S3, seed=1)
    b = _cv_track(times, SIGMA_M, Q_M2_PER_S3, seed=2) + 1e-3  # a far away second set
    t2 = np.concatenate([times, times])
    seg = np.repeat([0, 1], times.size)
    sigma, q = identify_position_noise(t2, np.r_[a[0], b[0]], np.r_[a[1], b[1]], segment=seg)
    assert sigma == pytest.approx(SIGMA_M, rel=0.05)
    assert q == pytest.approx(Q_M2_PER_S3, rel=0.3)
    with pytest.raises(ConfigError, match="at least 20"):
        identify_position_noise(times[:10], a[0, :10], a[1, :10])
    straight = 38.5e-6 * times  # no noise at all: nothing to identify
    with pytest.raises(ConfigError, match="do not fit"):
        identify_position_noise(times, straight, 0.0 * straight)


def test_kalman_needs_its_noise_levels_everywhere():
    with pytest.raises(ConfigError, match="position_noise"):
        MotionEstimator(0.2, "kalman")
    with pytest.raises(ConfigError, match="heading_position_noise"):
        RuntimeConfig(heading_estimator="kalman")
    with pytest.raises(ConfigError, match="accel_psd"):
        KalmanHeading(SIGMA_M, -1.0)
    kf = KalmanHeading(SIGMA_M, Q_M2_PER_S3)
    kf.update(1.0, 0.0, 0.0)
    with pytest.raises(ConfigError, match="increase"):
        kf.update(1.0, 0.0, 0.0)


def test_kalman_settings_survive_the_bundle(inverse_map, tmp_path):
    cfg = RuntimeConfig(
        speed=38.5e-6,
        heading_estimator="kalman",
        heading_position_noise=SIGMA_M,
        heading_accel_psd=Q_M2_PER_S3,
    )
    b = Bundle.from_design(
        robot=TS,
        coils=EightCoilSystem(),
        config=cfg,
        feedforward=KernelDirectionMap.from_model(inverse_map),
    )
    b.write(tmp_path / "k")
    loaded = load_bundle(tmp_path / "k")
    assert loaded.config() == cfg
    assert loaded.manifest["runtime"]["heading_position_noise_m"] == SIGMA_M
