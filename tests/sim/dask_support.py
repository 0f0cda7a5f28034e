"""What the Dask tests share (imported as ``sim.dask_support``: tests/ is on sys.path)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import pytest

#: A safety net for calls that should return long before it (no timing is asserted) [s].
SAFETY_NET_S = 120.0


def within(seconds: float, call: Callable[[], Any]) -> Any:
    """``call()``, failing the test if it has not returned after ``seconds``."""
    outcome: dict[str, Any] = {}

    def run() -> None:
        try:
            outcome["value"] = call()
        except BaseException as exc:  # noqa: BLE001 - re-raised in the test thread below
            outcome["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    if thread.is_alive():
        pytest.fail(f"still running after {seconds:g} s")
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"]
