"""The transfer weighting with unequal set counts (datadriven.transfer, eqs. 26-27)."""

from __future__ import annotations

import numpy as np
import pytest

from helixopt.core.exceptions import ConfigError
from helixopt.datadriven.transfer import transfer_weights


def _angles(n: int) -> np.ndarray:
    return np.linspace(-np.pi, np.pi, n, endpoint=False) + np.pi / n


def _new_share(ts) -> float:  # noqa: ANN001
    near = ts.is_new | ts.in_vicinity
    return float(ts.weights[ts.is_new].sum() / ts.weights[near].sum())


def test_literal_form_lets_the_robot_with_more_sets_dominate() -> None:
    """62 TS sets against 20 HS sets at 4:6: the HS data carry 20·0.6 / (20·0.6 + 62·0.4)."""
    ts = transfer_weights(_angles(62), _angles(20), (4, 6), metric="angle")
    assert ts.in_vicinity.sum() == 62  # 20 evenly spaced HS sets: every TS set is near one
    assert _new_share(ts) == pytest.approx(12.0 / (12.0 + 24.8))
    assert set(np.round(ts.weights, 12)) == {0.4, 0.6}


@pytest.mark.parametrize("ratio", [(1, 1), (4, 6), (3, 7), (1, 9)])
def test_count_balance_gives_the_new_data_the_ratio_share(ratio) -> None:  # noqa: ANN001
    ts = transfer_weights(_angles(62), _angles(20), ratio, metric="angle", balance="count")
    assert _new_share(ts) == pytest.approx(ratio[1] / sum(ratio))
    # the same total weight as the literal form at 1:1 (mean 0.5), so C0 keeps its scale
    assert ts.weights.mean() == pytest.approx(0.5)


def test_both_forms_agree_with_equal_counts_and_old_data_far_away_keep_weight_one() -> None:
    old, new = _angles(20), _angles(20)
    a = transfer_weights(old, new, (4, 6), metric="angle")
    b = transfer_weights(old, new, (4, 6), metric="angle", balance="count")
    np.testing.assert_allclose(a.weights, b.weights)
    far = transfer_weights([0.0, 0.05, 3.0], [0.0, 0.1], (4, 6), metric="angle", balance="count")
    assert far.weights[2] == 1.0 and not far.in_vicinity[2]
    # near: 2 old and 2 new sets, S = 2: the literal weights 0.4 and 0.6; the far set keeps 1
    np.testing.assert_allclose(far.weights, [0.4, 0.4, 1.0, 0.6, 0.6])
    far3 = transfer_weights([0.0, 0.05, 3.0], [0.0], (4, 6), metric="angle", balance="count")
    assert far3.weights[-1] / far3.weights[0] == pytest.approx(2 * 1.5)  # 2 old vs 1 new set
    with pytest.raises(ConfigError, match="balance"):
        transfer_weights(old, new, (4, 6), metric="angle", balance="even")
