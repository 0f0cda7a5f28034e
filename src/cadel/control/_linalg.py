"""Small shared helpers: matrix checks and frequency responses of a :class:`LinearPlant`."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cadel.errors import ConfigError
from cadel.model.linear import LinearPlant


def as_matrix(
    value: ArrayLike, name: str, shape: tuple[int, int] | None = None
) -> NDArray[np.float64]:
    """Convert ``value`` to a finite float64 2-D array, checking its shape by name."""
    try:
        arr = np.array(value, dtype=float, ndmin=2)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{name} must be a real matrix, got {value!r}") from err
    if arr.ndim != 2:
        raise ConfigError(f"{name} must be a 2-d matrix, got {arr.ndim} dimensions")
    if shape is not None and arr.shape != shape:
        raise ConfigError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def as_poles(poles: ArrayLike, name: str = "poles") -> NDArray[np.complex128]:
    """Convert a pole list to a complex 1-D array closed under conjugation."""
    try:
        p = np.atleast_1d(np.asarray(poles, dtype=complex)).ravel()
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{name} must be a list of numbers, got {poles!r}") from err
    if p.size == 0 or not np.all(np.isfinite(p)):
        raise ConfigError(f"{name} must be a non-empty list of finite numbers, got {p.tolist()}")
    for lam in p[np.abs(p.imag) > 0]:
        if np.min(np.abs(p - np.conj(lam))) > 1e-9 * max(1.0, abs(lam)):
            raise ConfigError(
                f"{name} must contain complex poles in conjugate pairs, {lam} has none"
            )
    return p


def frequency_response(plant: LinearPlant, omega_rad_s: float) -> complex:
    """``P(j w) = C (j w I - A)^{-1} B`` of the voltage-to-angle plant [rad/V]."""
    n = plant.n_states
    s = 1j * omega_rad_s
    x = np.linalg.solve(s * np.eye(n) - plant.A, plant.B[:, 0].astype(complex))
    return complex(plant.C[0] @ x)


def second_order_coefficients(plant: LinearPlant) -> tuple[float, float, float]:
    """``(b, a1, a0)`` of a two-state plant ``P(s) = b / (s^2 + a1 s + a0)`` without zeros."""
    if plant.n_states != 2:
        raise ConfigError(f"plant must have 2 states for polynomial matching, got {plant.n_states}")
    A, B, C = plant.A, plant.B[:, 0], plant.C[0]
    a1 = -float(np.trace(A))
    a0 = float(np.linalg.det(A))
    # numerator of C adj(sI - A) B: n1 s + n0
    n1 = float(C @ B)
    # adj(sI - A) = s I + adj(-A) and adj(-A) = A - tr(A) I for 2x2 matrices
    n0 = float(C @ (A - np.trace(A) * np.eye(2)) @ B)
    if abs(n1) > 1e-12 * max(1.0, abs(n0)):
        raise ConfigError("plant must have no finite zero for polynomial matching (C B != 0)")
    if n0 == 0:
        raise ConfigError(
            "plant must have a nonzero gain for polynomial matching, got C adj(A) B = 0"
        )
    return n0, a1, a0
