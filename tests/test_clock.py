"""cadel.clock: the wall clock and the simulated clock behind one interface."""

from __future__ import annotations

import math
import time

import pytest

from cadel.clock import Clock, SimulatedClock, WallClock
from cadel.errors import ConfigError


def test_both_clocks_are_clocks():
    assert isinstance(WallClock(), Clock) and isinstance(SimulatedClock(), Clock)
    assert WallClock.realtime and not SimulatedClock.realtime


def test_simulated_time_advances_only_when_slept_on(monkeypatch):
    def no_sleep(_s: float) -> None:
        raise AssertionError("a simulated clock must not sleep on the wall clock")

    monkeypatch.setattr(time, "sleep", no_sleep)
    c = SimulatedClock(2.0)
    assert c.now() == 2.0
    c.sleep(0.5)
    c.sleep(-1.0)  # nothing
    assert c.now() == 2.5
    c.sleep_until(3.0)
    c.sleep_until(1.0)  # never backwards
    assert c.now() == 3.0
    for _ in range(1000):  # a 1 kHz loop for one second: the sum of its periods
        c.sleep(0.001)
    assert c.now() == pytest.approx(4.0, abs=1e-12)
    with pytest.raises(ConfigError, match="start_s must be a finite number"):
        SimulatedClock(math.nan)


def test_the_wall_clock_sleeps_at_least_as_long_as_asked():
    c = WallClock()
    t0 = c.now()
    c.sleep_until(t0 + 0.02)
    assert c.now() - t0 >= 0.02
    t1 = c.now()
    c.sleep(0.0)
    c.sleep_until(t1 - 1.0)  # in the past: returns at once
    assert c.now() - t1 < 0.5
