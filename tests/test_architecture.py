"""The layered picture holds: no module imports a layer above its own, and no module is
longer than 500 lines without a reason at its top (``tools/check_layers.py``)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

TOOL = Path(__file__).resolve().parents[1] / "tools" / "check_layers.py"


def _tool():
    spec = importlib.util.spec_from_file_location("check_layers", TOOL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


def test_no_module_imports_a_layer_above_its_own():
    assert _tool().violations() == []


def test_every_long_module_says_why():
    assert _tool().long_modules() == []


def test_the_checker_sees_an_upward_import(tmp_path):
    # the check can fail: a model module importing the session layer is found
    pkg = tmp_path / "cadel"
    (pkg / "model").mkdir(parents=True)
    (pkg / "session").mkdir()
    (pkg / "model" / "bad.py").write_text("def f():\n    from cadel.session import run_session\n")
    (pkg / "session" / "__init__.py").write_text("")
    (pkg / "model" / "__init__.py").write_text("")
    found = _tool().violations(pkg)
    assert len(found) == 1 and "cadel.model.bad (model) imports cadel.session (session)" in found[0]
    (pkg / "model" / "long.py").write_text('"""A long module."""\n' + "x = 1\n" * 600)
    assert any("long.py" in line for line in _tool().long_modules(pkg))
