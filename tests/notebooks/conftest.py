"""The notebook tests' runner: a notebook executed as a script, small workload, own folder."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import jupytext
import pytest

ROOT = Path(__file__).resolve().parents[2]

#: Longest a notebook may run under ``HELIXOPT_FAST``, s.
TIMEOUT_S = 600


def _run(name: str, out: Path, **env: str) -> subprocess.CompletedProcess[str]:
    notebook = ROOT / "notebooks" / name
    assert jupytext.read(notebook).cells, f"{name} is not a jupytext notebook"
    full_env = dict(
        os.environ, HELIXOPT_FAST="1", MPLBACKEND="Agg", HELIXOPT_OUTPUT_DIR=str(out), **env
    )
    code = f"import runpy; runpy.run_path({str(notebook)!r}, run_name='__main__')"
    proc = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        env=full_env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


@pytest.fixture
def run_notebook() -> Callable[..., subprocess.CompletedProcess[str]]:
    """``run_notebook(name, out, **env)``: run ``notebooks/name`` with ``HELIXOPT_FAST=1``,
    its outputs under ``out``; fails the test with the notebook's stderr if it fails."""
    return _run
