"""Compare two ``metrics.json`` files of a study, key by key.

A study's metrics are a nested JSON object. Two runs of the same study on the same code and
seeds must give the same numbers, wall times aside: this is what ``helixopt compare`` checks
(for instance before and after a refactoring, or across machines).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from helixopt.core.exceptions import ConfigError

__all__ = ["IGNORED_KEYS", "compare_metrics", "flatten_metrics"]

#: Keys whose values depend on the machine, not on the study: never compared.
IGNORED_KEYS = frozenset({"wall_time_s"})


def flatten_metrics(obj: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """Yield ``(path, value)`` for every leaf of a nested JSON object.

    Parameters
    ----------
    obj : object
        A parsed JSON value.
    prefix : str, optional
        The path of ``obj`` itself (``"/steps/PID"``).

    Yields
    ------
    tuple of (str, object)
        The slash-separated path of a leaf and its value; list items appear as ``[i]``.
    """
    if isinstance(obj, dict):
        for key, value in obj.items():
            if key not in IGNORED_KEYS:
                yield from flatten_metrics(value, f"{prefix}/{key}")
    elif isinstance(obj, list):
        for i, value in enumerate(obj):
            yield from flatten_metrics(value, f"{prefix}[{i}]")
    else:
        yield prefix, obj


def _load(path: str | Path) -> dict[str, Any]:
    """The flattened metrics; a file path inside the run's own folder is written relative to
    it (``<run>/lab_workflow/…``), so two runs in two folders compare equal, whether their
    ``--out`` was absolute or relative (``helixopt-demo/lab_workflow``)."""
    p = Path(path)
    if p.is_dir():
        p = p / "metrics.json"
    try:
        flat = dict(flatten_metrics(json.loads(p.read_text())))
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such metrics file") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{p}: not valid JSON ({exc})") from None
    # the run's folder as it may be written: absolute, resolved, or (a run given a relative
    # --out, e.g. the default "helixopt-demo") relative to the folder that holds it
    roots = sorted(
        {str(p.parent), str(p.parent.resolve()), p.parent.resolve().name}, key=len, reverse=True
    )
    return {k: _relative(v, roots) for k, v in flat.items()}


def _relative(value: Any, roots: list[str]) -> Any:
    if isinstance(value, str):
        for root in roots:
            if value == root or value.startswith(root + "/"):
                return "<run>" + value[len(root) :]
    return value


def _equal(a: Any, b: Any, rtol: float) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b) and a == b
    if not (isinstance(a, int | float) and isinstance(b, int | float)):
        return a == b
    if math.isnan(a) and math.isnan(b):
        return True
    return a == b or math.isclose(a, b, rel_tol=rtol, abs_tol=0.0)


def compare_metrics(
    before: str | Path, after: str | Path, *, rtol: float = 0.0
) -> list[tuple[str, Any, Any]]:
    """List the metrics that differ between two study runs.

    Parameters
    ----------
    before, after : str or Path
        ``metrics.json`` files, or the folders that hold them.
    rtol : float, optional
        Relative tolerance for numbers (default 0: identical).

    Returns
    -------
    list of tuple of (str, object, object)
        ``(path, value before, value after)`` for each differing leaf; a leaf present in only
        one file has ``None`` on the other side. Empty when the runs agree.
    """
    if not rtol >= 0.0:
        raise ConfigError(f"rtol must be a number >= 0, got {rtol!r}")
    a, b = _load(before), _load(after)
    diffs = []
    for key in sorted(a.keys() | b.keys()):
        if key not in a or key not in b or not _equal(a[key], b[key], rtol):
            diffs.append((key, a.get(key), b.get(key)))
    return diffs
