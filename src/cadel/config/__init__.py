"""Typed, validated scenario configuration loaded from TOML.

>>> from cadel.config import load_scenario
>>> load_scenario().device.supply_voltage_v
12.0
"""

from cadel.config.scenario import Scenario, default_scenario_text, load_scenario

__all__ = ["Scenario", "default_scenario_text", "load_scenario"]
