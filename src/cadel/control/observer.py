"""Velocity estimation from the quantised angle: Luenberger observer or filtered derivative.

The XL430 reports the position in 4096 steps per turn (1.53 mrad) and the speed in
0.229 rpm steps (0.024 rad/s), so state feedback works better on an estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cadel.control._linalg import as_poles
from cadel.control.statefeedback import place_poles
from cadel.errors import ConfigError, DesignError
from cadel.model.linear import LinearPlant

__all__ = ["LuenbergerObserver", "DerivativeEstimator", "luenberger_observer", "observer_poles", "derivative_estimator"]


@dataclass(frozen=True)
class LuenbergerObserver:
    """``xhat' = A xhat + B u + E d_ref + G (theta_meas - C xhat)`` on the two-state plant.

    ``u`` is the saturated command actually applied and ``d_ref`` the load torque
    predicted at the reference pose (ITMO "State observers").

    Attributes
    ----------
    A, B, E, C : ndarray
        Plant matrices (n,n), (n,1), (n,1), (1,n).
    G : ndarray, shape (n, 1)
        Observer gain.
    poles : ndarray of complex, shape (n,)
        ``eig(A - G C)`` [rad/s].
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    E: NDArray[np.float64]
    C: NDArray[np.float64]
    G: NDArray[np.float64]
    poles: NDArray[np.complex128]


def observer_poles(bandwidth_rad_s: float, order: int = 2) -> NDArray[np.complex128]:
    """Butterworth pattern of radius ``bandwidth_rad_s`` (distinct poles, damping 1/sqrt 2 for n = 2)."""
    if not (math.isfinite(bandwidth_rad_s) and bandwidth_rad_s > 0):
        raise ConfigError(f"observer bandwidth must be a finite number > 0, got {bandwidth_rad_s!r}")
    k = np.arange(order)
    ang = math.pi / 2 + (2 * k + 1) * math.pi / (2 * order)
    p = bandwidth_rad_s * np.exp(1j * ang)
    return np.where(np.abs(p.imag) < 1e-12 * bandwidth_rad_s, p.real + 0j, p)


def luenberger_observer(plant: LinearPlant, poles: NDArray[np.complex128]) -> LuenbergerObserver:
    """Observer gain by duality (``place`` on ``(A', C')``) on ``plant.reduced()``.

    Raises
    ------
    DesignError
        When ``(A, C)`` is not observable.
    """
    red = plant.reduced()
    p = as_poles(poles)
    if p.size != red.n_states:
        raise ConfigError(f"observer poles must hold {red.n_states} values, got {p.size}")
    try:
        pl = place_poles(red.A.T, red.C.T, p)
    except DesignError as err:
        raise DesignError("the plant (A, C) is not observable from the angle; no observer exists") from err
    g = pl.K.T
    return LuenbergerObserver(A=red.A, B=red.B, E=red.E, C=red.C, G=g, poles=np.linalg.eigvals(red.A - g @ red.C))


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


def derivative_estimator(cutoff_rad_s: float, order: int = 2, damping: float = 1.0 / math.sqrt(2.0)) -> DerivativeEstimator:
    """Filtered derivative of cutoff ``cutoff_rad_s`` [rad/s] (order 1 or 2)."""
    if not (math.isfinite(cutoff_rad_s) and cutoff_rad_s > 0):
        raise ConfigError(f"derivative cutoff_rad_s must be a finite number > 0, got {cutoff_rad_s!r}")
    wc = float(cutoff_rad_s)
    if order == 1:
        # x' = wc (theta - x); omega_hat = wc (theta - x)
        return DerivativeEstimator(1, wc, damping, np.array([[-wc]]), np.array([[wc]]), np.array([[-wc]]), np.array([[wc]]))
    if order == 2:
        if not (math.isfinite(damping) and damping > 0):
            raise ConfigError(f"derivative damping must be a finite number > 0, got {damping!r}")
        a = np.array([[0.0, 1.0], [-wc * wc, -2 * damping * wc]])
        b = np.array([[0.0], [wc * wc]])
        return DerivativeEstimator(2, wc, damping, a, b, np.array([[0.0, 1.0]]), np.zeros((1, 1)))
    raise ConfigError(f"derivative order must be 1 or 2, got {order!r}")
