"""Errors raised by cadel.

Every message is one lower-case sentence that names the thing, the value and the
expectation, e.g. ``patient.forearm_mass_kg must be > 0, got -1.0``.  The CLI shows
the sentence alone (no traceback) and exits non-zero.
"""

from __future__ import annotations


class CadelError(Exception):
    """Base class of every error cadel raises on purpose."""


class ConfigError(CadelError, ValueError):
    """A scenario or parameter value is invalid."""


class GeometryError(CadelError, ValueError):
    """A cable length or motor angle lies outside the geometry's valid range."""


class TrajectoryError(CadelError, ValueError):
    """A planned motion violates the patient's limits or is ill-formed."""


class DesignError(CadelError, ValueError):
    """A controller cannot be designed as specified (e.g. an unreachable system)."""


class SafetyStop(CadelError):
    """A safety monitor stopped the motion; ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class BusError(CadelError, OSError):
    """The servo bus failed (no answer, corrupt packet, port problem)."""


class PortLostError(BusError):
    """The serial port itself failed (adapter unplugged, I/O error): no retry can help."""
