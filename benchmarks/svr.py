"""Benchmark: weighted ε-SVR fit time, helixopt vs libsvm (scikit-learn) and scikit-learn-intelex.

Default run (hard data, issue 13): 2-D inputs uniform on [−2, 2]², target
sin(2 x₁) cos(1.5 x₂) + 0.3·noise, RBF kernel with C = 10, ε = 0.05, γ = 1 (most samples are
support vectors). Rows at n = 20000, all fitted on the same data in the same run:

* ``sklearn``: ``sklearn.svm.SVR`` at its default tol (1e-3);
* ``sklearnex``: ``sklearnex.svm.SVR`` (oneDAL) at its default tol, if installed
  (``pip install -e ".[bench]"``);
* ``helixopt``: the default ``WeightedSVR(C=10, epsilon=0.05, gamma=1.0)`` (``solver="auto"``:
  the structured interior point on the exact-to-rounding pivoted-Cholesky factor);
* ``sklearn tol=1e-6``: the accuracy reference (fit once).

Ratios are sklearn time / other time (> 1: faster than sklearn), each the best of ``REPEATS``
fits, measured in the same run on a machine shared with other jobs. Predictions are compared
on 2000 test points with the tol = 1e-6 reference. Then n = 100000 for helixopt alone (libsvm
needs minutes there). The last line is one JSON object.

``--easy``: the older inverse-map-like data set (n = 500 … 20000, C = 1, ε = 0.1, several
helixopt variants). ``--quick``: n = 5000 and 20000 instead of 20000 and 100000.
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


def easy(sizes=SIZES) -> dict:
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


REPEATS = 2
HARD_N = 20000
HARD_BIG_N = 100000
HARD = {"C": 10.0, "epsilon": 0.05, "gamma": 1.0}


def hard_data(n: int, seed: int = 0):
    """The hard data set: 2-D inputs, noisy target, most samples support vectors."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-2.0, 2.0, size=(n, 2))
    y = np.sin(2.0 * X[:, 0]) * np.cos(1.5 * X[:, 1]) + 0.3 * rng.normal(size=n)
    Xt = np.random.default_rng(seed + 1).uniform(-2.0, 2.0, size=(2000, 2))
    return X, y, Xt


def _timed(k: int, make, X, y):
    best, out = np.inf, None
    for _ in range(k):
        t0 = time.perf_counter()
        out = make().fit(X, y)
        best = min(best, time.perf_counter() - t0)
    return best, out


def hard(n: int = HARD_N, big_n: int = HARD_BIG_N) -> dict:
    """The hard-data comparison (see the module docstring)."""
    try:
        from sklearnex.svm import SVR as SVRX  # optional peer: the bench extra
    except ImportError:  # pragma: no cover
        SVRX = None
    X, y, Xt = hard_data(n)
    t_sk, sk = _timed(REPEATS, lambda: SVR(**HARD), X, y)
    t_ref, ref = _timed(1, lambda: SVR(**HARD, tol=1e-6), X, y)
    p_ref = ref.predict(Xt)
    sv_frac = ref.support_.size / n
    t_hx, hx = _timed(REPEATS, lambda: WeightedSVR(**HARD), X, y)
    rows = [
        {"name": "sklearn (tol 1e-3)", "n": n, "s": t_sk, "dpred": _d(sk.predict(Xt), p_ref)},
        {"name": "sklearn (tol 1e-6)", "n": n, "s": t_ref, "dpred": 0.0},
    ]
    if SVRX is not None:
        t_x, svx = _timed(REPEATS, lambda: SVRX(**HARD), X, y)
        rows.append(
            {"name": "sklearnex (tol 1e-3)", "n": n, "s": t_x, "dpred": _d(svx.predict(Xt), p_ref)}
        )
    info = hx.fit_info_[0]
    rows.append({"name": "helixopt default", "n": n, "s": t_hx, "dpred": _d(hx.predict(Xt), p_ref)})
    Xb, yb, Xbt = hard_data(big_n)
    t_big, hb = _timed(1, lambda: WeightedSVR(**HARD), Xb, yb)
    rows.append({"name": "helixopt default", "n": big_n, "s": t_big, "dpred": None})
    print(f"hard data: C=10, eps=0.05, gamma=1; support vectors {sv_frac:.0%} of n={n} (tol 1e-6)")
    print(f"{'row':>22} {'n':>7} {'fit s':>8} {'sklearn/row':>12} {'max |dpred| vs 1e-6':>20}")
    for r in rows:
        r["ratio"] = t_sk / r["s"]
        dp = "-" if r["dpred"] is None else f"{r['dpred']:.2e}"
        print(f"{r['name']:>22} {r['n']:>7} {r['s']:>8.2f} {r['ratio']:>12.2f} {dp:>20}")
    print(
        f"helixopt n={n}: {info['path']} ({info['path_reason']}), {info['iterations']} iterations"
    )
    bi = hb.fit_info_[0]
    print(f"helixopt n={big_n}: {bi['path']}, rank {hb.rank_}, {bi['iterations']} iterations")
    ratio = t_sk / t_hx
    acc = rows[-2]["dpred"]
    met = {
        "3x_faster_than_sklearn": bool(ratio >= 3.0),
        "within_1e-3_of_sklearn_tol_1e-6": bool(acc <= 1e-3),
        "n100000_under_60s": bool(t_big < 60.0),
    }
    for k, v in met.items():
        print(f"target {k}: {'MET' if v else 'NOT MET'}")
    out = {
        "benchmark": "svr_hard",
        "n": n,
        "support_vector_fraction": sv_frac,
        "rows": rows,
        "ratio_sklearn_over_helixopt": ratio,
        "rank": hx.rank_,
        "rank_big": hb.rank_,
        "targets": met,
        "machine": "shared with other jobs; ratios from the same run",
    }
    print(json.dumps(out))
    return out


def _d(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(np.asarray(a) - np.asarray(b)).max())


if __name__ == "__main__":
    if "--easy" in sys.argv:
        easy((500, 2000) if "--quick" in sys.argv else SIZES)
    elif "--quick" in sys.argv:
        hard(5000, 20000)
    else:
        hard()
