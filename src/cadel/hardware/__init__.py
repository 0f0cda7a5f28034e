"""The servos: the Protocol 2.0 bus through dynamixel-sdk, cadel's emulator, the device interface.

The names below are imported from their module on first use (PEP 562), so importing
the package stays light.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from cadel._lazy import lazy_exports

#: public name -> the module it comes from
_LAZY = {
    "DynamixelBus": "cadel.hardware.bus",
    "Emulator": "cadel.hardware.emulator",
    "EmulatorOptions": "cadel.hardware.emulator",
    "LockstepClock": "cadel.hardware.emulator",
    "spawn_emulator_process": "cadel.hardware.emulator",
    "Device": "cadel.hardware.device",
    "DeviceSetup": "cadel.hardware.device",
    "DeviceState": "cadel.hardware.device",
    "SimulatedDevice": "cadel.hardware.device",
    "PwmCommand": "cadel.hardware.device",
    "PositionCommand": "cadel.hardware.device",
    "ProfileCommand": "cadel.hardware.device",
    "StopReport": "cadel.hardware.device",
    "Calibration": "cadel.hardware.calibration",
    "calibrate_bus": "cadel.hardware.calibration",
    "SafetyLimits": "cadel.hardware.safety",
    "SafetyMonitor": "cadel.hardware.safety",
    "Violation": "cadel.hardware.safety",
    "LogWriter": "cadel.hardware.log",
    "SessionLog": "cadel.hardware.log",
    "read_log": "cadel.hardware.log",
}

__all__ = [
    "DynamixelBus",
    "Emulator",
    "EmulatorOptions",
    "LockstepClock",
    "spawn_emulator_process",
    "Device",
    "DeviceSetup",
    "DeviceState",
    "SimulatedDevice",
    "PwmCommand",
    "PositionCommand",
    "ProfileCommand",
    "StopReport",
    "Calibration",
    "calibrate_bus",
    "SafetyLimits",
    "SafetyMonitor",
    "Violation",
    "LogWriter",
    "SessionLog",
    "read_log",
]

if TYPE_CHECKING:
    from cadel.hardware.bus import DynamixelBus
    from cadel.hardware.calibration import Calibration, calibrate_bus
    from cadel.hardware.device import (
        Device,
        DeviceSetup,
        DeviceState,
        PositionCommand,
        ProfileCommand,
        PwmCommand,
        SimulatedDevice,
        StopReport,
    )
    from cadel.hardware.emulator import (
        Emulator,
        EmulatorOptions,
        LockstepClock,
        spawn_emulator_process,
    )
    from cadel.hardware.log import LogWriter, SessionLog, read_log
    from cadel.hardware.safety import SafetyLimits, SafetyMonitor, Violation


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, __all__)
