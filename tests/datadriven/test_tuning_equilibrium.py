"""VRFT on data logged around a nonzero operating point (``vrft(..., equilibrium=...)``)."""

from __future__ import annotations

import control
import numpy as np
import pytest

from helixopt.core.exceptions import ConfigError
from helixopt.datadriven.vrft import ExtendedPID, vrft

DT = 1.0
PLANT = control.tf([0.5], [1, -0.9], DT)  # the PythonVRFT example plant, DC gain 5
M = control.tf([0.6], [1, -0.4], DT)  # its reference model; the ideal PI is (1.2, -1.08)


def _data(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    u = np.r_[np.zeros(5), rng.normal(size=995)]  # from rest
    y = control.forced_response(PLANT, U=u).outputs
    return u, y


def test_offset_data_with_equilibrium_recovers_the_ideal_controller() -> None:
    u, y = _data()
    u_eq, y_eq = 1.0, 5.0  # a steady state of the plant: y = 5 u
    ideal = np.array([1.2, -1.08])
    at_rest = vrft(u, y, M, ExtendedPID(order=1))
    np.testing.assert_allclose(at_rest.theta, ideal, atol=1e-8)
    shifted = vrft(u + u_eq, y + y_eq, M, ExtendedPID(order=1), equilibrium="initial")
    np.testing.assert_allclose(shifted.theta, ideal, atol=1e-8)
    explicit = vrft(u + u_eq, y + y_eq, M, ExtendedPID(order=1), equilibrium=(u_eq, y_eq))
    np.testing.assert_allclose(explicit.theta, ideal, atol=1e-8)
    # without it the filters start from a jump to the operating point and the fit is biased
    naive = vrft(u + u_eq, y + y_eq, M, ExtendedPID(order=1))
    assert np.max(np.abs(naive.theta - ideal)) > 1e-3


def test_nonlinear_part_sees_absolute_values() -> None:
    """D²-OIC mode: u_nl is called on r_v + y_eq; a consistent operating point changes nothing."""
    u, y = _data(1)
    a = 0.1  # feedforward u_nl(r) = a r; at the operating point u_eq = a y_eq
    y_eq = 4.0
    u_eq = a * y_eq
    calls: list[float] = []

    def u_nl(r: np.ndarray) -> np.ndarray:
        calls.append(float(np.mean(r)))
        return a * r

    ref = vrft(u, y, M, ExtendedPID(order=1), u_nl=lambda r: a * r)
    res = vrft(u + u_eq, y + y_eq, M, ExtendedPID(order=1), u_nl=u_nl, equilibrium=(u_eq, y_eq))
    np.testing.assert_allclose(res.theta, ref.theta, atol=1e-9)
    # r_v = M⁻¹ y has the mean of y (M(1) = 1): absolute values, not deviations, were passed
    assert calls[0] == pytest.approx(np.mean(y) + y_eq, abs=0.2)


@pytest.mark.parametrize("bad", ["first", (1.0,), (np.nan, 0.0), 3.0])
def test_bad_equilibrium_is_typed(bad: object) -> None:
    u, y = _data()
    with pytest.raises(ConfigError, match="equilibrium"):
        vrft(u, y, M, ExtendedPID(order=1), equilibrium=bad)  # type: ignore[arg-type]
