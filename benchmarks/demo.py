"""Benchmark: ``helixopt demo`` stage by stage, side by side for several source trees or settings.

Each variant runs ``python -m helixopt demo --out DIR`` in its own process (``PYTHONPATH`` set
to the variant's source tree, ``HELIXOPT_N_JOBS`` if given), the variants taking turns when
``--repeat`` > 1 (this machine's speed drifts, so only times of one run are compared). A stage's
time runs from its progress line (``[  30.5 s] closed-loop experiment ...``) to the next one,
time-stamped as the lines arrive; the last stage ends when the process does. Prints a table
(per stage: the median of each variant, and each variant's ratio to the first) and, on its last
line, JSON. Since the demo runs the study and the lab workflow in two processes side by side,
their progress lines interleave: a stage's time is then to the next line of either part, and
only the whole run's time compares (the stages of a serial tree, e.g. one before, still add up).

Examples::

    python benchmarks/demo.py                                   # this tree, default n_jobs
    python benchmarks/demo.py --variant serial=.:1 --variant parallel=.:
    python benchmarks/demo.py --variant before=/tmp/base_src --variant after=. --repeat 2
    python benchmarks/demo.py --variant before=/tmp/base_src --variant after=. --cold
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STAGE = re.compile(r"^\[\s*([0-9.]+) s\] (.*)$")
ROOT = Path(__file__).resolve().parents[1]


def run_demo(
    src: Path, n_jobs: str | None, out: Path, *, cold: bool = False
) -> tuple[dict[str, float], float]:
    """One demo run: the seconds of each stage and the whole run's wall time.

    ``cold``: numba's cache in a new empty folder (``NUMBA_CACHE_DIR``), so that the run
    compiles every kernel, as a fresh clone's first run does.

    Each progress line is time-stamped here as it arrives (unbuffered child), so a stage runs
    from its line to the next and the last one to the process's end; ``start-up`` is the time
    before the first line (interpreter, imports).
    """
    env = dict(os.environ, PYTHONPATH=str(src), MPLBACKEND="Agg")
    if n_jobs:
        env["HELIXOPT_N_JOBS"] = n_jobs
    else:
        env.pop("HELIXOPT_N_JOBS", None)
    if cold:
        env["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="helixopt_numba_cold_")
    t0 = time.perf_counter()
    marks: list[tuple[float, str]] = [(0.0, "start-up (interpreter, imports)")]
    tail: list[str] = []
    with subprocess.Popen(
        [sys.executable, "-u", "-m", "helixopt", "demo", "--out", str(out)],
        env=env,
        cwd=tempfile.gettempdir(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    ) as proc:
        assert proc.stdout is not None
        for line in proc.stdout:
            m = STAGE.match(line.rstrip("\n"))
            if m:
                marks.append((time.perf_counter() - t0, m[2][:60]))
            tail = (tail + [line])[-40:]
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"demo failed ({src}):\n{''.join(tail)}")
    ends = [t for t, _ in marks[1:]] + [wall]
    return {name: end - t for (t, name), end in zip(marks, ends, strict=True)}, wall


def main(argv: list[str] | None = None) -> dict:
    """Run the variants and print the table and the JSON line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--variant",
        action="append",
        default=[],
        help="NAME=SRC[:N_JOBS]: a source tree (for PYTHONPATH) and HELIXOPT_N_JOBS (empty: "
        "the default); default: this tree",
    )
    ap.add_argument("--repeat", type=int, default=1, help="runs per variant, taking turns")
    ap.add_argument(
        "--warmup", type=int, default=0, help="untimed rounds first (numba caches, disk)"
    )
    ap.add_argument("--out", default=None, help="folder for the runs' outputs (default: temp)")
    ap.add_argument(
        "--cold",
        action="store_true",
        help="every run compiles numba's kernels (an empty cache each), as a first run does",
    )
    args = ap.parse_args(argv)
    variants = []
    for spec in args.variant or ["this=."]:
        name, _, rest = spec.partition("=")
        src, _, jobs = rest.partition(":")
        variants.append((name, (ROOT if src in ("", ".") else Path(src)).resolve(), jobs or None))
    base = Path(args.out or tempfile.mkdtemp(prefix="helixopt_demo_bench_"))
    runs: dict[str, list[tuple[dict[str, float], float]]] = {v[0]: [] for v in variants}
    for r in range(args.warmup + args.repeat):
        for name, src, jobs in variants:
            run = run_demo(src, jobs, base / f"{name}_{r}", cold=args.cold)
            if r < args.warmup:
                continue
            runs[name].append(run)
            print(f"{name} run {r + 1}: {runs[name][-1][1]:.1f} s", file=sys.stderr)
    names = [v[0] for v in variants]
    stage_names = list(runs[names[0]][0][0])
    table: dict[str, dict[str, float]] = {}
    for stage in [*stage_names, "whole run"]:
        row = {}
        for name in names:
            vals = [
                w if stage == "whole run" else s.get(stage, float("nan")) for s, w in runs[name]
            ]
            row[name] = statistics.median(vals)
        table[stage] = row
    width = max(len(s) for s in table)
    head = "".join(f"{n:>12}" for n in names) + "".join(
        f"{n + '/' + names[0]:>16}" for n in names[1:]
    )
    print(f"{'stage (s)':<{width}}{head}")
    for stage, row in table.items():
        cells = "".join(f"{row[n]:12.1f}" for n in names)
        ratios = "".join(f"{row[n] / row[names[0]]:16.2f}" for n in names[1:] if row[names[0]])
        print(f"{stage:<{width}}{cells}{ratios}")
    result = {"variants": {n: {"src": str(s), "n_jobs": j} for n, s, j in variants},
              "repeat": args.repeat, "cold": args.cold, "stages_s": table,
              "out": str(base)}  # fmt: skip
    print("(the study and the lab workflow run side by side: compare the whole run's time)")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
