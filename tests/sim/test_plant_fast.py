"""The plant's per-call fast path (what the loop sends every 10 ms) is the plain path, bit for bit.

``averaged_step`` adds the field noise and checks finiteness inside numba; these tests compare
it with the NumPy addition followed by the bare kernel, and check that bad currents sent in
small blocks are refused before anything is integrated.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from helixopt.core.exceptions import ConfigError
from helixopt.hardware.coils import in_plane_axis, rotating_field
from helixopt.sim import kernels as K
from helixopt.sim.kernels import _Pool
from helixopt.sim.plant import FIELD_REFRESH_DISTANCE, Plant
from helixopt.solvers.allocator import allocate


def _currents(plant: Plant, seconds: float) -> np.ndarray:
    _, B = rotating_field(in_plane_axis(0.5), 8.0, 10e-3, rate=1000.0, n=int(seconds * 1000))
    return allocate(plant.coils, B)


def _buffer(p: Plant) -> np.ndarray:
    """A copy of the plant's buffer W = S | P | impurities, set for 1 ms samples, 1 step each,
    field noise 1e-4 T."""
    W = p._W.copy()
    P = W[K._NSTATE : K._W_IMP]
    P[K._P_HS], P[K._P_NSUB], P[K._P_NOISE] = 1e-3, 1.0, 1e-4
    return W


def test_averaged_step_equals_numpy_noise_and_the_bare_kernel() -> None:
    rng = np.random.default_rng(3)
    p = Plant("TS", "harsh", seed=4)
    k, m = 40, p._imp.shape[0]
    B = rng.normal(0.0, 5e-3, (k, 3))
    noise = rng.standard_normal((k, 3))
    rows = k // K.NOISE_EVERY + 2
    R = np.hstack([rng.standard_normal((rows, 7)), rng.uniform(size=(rows, 2)),
                   rng.standard_normal((rows, 2 * m))])  # fmt: skip
    outs = []
    for fast in (True, False):
        W = _buffer(p)
        out = np.empty((k, 8))
        if fast:
            ret = K.averaged_step(B.copy(), noise, W, R, out)
            assert ret == -1 or 0 <= ret < k
        else:
            S, P, imp = W[: K._NSTATE], W[K._NSTATE : K._W_IMP], W[K._W_IMP :].reshape(m, 6)
            Bn = B.copy()
            Bn += 1e-4 * noise
            K._averaged_kernel(Bn, 1, S, P, imp, R, out)
            S[K._STEP] += k  # averaged_step also counts the steps
            K._finish_report(S, P)  # and derives the reported headings and S[_GNEAR]
        outs.append((W, out))
    for a, b in zip(*outs, strict=True):
        np.testing.assert_array_equal(a, b)


def test_ten_ms_blocks_equal_one_call_bit_for_bit() -> None:
    """0.5 s on the bench: one block (no field-matrix refresh), so 10 ms calls equal one call."""
    a, b = Plant("TS", "bench", seed=5), Plant("TS", "bench", seed=5)
    cur = _currents(a, 0.5)  # 0.5 s: one block, the robot moves < 50 µm (no G refresh)
    ta = a.simulate(cur, sample_every=1)
    xs = []
    for i in range(0, cur.shape[0], 10):
        xs.append(b.apply_currents(cur[i : i + 10]).x)
    assert xs[-1] == ta.x[-1]
    np.testing.assert_array_equal(np.array(xs), ta.x[9::10])
    assert a.state == b.state


def test_field_matrix_is_refreshed_exactly_when_the_robot_moved_past_the_distance() -> None:
    """The kernels' near-test (with a margin) leaves the decision to the exact one."""
    p = Plant("TS", "bench", seed=1)
    cur = _currents(p, 6.0)
    refreshes = 0
    for i in range(0, cur.shape[0], 10):
        pos, s = p._G_pos, p.state
        moved = pos is None or math.hypot(s.x - pos[0], s.y - pos[1]) > FIELD_REFRESH_DISTANCE
        p.apply_currents(cur[i : i + 10])
        assert (p._G_pos is not pos) == moved
        if moved:
            assert p._G_pos == (s.x, s.y)
            refreshes += 1
    assert refreshes >= 5


