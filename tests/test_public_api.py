"""Every public name of helixopt resolves, and every public callable has a numpydoc docstring."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

import helixopt


@pytest.mark.parametrize("name", sorted(helixopt._EXPORTS))
def test_export_resolves_and_is_documented(name: str) -> None:
    obj = getattr(helixopt, name)
    assert obj is not None
    if callable(obj) or inspect.isclass(obj):
        doc = inspect.getdoc(obj)
        assert doc and len(doc.splitlines()[0]) > 5, f"{name} lacks a summary line"


def test_unknown_attribute_raises() -> None:
    with pytest.raises(AttributeError, match="no attribute"):
        helixopt.no_such_thing  # noqa: B018


def _modules() -> list[str]:
    return sorted(
        m.name
        for m in pkgutil.walk_packages(helixopt.__path__, "helixopt.")
        if not m.name.endswith("__main__")
    )


@pytest.mark.parametrize("module", _modules())
def test_module_docstring_and_public_functions_documented(module: str) -> None:
    mod = importlib.import_module(module)
    assert inspect.getdoc(mod), f"{module} has no module docstring"
    for name in getattr(mod, "__all__", []):
        obj = getattr(mod, name)
        if inspect.isfunction(obj) or inspect.isclass(obj):
            assert inspect.getdoc(obj), f"{module}.{name} has no docstring"


def test_excitation_error_is_exported() -> None:
    from helixopt.core.exceptions import ConfigError, ExcitationError

    assert "ExcitationError" in helixopt.__all__
    assert helixopt.ExcitationError is ExcitationError and issubclass(ExcitationError, ConfigError)
