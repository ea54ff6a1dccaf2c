"""Tests of the eight-coil field model and rotating fields (helixopt.hardware.coils)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares, linprog
from scipy.spatial.transform import Rotation

from helixopt.core.exceptions import ConfigError
from helixopt.hardware.coils import (
    REFERENCE_FIELD_MATRIX,
    EightCoilSystem,
    in_plane_axis,
    rodrigues,
    rotating_field,
)


@pytest.fixture(scope="module")
def coils() -> EightCoilSystem:
    return EightCoilSystem()


def _workspace_points(rng: np.random.Generator, n: int, radius: float) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * radius * rng.uniform(0, 1, size=(n, 1)) ** (1 / 3)


def _lp_reach(G: np.ndarray, imax: np.ndarray, u: np.ndarray) -> float:
    """max s with G I = s u, |I| <= imax, by scipy's HiGHS (independent of helixopt)."""
    c = np.zeros(G.shape[1] + 1)
    c[-1] = -1.0
    res = linprog(
        c,
        A_eq=np.hstack([G, -u[:, None]]),
        b_eq=np.zeros(3),
        bounds=[(-m, m) for m in imax] + [(0, None)],
        method="highs",
    )
    assert res.status == 0
    return float(res.x[-1])


def test_centre_matrix_close_to_reference(coils: EightCoilSystem) -> None:
    G = coils.field_matrix()
    assert G.shape == (3, 8)
    # the reference matrix has two decimals in mT/A; the fitted model gives them to 1e-4 mT/A
    np.testing.assert_allclose(G * 1e3, REFERENCE_FIELD_MATRIX * 1e3, atol=1e-4)
    assert np.linalg.cond(G) == pytest.approx(1.33, abs=0.01)


def test_design_figures_at_8A(coils: EightCoilSystem, rng: np.random.Generator) -> None:
    G = coils.field_matrix()
    # isotropic reach: the minimum over directions of the LP reach; the facet formula is exact
    normals, offsets = coils.reach_facets()
    iso = offsets.min()
    assert iso == pytest.approx(33.6e-3, abs=0.1e-3)
    u = normals[np.argmin(offsets)]
    assert _lp_reach(G, coils.max_current, u) == pytest.approx(iso, rel=1e-7)
    dirs = rng.normal(size=(40, 3))
    for d in dirs / np.linalg.norm(dirs, axis=1, keepdims=True):
        assert _lp_reach(G, coils.max_current, d) >= iso * (1 - 1e-9)
    # max dBx/dx over the current box: the LP of a linear function over a box is sum |c| I_max
    gxx = coils.gradient_matrix()[0]
    res = linprog(-gxx, bounds=[(-8, 8)] * 8, method="highs")
    assert -res.fun == pytest.approx(1.6, abs=1e-3)


def test_default_constants_are_the_fit(coils: EightCoilSystem) -> None:
    """Re-fit the four model constants from a perturbed start; they land on the defaults."""

    def residual(x: np.ndarray) -> np.ndarray:
        q_ring, q_upper, depth, elev, recess = x
        s = EightCoilSystem(
            charges=[q_ring] * 4 + [q_upper] * 4,
            focus_depth=depth,
            upper_elevation=elev,
            pole_recess=recess,
        )
        gxx = s.gradient_matrix()[0]
        return np.concatenate(
            [
                (s.field_matrix() - REFERENCE_FIELD_MATRIX).ravel() * 1e3,
                [np.sum(np.abs(gxx)) * 8 - 1.6],
            ]
        )

    x_default = np.array(
        [
            coils.charges[0],
            coils.charges[4],
            coils.focus_depth,
            coils.upper_elevation,
            coils.pole_recess,
        ]
    )
    fit = least_squares(residual, x_default * 1.1, x_scale=np.abs(x_default))
    np.testing.assert_allclose(fit.x, x_default, rtol=1e-4)
    assert np.max(np.abs(residual(x_default))) < 1e-4


