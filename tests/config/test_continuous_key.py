"""simulation.continuous_controller is a scenario key that reaches the simulator."""

from __future__ import annotations

import pytest

from cadel.config import load_scenario
from cadel.errors import ConfigError
from cadel.sim.engine import SimOptions


def test_the_key_loads_checks_and_reaches_the_simulation_options():
    assert SimOptions.from_scenario(load_scenario()).continuous_controller is False
    sc = load_scenario(overrides=["simulation.continuous_controller=true"])
    assert sc.simulation.continuous_controller is True
    assert SimOptions.from_scenario(sc).continuous_controller is True
    with pytest.raises(
        ConfigError, match=r"simulation.continuous_controller must be true or false, got 3"
    ):
        load_scenario(overrides=["simulation.continuous_controller=3"])
