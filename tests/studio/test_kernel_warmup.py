"""The demo's compiled kernels: compiled by group, and by the warm-up helpers on a first run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from helixopt.core.exceptions import ConfigError
from helixopt.hardware.coils import EightCoilSystem
from helixopt.solvers import allocator
from helixopt.studio import kernel_warmup


def test_compile_kernels_refuses_an_unknown_group() -> None:
    with pytest.raises(ConfigError, match=r"groups: unknown kernel group\(s\) \['fast'\]"):
        allocator.compile_kernels(("fixed", "fast"))


def test_compile_kernels_groups_compile_their_entry_points() -> None:
    k = allocator.compile_kernels(("fixed",))
    assert k.alloc_fixed.signatures and k.alloc_fixed_batch.signatures
    k = allocator.compile_kernels(("exact",))
    assert k.solve_qp.signatures and k.solve_qp_batch.signatures


def test_warmup_starts_no_helper_on_one_cpu_and_finish_loads_everything() -> None:
    assert kernel_warmup.start(1) is False
    kernel_warmup.finish()
    assert allocator.load_kernels()  # already loaded: returns at once
    # the loaded kernels give the allocation its compiled path: equal to the exact one
    system = EightCoilSystem()
    B = np.array([[0.0, 0.0, 5e-3], [20e-3, 0.0, 0.0]])
    alloc = allocator.Allocator(system)
    np.testing.assert_allclose(alloc(B), alloc.solve(B).currents, atol=1e-6)


def _nothing() -> None:
    pass


def test_warmup_helpers_run_once(monkeypatch: pytest.MonkeyPatch) -> None:
    ran: list[str] = []
    monkeypatch.setattr(kernel_warmup, "_TASKS", {"allocation": _nothing, "simulator": _nothing})
    monkeypatch.setattr(kernel_warmup, "warm_allocation_kernels", lambda: ran.append("a"))
    monkeypatch.setattr(kernel_warmup, "warm_simulator_kernels", lambda: ran.append("s"))
    monkeypatch.setattr(kernel_warmup.threading, "active_count", lambda: 1)
    monkeypatch.setattr(kernel_warmup.sys, "platform", "linux")
    assert kernel_warmup.start(2) is True
    assert len(kernel_warmup._HELPERS) == 2
    assert kernel_warmup.start(2) is True  # the command line started them: none more
    assert len(kernel_warmup._HELPERS) == 2
    kernel_warmup.finish()
    assert kernel_warmup._HELPERS == {} and ran == ["s", "a"]  # the shorter helper's first


def test_no_helper_without_a_writable_cache(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    asked: list[str] = []

    def read_only(path: object, mode: int) -> bool:
        asked.append(str(path))
        return False

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))
    monkeypatch.setattr(kernel_warmup.os, "access", read_only)
    assert kernel_warmup._cache_writable() is False
    assert asked == [str(tmp_path)]  # the nearest existing folder of NUMBA_CACHE_DIR
    monkeypatch.setattr(kernel_warmup.threading, "active_count", lambda: 1)
    monkeypatch.setattr(kernel_warmup.sys, "platform", "linux")
    assert kernel_warmup.start(2) is False and kernel_warmup._HELPERS == {}


def test_a_cache_folder_to_create_counts_as_writable(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "new" / "cache"))
    assert kernel_warmup._cache_writable() is True
