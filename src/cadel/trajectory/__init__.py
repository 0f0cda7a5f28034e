"""Therapy-motion planning: quintic segments with pauses, via-point motions, limit checks.

>>> from cadel.config import load_scenario
>>> from cadel.trajectory import plan_trajectory
>>> plan_trajectory(load_scenario()).duration_s
50.0
"""

from cadel.trajectory.plan import (
    ElbowMotion,
    MotorReference,
    Trajectory,
    build_trajectory,
    plan_trajectory,
)
from cadel.trajectory.polynomial import Piece, quintic_coeffs, via_point_coeffs

__all__ = [
    "ElbowMotion",
    "MotorReference",
    "Piece",
    "Trajectory",
    "build_trajectory",
    "plan_trajectory",
    "quintic_coeffs",
    "via_point_coeffs",
]
