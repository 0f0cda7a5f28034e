"""What a session reports: live progress and how it ended."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cadel.hardware.calibration import Calibration
from cadel.hardware.device import DeviceInfo, StopReport
from cadel.hardware.safety import Violation

__all__ = ["SessionProgress", "SessionResult"]


@dataclass(frozen=True)
class SessionProgress:
    """A live snapshot for the terminal (sent about 4 times a second)."""

    phase: str
    cycle: int
    cycles: int
    t_s: float
    duration_s: float
    tracking_error_deg: float
    voltage_v: float
    loop_rate_hz: float


@dataclass(frozen=True)
class SessionResult:
    """How a session ended.

    Attributes
    ----------
    log_path : Path
    reason : str
        ``"completed"`` or the stop reason.
    violation : Violation or None
        The safety monitor that stopped it.
    interrupted : bool
        Stopped by Ctrl-C or a stop request.
    periods : int
        Control periods run.
    stop : StopReport
    info : DeviceInfo
    summary : dict
        Loop statistics and the largest errors (also the log's ``end`` event).
    signal : str or None
        The signal (SIGTERM, SIGHUP, SIGINT) that stopped it, if any.
    calibration : Calibration or None
        The calibration in the servos' frame at the end (a bus): a calibration given to
        :func:`run_session` is stale afterwards (the torque changes re-based the frame).
    """

    log_path: Path
    reason: str
    violation: Violation | None
    interrupted: bool
    periods: int
    stop: StopReport
    info: DeviceInfo
    summary: dict[str, Any] = field(default_factory=dict)
    signal: str | None = None
    calibration: Calibration | None = None

    @property
    def completed(self) -> bool:
        return self.reason == "completed"