def test_field_is_divergence_and_curl_free(
    coils: EightCoilSystem, rng: np.random.Generator
) -> None:
    pts = _workspace_points(rng, 25, coils.workspace_radius * 0.99)
    h = 1e-6
    for p in pts:
        J = np.zeros((3, 3, 8))
        for j in range(3):
            e = np.zeros(3)
            e[j] = h
            J[:, j, :] = (coils.field_matrix(p + e) - coils.field_matrix(p - e)) / (2 * h)
        scale = np.max(np.abs(J))
        div = np.trace(J, axis1=0, axis2=1)
        curl = J - np.transpose(J, (1, 0, 2))
        assert np.max(np.abs(div)) < 1e-6 * scale
        assert np.max(np.abs(curl)) < 1e-6 * scale
        # the analytic Jacobian agrees with finite differences
        np.testing.assert_allclose(coils.field_jacobian(p), J, atol=1e-6 * scale)


def test_gradient_matrix_entries(coils: EightCoilSystem, rng: np.random.Generator) -> None:
    pts = _workspace_points(rng, 5, 0.01)
    J = coils.field_jacobian(pts)
    Gg = coils.gradient_matrix(pts)
    assert Gg.shape == (5, 5, 8)
    np.testing.assert_allclose(Gg[:, 0], J[:, 0, 0])
    np.testing.assert_allclose(Gg[:, 1], J[:, 0, 1])
    np.testing.assert_allclose(Gg[:, 2], J[:, 0, 2])
    np.testing.assert_allclose(Gg[:, 3], J[:, 1, 1])
    np.testing.assert_allclose(Gg[:, 4], J[:, 1, 2])
    # traceless: dBz/dz = -(dBx/dx + dBy/dy)
    np.testing.assert_allclose(J[:, 2, 2], -(Gg[:, 0] + Gg[:, 3]), atol=1e-12)


def test_vectorised_over_points_and_field_varies(
    coils: EightCoilSystem, rng: np.random.Generator
) -> None:
    pts = _workspace_points(rng, 7, 0.015)
    stacked = np.stack([coils.field_matrix(p) for p in pts])
    np.testing.assert_allclose(coils.field_matrix(pts), stacked)
    # G depends on p: 10 mm towards coil 1 its per-amp field is clearly stronger
    g1 = np.linalg.norm(coils.field_matrix([0.01, 0, 0])[:, 0])
    assert g1 > 1.3 * np.linalg.norm(coils.field_matrix()[:, 0])
    cur = rng.uniform(-8, 8, size=8)
    np.testing.assert_allclose(coils.field(cur), coils.field_matrix() @ cur)


def test_failed_coils_have_zero_columns(coils: EightCoilSystem) -> None:
    s = coils.with_failed([2]).with_failed(5)
    assert s.failed == (2, 5)
    assert np.all(s.field_matrix()[:, [2, 5]] == 0)
    assert np.all(s.gradient_matrix()[:, [2, 5]] == 0)
    np.testing.assert_allclose(s.field_matrix()[:, [0, 1]], coils.field_matrix()[:, [0, 1]])
    assert s.healthy.tolist() == [True, True, False, True, True, False, True, True]


def test_perturbed_is_reproducible_and_close(coils: EightCoilSystem) -> None:
    a, b, c = coils.perturbed(1), coils.perturbed(1), coils.perturbed(2)
    np.testing.assert_array_equal(a.field_matrix(), b.field_matrix())
    assert not np.allclose(a.field_matrix(), c.field_matrix())
    rel = np.linalg.norm(a.field_matrix() - coils.field_matrix()) / np.linalg.norm(
        coils.field_matrix()
    )
    assert 0.005 < rel < 0.25
    assert np.all(a.max_current == coils.max_current)
    exact = coils.perturbed(3, gain_sigma=0, axis_sigma=0, position_sigma=0)
    np.testing.assert_allclose(exact.field_matrix(), coils.field_matrix(), rtol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"max_current": -8.0}, "max_current"),
        ({"max_current": [8.0] * 7}, "max_current"),
        ({"max_current": np.nan}, "max_current"),
        ({"resistance": 0.0}, "resistance"),
        ({"max_field": -1e-3}, "max_field"),
        ({"max_gradient": float("inf")}, "max_gradient"),
        ({"failed": [8]}, "failed"),
        ({"workspace_radius": 0}, "workspace_radius"),
    ],
)
def test_bad_parameters_raise_named_errors(kwargs: dict, name: str) -> None:
    with pytest.raises(ConfigError, match=name):
        EightCoilSystem(**kwargs)


