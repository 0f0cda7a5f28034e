"""Velocity estimation from the quantised angle: Luenberger observer or filtered derivative.

The XL430 reports the position in 4096 steps per turn (1.53 mrad) and the speed in
0.229 rpm steps (0.024 rad/s), so state feedback works better on an estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cadel.control._linalg import as_poles
from cadel.control.base import N_W, W_INDEX
from cadel.control.statefeedback import place_poles
from cadel.errors import ConfigError, DesignError
from cadel.model.linear import LinearPlant

__all__ = [
    "LuenbergerObserver",
    "DerivativeEstimator",
    "luenberger_observer",
    "observer_poles",
    "derivative_estimator",
]


@dataclass(frozen=True)
class LuenbergerObserver:
    """``xhat' = A xhat + B u + E d_ref + G (theta_meas - C xhat)`` on the plant it was designed for.

    ``u`` is the saturated command actually applied and ``d_ref`` the part of the
    reference load torque that the model's ``A`` does not already hold
    (:meth:`disturbance_row`; ITMO "State observers").

    Attributes
    ----------
    A, B, E, C : ndarray
        The plant's matrices, exactly as given: (n,n), (n,1), (n,1), (1,n).
    G : ndarray, shape (n, 1)
        Observer gain.
    poles : ndarray of complex, shape (n,)
        ``eig(A - G C)`` [rad/s].
    state_names : tuple of str
        The plant's state names (the estimate's order).
    load_inertia_kg_m2, load_damping_nm_s_per_rad, load_stiffness_nm_per_rad : float
        The arm's share the plant's ``A`` already holds (:class:`LinearPlant`: reflected
        inertia ``I_r`` [kg*m^2], damping ``b_r`` [N*m*s/rad], gravity slope ``K_l``
        [N*m/rad]); 0 for a plant without a load.
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    E: NDArray[np.float64]
    C: NDArray[np.float64]
    G: NDArray[np.float64]
    poles: NDArray[np.complex128]
    state_names: tuple[str, ...] = ()
    load_inertia_kg_m2: float = 0.0
    load_damping_nm_s_per_rad: float = 0.0
    load_stiffness_nm_per_rad: float = 0.0

    def disturbance_row(self) -> NDArray[np.float64]:
        """Row (N_W,) of ``w`` giving the observer's disturbance input ``d_ref``.

        The linear model (:meth:`DeviceModel.linearise`) is, per motor,
        ``(I_m + I_r) theta'' + (F_m + b_r) theta' + K_l theta + d = k_t i``, while the
        device obeys ``I_m theta'' + F_m theta' + C = k_t i`` with ``C`` the whole
        cable torque (``load_torque_ref`` along the reference).  The model is exact
        along the reference for ``d = C - I_r theta_r'' - b_r theta_r' - K_l theta_r``:
        the constant gravity load at the operating pose (``C - K_l theta`` there) is in
        ``d``, the arm's inertia, damping and gravity slope are in ``A`` and must not be
        fed again through ``E``.
        """
        row = np.zeros(N_W)
        row[W_INDEX["load_torque_ref"]] = 1.0
        row[W_INDEX["ddtheta_ref"]] = -self.load_inertia_kg_m2
        row[W_INDEX["dtheta_ref"]] = -self.load_damping_nm_s_per_rad
        row[W_INDEX["theta_ref"]] = -self.load_stiffness_nm_per_rad
        return row


def observer_poles(bandwidth_rad_s: float, order: int = 2) -> NDArray[np.complex128]:
    """Butterworth pattern of radius ``bandwidth_rad_s`` (distinct poles, damping 1/sqrt 2 for n = 2).

    Parameters
    ----------
    bandwidth_rad_s : float
        Radius of the pattern [rad/s], > 0.
    order : int
        Number of poles, >= 1 (the observed plant's order).

    Returns
    -------
    ndarray of complex, shape (order,)
    """
    if not (math.isfinite(bandwidth_rad_s) and bandwidth_rad_s > 0):
        raise ConfigError(
            f"observer bandwidth must be a finite number > 0, got {bandwidth_rad_s!r}"
        )
    if not (isinstance(order, int) and not isinstance(order, bool) and order >= 1):
        raise ConfigError(f"observer order must be an integer >= 1, got {order!r}")
    k = np.arange(order)
    ang = math.pi / 2 + (2 * k + 1) * math.pi / (2 * order)
    p = bandwidth_rad_s * np.exp(1j * ang)
    return np.where(np.abs(p.imag) < 1e-12 * bandwidth_rad_s, p.real + 0j, p)


