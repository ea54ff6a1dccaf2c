"""Benchmark: simulated seconds per wall second of the plant (one robot, one core).

Timed side by side in one run, with the currents precomputed (the lab side is not timed except
in the end-to-end row):

* averaged plant, 1 ms steps, ``apply_currents`` with 1 s blocks and with 10 ms blocks (the
  control period; target ≥ 1000× real time, with the per-call overhead beside the kernel's own
  time) under ``"bench"``, and 1 s blocks under ``"harsh"`` (40 impurities);
* the same averaged kernel run as plain Python (numba's ``py_func``) — the peer for the
  compiled integrator — and the ratio;
* end to end: ``sim.acquisition.drive`` (rotating field + real-time allocation + plant);
* rotation-resolved 6-DOF mode (20 sub-steps per 1 ms field sample), and the peer
  ``scipy.integrate.solve_ivp`` (RK45, rtol 1e-6) on the same 6-DOF equations, with the mean
  speeds of both so the comparison is like for like.

Prints a table; the last line is one JSON object with the figures and ratios.

Run::

    python benchmarks/plant.py
    HELIXOPT_FAST=1 python benchmarks/plant.py   # smaller, for smoke tests
"""

from __future__ import annotations

import json
import os
import platform
import time

import numpy as np
from scipy.integrate import solve_ivp

from helixopt.hardware.coils import in_plane_axis, rotating_field
from helixopt.hardware.robot import TS
from helixopt.sim import kernels as plant_mod
from helixopt.sim.acquisition import drive
from helixopt.sim.plant import Disturbances, Plant
from helixopt.solvers.allocator import allocate

FAST = os.environ.get("HELIXOPT_FAST", "") not in ("", "0")
SIM = 5.0 if FAST else 30.0  # simulated seconds for the averaged rows
FREQ, MAG = 10.0, 10e-3


#: Simulated seconds per CPU second of each row (the process's CPU time: on a shared machine
#: the wall time also counts the time other processes hold the core).
CPU: dict[str, float] = {}


def _rate(fn, sim_seconds: float, repeat: int = 5, name: str | None = None) -> float:
    best, best_cpu = np.inf, np.inf
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    if name is not None:
        CPU[name] = sim_seconds / max(best_cpu, 1e-9)
    return sim_seconds / best


def _currents(plant: Plant, seconds: float, rate: float = 1000.0) -> np.ndarray:
    _, B = rotating_field(in_plane_axis(0.4), FREQ, MAG, rate=rate, n=int(seconds * rate))
    return allocate(plant.coils, B)


def averaged_rows() -> dict[str, float]:
    out: dict[str, float] = {}
    p = Plant("TS", "bench", seed=1)
    cur = _currents(p, SIM)
    p.apply_currents(cur[:10])  # compile / warm up

    def blocks(size: int, n: int) -> None:
        p.reset()
        for k in range(0, n, size):
            p.apply_currents(cur[k : k + size])

    out["averaged_1s_blocks"] = _rate(
        lambda: blocks(1000, cur.shape[0]), SIM, name="averaged_1s_blocks"
    )
    n10 = min(cur.shape[0], 20000)
    out["averaged_10ms_blocks"] = _rate(
        lambda: blocks(10, n10), n10 * 1e-3, name="averaged_10ms_blocks"
    )
    h = Plant("TS", "harsh", seed=1)
    h.apply_currents(cur[:10])

    def harsh() -> None:
        h.reset()
        for k in range(0, cur.shape[0], 1000):
            h.apply_currents(cur[k : k + 1000])

    out["averaged_harsh_1s_blocks"] = _rate(harsh, SIM, name="averaged_harsh_1s_blocks")

    # peer: the same kernel interpreted by CPython
    q = Plant("TS", "bench", seed=1)
    n_py = 500 if FAST else 2000
    S, P = q._S.copy(), q._params.copy()
    P[plant_mod._P_HS] = 1e-3
    B = cur[:n_py] @ q._true_coils.field_matrix().T
    rows = n_py // plant_mod.NOISE_EVERY + 2
    R = np.random.default_rng(0).standard_normal((rows, 7))  # the random rows (no impurities)
    imp = np.zeros((0, 6))
    o = np.empty((n_py, 8))

    def py() -> None:
        plant_mod._averaged_kernel.py_func(B, 1, S.copy(), P, imp, R, o)

    def nb() -> None:
        plant_mod._averaged_kernel(B, 1, S.copy(), P, imp, R, o)

    nb()
    # the interpreted loop calls the compiled helpers with Python scalars: compile those
    # specialisations before timing (on a cold numba cache the one timed run included them)
    plant_mod._averaged_kernel.py_func(B[:1], 1, S.copy(), P, imp, R, o)
    out["kernel_numba"] = _rate(nb, n_py * 1e-3, repeat=5, name="kernel_numba")
    out["kernel_python_peer"] = _rate(py, n_py * 1e-3, repeat=1, name="kernel_python_peer")

    e = Plant("TS", "bench", seed=1)
    drive(e, 0.4, frequency=FREQ, magnitude=MAG, duration=0.01)
    dur = 5.0 if FAST else 20.0

    def e2e() -> None:
        e.reset()
        for _ in range(int(dur)):
            drive(e, 0.4, frequency=FREQ, magnitude=MAG, duration=1.0)

    out["end_to_end_drive_1s"] = _rate(e2e, dur, name="end_to_end_drive_1s")
    return out


