"""Shared fixtures."""

from __future__ import annotations

import pytest

from cadel.config import load_scenario
from cadel.model import DeviceModel


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The real-time tests run one after the other on one worker (``--dist loadgroup``):
    their tolerances are stated for a loaded machine, not for two of them side by side."""
    for item in items:
        if item.get_closest_marker("realtime") is not None:
            item.add_marker(pytest.mark.xdist_group("realtime"))


@pytest.fixture(scope="session")
def scenario():
    return load_scenario()


@pytest.fixture(scope="session")
def model(scenario):
    return DeviceModel.from_scenario(scenario)
