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


class SessionSafetySection(_Section):
    """Thresholds of the safety monitors of ``cadel run`` (each stop names its reason)."""

    #: Allowed excursion of the estimated elbow angle beyond the patient's range [deg].
    range_margin_deg: float = Field(3.0, ge=0, le=20)
    #: Stop when the elbow speed exceeds this multiple of patient.max_speed_deg_s.
    speed_limit_factor: float = Field(1.5, ge=1.0, le=10.0)
    #: Largest tracking error of the elbow angle [deg].
    max_tracking_error_deg: float = Field(10.0, gt=0, le=90)
    #: Largest difference between the two motors' angles (output shaft) [deg].
    max_motor_disagreement_deg: float = Field(90.0, gt=0)
    #: Input voltage window [V] (the XL430 accepts 6.5-12 V; 12 V supply nominal).
    min_input_voltage_v: float = Field(9.5, ge=0)
    max_input_voltage_v: float = Field(13.0, gt=0)
    #: Highest servo temperature [degC] (the servo's own limit is 72 degC).
    max_temperature_c: float = Field(65.0, gt=0, le=100)
    #: Consecutive failed bus transactions that count as a communication failure.
    max_failed_transactions: int = Field(3, ge=1, le=1000)
    #: A control period longer than this multiple of the nominal period is an overrun.
    overrun_factor: float = Field(5.0, gt=1.0)

    @model_validator(mode="after")
    def _voltage_window(self) -> SessionSafetySection:
        if not self.min_input_voltage_v < self.max_input_voltage_v:
            raise ValueError(
                f"session.safety.min_input_voltage_v must be < max_input_voltage_v "
                f"({self.max_input_voltage_v}), got {self.min_input_voltage_v}"
            )
        return self


class SessionSection(_Section):
    """How ``cadel run`` drives the motors (the hardware session)."""

    mode: Literal["pwm", "position-stream", "profile"] = "pwm"
    #: Name of one of the scenario's [[controllers]]; "" = the first one.  In
    #: position-stream mode it must be a PID design (its gains go into the servos).
    controller: str = ""
    #: Host control-loop rate [Hz] (pwm and position-stream; profile mode polls at it).
    rate_hz: float = Field(100.0, gt=0, le=2000)
    #: Therapy cycles (repetitions of the planned trajectory) per session.
    cycles: int = Field(1, ge=1, le=10000)
    #: What the motors do after the session or a safety stop: "torque-off" or "hold".
    stop: Literal["torque-off", "hold"] = "torque-off"
    #: Duration of the controlled stop before torque off / hold [s].
    stop_duration_s: float = Field(0.2, ge=0, le=5)
    #: Folder of the session logs.
    log_dir: str = "cadel-out/sessions"
    #: Serial port of the servos; "" = cadel's emulator (coupled, wire timing).
    port: str = ""
    baud: int = 1_000_000
    #: Servo IDs, one per motor, in the order of device.motor_mounting.
    ids: tuple[int, ...] = (1, 2)
    #: Present Position [tick] of each servo at motor angle 0 (the elbow at
    #: device.cable.zero_elbow_angle_deg); [] = the position read at the session start.
    zero_ticks: tuple[int, ...] = ()
    #: Largest start-pose error that is homed by a slow move [deg of elbow angle];
    #: beyond it the session refuses to start.
    max_homing_deg: float = Field(30.0, ge=0, le=180)
    #: Peak elbow speed of the homing and return moves [deg/s].
    homing_speed_deg_s: float = Field(10.0, gt=0)
    #: Bus Watchdog [s] (20 ms steps, 0.02-2.54 s): the servos stop if the host falls silent.
    watchdog_s: float = Field(0.1, ge=0.02, le=2.54)
    #: PWM Limit as a fraction of full duty (also bounds every controller command).
    pwm_limit: float = Field(1.0, gt=0, le=1.0)
    safety: SessionSafetySection = SessionSafetySection()

    @field_validator("ids")
    @classmethod
    def _ids(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if not v or len(set(v)) != len(v) or any(not 0 <= i <= 252 for i in v):
            raise ValueError(f"must be distinct servo IDs 0..252, got {list(v)}")
        return v

    @field_validator("baud")
    @classmethod
    def _baud(cls, v: int) -> int:
        rates = (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000)
        if v not in rates:
            raise ValueError(f"must be an XL430 baud rate the SDK can set {list(rates)}, got {v}")
        return v


class ScenarioModel(_Section):
    """The whole scenario file as read (edge units)."""

    device: DeviceSection = DeviceSection()
    patient: PatientSection = PatientSection()
    trajectory: TrajectorySection
    specs: SpecsSection = SpecsSection()
    controllers: tuple[dict[str, Any], ...] = ()
    simulation: SimulationSection = SimulationSection()
    session: SessionSection = SessionSection()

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
        ses = self.session
        if len(ses.ids) != self.device.n_motors:
            raise ValueError(
                f"session.ids must list one servo ID per motor ({self.device.n_motors}), "
                f"got {list(ses.ids)}"
            )
        if ses.zero_ticks and len(ses.zero_ticks) != self.device.n_motors:
            raise ValueError(
                f"session.zero_ticks must be [] or list one tick per motor ({self.device.n_motors}), "
                f"got {list(ses.zero_ticks)}"
            )
        if ses.controller and ses.controller not in names:
            raise ValueError(
                f"session.controller must name one of the scenario's controllers "
                f"{[n for n in names if n]}, got {ses.controller!r}"
            )
        if not math.isfinite(z):
            raise ValueError("device.cable.zero_elbow_angle_deg must be finite")
        return self
