"""Every docstring example in cadel runs and prints what it says (``doctest``).

The modules are imported as installed (not from ``src/`` by path), so the examples are
checked against the package a user has.  Examples marked ``# doctest: +SKIP`` need a
pty or a long run and are covered by the tests of their module.
"""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import cadel

MODULES = sorted(
    m.name
    for m in pkgutil.walk_packages(cadel.__path__, "cadel.")
    if not m.name.endswith("__main__")
)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name: str) -> None:
    mod = importlib.import_module(name)
    res = doctest.testmod(
        mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False, report=True
    )
    assert res.failed == 0, f"{res.failed} of {res.attempted} examples failed in {name}"


def test_the_examples_are_many():
    # a guard against a walk that finds nothing (the test above would pass vacuously)
    assert len(MODULES) > 50
    found = sum(
        len(
            [
                e
                for t in doctest.DocTestFinder().find(importlib.import_module(n))
                for e in t.examples
            ]
        )
        for n in MODULES
    )
    assert found >= 20
