"""Sphinx configuration of helixopt's documentation (``sphinx-build -W -b html docs docs/_build``).

The API reference is generated from ``helixopt.__all__`` (:mod:`_apigen`), so every public name
has a page and an addition to the API needs no edit here. The notebooks in ``../notebooks``
(jupytext percent ``.py`` files) are copied into ``notebooks/`` and rendered as pages by myst-nb;
set ``HELIXOPT_DOCS_EXECUTE=1`` to execute them (with ``HELIXOPT_FAST=1``) during the build.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

import _apigen  # noqa: E402

import helixopt  # noqa: E402

project = "helixopt"
author = "the helixopt developers"
copyright = "2026, the helixopt developers"  # noqa: A001
release = helixopt.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.doctest",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_nb",
]

# -- sources -------------------------------------------------------------------------------------
# the API pages are generated anew each build, so a name removed from the API leaves no page
shutil.rmtree(HERE / "generated", ignore_errors=True)
_apigen.write_api_page(HERE / "api.rst")
_NOTEBOOKS = HERE / "notebooks"
_NOTEBOOKS.mkdir(exist_ok=True)
for _nb in sorted((ROOT / "notebooks").glob("*.py")):
    _dst = _NOTEBOOKS / _nb.name
    if not _dst.exists() or _dst.read_bytes() != _nb.read_bytes():
        shutil.copyfile(_nb, _dst)
_apigen.write_notebook_index(_NOTEBOOKS / "index.md", sorted((ROOT / "notebooks").glob("*.py")))

source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".py": "myst-nb"}
nb_custom_formats = {".py": ["jupytext.reads", {"fmt": "py:percent"}]}
exclude_patterns = ["_build", "conf.py", "_apigen.py", "**/__pycache__"]
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3

if os.environ.get("HELIXOPT_DOCS_EXECUTE") == "1":
    os.environ.setdefault("HELIXOPT_FAST", "1")
    os.environ.setdefault("MPLBACKEND", "Agg")
    os.environ.setdefault("HELIXOPT_OUTPUT_DIR", str(HERE / "_build" / "notebook_outputs"))
    nb_execution_mode = "force"
    nb_execution_timeout = 900
    nb_execution_raise_on_error = True
else:
    nb_execution_mode = "off"

# -- API pages -----------------------------------------------------------------------------------
templates_path = ["_templates"]
autosummary_generate = True
autosummary_imported_members = True
autodoc_default_options = {
    "members": True,
    "inherited-members": False,
    # scikit-learn's generated metadata-routing methods and inherited scorers
    "exclude-members": "set_fit_request,set_predict_request,set_score_request,"
    "set_transform_request,score",
}
autodoc_typehints = "none"  # numpydoc's Parameters sections carry the types
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
numpydoc_validation_checks: set[str] = set()

# -- output --------------------------------------------------------------------------------------
html_theme = "furo"
html_title = f"helixopt {release}"
html_static_path: list[str] = []
nitpicky = False
suppress_warnings = ["mystnb.unknown_mime_type"]
