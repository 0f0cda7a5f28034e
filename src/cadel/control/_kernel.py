"""Compiled step of :class:`~cadel.control.base.LinearController`: one implementation.

``LinearController.step`` and the simulator's compiled closed loop both call
:func:`controller_step_row`, so the controller that is simulated is the controller that
runs on the motors.  Rows are processed independently in a fixed order (a batch of N
equals N single runs bit for bit).
"""

from __future__ import annotations

import numba
import numpy as np

_NB = {"cache": True, "nogil": True, "error_model": "numpy"}


@numba.njit(**{**_NB, "inline": "always"})
def controller_step_row(
    x: np.ndarray, w: np.ndarray, Ad: np.ndarray, Bd: np.ndarray, C: np.ndarray,
    D: np.ndarray, Ld: np.ndarray, u_max: float, x_next: np.ndarray,
) -> tuple[float, float]:
    """One sample of ``v = C x + D w; u = clip(v); x+ = Ad x + Bd w + Ld (u - v)``.

    Returns ``(u, v)``: the saturated and the unsaturated command [V].  ``x_next`` may
    not alias ``x``.
    """
    nc = x.shape[0]
    nw = w.shape[0]
    v = 0.0
    for j in range(nc):
        v += C[0, j] * x[j]
    for j in range(nw):
        v += D[0, j] * w[j]
    u = v
    if u > u_max:
        u = u_max
    elif u < -u_max:
        u = -u_max
    for i in range(nc):
        acc = 0.0
        for j in range(nc):
            acc += Ad[i, j] * x[j]
        for j in range(nw):
            acc += Bd[i, j] * w[j]
        x_next[i] = acc + Ld[i, 0] * (u - v)
    return u, v


@numba.njit(**_NB)
def controller_step_rows(
    X: np.ndarray, W: np.ndarray, Ad: np.ndarray, Bd: np.ndarray, C: np.ndarray,
    D: np.ndarray, Ld: np.ndarray, u_max: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`controller_step_row` for every row: ``(X_next, u, v)``."""
    n = X.shape[0]
    Xn = np.empty_like(X)
    u = np.empty(n)
    v = np.empty(n)
    for r in range(n):
        u[r], v[r] = controller_step_row(X[r], W[r], Ad, Bd, C, D, Ld, u_max, Xn[r])
    return Xn, u, v
