"""Closed-loop pole sets: explicit, from the specification, and standard polynomials (ITMO "Modal control")."""

from __future__ import annotations

import math

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from cadel.control._linalg import as_poles
from cadel.control.specs import SecondOrderSpec
from cadel.errors import ConfigError

__all__ = [
    "THESIS_EIGENVALUES",
    "STANDARD_POLYNOMIALS",
    "explicit_poles",
    "poles_from_specs",
    "standard_polynomial_poles",
]

#: The eigenvalues of the thesis's servo (chapter 4.2.2) [rad/s]; errata 16: their
#: dominant pair gives t_s ~= 7 s, not 0.15 s.
THESIS_EIGENVALUES: NDArray[np.complex128] = np.array(
    [-10000.0, -5.301, -0.3870 + 0.8392j, -0.3870 - 0.8392j, -0.7888], dtype=complex
)

STANDARD_POLYNOMIALS = ("binomial", "butterworth", "bessel")


def explicit_poles(poles: ArrayLike, order: int | None = None) -> NDArray[np.complex128]:
    """Validate an explicit pole list (conjugate pairs, strictly stable, ``order`` values)."""
    p = as_poles(poles)
    if order is not None and p.size != order:
        raise ConfigError(f"poles must hold {order} values, got {p.size}")
    if np.any(p.real >= 0):
        raise ConfigError(f"poles must all have negative real part, got {p.tolist()}")
    return p


def poles_from_specs(
    spec: SecondOrderSpec,
    order: int,
    *,
    real_pole_factor: float = 3.0,
    real_pole_spread: float = 0.2,
) -> NDArray[np.complex128]:
    """Dominant pair of eq. 3.56 plus ``order - 2`` faster real poles.

    The real poles sit at ``-real_pole_factor * delta * w_n * (1 + k * real_pole_spread)``
    for ``k = 0, 1, ...``.  The default spread (0.2) keeps them distinct so that
    ``place`` can cross-check Ackermann; 0 gives a repeated pole (Ackermann only).

    Parameters
    ----------
    spec : SecondOrderSpec
    order : int
        Number of poles (q + n for the servo), >= 2.
    real_pole_factor : float
        Multiple of ``delta w_n`` for the first real pole, > 0 (default 3).
    real_pole_spread : float
        Relative spacing of the real poles, >= 0.

    Returns
    -------
    ndarray of complex, shape (order,) [rad/s]
    """
    if order < 2:
        raise ConfigError(f"order must be >= 2, got {order}")
    if not (math.isfinite(real_pole_factor) and real_pole_factor > 0):
        raise ConfigError(f"real_pole_factor must be a finite number > 0, got {real_pole_factor!r}")
    if not (math.isfinite(real_pole_spread) and real_pole_spread >= 0):
        raise ConfigError(
            f"real_pole_spread must be a finite number >= 0, got {real_pole_spread!r}"
        )
    base = real_pole_factor * spec.decay_rate_rad_s
    real = [-base * (1.0 + k * real_pole_spread) + 0j for k in range(order - 2)]
    return np.concatenate([spec.dominant_poles, np.array(real, dtype=complex)])


def standard_polynomial_poles(
    kind: str, order: int, frequency_rad_s: float
) -> NDArray[np.complex128]:
    """Roots of a standard polynomial of degree ``order`` scaled by ``frequency_rad_s``.

    ``"binomial"`` (Newton): ``(s + w_0)^order``, a repeated root (``place`` refuses it;
    Ackermann handles it).  ``"butterworth"``: roots on the circle of radius ``w_0``.
    ``"bessel"``: scipy's Bessel prototype normalised so that ``|H(j w_0)| = 1/sqrt 2``
    (``norm="mag"``), the same -3 dB scaling as Butterworth.

    Returns
    -------
    ndarray of complex, shape (order,) [rad/s]
    """
    if kind not in STANDARD_POLYNOMIALS:
        raise ConfigError(f"polynomial must be one of {STANDARD_POLYNOMIALS}, got {kind!r}")
    if not (isinstance(order, int) and order >= 1):
        raise ConfigError(f"order must be an integer >= 1, got {order!r}")
    if not (math.isfinite(frequency_rad_s) and frequency_rad_s > 0):
        raise ConfigError(
            f"characteristic_frequency_rad_s must be a finite number > 0, got {frequency_rad_s!r}"
        )
    w = float(frequency_rad_s)
    if kind == "binomial":
        return np.full(order, -w, dtype=complex)
    if kind == "butterworth":
        _, p, _ = scipy.signal.buttap(order)
    else:
        _, p, _ = scipy.signal.besselap(order, norm="mag")
    p = np.asarray(p, dtype=complex) * w
    # exact conjugate symmetry
    p = np.where(np.abs(p.imag) < 1e-12 * w, p.real + 0j, p)
    return p
