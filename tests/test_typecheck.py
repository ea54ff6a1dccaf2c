"""The package type-checks: ``mypy`` with the settings of pyproject.toml's ``[tool.mypy]``.

The run uses mypy's default cache (``.mypy_cache`` in the repository root): the first run
takes ~30 s, later ones ~10 s. Modules that do not type-check yet are listed in pyproject.toml
under "not yet typed: this list only shrinks".
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_package_type_checks() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "mypy"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    out = (proc.stdout + proc.stderr).strip()
    assert proc.returncode == 0, f"mypy exited {proc.returncode}:\n{out}"
    assert "Success: no issues found" in out, out
