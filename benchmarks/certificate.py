"""Benchmark: coverage of the VRFT certificate's 95 % bound on known plants (issue 24).

Twelve cases (:data:`helixopt.datadriven.vrft_calibration.CASES`): a first-order plant, a
lightly damped resonance with delay and the Landau flexible transmission (no load), each at
N = 2048 and 16384, with δ_N at the unconstrained optimum's true ‖δ‖∞ ("near") and 0.25 above
it ("far"). Each seed: white input, 5 % output noise, a repeat for the instruments, VRFT with
the stability constraint; the true ‖δ(θ̂)‖∞ from the true plant (python-control).

Printed per case and bound (``calibrated``: the certificate's ``upper_bound``;
``asymptotic``: the van Heusden–Karimi–Bonvin (2011) anchor, FIR estimate plus pointwise
asymptotic band; ``estimate``: ‖δ̂‖∞ alone): coverage (share of seeds with bound ≥ true),
the median of bound − true, how many designs each certifies (bound ≤ δ_N) and how many of
those are false (true ≥ δ_N).

Run: ``python benchmarks/certificate.py`` (200 seeds a case, about an hour on two cores);
``HELIXOPT_FAST=1`` uses 40 seeds. ``--cases first_order:2048:near,...`` picks cases;
``--first-seed K --raw run.npz`` runs seeds K… and keeps every seed's values, and
``--merge a.npz b.npz --seeds S`` prints the table of such runs together (S seeds each), so
two processes can share the 200 seeds. The last line is one JSON object with all figures.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings

import numpy as np

from helixopt.datadriven.vrft_calibration import CASES, case_delta_n, coverage_table, run_case

BOUNDS = ("calibrated", "asymptotic", "estimate")


def main(argv: list[str] | None = None) -> int:
    """Run the cases, print the table, end with one JSON line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    fast = os.environ.get("HELIXOPT_FAST") == "1"
    ap.add_argument("--seeds", type=int, default=40 if fast else 200)
    ap.add_argument("--cases", default="", help="plant:N:regime,... (default: all twelve)")
    ap.add_argument("--first-seed", type=int, default=0, help="seeds first..first+seeds-1")
    ap.add_argument("--raw", default="", help="also save every seed's values to this .npz")
    ap.add_argument(
        "--merge", nargs="+", default=(), help="no run: the table of runs saved with --raw"
    )
    args = ap.parse_args(argv)
    if args.merge:
        return _merge(args.merge, args.seeds)
    cases = list(CASES)
    if args.cases:
        cases = []
        for item in args.cases.split(","):
            plant, n, regime = item.split(":")
            cases.append((plant, int(n), regime))
    warnings.simplefilter("ignore", RuntimeWarning)
    figures = []
    raw: dict[str, np.ndarray] = {}
    _head()
    for plant, n, regime in cases:
        t0 = time.perf_counter()
        result = run_case(plant, n, regime, args.seeds, first_seed=args.first_seed)
        table = coverage_table(result)
        for key in ("true", *BOUNDS):
            raw[f"{plant}:{n}:{regime}:{key}"] = result[key]
        if args.raw:
            np.savez(args.raw, **raw)
        dt = time.perf_counter() - t0
        _row(f"{plant} N={n} {regime}", table, dt)
        figures.append({"plant": plant, "n": n, "regime": regime, "seconds": dt, **table})
    _close(figures, args.seeds)
    return 0


def _head() -> None:
    head = (
        f"{'case':<34} {'δ_N':>6} {'bound':<11} {'cover':>6} {'median up−true':>15} "
        f"{'cert':>5} {'false':>5}"
    )
    print(head)
    print("-" * len(head))


def _row(name: str, table: dict, dt: float) -> None:
    for key in BOUNDS:
        r = table[key]
        med = "n/a" if r["median_excess"] is None else f"{r['median_excess']:+.4f}"
        print(
            f"{name:<34} {table['delta_n']:>6.3f} {key:<11} {r['coverage']:>6.3f} "
            f"{med:>15} {r['certified']:>5} {r['false_certificates']:>5}"
        )
        name = ""
    print(f"{'':<34} {table['designs']} designs, {table['infeasible']} infeasible, {dt:.0f} s")
    sys.stdout.flush()


def _merge(files: list[str], seeds: int) -> int:
    """The table of several ``--raw`` runs of ``seeds`` seeds each, cases in CASES order."""
    loaded = [dict(np.load(f)) for f in files]
    _head()
    figures = []
    for plant, n, regime in CASES:
        key = f"{plant}:{n}:{regime}"
        parts = [d for d in loaded if f"{key}:true" in d]
        if not parts:
            continue
        result = {k: np.concatenate([d[f"{key}:{k}"] for d in parts]) for k in ("true", *BOUNDS)}
        result["delta_n"] = case_delta_n(plant, regime)
        result["infeasible"] = seeds * len(parts) - result["true"].size
        table = coverage_table(result)
        _row(f"{plant} N={n} {regime}", table, 0.0)
        figures.append(
            {"plant": plant, "n": n, "regime": regime, "seeds": seeds * len(parts), **table}
        )
    _close(figures, seeds * len(files))
    return 0


def _close(figures: list[dict], seeds: int) -> None:
    """The summary line and the JSON line."""
    shrink = {}
    for f in figures:
        if f["n"] != 2048:
            continue
        long = next(
            (
                g
                for g in figures
                if (g["plant"], g["regime"]) == (f["plant"], f["regime"]) and g["n"] > 2048
            ),
            None,
        )
        if long is not None:
            a, b = f["calibrated"]["median_excess"], long["calibrated"]["median_excess"]
            shrink[f"{f['plant']} {f['regime']}"] = None if a is None or b is None else b < a
    cal = [f["calibrated"]["coverage"] for f in figures]
    print(
        f"calibrated: min coverage {min(cal):.3f}, false certificates "
        f"{sum(f['calibrated']['false_certificates'] for f in figures)}; median excess shrinks "
        f"with N: {shrink}"
    )
    print(json.dumps({"seeds": seeds, "cases": figures, "excess_shrinks": shrink}))


if __name__ == "__main__":
    raise SystemExit(main())
