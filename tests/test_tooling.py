"""The static checks run by the README's test command too: ruff and mypy must pass.

Each tool runs on the repository exactly as ``.ci/run`` calls it (the configuration is
``pyproject.toml``'s), in a subprocess; a finding makes the test fail with the tool's
report.  A tool that is not installed (an install without the ``test`` extra) is a skip
that says so, not a pass.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LINTED = ["src", "tests", "tools", "benchmarks"]


def _tool(name: str) -> str:
    """The tool installed beside this interpreter (the venv's), else the one on PATH."""
    here = Path(sys.executable).parent / name
    found = str(here) if here.exists() else shutil.which(name)
    if found is None:
        pytest.skip(f"{name} is not installed (pip install '.[test]' installs it)")
    return found


def _run(cmd: list[str], timeout_s: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s, check=False
    )


def test_ruff_check_finds_nothing():
    res = _run([_tool("ruff"), "check", *LINTED], timeout_s=120)
    assert res.returncode == 0, f"ruff check found:\n{res.stdout}{res.stderr}"


def test_ruff_format_would_change_nothing():
    res = _run([_tool("ruff"), "format", "--check", *LINTED], timeout_s=120)
    assert res.returncode == 0, f"ruff format would reformat:\n{res.stdout}{res.stderr}"


def test_mypy_finds_no_error(tmp_path):
    # the options are pyproject.toml's [tool.mypy]; a fresh cache (about 10 s on one core),
    # so the verdict never comes from a stale one
    res = _run(
        [_tool("mypy"), "src/cadel", "--cache-dir", str(tmp_path / "mypy-cache")],
        timeout_s=600,
    )
    assert res.returncode == 0, f"mypy found:\n{res.stdout}{res.stderr}"
