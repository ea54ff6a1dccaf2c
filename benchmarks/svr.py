"""Benchmark: weighted ε-SVR fit time, helixopt (cvxpy + Clarabel) vs scikit-learn's libsvm SVR.

Same data and weights for both: an inverse-map-like set (inputs (cos, sin) of a motion angle
with 0.05 noise, target the sine of a distorted command angle with 0.05 noise, weights
uniform in [0.2, 1]), RBF kernel, C = 1, ε = 0.1, gamma = "scale", sklearn at tol = 1e-6.

Rows (all through ``helixopt.WeightedSVR``, i.e. factor + problem + solve + bias):

* ``exact/CLARABEL``: dual on a pivoted-Cholesky factor run to a residual trace ≤ 1e-12·trace K
  (exact to rounding), cvxpy + Clarabel; attempted up to n = 5000.
* ``r60/CLARABEL``: dual on a rank-60 pivoted-Cholesky factor, cvxpy + Clarabel.
* ``exact/IPM`` and ``r60/IPM``: the same problems (primal form) solved by helixopt's structured
  interior point ``LOWRANK_IPM`` (one (r+1)×(r+1) BLAS system per iteration).

Timings are the best of 3 runs (1 run for the Clarabel rows at n ≥ 5000) for both sides, since
the machine is shared. Printed: fit times, the time ratio sklearn/helixopt (> 1 means helixopt
is faster), the max prediction difference on 2000 test points and the factor's trace error.
The last line is one JSON object.

Run: ``/work/venv/bin/python benchmarks/svr.py`` (a few minutes; ``--quick`` for n ≤ 2000).
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
from sklearn.svm import SVR

from helixopt.datadriven.svr import WeightedSVR

SIZES = (500, 2000, 5000, 20000)
EXACT_MAX_N = 5000
LOW_RANK = 60


def best_of(k: int, make, X, y, w):
    """Best wall time of k fits of ``make()`` on (X, y, w), and the last fitted model."""
    best, out = np.inf, None
    for _ in range(k):
        t0 = time.perf_counter()
        out = make().fit(X, y, sample_weight=w)
        best = min(best, time.perf_counter() - t0)
    return best, out


def data(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    th = rng.uniform(-np.pi, np.pi, n)
    X = np.c_[np.cos(th), np.sin(th)] + 0.05 * rng.normal(size=(n, 2))
    y = np.sin(th + 0.3 * np.sin(2 * th)) + 0.05 * rng.normal(size=n)
    w = rng.uniform(0.2, 1.0, n)
    tt = np.linspace(-np.pi, np.pi, 2000)
    return X, y, w, np.c_[np.cos(tt), np.sin(tt)]


def main(sizes=SIZES) -> dict:
    rows = []
    print(
        f"{'n':>6} {'variant':>8} {'rank':>5} {'sklearn s':>10} {'helixopt s':>11} "
        f"{'ratio':>7} {'max |dpred|':>12} {'trace err':>10}"
    )
    for n in sizes:
        X, y, w, Xt = data(n)
        t_sk, sk = best_of(3, lambda: SVR(C=1.0, epsilon=0.1, tol=1e-6), X, y, w)
        p_sk = sk.predict(Xt)
        variants = [
            ("r60/CLARABEL", LOW_RANK, "CLARABEL", "dual"),
            ("exact/IPM", None, "LOWRANK_IPM", "primal"),
            ("r60/IPM", LOW_RANK, "LOWRANK_IPM", "primal"),
        ]
        if n <= EXACT_MAX_N:
            variants.insert(0, ("exact/CLARABEL", None, "CLARABEL", "dual"))
        for name, rank, solver, form in variants:
            reps = 1 if (solver == "CLARABEL" and n >= 5000) else 3
            t_ours, ours = best_of(
                reps,
                lambda rank=rank, solver=solver, form=form: WeightedSVR(
                    C=1.0, epsilon=0.1, rank=rank, solver=solver, formulation=form
                ),
                X,
                y,
                w,
            )
            diff = float(np.abs(ours.predict(Xt) - p_sk).max())
            row = {
                "n": n,
                "variant": name,
                "rank": ours.rank_,
                "sklearn_s": t_sk,
                "helixopt_s": t_ours,
                "ratio": t_sk / t_ours,
                "max_pred_diff": diff,
                "trace_error": ours.approximation_error_,
                "solve_s": ours.fit_info_[0]["solve_time"],
                "compile_s": ours.fit_info_[0]["compile_time"],
            }
            rows.append(row)
            print(
                f"{n:>6} {name:>8} {row['rank']:>5} {t_sk:>10.3f} {t_ours:>11.3f} "
                f"{row['ratio']:>7.3f} {diff:>12.2e} {row['trace_error']:>10.2e}"
            )
            sys.stdout.flush()
    big = [r for r in rows if r["n"] == max(sizes) and r["variant"] == "r60/IPM"]
    big_cl = [r for r in rows if r["n"] == max(sizes) and r["variant"] == "r60/CLARABEL"]
    target_speed = bool(big and big[0]["ratio"] >= 2.0)
    target_acc = bool(big and big[0]["max_pred_diff"] <= 1e-3)
    exact_ok = [r for r in rows if r["variant"] == "exact/CLARABEL" and r["n"] == EXACT_MAX_N]
    print()
    print("targets judged on r60/IPM (the fast path); r60/CLARABEL is the cvxpy path")
    print(
        f"target n={max(sizes)}: >= 2x faster than sklearn: {'MET' if target_speed else 'NOT MET'}"
        + (f" (ratio {big[0]['ratio']:.3f})" if big else "")
    )
    print(
        f"target n={max(sizes)}: predictions within 1e-3 of sklearn: "
        f"{'MET' if target_acc else 'NOT MET'}"
        + (
            f" (max diff {big[0]['max_pred_diff']:.2e}, trace error {big[0]['trace_error']:.2e})"
            if big
            else ""
        )
    )
    if big_cl:
        print(
            f"cvxpy + Clarabel at n={max(sizes)} (rank 60): ratio {big_cl[0]['ratio']:.3f} "
            f"({'meets' if big_cl[0]['ratio'] >= 2 else 'does not meet'} the 2x target)"
        )
    if exact_ok:
        print(
            f"exact dual at n={EXACT_MAX_N}: {exact_ok[0]['helixopt_s']:.1f} s, max diff "
            f"{exact_ok[0]['max_pred_diff']:.2e}"
        )
    out = {
        "benchmark": "svr",
        "rows": rows,
        "target_2x_met": target_speed,
        "target_1e-3_met": target_acc,
    }
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main((500, 2000) if "--quick" in sys.argv else SIZES)
