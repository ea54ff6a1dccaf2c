"""Shared test configuration."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded random generator, fresh for each test."""
    return np.random.default_rng(20261212)


def _kill_when_ready(proc: subprocess.Popen, ready: Path, what: str = "the writer") -> None:
    """Wait (up to 60 s) until ``proc`` creates ``ready``, then SIGKILL it and reap it."""
    deadline = time.monotonic() + 60
    while not ready.exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert ready.exists(), f"{what} never got halfway"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)


@pytest.fixture
def kill_when_ready() -> Callable[..., None]:
    """``kill_when_ready(proc, ready, what)``: kill a writer process at its halfway mark."""
    return _kill_when_ready
