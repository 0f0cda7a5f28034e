"""Typed, validated scenario sections (pydantic models at the configuration boundary).

The field names carry the units used in the TOML file (degrees, rpm at the edges);
:mod:`cadel.config.scenario` converts them to SI exactly once.  Every model forbids
unknown keys, so a typo is an error, not a silently ignored setting.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

#: Anatomical limits of the elbow angle alpha [deg] (alpha = anatomical flexion - 90 deg):
#: -10 deg of hyperextension to 160 deg of passive flexion.
ANATOMICAL_RANGE_DEG: tuple[float, float] = (-100.0, 70.0)

PositiveFloat = Field(gt=0, allow_inf_nan=False)


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class MotorSection(_Section):
    estimate: Literal["datasheet", "direct"] = "datasheet"
    datasheet_voltage_v: float = Field(12.0, gt=0)
    stall_torque_nm: float = Field(1.5, gt=0)
    stall_current_a: float = Field(1.4, gt=0)
    no_load_speed_rpm: float = Field(61.0, gt=0)
    rotor_inertia_kg_m2: float = Field(3.0e-8, gt=0)
    armature_inductance_h: float = Field(0.0, ge=0)
    torque_constant_nm_per_a: float = Field(1.0714285714, gt=0)
    resistance_ohm: float = Field(8.5714285714, gt=0)
    friction_nm_s_per_rad: float = Field(0.1009, ge=0)


class GearboxSection(_Section):
    ratio: float = Field(258.5, gt=0)


class DriverSection(_Section):
    gain: float = Field(1.0, gt=0)
    time_constant_s: float = Field(0.0005, ge=0)


class PulleySection(_Section):
    radius_m: float = Field(0.008, gt=0, le=0.1)
    inertia_kg_m2: float = Field(2.0e-6, ge=0)


class CableSection(_Section):
    exit_point_m: tuple[float, float] = (0.0, 0.15)
    anchor_distance_m: float = Field(0.25, gt=0, le=1.0)
    anchor_offset_m: float = Field(0.0, ge=-0.2, le=0.2)
    pretension_n: float = Field(2.0, ge=0)
    zero_elbow_angle_deg: float = 0.0


class DeviceSection(_Section):
    n_motors: int = Field(2, ge=1, le=8)
    supply_voltage_v: float = Field(12.0, ge=6.5, le=12.0)
    motor_mounting: tuple[Literal["normal", "mirrored"], ...] = ("normal", "mirrored")
    motor: MotorSection = MotorSection()
    gearbox: GearboxSection = GearboxSection()
    driver: DriverSection = DriverSection()
    pulley: PulleySection = PulleySection()
    cable: CableSection = CableSection()

    @model_validator(mode="after")
    def _mounting_per_motor(self) -> DeviceSection:
        if len(self.motor_mounting) != self.n_motors:
            raise ValueError(
                f"device.motor_mounting must list one entry per motor ({self.n_motors}), "
                f"got {len(self.motor_mounting)}"
            )
        return self


class PatientSection(_Section):
    forearm_length_m: float = Field(0.26, gt=0.1, le=0.5)
    forearm_mass_kg: float = Field(1.6, gt=0, le=5.0)
    com_distance_m: float = Field(0.15, gt=0)
    gyration_radius_m: float = Field(0.215, gt=0)
    joint_damping_nm_s_per_rad: float = Field(0.05, ge=0)
    range_of_motion_deg: tuple[float, float] = (-65.0, 65.0)
    max_speed_deg_s: float = Field(60.0, gt=0)
    max_acceleration_deg_s2: float = Field(120.0, gt=0)

    @field_validator("range_of_motion_deg")
    @classmethod
    def _rom(cls, v: tuple[float, float]) -> tuple[float, float]:
        lo, hi = v
        if not lo < hi:
            raise ValueError(f"must be [min, max] with min < max, got [{lo}, {hi}]")
        a_lo, a_hi = ANATOMICAL_RANGE_DEG
        if lo < a_lo or hi > a_hi:
            raise ValueError(
                f"must lie inside the anatomical elbow range [{a_lo:g}, {a_hi:g}] deg "
                f"(alpha = flexion - 90 deg), got [{lo}, {hi}]"
            )
        return v

    @model_validator(mode="after")
    def _com_on_forearm(self) -> PatientSection:
        if self.com_distance_m >= self.forearm_length_m + 0.1:
            raise ValueError(
                f"patient.com_distance_m must be less than the forearm and hand length "
                f"(forearm_length_m + 0.1 m = {self.forearm_length_m + 0.1:g}), "
                f"got {self.com_distance_m}"
            )
        return self


class SegmentSection(_Section):
    to_deg: float
    duration_s: float = Field(gt=0)
    pause_s: float = Field(0.0, ge=0)


class ViaPointSection(_Section):
    at_s: float = Field(ge=0)
    angle_deg: float


class TrajectorySection(_Section):
    kind: Literal["quintic", "via-points"] = "quintic"
    start_deg: float = 0.0
    repetitions: int = Field(1, ge=1, le=10000)
    segments: tuple[SegmentSection, ...] = ()
    via_points: tuple[ViaPointSection, ...] = ()
    pause_s: float = Field(0.0, ge=0)

    @model_validator(mode="after")
    def _kind_has_data(self) -> TrajectorySection:
        if self.kind == "quintic" and not self.segments:
            raise ValueError("trajectory.segments must list at least one segment for kind 'quintic'")
        if self.kind == "via-points" and len(self.via_points) < 2:
            raise ValueError(
                "trajectory.via_points must list at least two points (start and end) for kind "
                f"'via-points', got {len(self.via_points)}"
            )
        return self


class SpecsSection(_Section):
    settling_time_s: float = Field(0.15, gt=0)
    overshoot: float = Field(0.05, gt=0, lt=1)


class SimulationSection(_Section):
    controller_rate_hz: float = Field(1000.0, gt=0, le=100000)
    plant_substeps: int = Field(1, ge=1, le=1000)
    encoder_quantisation: bool = False
    velocity_quantisation: bool = False
    measurement_delay_s: float = Field(0.0, ge=0, le=1.0)
    coulomb_friction_nm: float = Field(0.0, ge=0)
    seed: int = 0
    plant_overrides: tuple[str, ...] = ()


class ScenarioModel(_Section):
    """The whole scenario file as read (edge units)."""

    device: DeviceSection = DeviceSection()
    patient: PatientSection = PatientSection()
    trajectory: TrajectorySection
    specs: SpecsSection = SpecsSection()
    controllers: tuple[dict[str, Any], ...] = ()
    simulation: SimulationSection = SimulationSection()
    session: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _cross_checks(self) -> ScenarioModel:
        cab, pat = self.device.cable, self.patient
        if cab.anchor_distance_m > pat.forearm_length_m + 1e-9:
            raise ValueError(
                f"device.cable.anchor_distance_m must not exceed patient.forearm_length_m "
                f"({pat.forearm_length_m}), got {cab.anchor_distance_m}"
            )
        names = [c.get("name") for c in self.controllers]
        dup = sorted({n for n in names if n is not None and names.count(n) > 1})
        if dup:
            raise ValueError(f"controllers must have unique names, got duplicates {dup}")
        lo, hi = pat.range_of_motion_deg
        z = cab.zero_elbow_angle_deg
        if not lo <= z <= hi:
            raise ValueError(
                f"device.cable.zero_elbow_angle_deg must lie in the patient's range of motion "
                f"[{lo}, {hi}], got {z}"
            )
        if not math.isfinite(z):
            raise ValueError("device.cable.zero_elbow_angle_deg must be finite")
        return self
