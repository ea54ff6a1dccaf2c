"""Compile a small hot loop with numba on its first call, so importing helixopt stays light."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

__all__ = ["compiled_on_first_use"]


def compiled_on_first_use(
    fn: Callable[..., Any], **options: Any
) -> Callable[[], Callable[..., Any]]:
    """A getter for ``fn`` compiled by numba (nopython, cached on disk, no GIL).

    numba is imported, and ``fn`` compiled, the first time the getter is called; later calls
    return the same compiled function. ``fn`` itself stays plain Python (tests and readers can
    run it as written).

    Parameters
    ----------
    fn : callable
        A function numba's nopython mode can compile.
    **options
        Further ``numba.njit`` options (e.g. ``error_model="numpy"``: IEEE division, no
        ``ZeroDivisionError``).

    Returns
    -------
    callable
        ``getter()`` → the compiled ``fn``.
    """

    @functools.cache
    def getter() -> Callable[..., Any]:
        from numba import njit

        return njit(cache=True, nogil=True, **options)(fn)

    return getter
