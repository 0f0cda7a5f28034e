"""The patient's forearm and hand as the load of the device.

Gravity opposes flexion (errata 4 and 5): the elbow torque of the forearm + hand is
``tau_g = m g l_c cos(alpha)`` with ``l_c`` the distance of the centre of mass from the
elbow (not the forearm length, as thesis eq. 4.1 has it), acting to lower the hand.
It reaches the motors through the cables (see :class:`cadel.model.plant.DeviceModel`),
not straight onto the pulley as eq. 4.1 assumes.

``g`` is the *local* gravity, a parameter of the load (:attr:`ForearmLoad.gravity_m_s2`,
scenario key ``device.gravity_m_s2``, default standard gravity): the forearm's weight is
the only weight in the model, so every gravity torque -- the design model here, the
plant's kernels (:mod:`cadel.model._kernels`), the emulator through the plant -- reads
this one value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cadel.errors import ConfigError
from cadel.units import EARTH_GRAVITY_RANGE_M_S2, STANDARD_GRAVITY_M_S2


@dataclass(frozen=True)
class ForearmLoad:
    """Forearm + hand rotating about the elbow in the sagittal plane.

    Parameters
    ----------
    mass_kg : float
        Mass of forearm and hand [kg], > 0.
    com_distance_m : float
        ``l_c``: distance of the centre of mass from the elbow [m], > 0.
    gyration_radius_m : float
        Radius of gyration about the elbow [m]; inertia ``m rho^2``.
    joint_damping_nm_s_per_rad : float
        Passive viscous resistance of the elbow [N*m*s/rad], >= 0.
    gravity_m_s2 : float
        Local gravity ``g`` [m/s^2], in :data:`cadel.units.EARTH_GRAVITY_RANGE_M_S2`
        (9.7 .. 9.9); default standard gravity 9.80665.
    """

    mass_kg: float
    com_distance_m: float
    gyration_radius_m: float
    joint_damping_nm_s_per_rad: float = 0.0
    gravity_m_s2: float = STANDARD_GRAVITY_M_S2

    def __post_init__(self) -> None:
        for name, v in (
            ("patient.forearm_mass_kg", self.mass_kg),
            ("patient.com_distance_m", self.com_distance_m),
            ("patient.gyration_radius_m", self.gyration_radius_m),
        ):
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be a finite number > 0, got {v!r}")
        if not (
            math.isfinite(self.joint_damping_nm_s_per_rad) and self.joint_damping_nm_s_per_rad >= 0
        ):
            raise ConfigError(
                "patient.joint_damping_nm_s_per_rad must be a finite number >= 0, "
                f"got {self.joint_damping_nm_s_per_rad!r}"
            )
        g_lo, g_hi = EARTH_GRAVITY_RANGE_M_S2
        if not (math.isfinite(self.gravity_m_s2) and g_lo <= self.gravity_m_s2 <= g_hi):
            raise ConfigError(
                f"device.gravity_m_s2 must be the local gravity on Earth, a number in "
                f"[{g_lo:g}, {g_hi:g}] m/s^2 (standard gravity {STANDARD_GRAVITY_M_S2}), "
                f"got {self.gravity_m_s2!r}"
            )

    @property
    def inertia_kg_m2(self) -> float:
        """Inertia of forearm + hand about the elbow, ``m rho^2`` [kg*m^2]."""
        return self.mass_kg * self.gyration_radius_m**2

    def gravity_torque(self, elbow_angle_rad: ArrayLike) -> NDArray[np.float64]:
        """Elbow torque of gravity [N*m], positive = opposing flexion (errata 4, 5).

        ``tau_g = m g l_c cos(alpha)`` with ``g`` the local :attr:`gravity_m_s2`: largest
        with the forearm horizontal.
        """
        a = np.asarray(elbow_angle_rad, dtype=float)
        return self.mass_kg * self.gravity_m_s2 * self.com_distance_m * np.cos(a)

    def gravity_torque_slope(self, elbow_angle_rad: ArrayLike) -> NDArray[np.float64]:
        """``d tau_g / d alpha`` [N*m/rad]."""
        a = np.asarray(elbow_angle_rad, dtype=float)
        return -self.mass_kg * self.gravity_m_s2 * self.com_distance_m * np.sin(a)

    def elbow_torque(
        self,
        elbow_angle_rad: ArrayLike,
        elbow_speed_rad_s: ArrayLike = 0.0,
        elbow_accel_rad_s2: ArrayLike = 0.0,
    ) -> NDArray[np.float64]:
        """Torque the cables must produce about the elbow for a motion [N*m].

        ``I alpha'' + b alpha' + m g l_c cos(alpha)``; positive means the cables pull
        (flexion direction).
        """
        return (
            self.inertia_kg_m2 * np.asarray(elbow_accel_rad_s2, dtype=float)
            + self.joint_damping_nm_s_per_rad * np.asarray(elbow_speed_rad_s, dtype=float)
            + self.gravity_torque(elbow_angle_rad)
        )
