"""Compiled per-row kernels of the nonlinear plant: the single implementation of its dynamics.

:class:`cadel.model.plant.NonlinearPlant` calls these for every step and output, and the
simulator's closed loop (:mod:`cadel.sim.engine`) calls the same functions from its own
compiled loop, so the simulator, the emulator and the tests run one copy of the physics.
Rows are independent and processed in a fixed order, so a row's result does not depend
on how many rows run with it (a batch of N equals N single runs bit for bit).

Parameter vectors (float64):

``geo``  = ``[c0, rho, psi, l0, R, cos psi, sin psi]``: the cable geometry of
:class:`~cadel.model.geometry.CableGeometry` (``l^2 = c0 - 2 rho sin(alpha + psi)``,
``theta = (l0 - l)/R``);
``mot``  = ``[k_t, k_e, R_a, L_a, F_m, I_m, k_drv, T_drv, tau_coulomb, friction_zone]``;
``lay``  = ``[n_dof, n_motors, has_driver, has_current, coupled]`` (int64);
``load`` = array (n_rows, 4) of ``[m, l_c, I_e, b]`` per row (1 row = shared by all).
"""

from __future__ import annotations

import math

import numba
import numpy as np

GRAVITY = 9.80665
# error_model "numpy": a division by zero gives inf/NaN (caught by the loop's divergence
# check) instead of raising, and removes a branch from every division.
_NB = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}
# Small per-row functions are inlined into their callers: a call between compiled
# functions passes every array by reference count (atomic increments and decrements),
# which costs more than the arithmetic here.
_INL = {**_NB, "inline": "always"}


@numba.njit(**_INL)
def _length_and_sine(theta: float, geo: np.ndarray) -> tuple[float, float]:
    """Cable length ``l = l0 - R theta`` and ``sin(alpha + psi) = (c0 - l^2) / (2 rho)``."""
    l = geo[3] - geo[4] * theta
    s = (geo[0] - l * l) / (2.0 * geo[1])
    if s > 1.0:
        s = 1.0
    elif s < -1.0:
        s = -1.0
    return l, s


@numba.njit(**_INL)
def elbow_from_motor(theta: float, geo: np.ndarray) -> float:
    """Elbow angle of a motor angle (closed form on the monotone branch)."""
    _, s = _length_and_sine(theta, geo)
    return math.asin(s) - geo[2]


@numba.njit(**_INL)
def armature(x: np.ndarray, u: np.ndarray, i: int, mot: np.ndarray, lay: np.ndarray) -> tuple[float, float]:
    """Armature voltage and current of motor ``i`` of a row (eqs 2.12, 2.15 with errata 3)."""
    n_dof, n_mot, has_drv, has_cur, coupled = lay[0], lay[1], lay[2], lay[3], lay[4]
    off_u = 2 * n_dof
    off_i = off_u + (n_mot if has_drv else 0)
    ua = x[off_u + i] if has_drv else mot[6] * u[i]
    if has_cur:
        return ua, x[off_i + i]
    w = x[n_dof + (0 if coupled else i)]
    return ua, (ua - mot[1] * w) / mot[2]