def luenberger_observer(plant: LinearPlant, poles: ArrayLike) -> LuenbergerObserver:
    """Observer gain for the plant's own ``(A, C)``, any order, by duality.

    ``eig(A - G C) = eig(A' - C' G')``, so ``G' = place(A', C', poles)``
    (:func:`cadel.control.statefeedback.place_poles`: Ackermann cross-checked with
    python-control's ``place``).  The plant is used as given: pass ``plant.reduced()``
    for an observer of the two-state design model, the full plant to estimate the
    driver state as well.

    Parameters
    ----------
    plant : LinearPlant
        Any ``(A, B, E, C)``, ``n`` states.
    poles : array_like, shape (n,)
        Observer poles [rad/s] (conjugate pairs).

    Raises
    ------
    ConfigError
        When the number of poles is not ``n``.
    DesignError
        When ``(A, C)`` is not observable.
    """
    p = as_poles(poles, "observer poles")
    n = plant.n_states
    if p.size != n:
        raise ConfigError(
            f"observer poles must hold {n} values (one per state of {plant.state_names}), got {p.size}"
        )
    try:
        pl = place_poles(plant.A.T, plant.C.T, p)
    except DesignError as err:
        raise DesignError(
            f"the plant with states {plant.state_names} is not observable from its output C = "
            f"{plant.C.tolist()}; no observer exists"
        ) from err
    g = pl.K.T
    return LuenbergerObserver(
        A=plant.A,
        B=plant.B,
        E=plant.E,
        C=plant.C,
        G=g,
        poles=np.linalg.eigvals(plant.A - g @ plant.C).astype(np.complex128),
        state_names=plant.state_names,
        load_inertia_kg_m2=float(plant.load_inertia_kg_m2),
        load_damping_nm_s_per_rad=float(plant.load_damping_nm_s_per_rad),
        load_stiffness_nm_per_rad=float(plant.load_stiffness_nm_per_rad or 0.0),
    )


@dataclass(frozen=True)
class DerivativeEstimator:
    """``omega_hat = s F(s) theta_meas``: first order ``1/(tau s + 1)`` or eq. 3.9's second order.

    State-space: ``x' = A x + B theta_meas``, ``omega_hat = C x + D theta_meas``.

    Attributes
    ----------
    order : int
        1 or 2.
    cutoff_rad_s : float
    damping : float
        Second-order damping (ignored for order 1).
    A, B, C, D : ndarray
    """

    order: int
    cutoff_rad_s: float
    damping: float
    A: NDArray[np.float64]
    B: NDArray[np.float64]
    C: NDArray[np.float64]
    D: NDArray[np.float64]


def derivative_estimator(
    cutoff_rad_s: float, order: int = 2, damping: float = 1.0 / math.sqrt(2.0)
) -> DerivativeEstimator:
    """Filtered derivative of cutoff ``cutoff_rad_s`` [rad/s] (order 1 or 2)."""
    if not (math.isfinite(cutoff_rad_s) and cutoff_rad_s > 0):
        raise ConfigError(
            f"derivative cutoff_rad_s must be a finite number > 0, got {cutoff_rad_s!r}"
        )
    wc = float(cutoff_rad_s)
    if order == 1:
        # x' = wc (theta - x); omega_hat = wc (theta - x)
        return DerivativeEstimator(
            1, wc, damping, np.array([[-wc]]), np.array([[wc]]), np.array([[-wc]]), np.array([[wc]])
        )
    if order == 2:
        if not (math.isfinite(damping) and damping > 0):
            raise ConfigError(f"derivative damping must be a finite number > 0, got {damping!r}")
        a = np.array([[0.0, 1.0], [-wc * wc, -2 * damping * wc]])
        b = np.array([[0.0], [wc * wc]])
        return DerivativeEstimator(2, wc, damping, a, b, np.array([[0.0, 1.0]]), np.zeros((1, 1)))
    raise ConfigError(f"derivative order must be 1 or 2, got {order!r}")
