"""The 3-D loop's compiled tick equals its reference steps (field samples, allocation, plant).

:meth:`Plant3D.apply_rotating_field` runs :func:`helixopt.sim.kernels3d.drive_kernel` (the
samples of :class:`RotatingField3D`, the zero-gradient currents of :class:`FieldAllocator3D`
and the averaged model in one call); the reference is the three separate calls.
"""

from __future__ import annotations

import numpy as np
import pytest

from helixopt.core.exceptions import ConfigError, OutOfReachError
from helixopt.hardware.calibration import load_system
from helixopt.hardware.coils import EightCoilSystem
from helixopt.runtime.field3d import FieldAllocator3D, RotatingField3D
from helixopt.sim.loop3d import Camera3D, LoopConfig3D
from helixopt.sim.plant3d import Plant3D

SYSTEMS = {"octomag": lambda: load_system("octomag"), "eight coils": EightCoilSystem}


def _drive(coils, fused: bool, ticks: int = 300):
    """Tick a bench with changing axes; return the positions, axes and last currents."""
    plant = Plant3D(coils=coils, seed=4)
    gen, alloc = RotatingField3D(), FieldAllocator3D(coils, zero_gradient=True)
    rng = np.random.default_rng(1)
    pos, axes = [], []
    for k in range(ticks):
        axis = np.array([1.0, 0.3 * np.sin(0.05 * k), 0.4]) + 0.05 * rng.standard_normal(3)
        f = 12.0 + 4.0 * np.sin(0.03 * k)
        p = plant.position + 0.3e-6 * rng.standard_normal(3)  # a noisy camera
        if fused:
            plant.apply_rotating_field(gen, alloc, p, axis, f, 10e-3, 10, 1e-3)
        else:
            plant.apply_currents(alloc(p, gen.samples(axis, f, 10e-3, 10, 1e-3)), 1e-3)
        st = plant.state
        pos.append(st.position)
        axes.append(st.axis)
    return np.array(pos), np.array(axes), plant.t, gen._b.copy()


@pytest.mark.parametrize("system", sorted(SYSTEMS))
def test_compiled_tick_equals_the_reference_steps(system: str) -> None:
    coils = SYSTEMS[system]()
    p_ref, e_ref, t_ref, b_ref = _drive(coils, fused=False)
    p, e, t, b = _drive(coils, fused=True)
    assert t == pytest.approx(t_ref, rel=1e-12)
    # 3 s of swimming (hundreds of µm, several map rebuilds and field refreshes)
    assert np.ptp(p_ref[:, 0]) > 100e-6
    np.testing.assert_allclose(p, p_ref, rtol=0, atol=1e-15)  # m: floating-point rounding
    np.testing.assert_allclose(e, e_ref, rtol=0, atol=1e-11)
    np.testing.assert_allclose(b, b_ref, rtol=0, atol=1e-12)  # the field's phase carries on


def test_compiled_tick_refuses_what_the_reference_refuses() -> None:
    coils = EightCoilSystem()
    plant = Plant3D(coils=coils, seed=0)
    gen, alloc = RotatingField3D(), FieldAllocator3D(coils, zero_gradient=True)
    p0 = plant.position
    with pytest.raises(OutOfReachError, match="zero-gradient field needs"):
        plant.apply_rotating_field(gen, alloc, p0, np.array([1.0, 0, 0]), 10.0, 5.0, 10, 1e-3)
    assert plant.t == 0.0 and np.array_equal(plant.position, p0)  # nothing integrated
    with pytest.raises(ConfigError, match="NaN"):
        plant.apply_rotating_field(gen, alloc, p0, np.array([np.nan, 0, 0]), 10.0, 10e-3, 10, 1e-3)
    gen = RotatingField3D()  # (the NaN axis left a NaN field direction, as the reference does)
    with pytest.raises(ConfigError, match="dt_field"):
        plant.apply_rotating_field(gen, alloc, p0, np.array([1.0, 0, 0]), 10.0, 10e-3, 10, 0.0)
    assert plant.t == 0.0


def test_plain_allocation_takes_the_reference_path() -> None:
    coils = EightCoilSystem()
    a, b = Plant3D(coils=coils, seed=2), Plant3D(coils=coils, seed=2)
    ga, gb = RotatingField3D(), RotatingField3D()
    alloc = FieldAllocator3D(coils, zero_gradient=False)
    for _ in range(20):
        a.apply_rotating_field(
            ga, alloc, a.position, np.array([0.0, 1.0, 0.2]), 13.0, 8e-3, 10, 1e-3
        )
        b.apply_currents(alloc(b.position, gb.samples((0.0, 1.0, 0.2), 13.0, 8e-3, 10, 1e-3)))
    np.testing.assert_allclose(a.position, b.position, rtol=0, atol=1e-15)


def test_linear_map_is_the_allocation() -> None:
    coils = load_system("octomag")
    alloc = FieldAllocator3D(coils, zero_gradient=True)
    p = np.array([30e-6, -20e-6, 50e-6])
    B = RotatingField3D().samples((0.2, 0.1, 1.0), 11.0, 10e-3, 10, 1e-3)
    np.testing.assert_allclose(B @ alloc.linear_map(p), alloc(p, B), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(alloc.built_at, p)
    with pytest.raises(ConfigError, match="zero_gradient=True"):
        FieldAllocator3D(coils).linear_map(p)


def test_motion_estimate_is_the_least_squares_slope() -> None:
    cam = Camera3D(LoopConfig3D(position_noise=0.5e-6, seed=3))
    v = np.array([100e-6, -40e-6, 10e-6])
    for k in range(9):
        t = 0.02 * k
        cam.capture(t, v * t)
    T = np.array(cam._t)
    P = np.array(cam._p)
    slope = np.polyfit(T, P, 1)[0]
    np.testing.assert_allclose(cam.velocity(), slope, rtol=1e-9, atol=1e-15)


def test_a_nan_measurement_gets_what_the_reference_gives() -> None:
    """A NaN camera position never satisfies the map's cache: the separate steps run as they are."""
    coils = EightCoilSystem()
    out = []
    for fused in (True, False):
        plant = Plant3D(coils=coils, seed=5)
        gen, alloc = RotatingField3D(), FieldAllocator3D(coils, zero_gradient=True)
        axis = np.array([1.0, 0.2, 0.3])
        plant.apply_rotating_field(gen, alloc, plant.position, axis, 12.0, 10e-3, 10, 1e-3)
        bad = np.array([np.nan, 0.0, 0.0])
        if fused:
            plant.apply_rotating_field(gen, alloc, bad, axis, 12.0, 10e-3, 10, 1e-3)
        else:
            plant.apply_currents(alloc(bad, gen.samples(axis, 12.0, 10e-3, 10, 1e-3)), 1e-3)
        out.append((plant.t, plant.position))
    assert out[0][0] == pytest.approx(out[1][0], rel=1e-12) and out[0][0] > 0.015
    np.testing.assert_allclose(out[0][1], out[1][1], rtol=0, atol=1e-15)
