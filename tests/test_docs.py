"""The documentation site lists every public name and every notebook (the build runs in CI)."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import helixopt

ROOT = Path(__file__).resolve().parents[1]


def _apigen():
    spec = importlib.util.spec_from_file_location("_apigen", ROOT / "docs" / "_apigen.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_public_name_is_in_the_api_index_once() -> None:
    page = _apigen().api_page()
    listed = re.findall(r"^   (\w+)$", page, re.M)
    public = [n for n in helixopt.__all__ if n != "__version__"]
    assert sorted(listed) == sorted(public)
    assert "Other" not in page.splitlines()  # every name's module belongs to a section


def test_every_notebook_is_a_page() -> None:
    notebooks = sorted((ROOT / "notebooks").glob("*.py"))
    assert notebooks
    index = _apigen().notebook_index(notebooks)
    toctree = index.split("```{toctree}")[1]
    assert [line for line in toctree.splitlines()[3:] if line and line != "```"] == [
        p.stem for p in notebooks
    ]
    for nb in notebooks:  # myst-nb reads them through jupytext: each needs its header
        assert nb.read_text(encoding="utf-8").startswith("# ---\n# jupyter:"), nb.name


def test_the_user_guide_pages_are_in_its_toctree() -> None:
    guide = ROOT / "docs" / "guide"
    toc = (guide / "index.md").read_text(encoding="utf-8")
    for page in guide.glob("*.md"):
        if page.name != "index.md":
            assert f"\n{page.stem}\n" in toc, page.name
