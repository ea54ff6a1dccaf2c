"""The demo's child processes: a result comes back, an error is raised in the parent."""

from __future__ import annotations

import multiprocessing

import pytest

from helixopt.core.exceptions import ConfigError
from helixopt.studio.demo import _Child


def _add(a: int, b: int) -> int:
    return a + b


def _fail() -> None:
    raise ConfigError("card.toml: [study] n_sets must be positive")


class _Unpicklable(Exception):
    def __reduce__(self) -> tuple:
        raise TypeError("cannot pickle this error")


def _fail_unpicklably() -> None:
    raise _Unpicklable("lost in the pipe")


@pytest.fixture(params=["fork", "spawn"])
def ctx(request: pytest.FixtureRequest) -> multiprocessing.context.BaseContext:
    if request.param not in multiprocessing.get_all_start_methods():
        pytest.skip(f"no {request.param} here")
    return multiprocessing.get_context(request.param)


def test_child_returns_its_result(ctx: multiprocessing.context.BaseContext) -> None:
    child = _Child(ctx, _add, 2, 3)
    try:
        assert child.result() == 5
    finally:
        child.close()


def test_child_error_is_raised_in_the_parent(ctx: multiprocessing.context.BaseContext) -> None:
    child = _Child(ctx, _fail)
    try:
        with pytest.raises(ConfigError, match=r"n_sets must be positive"):
            child.result()
    finally:
        child.close()


def test_an_error_that_does_not_pickle_comes_back_as_its_text(
    ctx: multiprocessing.context.BaseContext,
) -> None:
    child = _Child(ctx, _fail_unpicklably)
    try:
        with pytest.raises(RuntimeError, match=r"in a demo process: .*lost in the pipe"):
            child.result()
    finally:
        child.close()