@numba.njit(**_NB)
def armature_rows(
    X: np.ndarray, U: np.ndarray, mot: np.ndarray, lay: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Armature voltage and current of every motor of every row, shapes (rows, n_motors)."""
    ua = np.empty(U.shape)
    cur = np.empty(U.shape)
    for r in range(X.shape[0]):
        for i in range(U.shape[1]):
            ua[r, i], cur[r, i] = armature(X[r], U[r], i, mot, lay)
    return ua, cur


@numba.njit(**_INL)
def pose_terms(theta: float, geo: np.ndarray) -> tuple[float, float, float]:
    """``(J, dJ/dalpha, cos alpha)`` at a motor angle, with one square root.

    ``sin(alpha + psi) = (c0 - l^2) / (2 rho)`` follows from the cable length
    ``l = l0 - R theta`` and ``cos(alpha + psi) >= 0`` on the monotone branch, so no
    inverse or direct trigonometric function is needed (same formulas as
    :meth:`CableGeometry.motor_angle_derivatives`).
    """
    rho, R, cpsi, spsi = geo[1], geo[4], geo[5], geo[6]
    l, s = _length_and_sine(theta, geo)
    c = math.sqrt(1.0 - s * s)
    l1 = -rho * c / l
    l2 = (rho * s - l1 * l1) / l
    # cos(alpha) = cos((alpha + psi) - psi)
    return -l1 / R, -l2 / R, c * cpsi + s * spsi


@numba.njit(**_INL)
def row_forces(
    x: np.ndarray, u: np.ndarray, geo: np.ndarray, mot: np.ndarray, lay: np.ndarray,
    ld: np.ndarray, lin: np.ndarray, oth: np.ndarray, inv_i: np.ndarray, dinv: np.ndarray,
) -> float:
    """Torques of one row: the linear motor torque ``lin``, every other torque ``oth``,
    the inverse inertia ``inv_i`` and its slope with the elbow angle ``dinv`` per dof.

    Returns the Jacobian ``J = dtheta/dalpha`` (NaN for an uncoupled plant).
    """
    n_dof, n_mot, coupled = lay[0], lay[1], lay[4]
    kt, fm, im = mot[0], mot[4], mot[5]
    tc, zone = mot[8], mot[9]
    for d in range(n_dof):
        lin[d] = 0.0
        oth[d] = 0.0
    for i in range(n_mot):
        d = 0 if coupled else i
        w = x[n_dof + d]
        _, cur = armature(x, u, i, mot, lay)
        lin[d] += kt * cur - fm * w
        if tc > 0.0:
            r = w / zone
            if r > 1.0:
                r = 1.0
            elif r < -1.0:
                r = -1.0
            oth[d] -= tc * r
    if not coupled:
        for d in range(n_dof):
            inv_i[d] = 1.0 / im
            dinv[d] = 0.0
        return math.nan
    J, Ja, cos_a = pose_terms(x[0], geo)
    w = x[1]
    m, lc, ie, b = ld[0], ld[1], ld[2], ld[3]
    tau_g = m * GRAVITY * lc * cos_a
    oth[0] += -b * w / (J * J) - tau_g / J + ie * Ja * w * w / (J * J * J * J)
    s = 1.0 / (n_mot * im + ie / (J * J))
    inv_i[0] = s
    dinv[0] = s * s * 2.0 * ie * Ja / (J * J * J)
    return J


@numba.njit(**_INL)
def _blocks_at(coeffs: np.ndarray, z: float, M: np.ndarray) -> None:
    """``M = sum_k z^k C_k``: the exact step blocks at one inverse inertia (Horner in z).

    Every entry is an independent Horner chain, so the loop runs at throughput rather
    than at the latency of one long dependent sum.
    """
    K, nx, nc = coeffs.shape[0], coeffs.shape[1], coeffs.shape[2]
    for i in range(nx):
        for j in range(nc):
            M[i, j] = coeffs[K - 1, i, j]
    for k in range(K - 2, -1, -1):
        for i in range(nx):
            for j in range(nc):
                M[i, j] = M[i, j] * z + coeffs[k, i, j]


def scratch_size(nx: int, nu: int, n_dof: int) -> int:
    """Length of the work buffer :func:`step_row` needs (the blocks matrix is separate)."""
    return 8 * n_dof + 3 * nx + nu + n_dof


@numba.njit(**_INL)
def step_row(
    x: np.ndarray, u: np.ndarray, dt: float, coeffs: np.ndarray, s_mid: float, s_half: float,
    geo: np.ndarray, mot: np.ndarray, lay: np.ndarray, ld: np.ndarray, out: np.ndarray,
    wk: np.ndarray, M: np.ndarray,
) -> None:
    """One exact-linear / ETD2 step of one row (see :meth:`NonlinearPlant.step`).

    ``wk`` is a work buffer of :func:`scratch_size` floats and ``M`` one of the shape of
    ``coeffs[0]`` (no allocation per step).
    """
    n_dof = lay[0]
    nx = x.shape[0]
    nu = u.shape[0]
    lin = wk[0:n_dof]
    oth = wk[n_dof : 2 * n_dof]
    s0 = wk[2 * n_dof : 3 * n_dof]
    ds0 = wk[3 * n_dof : 4 * n_dof]
    sm = wk[4 * n_dof : 5 * n_dof]
    n0 = wk[5 * n_dof : 6 * n_dof]
    dn = wk[6 * n_dof : 7 * n_dof]
    o = 8 * n_dof
    vec = wk[o : o + nx + nu + n_dof]
    pred = wk[o + nx + nu + n_dof : o + 2 * nx + nu + n_dof]
    corr = wk[o + 2 * nx + nu + n_dof : o + 3 * nx + nu + n_dof]
    J = row_forces(x, u, geo, mot, lay, ld, lin, oth, s0, ds0)
    for d in range(n_dof):
        sm[d] = s0[d]
    if not math.isnan(J):
        # inverse inertia at the predicted mid-step pose
        sm[0] = s0[0] + ds0[0] * (x[1] / J) * (0.5 * dt)
    for i in range(nx):
        vec[i] = x[i]
    for i in range(nu):
        vec[nx + i] = u[i]
    for d in range(n_dof):
        n0[d] = s0[d] * (lin[d] + oth[d]) - sm[d] * lin[d]
        vec[nx + nu + d] = n0[d]
    z = (sm[0] - s_mid) / s_half if s_half > 0.0 else 0.0
    _blocks_at(coeffs, z, M)
    nv = nx + nu + n_dof
    for i in range(nx):
        acc = 0.0
        for j in range(nv):
            acc += M[i, j] * vec[j]
        pred[i] = acc
    row_forces(pred, u, geo, mot, lay, ld, lin, oth, s0, ds0)
    for d in range(n_dof):
        dn[d] = s0[d] * (lin[d] + oth[d]) - sm[d] * lin[d] - n0[d]
    for i in range(nx):
        acc = 0.0
        for d in range(n_dof):
            acc += M[i, nv + d] * dn[d]
        out[i] = pred[i] + acc


@numba.njit(**_NB)
def step_rows(
    X: np.ndarray, U: np.ndarray, dt: float, coeffs: np.ndarray, s_mid: float, s_half: float,
    geo: np.ndarray, mot: np.ndarray, lay: np.ndarray, load: np.ndarray,
) -> np.ndarray:
    """:func:`step_row` for every row of ``X`` (rows share the load if ``load`` has one row)."""
    out = np.empty_like(X)
    shared = load.shape[0] == 1
    wk = np.empty(8 * lay[0] + 3 * X.shape[1] + U.shape[1] + lay[0])
    M = np.empty((coeffs.shape[1], coeffs.shape[2]))
    for r in range(X.shape[0]):
        step_row(X[r], U[r], dt, coeffs, s_mid, s_half, geo, mot, lay, load[0 if shared else r], out[r], wk, M)
    return out


@numba.njit(**_NB)
def forces_rows(
    X: np.ndarray, U: np.ndarray, geo: np.ndarray, mot: np.ndarray, lay: np.ndarray, load: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row: the full acceleration of each dof, the inverse inertia and the elbow angle."""
    n_dof = lay[0]
    acc = np.empty((X.shape[0], n_dof))
    inv = np.empty((X.shape[0], n_dof))
    alpha = np.empty(X.shape[0])
    lin = np.empty(n_dof)
    oth = np.empty(n_dof)
    ds = np.empty(n_dof)
    shared = load.shape[0] == 1
    for r in range(X.shape[0]):
        J = row_forces(X[r], U[r], geo, mot, lay, load[0 if shared else r], lin, oth, inv[r], ds)
        alpha[r] = math.nan if math.isnan(J) else elbow_from_motor(X[r, 0], geo)
        for d in range(n_dof):
            acc[r, d] = inv[r, d] * (lin[d] + oth[d])
    return acc, inv, alpha
