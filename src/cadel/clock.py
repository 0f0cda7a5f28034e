"""Time as an object: the wall clock, a simulated clock, and the interface both share.

The session, the bus and the emulator own time; their parts never call
``time.monotonic()`` or ``time.sleep()`` themselves but a :class:`Clock` they are
given (Drake's lesson: a run is repeatable when time is a value, not a side effect).

* :class:`WallClock` -- ``time.monotonic`` and ``time.sleep``: the real motors.
* :class:`SimulatedClock` -- time advances only when the owner sleeps: a session on
  :class:`~cadel.hardware.device.SimulatedDevice` runs as fast as it computes and is
  the same on an idle machine and a busy one.
* :class:`~cadel.hardware.emulator.LockstepClock` -- the emulator's lock-step mode:
  the host's sleeps advance the emulated servos (defined with the emulator).

>>> clock = SimulatedClock()
>>> clock.sleep(0.25); clock.sleep_until(1.0); clock.now()
1.0
>>> clock.sleep_until(0.5); clock.now()   # time never runs backwards
1.0
"""

from __future__ import annotations

import math
import time
from typing import Protocol, runtime_checkable

from cadel.errors import ConfigError

__all__ = ["Clock", "WallClock", "SimulatedClock"]


@runtime_checkable
class Clock(Protocol):
    """A monotonic clock in seconds that can be slept on.

    Attributes
    ----------
    realtime : bool
        True when the clock is the wall clock (periods can stretch, a busy machine is
        visible); False for a simulated or lock-step clock (time advances only by
        :meth:`sleep` / :meth:`sleep_until` and by what the clock's owner accounts).
    """

    realtime: bool

    def now(self) -> float:
        """Current time [s] (monotonic; its origin is arbitrary)."""
        ...

    def sleep(self, duration_s: float) -> None:
        """Let ``duration_s`` pass (nothing for a value <= 0)."""
        ...

    def sleep_until(self, t_s: float) -> None:
        """Let time pass until :meth:`now` >= ``t_s`` (nothing if it already is)."""
        ...


class WallClock:
    """The wall clock: ``time.monotonic`` and ``time.sleep``."""

    realtime = True

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, duration_s: float) -> None:
        if duration_s > 0:
            time.sleep(duration_s)

    def sleep_until(self, t_s: float) -> None:
        dt = t_s - time.monotonic()
        if dt > 0:
            time.sleep(dt)

    def __repr__(self) -> str:
        return "WallClock()"


class SimulatedClock:
    """A clock that advances only when it is slept on.

    Parameters
    ----------
    start_s : float
        Initial time [s].

    Examples
    --------
    >>> c = SimulatedClock(10.0)
    >>> c.sleep(0.001); round(c.now(), 6)
    10.001
    """

    realtime = False

    def __init__(self, start_s: float = 0.0) -> None:
        if not math.isfinite(start_s):
            raise ConfigError(f"clock start_s must be a finite number, got {start_s!r}")
        self._t = float(start_s)

    def now(self) -> float:
        return self._t

    def sleep(self, duration_s: float) -> None:
        if duration_s > 0:
            self._t += float(duration_s)

    def sleep_until(self, t_s: float) -> None:
        if t_s > self._t:
            self._t = float(t_s)

    def __repr__(self) -> str:
        return f"SimulatedClock(now={self._t!r})"
