"""Two-degree-of-freedom terms: feed-forward by model inversion and gravity compensation.

Both are linear in the reference part of ``w`` (:data:`cadel.control.base.W_LAYOUT`),
so they are one row added to any controller's ``D`` matrix: switchable and
combinable with every feedback design.

Together they invert the model the simulator runs.  Per motor, with ``L_a = 0``
(thesis eqs 2.12-2.18 corrected by errata 1-3; :mod:`cadel.model.motor`) and the cable
torque ``C = R T`` the arm puts on the shaft (:meth:`DeviceModel.motor_load_torque`:
gravity *and* the arm's inertia and damping along the motion)::

    I_m theta'' + F_m theta' + C = k_t i,   R_a i = u_a - k_e theta'
    T_drv u_a' + u_a = k_drv u

so following ``theta_ref`` exactly needs ``u = (u_a + T_drv u_a')/k_drv`` with
``u_a = (R_a/k_t)(I_m theta'' + F_m theta' + C) + k_e theta'``.  The model inversion
supplies the motor's part (``I_m``, ``F_m``, back-emf), the gravity compensation
``volts_per_nm * C``: the linear plant's inertia and damping already hold the arm's
share (``I_e/(n J^2)``, ``b/(n J^2)``), which the reference load torque contains again,
so with both terms on that share is taken out of the inversion
(:attr:`LinearPlant.load_inertia_kg_m2`, :attr:`LinearPlant.load_damping_nm_s_per_rad`).

The driver's ``T_drv C'`` needs the load torque's rate, which ``w`` carries
(``dload_torque_ref``, by the chain rule in :meth:`Trajectory.motor_reference`), so the
two rows together are the exact inverse of the model along the reference, driver lag
included.  (Before ``w`` carried the rate it was linearised at the operating point,
``I_r theta''' + b_r theta'' + K_l theta'``, 1.9e-5 V off with a 0.3 m gyration radius
and 2 N*m*s/rad of joint damping.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cadel.control.base import N_W, W_INDEX
from cadel.errors import DesignError
from cadel.model.linear import LinearPlant

__all__ = ["Feedforward", "feedforward_row", "model_inversion_row", "gravity_compensation_row"]


@dataclass(frozen=True)
class Feedforward:
    """Which two-degree-of-freedom terms to add.

    Attributes
    ----------
    model_inversion : bool
        ``u_ff = P^{-1} theta_ref`` from the reference derivatives (ITMO "Tracking
        control", eq. 24: F = 1/P).
    gravity_compensation : bool
        ``u_g = volts_per_nm * (C_ref + T_drv C_ref')`` from the reference load torque
        and its rate (ITMO eq. 35, reference-based, with the driver lag).
    include_load_stiffness : bool
        Invert the load-stiffness term ``K_l theta/I`` of the linear plant too.  Leave it
        False with gravity compensation on the device: the load torque at the reference
        pose already contains it (counting it twice would double the correction).
    """

    model_inversion: bool = False
    gravity_compensation: bool = False
    include_load_stiffness: bool = True

    @property
    def enabled(self) -> bool:
        """True when any term is on."""
        return self.model_inversion or self.gravity_compensation


def _volts_per_nm(plant: LinearPlant, what: str) -> float:
    vpn = plant.volts_per_nm
    if vpn is None:
        raise DesignError(
            f"{what} needs the plant's volts_per_nm (-E[1]/B[1] of a (theta, omega) motor plant with a "
            f"load-torque input), which the plant with states {plant.state_names} does not define"
        )
    return float(vpn)


def model_inversion_row(
    plant: LinearPlant,
    *,
    include_load_stiffness: bool = True,
    load_torque_in_reference: bool = False,
) -> NDArray[np.float64]:
    """Row (N_W,) of ``D`` with ``u_ff = P^{-1}(s) theta_ref``.

    For the two-state plant ``omega' = a10 theta + a11 omega + b u + e d`` (eq. 3.34
    corrected, ``a11 = -1/T_m``, ``b = k_m/T_m``, ``a10 = -K_l/I``):
    ``u_ff = (theta_r'' - a11 theta_r' - a10 theta_r)/b = (theta_r' + T_m theta_r'')/k_m
    [- a10 theta_r/b]``.  With the driver lag ``T_drv`` (``u_drv = u/(1 + T_drv s)``):
    ``u_ff = u_drv,ff + T_drv u_drv,ff'``, which needs the jerk ``theta_r'''``.

    Parameters
    ----------
    plant : LinearPlant
        The design plant; its driver lag (``driver_time_constant_s``) is inverted too.
    include_load_stiffness : bool
        Invert ``K_l theta`` as well.
    load_torque_in_reference : bool
        The reference load torque (added by :func:`gravity_compensation_row`) is the
        whole cable torque, so the load's share of the inertia and damping
        (``plant.load_inertia_kg_m2``, ``plant.load_damping_nm_s_per_rad``) is left out
        here: ``1/b = volts_per_nm I`` and ``-a11/b = volts_per_nm I/T_m`` lose
        ``volts_per_nm I_r`` and ``volts_per_nm b_r``.

    Raises
    ------
    ConfigError
        When the plant cannot be reduced to ``(theta, omega)``.
    DesignError
        When the voltage does not drive the speed (``b = 0``).
    """
    red = plant.reduced()
    a10, a11, b = float(red.A[1, 0]), float(red.A[1, 1]), float(red.B[1, 0])
    if b == 0:
        raise DesignError(
            "the plant's two-state B[1] is 0 (the voltage does not drive the speed); it cannot be inverted"
        )
    # u_drv,ff = c_dd theta'' + c_d theta' + c_th theta
    c_dd, c_d, c_th = 1.0 / b, -a11 / b, -a10 / b
    if load_torque_in_reference:
        vpn = _volts_per_nm(plant, "model inversion with gravity compensation")
        c_dd -= vpn * plant.load_inertia_kg_m2
        c_d -= vpn * plant.load_damping_nm_s_per_rad
    if not include_load_stiffness:
        c_th = 0.0
    row = np.zeros(N_W)
    row[W_INDEX["ddtheta_ref"]] += c_dd
    row[W_INDEX["dtheta_ref"]] += c_d
    row[W_INDEX["theta_ref"]] += c_th
    td = float(plant.driver_time_constant_s or 0.0)
    if td > 0:
        # + T_drv d/dt(u_drv,ff)
        row[W_INDEX["dddtheta_ref"]] += td * c_dd
        row[W_INDEX["ddtheta_ref"]] += td * c_d
        row[W_INDEX["dtheta_ref"]] += td * c_th
    return row


def gravity_compensation_row(plant: LinearPlant) -> NDArray[np.float64]:
    """Row (N_W,) of ``D`` with ``u_g = volts_per_nm (C_ref + T_drv C_ref')`` (ITMO eq. 35).

    ``C_ref`` is the load torque along the reference (``load_torque_ref``) and
    ``C_ref'`` its rate (``dload_torque_ref``), exact: the driver lag ``T_drv`` of
    eq. 2.12 is inverted without linearising the load.

    Raises
    ------
    DesignError
        When the plant does not define ``volts_per_nm``.
    """
    vpn = _volts_per_nm(plant, "gravity compensation")
    row = np.zeros(N_W)
    row[W_INDEX["load_torque_ref"]] = vpn
    td = float(plant.driver_time_constant_s or 0.0)
    if td > 0:
        row[W_INDEX["dload_torque_ref"]] = td * vpn
    return row


def feedforward_row(plant: LinearPlant, ff: Feedforward) -> NDArray[np.float64]:
    """Sum of the enabled rows, shape (N_W,) (zeros when none is enabled).

    With both terms the inversion leaves the load's inertia and damping to the
    reference load torque (one count of each, see the module notes).
    """
    row = np.zeros(N_W)
    if ff.model_inversion:
        row += model_inversion_row(
            plant,
            include_load_stiffness=ff.include_load_stiffness,
            load_torque_in_reference=ff.gravity_compensation,
        )
    if ff.gravity_compensation:
        row += gravity_compensation_row(plant)
    return row
