"""Shared fixtures."""

from __future__ import annotations

import pytest

from cadel.config import load_scenario
from cadel.model import DeviceModel


@pytest.fixture(scope="session")
def scenario():
    return load_scenario()


@pytest.fixture(scope="session")
def model(scenario):
    return DeviceModel.from_scenario(scenario)