def test_bad_points_and_unknown_keywords(coils: EightCoilSystem) -> None:
    with pytest.raises(ConfigError, match="outside the workspace"):
        coils.field_matrix([0.02, 0, 0])
    with pytest.raises(ConfigError, match="p contains NaN"):
        coils.gradient_matrix([np.nan, 0, 0])
    with pytest.raises(ConfigError, match=r"p must have shape"):
        coils.field_matrix([0.0, 0.0])
    with pytest.raises(TypeError, match="max_curent"):
        EightCoilSystem(max_curent=8.0)  # type: ignore[call-arg]
    with pytest.raises(ConfigError, match="max_curent"):
        coils.replace(max_curent=8.0)
    with pytest.raises(TypeError):
        coils.perturbed(0, sigma=1.0)  # type: ignore[call-arg]


def test_rodrigues_matches_scipy(rng: np.random.Generator) -> None:
    for _ in range(10):
        axis = rng.normal(size=3)
        angle = rng.uniform(-np.pi, np.pi)
        R = rodrigues(axis, angle)
        ref = Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()
        np.testing.assert_allclose(R, ref, atol=1e-12)
    Rs = rodrigues([0, 0, 1], np.linspace(0, 1, 4))
    assert Rs.shape == (4, 3, 3)
    with pytest.raises(ConfigError, match="axis"):
        rodrigues([0, 0, 0], 1.0)


def test_rotating_field_contract() -> None:
    axis = in_plane_axis(0.7)
    np.testing.assert_allclose(axis, [np.cos(0.7), np.sin(0.7), 0])
    t, B = rotating_field(axis, 30.0, 20e-3, rate=1000.0, duration=0.1)
    assert t.shape == (100,) and B.shape == (100, 3)
    np.testing.assert_allclose(np.linalg.norm(B, axis=1), 20e-3)
    np.testing.assert_allclose(B @ axis, 0, atol=1e-15)
    np.testing.assert_allclose(B[0], [0, 0, 20e-3], atol=1e-15)  # +z for horizontal axes
    # eq. 3 sample by sample
    for k in (0, 17, 99):
        np.testing.assert_allclose(B[k], rodrigues(axis, 2 * np.pi * 30 * t[k]) @ B[0], atol=1e-15)
    # phase continuity with absolute time: two calls equal one
    t1, B1 = rotating_field(axis, 30.0, 20e-3, n=40)
    t2, B2 = rotating_field(axis, 30.0, 20e-3, n=60, t0=0.04)
    np.testing.assert_allclose(np.vstack([B1, B2]), B, atol=1e-15)
    np.testing.assert_allclose(np.concatenate([t1, t2]), t)
    # vertical axis: starts along +x and rotates right-handed
    _, Bv = rotating_field([0, 0, 1], 1.0, 1.0, rate=4.0, n=2)
    np.testing.assert_allclose(Bv, [[1, 0, 0], [0, 1, 0]], atol=1e-12)
    with pytest.raises(ConfigError, match="duration"):
        rotating_field(axis, 30.0, 1e-3)
    with pytest.raises(ConfigError, match="magnitude"):
        rotating_field(axis, 30.0, -1e-3, n=3)
    with pytest.raises(ConfigError, match="b_ini"):
        rotating_field(axis, 30.0, 1e-3, n=3, b_ini=axis)


def test_docstring_examples() -> None:
    import doctest

    import helixopt.convex.allocation
    import helixopt.hardware.coils
    import helixopt.solvers.allocator

    for mod in (helixopt.hardware.coils, helixopt.solvers.allocator, helixopt.convex.allocation):
        result = doctest.testmod(mod, optionflags=doctest.ELLIPSIS)
        assert result.attempted > 0 and result.failed == 0, mod.__name__
