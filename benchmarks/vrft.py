"""Benchmark: VRFT tuning time, helixopt against pyvrft on the same data.

Workload (the issue's): N = 20000 samples, the extended PID class of order 3 (4 parameters),
plant G(z) = 0.2/(z (z − 0.8)) with 30 % output noise, reference model M(z) = 0.3/(z − 0.7),
standard prefilter L = (1 − M) M.

Timed, each as the median of ``--repeats`` runs (wall clock, whole call from data to θ):

* ``helixopt.vrft`` with the small-gain stability constraint on 200 frequencies (δ_N = 0.9,
  FIR length 100) — target ≤ 0.5 s; the first (cold) call is reported separately since it
  includes building and canonicalising the cvxpy problem;
* ``helixopt.vrft`` unconstrained;
* pyvrft's ``vrft.design`` on the same data (it drops the last sample after its non-causal
  inversion of M, so it gets N + 1 samples and computes the same N rows); the parameter
  difference is printed to show both solve the same problem;
* the uncompressed cvxpy form (Φ an (N, 4) Parameter) solved once, to show what the QR
  compression saves.

Run: ``python benchmarks/vrft.py`` (``--repeats 5`` by default). The last line
is one JSON object with all figures.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import statistics
import sys
import time
import warnings

import control as ct
import numpy as np
from scipy import signal

from helixopt.convex.vrft import VRFTProblem
from helixopt.datadriven.vrft import ExtendedPID, Stability, prepare, vrft


def _import_pyvrft():
    """Import pyvrft (import name ``vrft``) — not this script, which shares the name."""
    here = os.path.dirname(os.path.abspath(__file__))
    saved = sys.path[:]
    sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.getcwd()) != here]
    try:
        sys.modules.pop("vrft", None)
        return importlib.import_module("vrft")
    finally:
        sys.path[:] = saved


def _timeit(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20000)
    parser.add_argument("--order", type=int, default=3)
    parser.add_argument("--n-freq", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    n, order = args.n, args.order

    G = ct.tf([0.2], [1, -0.8, 0], 1.0)
    M = ct.tf([0.3], [1, -0.7], 1.0)
    rng = np.random.default_rng(0)
    u = rng.normal(size=n + 1)
    y0 = ct.forced_response(G, U=u).outputs
    y = y0 + 0.3 * np.std(y0) * rng.normal(size=n + 1)
    y[0] = 0.0  # from rest
    pid = ExtendedPID(order)
    stab = Stability(0.9, fir_length=100, n_freq=args.n_freq)

    t0 = time.perf_counter()
    cold = vrft(u[:n], y[:n], M, pid, stability=stab)
    t_cold = time.perf_counter() - t0
    t_stab, res_stab = _timeit(lambda: vrft(u[:n], y[:n], M, pid, stability=stab), args.repeats)
    t_unc, res_unc = _timeit(lambda: vrft(u[:n], y[:n], M, pid), args.repeats)

    # pyvrft, same data, same prefilter and class
    pyvrft = _import_pyvrft()
    Td = signal.TransferFunction([0.3], [1, -0.7], dt=1)
    basis = [
        [signal.TransferFunction(num, den, dt=1)] for num, den in pid.polys()
    ]  # z^(n-i) / (z^(n-1) (z - 1))
    L = signal.TransferFunction(np.polymul([1, -1], [0.3]), np.polymul([1, -0.7], [1, -0.7]), dt=1)

    def run_peer() -> np.ndarray:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return pyvrft.design(u[:, None], y[:, None], y[:, None], Td, basis, L).ravel()

    t_peer, theta_peer = _timeit(run_peer, max(1, min(args.repeats, 3)))
    diff = float(np.max(np.abs(np.asarray(theta_peer) - res_unc.theta)))

    # the uncompressed form, once (build + solve)
    data = prepare(u[:n], y[:n], M, pid)
    b, Phi = data.b, data.Phi
    t0 = time.perf_counter()
    full = VRFTProblem(order + 1, n_samples=n)
    rep_full = full.solve(Phi=Phi, b=b)
    t_full = time.perf_counter() - t0
    diff_full = float(np.max(np.abs(rep_full.primal["theta"] - res_unc.theta)))

    cert = res_stab.certificate
    rows = [
        ("helixopt vrft + stability (cold, incl. build)", t_cold),
        (f"helixopt vrft + stability ({args.n_freq} freqs), median", t_stab),
        ("helixopt vrft unconstrained, median", t_unc),
        ("pyvrft design unconstrained, median", t_peer),
        ("helixopt uncompressed cvxpy form (Phi as Parameter)", t_full),
    ]
    print(f"VRFT benchmark: N = {n}, ExtendedPID(order={order}), {args.n_freq} stability freqs")
    print(f"{'case':<58} {'time [s]':>10}")
    for name, t in rows:
        print(f"{name:<58} {t:>10.4f}")
    print(f"ratio pyvrft / helixopt (unconstrained): {t_peer / t_unc:.1f}x")
    print(f"max |theta_pyvrft - theta_helixopt|: {diff:.2e}; full vs compressed: {diff_full:.2e}")
    print(
        f"stability: ‖δ̂‖∞ = {cert.delta_hinf:.4f} (δ_N = {cert.delta_n}), binding: "
        f"{', '.join(cert.binding) or '-'}; unconstrained ‖δ̂‖∞ = "
        f"{res_unc.certificate.delta_hinf:.4f}"
    )
    print(f"target <= 0.5 s with stability: {'met' if t_stab <= 0.5 else 'NOT met'}")
    out = {
        "n": n,
        "order": order,
        "n_freq": args.n_freq,
        "t_stability_cold_s": t_cold,
        "t_stability_s": t_stab,
        "t_unconstrained_s": t_unc,
        "t_pyvrft_s": t_peer,
        "ratio_pyvrft_over_helixopt": t_peer / t_unc,
        "t_uncompressed_form_s": t_full,
        "theta_max_abs_diff_vs_pyvrft": diff,
        "theta_max_abs_diff_full_vs_compressed": diff_full,
        "delta_hinf_constrained": cert.delta_hinf,
        "delta_hinf_unconstrained": res_unc.certificate.delta_hinf,
        "target_met": bool(t_stab <= 0.5),
        "cold_theta_equal": bool(np.allclose(cold.theta, res_stab.theta)),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