def _ode_peer(robot, f: float, seconds: float) -> float:
    """Mean speed from solve_ivp on the 6-DOF overdamped equations (full 6x6 mobility)."""
    mob = np.linalg.inv(robot.resistance_6x6())
    m_body = np.array([0.0, robot.magnetic_moment, 0.0])
    w = 2 * np.pi * f

    def rhs(t: float, s: np.ndarray) -> np.ndarray:
        Q = s[3:].reshape(3, 3)
        B = MAG * np.array([0.0, -np.sin(w * t), np.cos(w * t)])  # about +x, B(0) = +z
        torque_body = Q.T @ np.cross(Q @ m_body, B)
        vw = mob @ np.concatenate([np.zeros(3), torque_body])
        v, om = Q @ vw[:3], Q @ vw[3:]
        K = np.array([[0, -om[2], om[1]], [om[2], 0, -om[0]], [-om[1], om[0], 0]])
        return np.concatenate([v, (K @ Q).ravel()])

    Q0 = np.column_stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    sol = solve_ivp(rhs, (0, seconds), np.concatenate([np.zeros(3), Q0.ravel()]), rtol=1e-6,
                    atol=1e-12, max_step=1 / (40 * f))  # fmt: skip
    return float(sol.y[0, -1] / seconds)


def resolved_rows() -> dict[str, float]:
    out: dict[str, float] = {}
    ideal = Disturbances.preset("ideal")
    r = Plant("TS", ideal, mode="resolved")
    sim = 2.0 if FAST else 10.0
    cur = _currents(r, sim)
    r.apply_currents(cur[:10])

    def run() -> None:
        r.reset()
        r.apply_currents(cur)

    out["resolved_20_substeps"] = _rate(run, sim, name="resolved_20_substeps")
    peer_sim = 0.5 if FAST else 1.0
    t0 = time.perf_counter()
    v_peer = _ode_peer(TS, FREQ, peer_sim)
    out["resolved_solve_ivp_peer"] = peer_sim / (time.perf_counter() - t0)
    r.reset(start=(0.0, 0.0, 0.0))
    _, B = rotating_field(in_plane_axis(0.0), FREQ, MAG, rate=1000.0, n=int(peer_sim * 1000))
    tr = r.simulate(allocate(r.coils, B))
    out["resolved_mean_speed_um_s"] = float(tr.x[-1] / tr.t[-1] * 1e6)
    out["solve_ivp_mean_speed_um_s"] = v_peer * 1e6
    return out


