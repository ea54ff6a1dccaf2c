"""Monte Carlo of the VRFT certificate on known plants (issue 24), a CI-sized part of
``benchmarks/certificate.py``.

60 seeds on the three plants at N = 2048 with δ_N at the unconstrained optimum's true ‖δ‖∞
(the hardest regime: the constraint binds on about half the seeds, so θ̂ is chosen where the
noise flatters δ̂). The threshold allows for the binomial spread only: with a true coverage of
0.95, P(at most 52 of 60 covered) = 0.0098, so coverage ≥ 53/60 (0.883) fails a calibrated
bound less than 1 % of the time. The true ‖δ(θ̂)‖∞ comes from the true plant (python-control).
The old bound, the asymptotic band of van Heusden, Karimi & Bonvin (2011), fails the same test
on the first-order and flexible plants: the check has the power to see an over-confident bound.
"""

from __future__ import annotations

import numpy as np
import pytest

from helixopt.datadriven.vrft_calibration import coverage_table, run_case

pytestmark = pytest.mark.slow

SEEDS = 60
FIRST_SEED = 500  # not the benchmark's seeds 0-199
MIN_COVERED = 53  # of 60: P(fewer | coverage 0.95) < 1 %


@pytest.fixture(scope="module")
def tables() -> dict[str, dict]:
    return {
        plant: coverage_table(run_case(plant, 2048, "near", SEEDS, first_seed=FIRST_SEED))
        for plant in ("first_order", "resonance_delay", "flexible_transmission")
    }


@pytest.mark.parametrize("plant", ["first_order", "resonance_delay", "flexible_transmission"])
def test_calibrated_bound_covers_at_95(tables, plant) -> None:
    t = tables[plant]
    assert t["designs"] >= 0.9 * SEEDS
    covered = round(t["calibrated"]["coverage"] * t["designs"])
    assert covered >= MIN_COVERED * t["designs"] / SEEDS, t
    # no certificate claims δ_N when the true ‖δ‖∞ is at or above it
    assert t["calibrated"]["false_certificates"] == 0, t
    # the bound is not vacuous: it exceeds the true value by a few hundredths at most
    assert 0 < t["calibrated"]["median_excess"] < 0.1, t


def test_the_asymptotic_anchor_fails_the_same_check(tables) -> None:
    for plant in ("first_order", "flexible_transmission"):
        t = tables[plant]["asymptotic"]
        assert t["coverage"] * SEEDS < MIN_COVERED, (plant, t)


def test_conservatism_shrinks_with_n() -> None:
    """The median of upper − true on the first-order plant falls from N = 2048 to 16384."""
    med = []
    for n in (2048, 16384):
        t = coverage_table(run_case("first_order", n, "far", 20, first_seed=FIRST_SEED))
        assert t["calibrated"]["coverage"] >= 17 / 20  # P(< 17 of 20 | 0.95) = 1.6 %
        med.append(t["calibrated"]["median_excess"])
    assert np.all(np.isfinite(med)) and med[1] < 0.7 * med[0], med
