"""Fixtures for the control tests."""

from __future__ import annotations

import pytest

from cadel.model.linear import LinearPlant, motor_plant


@pytest.fixture
def plant() -> LinearPlant:
    return motor_plant(0.532, 0.0086)


@pytest.fixture
def plant3() -> LinearPlant:
    return motor_plant(0.532, 0.0086, driver_time_constant_s=0.002)
