"""Constrained VRFT on short records of lightly damped plants: stable, rarely infeasible.

Each seed draws a fourth-order plant — a slow real pole in parallel with a lightly damped
resonance (ζ = 0.015 … 0.03 at 0.5 … 0.9 rad/sample) — and a white-noise experiment of N = 512
samples with 5 % output noise. The reference model M = 0.9/(z − 0.1) is aggressive and the
class a two-parameter extended PID (a PI); δ_N = 0.97. The unconstrained design destabilises
most of these plants, so this is the case the stability constraint exists for.

Only the test knows the true plant: it checks closed-loop stability from the true
characteristic polynomial, and whether a controller of the class meets ‖δ‖∞ ≤ δ_N at all by a
brute-force grid over the two parameters with the true δ(θ) = M − C(θ)(1 − M)G.
"""

from __future__ import annotations

import control as ct
import numpy as np
import pytest
import scipy.signal

from helixopt.core.exceptions import InfeasibleError
from helixopt.datadriven.vrft import ExtendedPID, Stability, vrft
from helixopt.datadriven.vrft_diagnosis import InfeasibilityDiagnosis

A_M = 0.1
M = ct.tf([1 - A_M], [1, -A_M], 1.0)
DELTA_N = 0.97
N = 512
SEEDS = range(40)
PID = ExtendedPID(order=1)


def _resonance(seed: int) -> tuple[float, float, float]:
    rng = np.random.default_rng(1000 + seed)
    return rng.uniform(0.5, 0.9), rng.uniform(0.015, 0.03), rng.uniform(0.8, 0.9)


def _plant(seed: int) -> tuple[np.ndarray, np.ndarray]:
    wr, zr, p1 = _resonance(seed)
    r = np.exp(-zr * wr)
    d2 = np.array([1.0, -2 * r * np.cos(wr), r * r])
    d1 = np.array([1.0, -p1])
    # G = (1 − p1)/(z − p1) + 0.3 d2(1) z / d2(z): unit DC gain from the slow pole
    num = np.polyadd(np.polymul([1 - p1], d2), np.polymul([0.3 * np.polyval(d2, 1.0), 0.0], d1))
    return num, np.polymul(d1, d2)


def _experiment(seed: int) -> tuple[np.ndarray, np.ndarray]:
    num, den = _plant(seed)
    rng = np.random.default_rng(seed)
    u = rng.normal(size=N)
    y0 = scipy.signal.lfilter(np.r_[np.zeros(len(den) - len(num)), num], den, u)
    return u, y0 + 0.05 * np.std(y0) * rng.normal(size=N)


def _stable(theta: np.ndarray, seed: int) -> bool:
    num, den = _plant(seed)
    # C = (χ0 z + χ1)/(z − 1): characteristic polynomial (z − 1) den + (χ0 z + χ1) num
    char = np.polyadd(np.polymul([1.0, -1.0], den), np.polymul(theta, num))
    return bool(np.all(np.abs(np.roots(char)) < 1.0))


def _class_meets_bound(seed: int) -> bool:
    """Brute force with the true plant: min over a θ grid of max_ω |δ(e^{jω}, θ)| ≤ δ_N."""
    num, den = _plant(seed)
    wr, zr, _ = _resonance(seed)
    # a uniform grid plus a dense one across the resonance peak (half-width ≈ ζ ω_r)
    w = np.r_[np.linspace(1e-3, np.pi, 160), wr + zr * wr * np.linspace(-6, 6, 97)]
    z = np.exp(1j * w)
    G = np.polyval(num, z) / np.polyval(den, z)
    Mz = (1 - A_M) / (z - A_M)
    F = (1 - Mz) * G / (z - 1)  # C(θ)(1 − M)G = (χ0 z + χ1) F
    c0, c1 = np.meshgrid(np.linspace(-0.5, 1.5, 81), np.linspace(-1.5, 0.5, 81), indexing="ij")
    c0, c1 = c0.astype(np.float32), c1.astype(np.float32)
    z, F, Mz = z.astype(np.complex64), F.astype(np.complex64), Mz.astype(np.complex64)
    D = np.abs(Mz - (c0[..., None] * z + c1[..., None]) * F).max(axis=-1)
    return bool(D.min() <= DELTA_N)


