"""Benchmark: coil allocation for a 30 Hz rotating field sampled at 1 kHz for 10 s.

The field magnitude is chosen so that about 10 % of the samples saturate (their least-norm
current exceeds 8 A, so the min-power QP must be solved). Timed side by side, per sample:

(a) re-solving the cvxpy ``CoilAllocation`` with new Parameter values (Clarabel),
(b) OSQP called directly (set up once, ``update`` + ``solve`` per sample, polished),
(c) the real-time path ``helixopt.solvers.allocator.Allocator``: single calls and one batch call,
(d) the pseudo-inverse ``Gᵀ(GGᵀ)⁻¹B``, which ignores the limits,

plus the dense QP libraries considered for the saturated samples (DAQP, quadprog, OSQP), and,
for the calibrated systems (the bundled OctoMag MPEM calibration beside the eight-coil model):

(e) ``field_matrix(p)`` at a new point each call (single, and a batch of points),
(f) allocation at a moving point (``G(p)`` re-evaluated every sample,
    :class:`helixopt.solvers.moving.MovingPointAllocator`), single calls and one batch call,
    against re-solving the cvxpy problem with ``G_mT`` and ``B_target_mT`` as new Parameter
    values each sample.

Prints a table; the last line is one JSON object with the figures and ratios.

Run::

    python benchmarks/allocation.py            # full (10 000 samples)
    HELIXOPT_FAST=1 python benchmarks/allocation.py   # smaller, for smoke tests
"""

from __future__ import annotations

import json
import os
import platform
import time

import numpy as np
import osqp
import scipy.sparse as sp

from helixopt.convex.allocation import CoilAllocation
from helixopt.hardware.coils import EightCoilSystem, in_plane_axis, rotating_field
from helixopt.hardware.system import CoilSystem
from helixopt.solvers.allocator import Allocator
from helixopt.solvers.moving import MovingPointAllocator

FAST = os.environ.get("HELIXOPT_FAST", "") not in ("", "0")
AXIS = in_plane_axis(0.3)
FREQ, RATE, DURATION = 30.0, 1000.0, (1.0 if FAST else 10.0)
N_CVXPY = 100 if FAST else 400