def test_bad_currents_in_a_small_block_are_refused_before_integrating() -> None:
    p = Plant("TS", "bench", seed=1)
    cur = _currents(p, 0.05)
    p.apply_currents(cur[:10])
    before = p.state
    bad = cur[10:20].copy()
    bad[4, 1] = np.inf
    with pytest.raises(ConfigError, match="first at sample 4"):
        p.apply_currents(bad)
    with pytest.raises(ConfigError, match="numbers in A"):
        p.apply_currents([["1.0"] * 8] * 10)
    with pytest.raises(ConfigError, match="dt_field"):
        p.apply_currents(cur[10:20], dt_field="0.001")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="dt_field"):
        p.apply_currents(cur[10:20], dt_field=True)  # type: ignore[arg-type]
    assert p.state == before  # nothing ran
    # and the run goes on exactly as if the bad calls had never been made
    q = Plant("TS", "bench", seed=1)
    q.apply_currents(cur[:10])
    assert p.apply_currents(cur[10:20]) == q.apply_currents(cur[10:20])


def test_state_is_a_plain_frozen_record() -> None:
    p = Plant("TS", "bench", seed=1)
    s = p.apply_currents(_currents(p, 0.02))
    assert type(s.x) is float and type(s.stepped_out) is bool and type(s.stuck) is bool
    assert -np.pi < s.heading <= np.pi
    with pytest.raises(AttributeError):
        s.x = 1.0  # type: ignore[misc]


def test_averaged_step_asks_for_rows_it_lacks_and_touches_nothing() -> None:
    p = Plant("TS", "bench", seed=2)
    W0 = _buffer(p)
    k, rng = 20, np.random.default_rng(0)
    B, noise = rng.normal(0.0, 5e-3, (k, 3)), rng.standard_normal((k, 3))
    out = np.empty((k, 8))
    need = k // K.NOISE_EVERY  # noise blocks of the 20 steps
    for n_noise, n_rows in ((k - 1, need), (k, need - 1)):  # one sample / one block short
        W, B0 = W0.copy(), B.copy()
        R = np.zeros((n_rows, 7))
        assert K.averaged_step(B0, noise[:n_noise], W, R, out) == K.NEED_ROWS
        np.testing.assert_array_equal(W, W0)
        np.testing.assert_array_equal(B0, B)
    W = W0.copy()
    assert K.averaged_step(B.copy(), noise, W, np.zeros((need, 7)), out) != K.NEED_ROWS
    assert W[K._NSAMP] == k and W[K._STEP] == k


def _pool() -> _Pool:
    return _Pool(
        (np.random.default_rng(1), (3,), False),
        (np.random.default_rng(2), (2,), True),
        (np.random.default_rng(3), (4, 2), False),
    )


def test_random_rows_do_not_depend_on_how_they_are_requested() -> None:
    whole = _pool().cover(0, 9000)
    piecewise, start = _pool(), 0
    for count in [1, 10, 7, 4096, 3, 4100, 700] + [10] * 8:
        got = piecewise.cover(start, count)
        row = start - piecewise.base
        np.testing.assert_array_equal(got[row : row + count], whole[start : start + count])
        start += count


def test_random_rows_hold_each_stream_as_drawn_alone_side_by_side() -> None:
    whole = _pool().cover(0, 5000)
    assert whole.shape == (5000, 3 + 2 + 8)
    np.testing.assert_array_equal(whole[:, :3], np.random.default_rng(1).standard_normal((5000, 3)))
    np.testing.assert_array_equal(whole[:, 3:5], np.random.default_rng(2).uniform(size=(5000, 2)))
    ref = np.random.default_rng(3).standard_normal((5000, 4, 2))
    np.testing.assert_array_equal(whole[:, 5:].reshape(5000, 4, 2), ref)


@pytest.mark.parametrize("dist", ["bench", "harsh"])
def test_many_small_calls_across_random_refills_equal_one_run(dist: str) -> None:
    """45 s without currents (no field-matrix refresh matters): 10 ms calls, 7-sample calls and
    one ``simulate`` cross several refills of the pre-drawn random numbers at different calls."""
    cur = np.zeros((45000, 8))
    a, b, c = (Plant("TS", dist, seed=3) for _ in range(3))
    ta = a.simulate(cur, sample_every=10)
    xs = [b.apply_currents(cur[i : i + 10]).x for i in range(0, cur.shape[0], 10)]
    for i in range(0, cur.shape[0], 7):
        c.apply_currents(cur[i : i + 7])
    np.testing.assert_array_equal(np.array(xs), ta.x)
    assert a.state == b.state == c.state
    assert a.events == b.events == c.events
    np.testing.assert_array_equal(a.impurities, c.impurities)


def test_nan_in_the_very_first_call_is_refused_and_leaves_no_trace() -> None:
    p, q = Plant("TS", "bench", seed=1), Plant("TS", "bench", seed=1)
    cur = _currents(p, 0.05)
    bad = cur[:10].copy()
    bad[0, 3] = np.nan
    before = p.state
    with pytest.raises(ConfigError, match="first at sample 0"):
        p.apply_currents(bad)
    assert p.state == before
    assert p.apply_currents(cur[:10]) == q.apply_currents(cur[:10])