def main() -> None:
    res = {"fast": FAST, "python": platform.python_version(), "machine": platform.machine()}
    res.update(averaged_rows())
    res.update(resolved_rows())
    res["ratio_numba_vs_python_kernel"] = res["kernel_numba"] / res["kernel_python_peer"]
    res["ratio_resolved_vs_solve_ivp"] = (
        res["resolved_20_substeps"] / res["resolved_solve_ivp_peer"]
    )
    res["target_averaged_realtime_factor"] = 1000.0
    res["meets_target_1s_blocks"] = bool(res["averaged_1s_blocks"] >= 1000.0)
    res["meets_target_10ms_blocks"] = bool(res["averaged_10ms_blocks"] >= 1000.0)
    # wall time of one 10 ms call, and the part of it the kernel's steps would take alone
    res["us_per_10ms_call"] = 1e4 / res["averaged_10ms_blocks"]
    res["us_kernel_per_10ms_call"] = 1e4 / res["kernel_numba"]
    res["us_overhead_per_10ms_call"] = res["us_per_10ms_call"] - res["us_kernel_per_10ms_call"]
    rows = [
        ("averaged, bench, 1 s blocks", res["averaged_1s_blocks"]),
        ("averaged, bench, 10 ms blocks", res["averaged_10ms_blocks"]),
        ("averaged, harsh (40 impurities), 1 s blocks", res["averaged_harsh_1s_blocks"]),
        ("averaged kernel, numba", res["kernel_numba"]),
        ("averaged kernel, plain Python (peer)", res["kernel_python_peer"]),
        ("end to end: field + allocation + plant, 1 s", res["end_to_end_drive_1s"]),
        ("resolved 6-DOF, 20 sub-steps / ms", res["resolved_20_substeps"]),
        ("resolved 6-DOF, scipy solve_ivp (peer)", res["resolved_solve_ivp_peer"]),
    ]
    keys = [
        "averaged_1s_blocks",
        "averaged_10ms_blocks",
        "averaged_harsh_1s_blocks",
        "kernel_numba",
        "kernel_python_peer",
        "end_to_end_drive_1s",
        "resolved_20_substeps",
        None,
    ]
    print(f"{'configuration':<48} {'sim s / wall s':>16} {'sim s / CPU s':>15}")
    for (name, v), key in zip(rows, keys, strict=True):
        cpu = f"{CPU[key]:>15.1f}" if key in CPU else f"{'':>15}"
        print(f"{name:<48} {v:>16.1f} {cpu}")
    # the same split in CPU time (on a shared machine the wall time includes waiting for a core)
    res["us_per_10ms_call_cpu"] = 1e4 / CPU["averaged_10ms_blocks"]
    res["us_kernel_per_10ms_call_cpu"] = 1e4 / CPU["kernel_numba"]
    res["us_overhead_per_10ms_call_cpu"] = (
        res["us_per_10ms_call_cpu"] - res["us_kernel_per_10ms_call_cpu"]
    )
    print(
        f"10 ms call: {res['us_per_10ms_call']:.1f} µs, of which the kernel's steps "
        f"{res['us_kernel_per_10ms_call']:.1f} µs and per-call overhead "
        f"{res['us_overhead_per_10ms_call']:.1f} µs (CPU time: {res['us_per_10ms_call_cpu']:.1f}"
        f" = {res['us_kernel_per_10ms_call_cpu']:.1f} + {res['us_overhead_per_10ms_call_cpu']:.1f}"
        f" µs; target: 10 ms blocks ≥ 1000x real time: wall "
        f"{'met' if res['meets_target_10ms_blocks'] else 'NOT met'}, CPU time "
        f"{'met' if CPU['averaged_10ms_blocks'] >= 1000.0 else 'NOT met'})"
    )
    print(
        f"numba / Python kernel: {res['ratio_numba_vs_python_kernel']:.0f}x;  resolved / "
        f"solve_ivp: {res['ratio_resolved_vs_solve_ivp']:.0f}x;  mean speed at {FREQ:g} Hz: "
        f"resolved {res['resolved_mean_speed_um_s']:.2f} µm/s, solve_ivp "
        f"{res['solve_ivp_mean_speed_um_s']:.2f} µm/s"
    )
    res.update({f"cpu_{k}": v for k, v in CPU.items()})
    res["cpu_meets_target_10ms_blocks"] = bool(CPU["averaged_10ms_blocks"] >= 1000.0)
    print(json.dumps(res))


if __name__ == "__main__":
    main()
