"""Lazy public names of a package (PEP 562): imported from their module on first use.

A package's ``__init__`` lists its public names and the module each comes from, and
calls :func:`lazy_exports` once; ``import cadel.control`` then loads none of
python-control, SciPy or numba until a name that needs them is used.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping, Sequence
from importlib import import_module
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(
    package: str, exports: Mapping[str, str], public: Sequence[str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of ``package``.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    exports : mapping of str to str
        Public name -> its module, absolute (``"cadel.config.scenario"``) or relative to
        the package (``"scenario"``).
    public : sequence of str
        The package's ``__all__``.

    Examples
    --------
    >>> import cadel.control as c
    >>> c.design_lqr.__module__
    'cadel.control.statefeedback'
    """
    namespace = sys.modules[package].__dict__

    def __getattr__(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        full = module if module.startswith("cadel.") else f"{package}.{module}"
        value = getattr(import_module(full), name)
        namespace[name] = value  # the next access is a plain attribute
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(public))

    return __getattr__, __dir__
