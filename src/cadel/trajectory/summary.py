"""Summary of a planned motion: durations, peaks, cable range, torque and tension."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cadel.model.plant import DeviceModel
from cadel.trajectory.plan import MotorReference, Trajectory


@dataclass(frozen=True)
class PlanSummary:
    """Figures of merit of a planned motion (SI; ``rows`` gives display units)."""

    duration_s: float
    angle_range_rad: tuple[float, float]
    peak_speed_rad_s: float
    peak_accel_rad_s2: float
    peak_jerk_rad_s3: float
    motor_angle_range_rad: tuple[float, float]
    peak_motor_speed_rad_s: float
    cable_length_range_m: tuple[float, float]
    peak_motor_torque_nm: float
    min_tension_n: float
    min_tension_time_s: float
    peak_voltage_v: float
    supply_voltage_v: float
    no_load_speed_rad_s: float

    @property
    def feasible(self) -> bool:
        """Whether the motors can follow the plan within the supply voltage."""
        return self.peak_voltage_v <= self.supply_voltage_v

    def rows(self) -> list[tuple[str, str, str]]:
        """``(quantity, value, unit)`` rows for a table."""
        d = math.degrees
        return [
            ("duration", f"{self.duration_s:.3f}", "s"),
            (
                "elbow angle range",
                f"{d(self.angle_range_rad[0]):.2f} … {d(self.angle_range_rad[1]):.2f}",
                "deg",
            ),
            ("peak elbow speed", f"{d(self.peak_speed_rad_s):.2f}", "deg/s"),
            ("peak elbow acceleration", f"{d(self.peak_accel_rad_s2):.2f}", "deg/s²"),
            ("peak elbow jerk", f"{d(self.peak_jerk_rad_s3):.2f}", "deg/s³"),
            (
                "motor angle range",
                f"{self.motor_angle_range_rad[0]:.3f} … {self.motor_angle_range_rad[1]:.3f}",
                "rad",
            ),
            (
                "peak motor speed",
                f"{self.peak_motor_speed_rad_s:.3f} ({100 * self.peak_motor_speed_rad_s / self.no_load_speed_rad_s:.0f} % of no-load)",
                "rad/s",
            ),
            (
                "cable length range",
                f"{1000 * self.cable_length_range_m[0]:.1f} … {1000 * self.cable_length_range_m[1]:.1f}",
                "mm",
            ),
            ("peak motor torque", f"{self.peak_motor_torque_nm:.4f}", "N·m"),
            (
                "minimum cable tension",
                f"{self.min_tension_n:.2f} at t = {self.min_tension_time_s:.2f} s",
                "N",
            ),
            (
                "peak command voltage (feed-forward)",
                f"{self.peak_voltage_v:.2f} of {self.supply_voltage_v:g}",
                "V",
            ),
        ]


def summarise(
    traj: Trajectory, model: DeviceModel, dt_s: float = 1e-3
) -> tuple[PlanSummary, MotorReference]:
    """Summarise a plan on a grid of ``dt_s`` (extremes of the elbow motion are exact)."""
    n = int(round(traj.duration_s / dt_s))
    ref = traj.motor_reference(model, np.arange(n + 1) * dt_s)
    ex = traj.extremes()
    e = ref.elbow
    torque = model.required_motor_torque(e.alpha, e.dalpha, e.ddalpha)
    volt = model.required_voltage(e.alpha, e.dalpha, e.ddalpha)
    i = int(np.argmin(ref.tension))
    summary = PlanSummary(
        duration_s=traj.duration_s,
        angle_range_rad=(ex["angle"][0], ex["angle"][1]),
        peak_speed_rad_s=max(abs(ex["speed"][0]), abs(ex["speed"][1])),
        peak_accel_rad_s2=max(abs(ex["acceleration"][0]), abs(ex["acceleration"][1])),
        peak_jerk_rad_s3=max(abs(ex["jerk"][0]), abs(ex["jerk"][1])),
        motor_angle_range_rad=(float(ref.theta.min()), float(ref.theta.max())),
        peak_motor_speed_rad_s=float(np.abs(ref.dtheta).max()),
        cable_length_range_m=(float(ref.cable_length.min()), float(ref.cable_length.max())),
        peak_motor_torque_nm=float(np.abs(torque).max()),
        min_tension_n=float(ref.tension[i]),
        min_tension_time_s=float(ref.t_s[i]),
        peak_voltage_v=float(np.abs(volt).max()),
        supply_voltage_v=model.supply_voltage_v,
        no_load_speed_rad_s=model.motor.no_load_speed_rad_s(model.supply_voltage_v),
    )
    return summary, ref
