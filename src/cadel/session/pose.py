"""The motor zero of a bus, established before the torque goes on (from a calibration)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from cadel.hardware.calibration import (
    Calibration,
    CalibrationError,
    calibrate_bus,
    check_calibration,
    geometry_fingerprint,
    recalibrate_hint,
)
from cadel.hardware.device import Device
from cadel.session.plan import SessionPlan

__all__ = ["establish_pose"]


@runtime_checkable
class _CalibratedBus(Protocol):
    """A device whose motor zero comes from a calibration (a servo bus)."""

    def apply_calibration(
        self, zero_ticks_at_calibration_frame: tuple[int, ...]
    ) -> tuple[int, ...]: ...

    def read_tokens(self) -> tuple[int, ...]: ...

    def homing_offsets(self) -> tuple[int, ...]: ...


def establish_pose(
    plan: SessionPlan, dev: Device, emulator: Any, calibration: Calibration | None
) -> tuple[str, Calibration | None, Path | None]:
    """Establish the motor zero of a bus before the torque goes on.

    Returns ``(how, calibration, file to write re-basings to)``.  A device other than a
    bus (the simulated plant) knows its pose by construction.
    """
    if not isinstance(dev, _CalibratedBus):
        return "the simulated plant's own state", None, None
    ses = plan.scenario.session
    fp = geometry_fingerprint(plan.scenario)
    if emulator is not None and calibration is None:
        # cadel's own emulator starts with the forearm at the zero pose by construction
        cal = calibrate_bus(
            dev,
            plan.scenario,
            plan.model,
            plan.model.geometry.zero_elbow_angle_rad,
            note="in-process emulator, calibrated at its start pose",
        )
        dev.apply_calibration(cal.zero_ticks)
        return "in-process emulator (the emulated arm starts at the zero pose)", cal, None
    cal_path: Path | None = None
    if calibration is None:
        cal_path = Path(ses.calibration_file)
        hint = recalibrate_hint(plan.scenario.source)
        try:
            calibration = Calibration.load(cal_path)
        except CalibrationError as err:
            raise CalibrationError(
                f"{err}: a session cannot start from a pose it cannot establish (the servos "
                f"know their shaft only within one turn); {hint}"
            ) from None
    else:
        hint = recalibrate_hint(plan.scenario.source)
    check_calibration(
        calibration,
        ids=tuple(plan.setup.ids),
        mount_signs=tuple(plan.setup.mount_signs),
        fingerprint=fp,
        tokens_read=dev.read_tokens(),
        homing_offsets_read=dev.homing_offsets(),
        path=cal_path or "given",
        hint=hint,
    )
    zero = dev.apply_calibration(calibration.zero_ticks)
    if zero != calibration.zero_ticks:
        calibration = calibration.with_zero_ticks(zero)
        if cal_path is not None:
            calibration.save(cal_path)  # the frame re-based by open(), for the next session
    when = calibration.created_utc
    return f"calibration {cal_path or '(given)'} of {when}", calibration, cal_path
