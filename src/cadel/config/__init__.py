"""Typed, validated scenario configuration loaded from TOML.

>>> from cadel.config import load_scenario
>>> load_scenario().device.supply_voltage_v
12.0

The names are imported from :mod:`cadel.config.scenario` on first use (PEP 562): a
command that never reads a scenario (``cadel --version``) does not load pydantic.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

#: public name -> the submodule of :mod:`cadel.config` that defines it
_EXPORTS: dict[str, str] = {
    "Scenario": "scenario",
    "default_scenario_text": "scenario",
    "load_scenario": "scenario",
    "ControllerSpec": "controllers",
    "ControllerSpecBase": "controllers",
    "parse_controller_spec": "controllers",
}

__all__ = [
    "Scenario",
    "default_scenario_text",
    "load_scenario",
    "ControllerSpec",
    "ControllerSpecBase",
    "parse_controller_spec",
]

if TYPE_CHECKING:
    from cadel.config.controllers import ControllerSpec, ControllerSpecBase, parse_controller_spec
    from cadel.config.scenario import Scenario, default_scenario_text, load_scenario


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'cadel.config' has no attribute {name!r}")
    value = getattr(import_module(f"cadel.config.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