@pytest.fixture(scope="module")
def designs():
    out = []
    for seed in SEEDS:
        u, y = _experiment(seed)
        unconstrained = vrft(u, y, M, PID)
        try:
            res = vrft(u, y, M, PID, stability=DELTA_N)
        except InfeasibleError as exc:
            res = exc
        out.append((seed, unconstrained, res))
    return out


def test_the_case_needs_the_constraint(designs) -> None:
    unstable = sum(not _stable(unc.theta, seed) for seed, unc, _ in designs)
    assert unstable >= len(SEEDS) // 2, unstable  # the unconstrained design fails often


def test_constrained_designs_are_stable_and_rarely_infeasible(designs) -> None:
    exists = {seed: _class_meets_bound(seed) for seed, _, _ in designs}
    assert sum(exists.values()) >= 0.9 * len(SEEDS)
    feasible = [(seed, r) for seed, _, r in designs if not isinstance(r, InfeasibleError)]
    assert all(_stable(r.theta, seed) for seed, r in feasible)  # 0 unstable closed loops
    infeasible = [seed for seed, _, r in designs if isinstance(r, InfeasibleError)]
    where_exists = [s for s in infeasible if exists[s]]
    assert len(where_exists) <= 0.05 * sum(exists.values()), where_exists
    for _, r in feasible:
        c = r.certificate
        assert c.fir_rule == "bic" and 2 <= c.fir_length <= N // 2
        assert c.delta_grid_max <= DELTA_N + 1e-6
        assert c.noise_band > 0 and c.delta_upper >= c.delta_grid_max
    # the FIR length is chosen from the data: far beyond the old min(100, N // 10) = 51
    assert np.median([r.certificate.fir_length for _, r in feasible]) > 150


def test_infeasibility_names_its_cause(designs) -> None:
    """Every infeasible design says which cause dominates (and what would help)."""
    for _, _, r in designs:
        if isinstance(r, InfeasibleError):
            diag = r.diagnosis
            assert isinstance(diag, InfeasibilityDiagnosis)
            assert diag.cause in ("tail", "noise", "class", "bounds")
            assert "Dominant cause" in str(r)
    # a given FIR that is too short: the estimation tail is named, with a longer ℓ suggested
    u, y = _experiment(3)
    with pytest.raises(InfeasibleError) as info:
        vrft(u, y, M, PID, stability=Stability(0.8, fir_length=20))
    assert info.value.diagnosis.cause == "tail"
    assert "fir_length=40" in str(info.value)
    # a bound the class cannot reach on noise-free data: the class / δ_N is named
    num, den = _plant(3)
    y0 = scipy.signal.lfilter(np.r_[np.zeros(len(den) - len(num)), num], den, u)
    with pytest.raises(InfeasibleError) as info:
        vrft(u, y0, M, PID, stability=0.3)
    assert info.value.diagnosis.cause == "class"
    assert info.value.diagnosis.delta_min > 0.3


def test_robust_constraint_covers_the_band(designs) -> None:
    """Stability(robust=True) keeps |δ̂| + band ≤ δ_N; where feasible, the loop is stable."""
    seed = next(s for s, _, r in designs if not isinstance(r, InfeasibleError))
    u, y = _experiment(seed)
    try:
        res = vrft(u, y, M, PID, stability=Stability(0.999, robust=True, confidence=0.5))
    except InfeasibleError as exc:
        assert exc.diagnosis.cause in ("noise", "class", "tail")
        return
    c = res.certificate
    assert c.robust and c.delta_upper <= 0.999 + 1e-5
    assert _stable(res.theta, seed)
