"""Fixtures for the hardware tests: an emulator and the real dynamixel-sdk talking to it."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from hw_helpers import BAUD, Sdk, open_sdk

from cadel.hardware.emulator import Emulator


@pytest.fixture
def emu() -> Iterator[Emulator]:
    with Emulator(ids=[1, 2], baud=BAUD) as e:
        yield e
        assert e.error is None, e.error


@pytest.fixture
def sdk(emu: Emulator) -> Iterator[Sdk]:
    s = open_sdk(emu)
    yield s
    s.port.closePort()
