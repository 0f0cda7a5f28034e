"""A lock-step clock's pace counts from when it is set (not from the clock's creation).

Found by the live view's load test: a pace set after a calibration let the session run
unpaced (125-144 periods a second instead of 100) until the emulated time had caught up
with the wall-clock time spent calibrating.
"""

from __future__ import annotations

import time

import pytest

from cadel.hardware.emulator import Emulator, LockstepClock


@pytest.mark.realtime
def test_a_pace_set_later_paces_from_then_on():
    with Emulator(ids=[1], lockstep=True) as emu:
        clock = LockstepClock(emu)
        time.sleep(0.5)  # the wall-clock time of a calibration, emulated time standing
        clock.pace = 1.0
        t0, w0 = clock.now(), time.monotonic()
        clock.sleep_until(t0 + 0.3)
        waited = time.monotonic() - w0
    # paced at real time from the setting on: 0.3 s of emulated time take 0.3 s of wall
    # time (not 0: the 0.5 s before the setting do not count); 0.05 s of slack for the
    # sleep's granularity, any excess is the machine's load (unbounded above)
    assert waited >= 0.3 - 0.05, waited


def test_a_pace_is_checked_when_set():
    from cadel.errors import ConfigError

    with Emulator(ids=[1], lockstep=True) as emu:
        clock = LockstepClock(emu)
        with pytest.raises(ConfigError, match="pace must be a finite number >= 0"):
            clock.pace = -1.0
