"""Compiled step of :class:`~cadel.control.base.LinearController`: one implementation.

``LinearController.step`` and the simulator's compiled closed loop both call
:func:`controller_step_lanes`, so the controller that is simulated is the controller
that runs on the motors.  Like the plant kernels (:mod:`cadel.model._kernels`) it works
on *lanes*: ``X[i, r]`` is state ``i`` of row ``r``, every operation a loop over the
rows (or, for one or two rows, one loop over the rows with the products inside), each
row through the same IEEE operations in the same order whatever the batch (a batch
of N equals N single runs bit for bit).
"""

from __future__ import annotations

import numba
import numpy as np

from cadel.model._kernels import FUSED_MAX_ROWS

_NB = {"cache": True, "nogil": True, "error_model": "numpy"}


@numba.njit(**{**_NB, "inline": "always"})
def controller_output_lanes(
    X: np.ndarray, W: np.ndarray, C: np.ndarray, D: np.ndarray, u_max: float,
    Uo: np.ndarray, Vo: np.ndarray,
) -> None:
    """``v = C x + D w`` and ``u = clip(v, -u_max, u_max)`` of every row into ``Vo``, ``Uo``.

    ``X`` (n_c, rows), ``W`` (7, rows).  Every product is a loop over the rows (zero
    coefficients skipped, the same for every row).
    """
    nc = X.shape[0]
    nw = W.shape[0]
    L = W.shape[1]
    if L <= FUSED_MAX_ROWS:
        for r in range(L):
            v = 0.0
            for j in range(nc):
                c = C[0, j]
                if c != 0.0:
                    v += c * X[j, r]
            for j in range(nw):
                c = D[0, j]
                if c != 0.0:
                    v += c * W[j, r]
            Vo[r] = v
            Uo[r] = min(max(v, -u_max), u_max)
        return
    for r in range(L):
        Vo[r] = 0.0
    for j in range(nc):
        c = C[0, j]
        if c != 0.0:
            for r in range(L):
                Vo[r] += c * X[j, r]
    for j in range(nw):
        c = D[0, j]
        if c != 0.0:
            for r in range(L):
                Vo[r] += c * W[j, r]
    for r in range(L):
        Uo[r] = min(max(Vo[r], -u_max), u_max)


@numba.njit(**{**_NB, "inline": "always"})
def controller_step_lanes(
    X: np.ndarray, W: np.ndarray, Ad: np.ndarray, Bd: np.ndarray, C: np.ndarray,
    D: np.ndarray, Ld: np.ndarray, u_max: float, XN: np.ndarray, Uo: np.ndarray,
    Vo: np.ndarray,
) -> None:
    """One sample of ``v = C x + D w; u = clip(v); x+ = Ad x + Bd w + Ld (u - v)``.

    ``X`` (n_c, rows), ``W`` (7, rows) -> ``XN`` (may not alias ``X``), the saturated
    ``Uo`` and unsaturated ``Vo`` commands (rows,) [V].
    """
    nc = X.shape[0]
    nw = W.shape[0]
    L = W.shape[1]
    controller_output_lanes(X, W, C, D, u_max, Uo, Vo)
    if L <= FUSED_MAX_ROWS:
        for r in range(L):
            du = Uo[r] - Vo[r]
            for i in range(nc):
                acc = 0.0
                for j in range(nc):
                    c = Ad[i, j]
                    if c != 0.0:
                        acc += c * X[j, r]
                for j in range(nw):
                    c = Bd[i, j]
                    if c != 0.0:
                        acc += c * W[j, r]
                c = Ld[i, 0]
                if c != 0.0:
                    acc += c * du
                XN[i, r] = acc
        return
    for i in range(nc):
        for r in range(L):
            XN[i, r] = 0.0
        for j in range(nc):
            c = Ad[i, j]
            if c != 0.0:
                for r in range(L):
                    XN[i, r] += c * X[j, r]
        for j in range(nw):
            c = Bd[i, j]
            if c != 0.0:
                for r in range(L):
                    XN[i, r] += c * W[j, r]
        c = Ld[i, 0]
        if c != 0.0:
            for r in range(L):
                XN[i, r] += c * (Uo[r] - Vo[r])


@numba.njit(**_NB)
def controller_step_rows(
    X: np.ndarray, W: np.ndarray, Ad: np.ndarray, Bd: np.ndarray, C: np.ndarray,
    D: np.ndarray, Ld: np.ndarray, u_max: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`controller_step_lanes` for row-major ``X`` (rows, n_c), ``W`` (rows, 7):
    ``(X_next, u, v)``."""
    n = X.shape[0]
    Xl = np.ascontiguousarray(X.T)
    Wl = np.ascontiguousarray(W.T)
    XN = np.empty_like(Xl)
    u = np.empty(n)
    v = np.empty(n)
    controller_step_lanes(Xl, Wl, Ad, Bd, C, D, Ld, u_max, XN, u, v)
    return np.ascontiguousarray(XN.T), u, v
