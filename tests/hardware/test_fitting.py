"""Fitting field models to magnetometer measurements synthesised from a known calibration."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from helixopt.core.datafiles import write_table
from helixopt.core.exceptions import ConfigError
from helixopt.hardware.fitting import FitResult
from helixopt.hardware.mpem import MPEMSystem
from helixopt.hardware.polynomial import PolynomialFieldSystem
from helixopt.hardware.system import CoilSystem

NOISE_T = 0.05e-3  # magnetometer noise per component (realistic: 0.05 mT)
OUTLIER_FRACTION = 0.03


def _measurements(true: CoilSystem, n: int, seed: int, half: float, imax: float) -> dict:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-half, half, (n, 3))
    cur = rng.uniform(-imax, imax, (n, true.n_coils))
    B = true.field(cur, pts) + NOISE_T * rng.standard_normal((n, 3))
    bad = rng.random(n) < OUTLIER_FRACTION  # gross errors: a bumped probe, a wrong range
    B[bad] += 5e-3 * rng.standard_normal((int(bad.sum()), 3))
    cols = {"x_m": pts[:, 0], "y_m": pts[:, 1], "z_m": pts[:, 2]}
    cols.update({f"i{k}_A": cur[:, k] for k in range(true.n_coils)})
    cols.update({"bx_T": B[:, 0], "by_T": B[:, 1], "bz_T": B[:, 2]})
    return {"cols": cols, "bad": bad}


def _true_error_mT(fit: FitResult, true: CoilSystem, half: float, imax: float) -> float:
    """RMS field error of the fitted model against the true one on fresh points and currents."""
    rng = np.random.default_rng(99)
    p = rng.uniform(-0.8 * half, 0.8 * half, (300, 3))
    cur = rng.uniform(-imax, imax, (300, true.n_coils))
    return float(np.sqrt(np.mean(((fit.system.field(cur, p) - true.field(cur, p)) * 1e3) ** 2)))


def _check(fit: FitResult, data: dict, true: CoilSystem, half: float, imax: float) -> None:
    noise_mT = NOISE_T * 1e3
    # the held-out RMSE sits at the noise floor; the outliers are found, not fitted
    assert fit.n_holdout > 0 and fit.holdout_rmse_mT < 1.3 * noise_mT
    assert fit.noise_mT == pytest.approx(noise_mT, rel=0.25)
    assert fit.holdout_rmse_all_mT > 3 * noise_mT  # outliers are in the held-out rows too
    found = fit.outliers
    assert (
        np.sum(found & data["bad"]) >= 0.9 * data["bad"].sum() and np.sum(found & ~data["bad"]) <= 2
    )
    # the fitted model recovers the true field within the noise floor
    assert _true_error_mT(fit, true, half, imax) < noise_mT


def test_matrix_fit_from_csv_recovers_the_field(tmp_path: Path) -> None:
    true = CoilSystem.from_file("octomag")
    data = _measurements(true, 800, seed=1, half=5e-3, imax=6.0)
    path = tmp_path / "magnetometer.csv"
    write_table(path, data["cols"])
    fit = CoilSystem.fit(path, model="matrix", order=3, max_current="8 A")
    assert isinstance(fit.system, PolynomialFieldSystem) and fit.system.n_coils == 8
    assert np.all(fit.system.max_current == 8.0)
    _check(fit, data, true, 5e-3, 6.0)
    assert "held-out" in fit.summary()
    # the fitted system serialises like any other (JSON, numpy-only reload)
    back = CoilSystem.from_dict(json.loads(json.dumps(fit.system.to_dict())))
    p = np.array([1e-3, -2e-3, 0.5e-3])
    np.testing.assert_array_equal(back.field_matrix(p), fit.system.field_matrix(p))
    np.testing.assert_array_equal(back.gradient_matrix(p), fit.system.gradient_matrix(p))


def test_mpem_fit_from_a_previous_calibration_recovers_the_field() -> None:
    true = CoilSystem.from_file("navion")
    data = _measurements(true, 300, seed=2, half=40e-3, imax=20.0)
    start = true.perturbed(5)  # the lab's previous calibration: off by gains and a tilt
    as_fit = FitResult(start, "mpem", 1, 0, 0, 0.0, 0.0, 0.0, 0.0, np.zeros(0, dtype=bool))
    assert _true_error_mT(as_fit, true, 40e-3, 20.0) > 5 * NOISE_T * 1e3
    fit = CoilSystem.fit(data["cols"], model="mpem", initial=start)
    assert isinstance(fit.system, MPEMSystem) and fit.system.n_coils == 3
    _check(fit, data, true, 40e-3, 20.0)


def test_mpem_fit_without_a_start_places_one_dipole_per_coil() -> None:
    true = CoilSystem.from_file("navion")
    data = _measurements(true, 300, seed=3, half=40e-3, imax=20.0)
    fit = CoilSystem.fit(data["cols"], model="mpem", order=2)
    assert fit.system.order <= 2 and len(fit.system.source_coil) == 3
    # one dipole per coil cannot match the nine-source calibration exactly; it comes within
    # 10 % of the RMS field (the calibration-started fit above reaches the noise floor)
    rng = np.random.default_rng(5)
    p, cur = rng.uniform(-32e-3, 32e-3, (300, 3)), rng.uniform(-20, 20, (300, 3))
    rms_field_mT = float(np.sqrt(np.mean((true.field(cur, p) * 1e3) ** 2)))
    assert _true_error_mT(fit, true, 40e-3, 20.0) < 0.1 * rms_field_mT


def test_fit_errors() -> None:
    true = CoilSystem.from_file("navion")
    cols = _measurements(true, 50, seed=4, half=40e-3, imax=20.0)["cols"]
    with pytest.raises(ConfigError, match="model"):
        CoilSystem.fit(cols, model="spline")
    with pytest.raises(ConfigError, match="rows cannot fit"):
        CoilSystem.fit(cols, model="matrix", order=4)
    broken = dict(cols)
    del broken["bz_T"]
    with pytest.raises(ConfigError, match="bz_T"):
        CoilSystem.fit(broken, model="matrix")
    with pytest.raises(ConfigError, match="coils"):
        CoilSystem.fit(cols, model="mpem", initial=CoilSystem.from_file("octomag"))
