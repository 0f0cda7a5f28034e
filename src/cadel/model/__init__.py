"""The physical model of the device: one implementation used by design, simulation and emulation.

>>> from cadel.model import default_device_model
>>> model = default_device_model()
>>> round(model.motor.torque_constant_nm_per_a, 3)
1.071
"""

from __future__ import annotations

from cadel.model.geometry import CableGeometry
from cadel.model.linear import LinearPlant, motor_plant
from cadel.model.load import ForearmLoad
from cadel.model.motor import (
    DriverParams,
    MotorParams,
    coulomb_friction_torque,
    present_load_fraction,
)
from cadel.model.plant import DeviceModel, NonlinearPlant, PlantOutputs


def default_device_model() -> DeviceModel:
    """The device model of the built-in default scenario."""
    from cadel.config import load_scenario

    return DeviceModel.from_scenario(load_scenario())


__all__ = [
    "CableGeometry",
    "DeviceModel",
    "DriverParams",
    "ForearmLoad",
    "LinearPlant",
    "MotorParams",
    "NonlinearPlant",
    "PlantOutputs",
    "coulomb_friction_torque",
    "default_device_model",
    "motor_plant",
    "present_load_fraction",
]
