"""The one typed entry point to numba's ``njit`` for cadel's kernels.

``numba.njit`` returns a ``Dispatcher``: to a type checker a decorated kernel loses its
signature (numba's own annotations cannot say what a dispatcher returns when called).
:func:`njit` is ``numba.njit`` with the decorated function's type kept, so a call of a
kernel with a wrong argument is a type error, and a kernel's result has its declared type.

It only forwards: the dispatcher numba builds is the one that runs, compiled, cached and
located exactly as with ``numba.njit`` (the cache locator of :mod:`cadel.control._kernel`
sees the decorated function itself, with its own ``__module__`` and file).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

__all__ = ["njit"]

F = TypeVar("F", bound=Callable[..., Any])


def njit(**options: Any) -> Callable[[F], F]:
    """``numba.njit(**options)`` as a decorator that keeps the function's type.

    Parameters
    ----------
    **options
        Passed unchanged to :func:`numba.njit` (``cache``, ``nogil``, ``error_model``,
        ``inline`` ...).

    Returns
    -------
    Callable[[F], F]
        A decorator: ``njit(cache=True)(f)`` is numba's dispatcher of ``f``, typed as ``f``.
    """

    def decorate(func: F) -> F:
        # the dispatcher is called like the function it compiles: the cast states it
        return cast(F, numba.njit(**options)(func))

    return decorate
