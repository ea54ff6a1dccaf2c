"""The demo's compiled kernels, compiled side by side in helper processes on a first run.

A first ``helixopt demo`` has numba compile the allocation's and the simulator's kernels
(~15 s of CPU, then cached on disk; :mod:`helixopt.core.jit`). :func:`start` forks two helper
processes that compile them into the disk cache, one group each, before the demo imports its
modules (~2 s), so that the import and the compile overlap; :func:`finish` waits for them and
loads the kernels into this process from the cache (about a second), before the demo forks the
processes of its parts. With the cache warm the helpers only load what is there.

This module imports nothing heavy, so that the command line can start the helpers first.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import threading
from pathlib import Path
from typing import Any

__all__ = [
    "finish",
    "start",
    "warm_allocation_kernels",
    "warm_simulator_kernels",
]


def warm_simulator_kernels() -> None:
    """Compile, or load from numba's disk cache, the simulator's kernels the demo runs: the
    averaged plant, the path projection and the camera's noise (a tiny run of each)."""
    import numpy as np

    from helixopt.control.paths import ReferencePath
    from helixopt.sim.plant import Plant
    from helixopt.sim.sensor_noise import rounded_gaussian_parts

    Plant("TS").apply_currents(np.zeros((4, 8)), 1e-3)
    line = ReferencePath(np.array([[0.0, 0.0], [1e-4, 0.0], [2e-4, 1e-4]]))
    line.nearest((5e-5, 1e-6))
    line.nearest((5e-5, 1e-6), hint=5e-5, window=1e-4)
    rounded_gaussian_parts(np.random.default_rng(0), 2.0, (4, 4))


def warm_allocation_kernels() -> None:
    """Compile, or load from numba's disk cache, the allocation kernels (the runtime's)."""
    from helixopt.solvers.allocator import load_kernels

    load_kernels()


def _fixed_allocation() -> None:
    from helixopt.solvers.allocator import compile_kernels

    compile_kernels(("fixed",))


def _simulator_then_exact_allocation() -> None:
    # the allocation's exact-path group shares its QP with the fixed group, which the other
    # helper caches in the first seconds: by now it is loaded, not compiled again
    from helixopt.solvers.allocator import compile_kernels

    warm_simulator_kernels()
    compile_kernels(("exact",))


#: The helpers' tasks by name: the two halves of the compile (on a first run ~8 s and ~6 s).
_TASKS: dict[str, Any] = {
    "allocation": _fixed_allocation,
    "simulator": _simulator_then_exact_allocation,
}


def _cache_writable() -> bool:
    """Whether numba can cache the kernels on disk, as far as can be told without importing it:
    ``NUMBA_CACHE_DIR`` set and writable, else the package's ``__pycache__`` folders (or the
    package folder, to create them), else the per-user cache (``~/.cache``)."""

    def writable(folder: Path) -> bool:
        while not folder.exists() and folder != folder.parent:
            folder = folder.parent  # the nearest folder that exists must let us create it
        return os.access(folder, os.W_OK)

    env = os.environ.get("NUMBA_CACHE_DIR", "").strip()
    if env:
        return writable(Path(env))
    package = Path(__file__).resolve().parents[1]
    sources = [package / "solvers" / "__pycache__", package / "sim" / "__pycache__"]
    if all(writable(folder) for folder in sources):
        return True
    return writable(Path.home() / ".cache" / "numba")


#: The helpers started by :func:`start` and not yet joined by :func:`finish`: name → process.
_HELPERS: dict[str, Any] = {}


def start(cpus: int | None = None) -> bool:
    """Fork the helper processes that compile the demo's kernels into the disk cache.

    Nothing happens when helpers already run (the command line starts them before it imports
    the demo; the demo calls this again), with fewer than two CPUs, where this process cannot
    fork safely (not Linux, or other threads running), or where numba has no writable disk
    cache (what the helpers compiled could not reach this process).

    Parameters
    ----------
    cpus : int, optional
        The CPUs the demo may use (default: those of this process, as joblib counts them).

    Returns
    -------
    bool
        Whether helpers run now (started here or before).
    """
    if _HELPERS:
        return True
    if cpus is None:
        from joblib import cpu_count

        cpus = int(cpu_count())
    if cpus < 2 or sys.platform != "linux" or threading.active_count() != 1:
        return False
    if not _cache_writable():
        return False
    sys.stdout.flush()  # a fork must not inherit unwritten output
    sys.stderr.flush()
    ctx = multiprocessing.get_context("fork")
    for name, task in _TASKS.items():
        proc = ctx.Process(target=task, name=f"helixopt-jit-{name}", daemon=True)
        proc.start()
        _HELPERS[name] = proc
    return True


def finish() -> None:
    """Wait for the helpers of :func:`start`, then load every kernel of the demo here.

    The simulator's helper ends first: its kernels load here (and numba starts up in this
    process, about a second) while the allocation's helper still compiles, then the
    allocation's. What the helpers did not leave in the cache (a helper that failed, a cache
    that cannot be written, no helpers at all) is compiled here, so the demo's kernels are
    always loaded on return.
    """
    helpers = dict(_HELPERS)
    _HELPERS.clear()
    loads = (("simulator", warm_simulator_kernels), ("allocation", warm_allocation_kernels))
    for name, load in loads:
        proc = helpers.get(name)
        if proc is not None:
            proc.join()
        load()
