"""Two-degree-of-freedom terms: feed-forward by model inversion and gravity compensation.

Both are linear in the reference part of ``w`` (:data:`cadel.control.base.W_LAYOUT`),
so they are one row added to any controller's ``D`` matrix: switchable and
combinable with every feedback design.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cadel.control.base import N_W, W_INDEX
from cadel.errors import ConfigError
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
        ``u_g = volts_per_nm * load_torque_ref`` (ITMO eq. 35, reference-based).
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


def model_inversion_row(plant: LinearPlant, *, include_load_stiffness: bool = True) -> NDArray[np.float64]:
    """Row (7,) of ``D`` with ``u_ff = P^{-1}(s) theta_ref``.

    For the two-state plant ``omega' = a10 theta + a11 omega + b u`` (eq. 3.34 corrected,
    ``a11 = -1/T_m``, ``b = k_m/T_m``, ``a10 = -K_l/I``):
    ``u_ff = (theta_r'' - a11 theta_r' - a10 theta_r)/b = (theta_r' + T_m theta_r'')/k_m
    [- a10 theta_r/b]``.  With the driver lag ``T_drv`` (``u_drv = u/(1 + T_drv s)``):
    ``u_ff = u_drv,ff + T_drv u_drv,ff'``, which needs the jerk ``theta_r'''``.
    """
    red = plant.reduced()
    a10, a11, b = red.A[1, 0], red.A[1, 1], red.B[1, 0]
    if b == 0:
        raise ConfigError("plant B[1] must be nonzero to invert the model")
    row = np.zeros(N_W)
    # u_drv,ff = (dd - a11 d - a10 th)/b
    row[W_INDEX["ddtheta_ref"]] += 1.0 / b
    row[W_INDEX["dtheta_ref"]] += -a11 / b
    if include_load_stiffness:
        row[W_INDEX["theta_ref"]] += -a10 / b
    td = plant.driver_time_constant_s
    if td > 0:
        # + T_drv d/dt(u_drv,ff) = T_drv (ddd - a11 dd - a10 d)/b
        row[W_INDEX["dddtheta_ref"]] += td / b
        row[W_INDEX["ddtheta_ref"]] += -td * a11 / b
        if include_load_stiffness:
            row[W_INDEX["dtheta_ref"]] += -td * a10 / b
    return row


def gravity_compensation_row(plant: LinearPlant) -> NDArray[np.float64]:
    """Row (7,) of ``D`` with ``u_g = volts_per_nm * load_torque_ref`` (ITMO eq. 35)."""
    row = np.zeros(N_W)
    row[W_INDEX["load_torque_ref"]] = plant.volts_per_nm
    return row


def feedforward_row(plant: LinearPlant, ff: Feedforward) -> NDArray[np.float64]:
    """Sum of the enabled rows, shape (7,) (zeros when none is enabled)."""
    row = np.zeros(N_W)
    if ff.model_inversion:
        row += model_inversion_row(plant, include_load_stiffness=ff.include_load_stiffness)
    if ff.gravity_compensation:
        row += gravity_compensation_row(plant)
    return row