def _best(fn, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def pick_magnitude(system: EightCoilSystem, target: float = 0.10) -> float:
    """The magnitude (T) whose saturated fraction is closest to ``target``."""
    pinv = Allocator(system).pinv
    best, best_err = 25e-3, np.inf
    for mag in np.linspace(24e-3, 30e-3, 121):
        _, B = rotating_field(AXIS, FREQ, mag, rate=RATE, n=1000)
        frac = np.mean(np.any(np.abs(B @ pinv.T) > system.max_current, axis=1))
        if abs(frac - target) < best_err:
            best, best_err = float(mag), abs(frac - target)
    return best


def _moving_case(system: CoilSystem, magnitude: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A 30 Hz rotating request at a point circling 5 mm about the centre at 2 Hz."""
    t, B = rotating_field(AXIS, FREQ, magnitude, rate=RATE, n=n)
    P = 5e-3 * np.column_stack(
        [np.cos(2 * np.pi * 2 * t), np.sin(2 * np.pi * 2 * t), 0.2 * np.sin(2 * np.pi * t)]
    )
    return P, B


def calibrated_rows() -> dict:
    """(e) G(p) at a new point and (f) allocation at a moving point, MPEM beside eight-coil."""
    n = 500 if FAST else 4000
    out: dict = {}
    systems = {"octomag_mpem": CoilSystem.from_file("octomag"), "eight_coil": EightCoilSystem()}
    for name, system in systems.items():
        rng = np.random.default_rng(0)
        pts = rng.uniform(-5e-3, 5e-3, (n, 3))
        single_g = _best(lambda: [system.field_matrix(p) for p in pts]) / n  # noqa: B023
        batch_g = _best(lambda: system.field_matrix(pts)) / n  # noqa: B023
        # a magnitude where some samples saturate along the moving path
        mag = 0.9 * min(
            Allocator(system, p=p).reach(b)
            for p, b in zip(*_moving_case(system, 1.0, 50), strict=True)
        )
        P, B = _moving_case(system, mag, n)
        alloc = MovingPointAllocator(system, policy="scale")
        single_a = _best(lambda: [alloc(p, b) for p, b in zip(P, B, strict=True)]) / n  # noqa: B023
        batch_a = _best(lambda: alloc.solve(P, B)) / n  # noqa: B023
        cur = alloc.solve(P, B)
        sat = float(np.mean(np.any(np.abs(cur) >= system.max_current * (1 - 1e-9), axis=1)))
        prob = CoilAllocation(system, policy="scale")
        k_cv = np.linspace(0, n - 1, min(n, N_CVXPY // 2)).astype(int)
        prob.solve(G_mT=system.field_matrix(P[0]) * 1e3, B_target_mT=B[0] * 1e3)  # compile
        t0 = time.perf_counter()
        dev = 0.0
        for k in k_cv:
            prob.set_parameters(G_mT=system.field_matrix(P[k]) * 1e3)
            rep = prob.allocate(B[k])
            dev = max(dev, float(np.max(np.abs(rep.primal["currents"] - cur[k]))))
        cvx = (time.perf_counter() - t0) / len(k_cv)
        out[name] = {
            "field_matrix_single_us": single_g * 1e6,
            "field_matrix_batch_us_per_point": batch_g * 1e6,
            "moving_single_us": single_a * 1e6,
            "moving_batch_us": batch_a * 1e6,
            "moving_cvxpy_resolve_us": cvx * 1e6,
            "moving_saturated_fraction": sat,
            "moving_magnitude_mT": mag * 1e3,
            "moving_max_dev_cvxpy_A": dev,
            "ratio_cvxpy_over_moving_single": cvx / single_a,
        }
    return out


def main() -> dict:
    system = EightCoilSystem()
    mag = pick_magnitude(system)
    t, B = rotating_field(AXIS, FREQ, mag, rate=RATE, duration=DURATION)
    n = len(t)
    alloc = Allocator(system)
    res = alloc.solve(B)
    sat = res.saturated
    G = system.field_matrix()

    # (c) real-time: batch and single calls
    batch_s = _best(lambda: alloc(B), repeat=5)
    I_rt = alloc(B)
    alloc_daqp = Allocator(system, batch_method="daqp")
    batch_daqp_s = _best(lambda: alloc_daqp(B), repeat=5)
    dev_batch_methods = float(np.max(np.abs(alloc_daqp(B) - I_rt)))

    def singles() -> None:
        for b in B:
            alloc(b)

    single_s = _best(singles, repeat=3)
    sat_idx = np.flatnonzero(sat)
    free_idx = np.flatnonzero(~sat)
    t0 = time.perf_counter()
    for k in sat_idx:
        alloc(B[k])
    single_sat_us = (time.perf_counter() - t0) / max(len(sat_idx), 1) * 1e6
    t0 = time.perf_counter()
    for k in free_idx:
        alloc(B[k])
    single_free_us = (time.perf_counter() - t0) / max(len(free_idx), 1) * 1e6

    # (d) pseudo-inverse (ignores limits)
    pinv = alloc.pinv
    pinv_batch_s = _best(lambda: B @ pinv.T, repeat=5)

    def pinv_singles() -> None:
        for b in B:
            pinv @ b

    pinv_single_s = _best(pinv_singles, repeat=3)
    I_pinv = B @ pinv.T

    # (a) cvxpy re-solve with new Parameter values, on a subset with half saturated samples
    rng = np.random.default_rng(0)
    pick = np.concatenate(
        [
            rng.choice(sat_idx, size=min(len(sat_idx), N_CVXPY // 2), replace=False),
            rng.choice(free_idx, size=N_CVXPY // 2, replace=False),
        ]
    )
    prob = CoilAllocation(system)
    prob.allocate(B[0])  # compile once
    dev_cvxpy = 0.0
    t0 = time.perf_counter()
    I_cv = []
    for k in pick:
        I_cv.append(prob.allocate(B[k]).primal["currents"])
    cvxpy_s = (time.perf_counter() - t0) / len(pick)
    I_cv = np.array(I_cv)
    # the bare cvxpy re-solve (Parameter update + Problem.solve), without the report building
    bare = prob.problem
    b_param = prob.parameters["B_target_mT"]
    t0 = time.perf_counter()
    for k in pick:
        b_param.value = B[k] * 1e3
        bare.solve(solver="CLARABEL")
    cvxpy_bare_s = (time.perf_counter() - t0) / len(pick)
    dev_cvxpy = float(np.max(np.abs(I_cv - I_rt[pick])))

    # (b) OSQP called directly, on every sample
    A = sp.csc_matrix(np.vstack([G * 1e3, np.eye(8)]))
    lo = np.concatenate([np.zeros(3), -system.max_current])
    hi = np.concatenate([np.zeros(3), system.max_current])
    m = osqp.OSQP()
    m.setup(
        P=sp.csc_matrix(2 * np.diag(system.resistance)),
        q=np.zeros(8),
        A=A,
        l=lo,
        u=hi,
        eps_abs=1e-9,
        eps_rel=1e-9,
        polishing=True,
        verbose=False,
        max_iter=100_000,
    )
    I_osqp = np.empty((n, 8))
    t0 = time.perf_counter()
    for k in range(n):
        lo[:3] = hi[:3] = B[k] * 1e3
        m.update(l=lo, u=hi)
        I_osqp[k] = m.solve().x
    osqp_s = (time.perf_counter() - t0) / n
    dev_osqp = float(np.max(np.abs(I_osqp - I_rt)))

    # dense QP libraries on the saturated samples (the QP path's choice)
    qp = {}
    Bs = B[sat_idx]
    t0 = time.perf_counter()
    I_daqp = np.array([alloc._qp(b) for b in Bs])
    qp["daqp"] = ((time.perf_counter() - t0) / max(len(Bs), 1) * 1e6, 0.0)
    try:
        import quadprog

        H = np.diag(system.resistance)
        C = np.hstack([G.T * 1e3, np.eye(8), -np.eye(8)])
        bb = np.concatenate([np.zeros(3), -system.max_current, -system.max_current])

        def qsolve(b: np.ndarray) -> np.ndarray:
            bb[:3] = b * 1e3
            return quadprog.solve_qp(H, np.zeros(8), C, bb, 3)[0]

        t0 = time.perf_counter()
        I_q = np.array([qsolve(b) for b in Bs])
        qp["quadprog"] = (
            (time.perf_counter() - t0) / max(len(Bs), 1) * 1e6,
            float(np.max(np.abs(I_q - I_daqp))) if len(Bs) else 0.0,
        )
    except ImportError:  # quadprog is a test extra, not a runtime dependency
        pass
    qp["osqp"] = (osqp_s * 1e6, float(np.max(np.abs(I_osqp[sat_idx] - I_daqp))) if len(Bs) else 0.0)

    rt_single_us = single_s / n * 1e6
    rows = [
        ("(a) cvxpy re-solve (CLARABEL)", cvxpy_s * 1e6, 1 / cvxpy_s, dev_cvxpy),
        ("(a) bare Problem.solve (CLARABEL)", cvxpy_bare_s * 1e6, 1 / cvxpy_bare_s, float("nan")),
        ("(b) OSQP direct", osqp_s * 1e6, 1 / osqp_s, dev_osqp),
        ("(c) real-time, single calls", rt_single_us, n / single_s, 0.0),
        ("(c) real-time, batch (active set)", batch_s / n * 1e6, n / batch_s, 0.0),
        (
            "(c) real-time, batch (DAQP loop)",
            batch_daqp_s / n * 1e6,
            n / batch_daqp_s,
            dev_batch_methods,
        ),
        ("(d) pseudo-inverse, single", pinv_single_s / n * 1e6, n / pinv_single_s, float("nan")),
        ("(d) pseudo-inverse, batch", pinv_batch_s / n * 1e6, n / pinv_batch_s, float("nan")),
    ]
    print(
        f"30 Hz rotating field, |B| = {mag * 1e3:.2f} mT about {np.round(AXIS, 3).tolist()}, "
        f"{n} samples at {RATE:g} Hz; {sat.mean() * 100:.1f} % saturating"
    )
    print(f"{'method':<34}{'µs/sample':>12}{'samples/s':>14}{'max |ΔI| vs real-time [A]':>28}")
    for name, us, rate, dev in rows:
        print(f"{name:<34}{us:>12.2f}{rate:>14.0f}{dev:>28.2e}")
    print(
        f"real-time single calls: {single_free_us:.2f} µs unsaturated, "
        f"{single_sat_us:.2f} µs saturated"
    )
    print(
        f"pseudo-inverse ignores the limits: max |I| = {np.max(np.abs(I_pinv)):.3f} A "
        f"(limit 8 A) on {int(np.sum(np.any(np.abs(I_pinv) > 8, axis=1)))} samples"
    )
    print("dense QP on saturated samples:", ", ".join(f"{k} {v[0]:.1f} µs" for k, v in qp.items()))
    cal = calibrated_rows()
    print()
    print("calibrated systems: G(p) at a new point, allocation at a moving point (µs per sample)")
    head = ["G(p) single", "G(p) batch", "moving single", "moving batch", "cvxpy re-solve"]
    print(
        f"{'system':<14}" + "".join(f"{h:>16}" for h in head) + f"{'sat.':>8}{'max |ΔI| [A]':>14}"
    )
    for name, r in cal.items():
        vals = [
            r["field_matrix_single_us"],
            r["field_matrix_batch_us_per_point"],
            r["moving_single_us"],
            r["moving_batch_us"],
            r["moving_cvxpy_resolve_us"],
        ]
        print(
            f"{name:<14}"
            + "".join(f"{v:>16.2f}" for v in vals)
            + f"{r['moving_saturated_fraction']:>8.2f}{r['moving_max_dev_cvxpy_A']:>14.2e}"
        )
    figures = {
        "benchmark": "allocation",
        "fast": FAST,
        "samples": n,
        "magnitude_mT": mag * 1e3,
        "saturated_fraction": float(sat.mean()),
        "cvxpy_us": cvxpy_s * 1e6,
        "cvxpy_samples": len(pick),
        "cvxpy_bare_problem_solve_us": cvxpy_bare_s * 1e6,
        "ratio_bare_cvxpy_over_realtime_single": cvxpy_bare_s * 1e6 / rt_single_us,
        "osqp_direct_us": osqp_s * 1e6,
        "realtime_single_us": rt_single_us,
        "realtime_single_unsaturated_us": single_free_us,
        "realtime_single_saturated_us": single_sat_us,
        "realtime_batch_us": batch_s / n * 1e6,
        "realtime_batch_samples_per_s": n / batch_s,
        "realtime_batch_daqp_loop_us": batch_daqp_s / n * 1e6,
        "max_dev_batch_methods_A": dev_batch_methods,
        "pinv_single_us": pinv_single_s / n * 1e6,
        "pinv_batch_us": pinv_batch_s / n * 1e6,
        "max_dev_cvxpy_A": dev_cvxpy,
        "max_dev_osqp_A": dev_osqp,
        "pinv_max_current_A": float(np.max(np.abs(I_pinv))),
        "qp_us_saturated": {k: v[0] for k, v in qp.items()},
        "qp_max_dev_vs_daqp_A": {k: v[1] for k, v in qp.items()},
        "ratio_cvxpy_over_realtime_single": cvxpy_s * 1e6 / rt_single_us,
        "ratio_cvxpy_over_realtime_batch": cvxpy_s / (batch_s / n),
        "ratio_osqp_over_realtime_single": osqp_s * 1e6 / rt_single_us,
        "ratio_realtime_single_over_pinv_single": rt_single_us / (pinv_single_s / n * 1e6),
        "targets_met": {
            "single_le_20us": rt_single_us <= 20.0,
            "batch_ge_200k_per_s": n / batch_s >= 200_000,
            "ge_100x_faster_than_cvxpy": cvxpy_s * 1e6 / rt_single_us >= 100,
            "same_currents_1e-6A": dev_cvxpy <= 1e-6,
        },
        "calibrated": cal,
        "ratio_mpem_over_eight_coil_field_matrix": cal["octomag_mpem"]["field_matrix_single_us"]
        / cal["eight_coil"]["field_matrix_single_us"],
        "machine": platform.processor() or platform.machine(),
    }
    figures["targets_met"]["mpem_field_matrix_le_20us"] = (
        cal["octomag_mpem"]["field_matrix_single_us"] <= 20.0
    )
    figures["targets_met"]["moving_point_le_40us"] = cal["octomag_mpem"]["moving_batch_us"] <= 40.0
    print(json.dumps(figures))
    return figures


if __name__ == "__main__":
    main()
