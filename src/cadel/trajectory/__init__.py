"""Therapy-motion planning: quintic segments with pauses, via-point motions, limit checks.

>>> from cadel.config import load_scenario
>>> from cadel.trajectory import plan_trajectory
>>> plan_trajectory(load_scenario()).duration_s
50.0

The names are imported from their submodule on first use (PEP 562), so importing
:mod:`cadel.trajectory.summary` or :mod:`cadel.trajectory.plan` loads only what that
module needs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from cadel._lazy import lazy_exports

#: public name -> the submodule of :mod:`cadel.trajectory` that defines it
_EXPORTS: dict[str, str] = {
    "ElbowMotion": "plan",
    "MotorReference": "plan",
    "Trajectory": "plan",
    "build_trajectory": "plan",
    "plan_trajectory": "plan",
    "Piece": "polynomial",
    "quintic_coeffs": "polynomial",
    "via_point_coeffs": "polynomial",
}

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

if TYPE_CHECKING:
    from cadel.trajectory.plan import (
        ElbowMotion,
        MotorReference,
        Trajectory,
        build_trajectory,
        plan_trajectory,
    )
    from cadel.trajectory.polynomial import Piece, quintic_coeffs, via_point_coeffs


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, __all__)
