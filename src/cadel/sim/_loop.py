"""The compiled sampled-data closed loop: plant kernel + controller kernel, row by row.

No physics and no control law is written here: the plant step is
:func:`cadel.model._kernels.step_row` and the controller step
:func:`cadel.control._kernel.controller_step_row`.  This module only sequences them:
measure (quantise, delay), control, hold, integrate, record.  Rows run independently
(in parallel over the two cores), so every row equals its single run bit for bit.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cadel.control._kernel import controller_step_row
from cadel.model._kernels import armature, elbow_from_motor, row_forces, step_row

#: Columns of the recorded signals, per row and recorded sample.
RECORD = (
    "theta",          # motor angle [rad]
    "omega",          # motor speed [rad/s]
    "theta_meas",     # measured motor angle (quantised, delayed) [rad]
    "u",              # saturated command [V]
    "v",              # unsaturated command [V]
    "u_arm",          # armature voltage, motor 1 [V]
    "current",        # armature current, motor 1 [A]
    "accel",          # motor acceleration [rad/s^2]
    "alpha",          # elbow angle [rad]
    "tension_min",    # lowest cable tension over the motors [N]
    "load_torque",    # cable torque on motor 1's shaft, R T [N*m]
)
N_RECORD = len(RECORD)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _quantise(value: float, step: float, offset: float) -> float:
    if step <= 0.0:
        return value
    return (math.floor((value + offset) / step + 0.5)) * step - offset


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _record(
    x: np.ndarray, uvec: np.ndarray, u: float, v: float, th_meas: float, geo: np.ndarray,
    mot: np.ndarray, lay: np.ndarray, ld: np.ndarray, lin: np.ndarray, oth: np.ndarray,
    inv: np.ndarray, ds: np.ndarray, out: np.ndarray,
) -> None:
    row_forces(x, uvec, geo, mot, lay, ld, lin, oth, inv, ds)
    alpha = elbow_from_motor(x[0], geo)
    acc = inv[0] * (lin[0] + oth[0])
    n_mot = lay[1]
    kt, fm, im, R = mot[0], mot[4], mot[5], geo[4]
    ua0, cur0 = armature(x, uvec, 0, mot, lay)
    tmin = math.inf
    load0 = 0.0
    for i in range(n_mot):
        _, cur = armature(x, uvec, i, mot, lay)
        load = kt * cur - fm * x[1] - im * acc
        if i == 0:
            load0 = load
        if load / R < tmin:
            tmin = load / R
    out[0] = x[0]
    out[1] = x[1]
    out[2] = th_meas
    out[3] = u
    out[4] = v
    out[5] = ua0
    out[6] = cur0
    out[7] = acc
    out[8] = alpha
    out[9] = tmin
    out[10] = load0


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def run_loop(
    X0: np.ndarray, ref: np.ndarray, n_steps: int, dt: float, substeps: int,
    coeffs: np.ndarray, s_mid: float, s_half: float, geo: np.ndarray, mot: np.ndarray,
    lay: np.ndarray, load: np.ndarray,
    Ad: np.ndarray, Bd: np.ndarray, C: np.ndarray, D: np.ndarray, Ld: np.ndarray, u_max: float,
    uses_velocity: bool, tick: float, vel_unit: float, enc_offset: np.ndarray,
    delay: int, record_every: int, rec: np.ndarray,
) -> None:
    """Simulate every row for ``n_steps`` controller samples; fill ``rec``.

    Parameters
    ----------
    X0 : (rows, n_x) initial plant states.
    ref : (n_steps, 5) reference ``[theta, dtheta, ddtheta, dddtheta, load_torque]`` at
        each sample (shared by every row).
    tick, vel_unit : quantisation steps of angle and speed (0 = off).
    enc_offset : (rows,) sub-tick offset of each row's encoder zero [rad].
    delay : measurement delay in samples.
    rec : (rows, n_rec, N_RECORD) output, one record every ``record_every`` samples.
    """
    rows, nx = X0.shape
    nm = lay[1]
    n_dof = lay[0]
    nc = Ad.shape[0]
    h = dt / substeps
    n_rec = rec.shape[1]
    n_load = load.shape[0]
    for r in numba.prange(rows):
        ld = load[r % n_load]
        x = X0[r].copy()
        xn = np.empty(nx)
        xc = np.zeros(nc)
        xcn = np.empty(nc)
        w = np.zeros(7)
        uvec = np.zeros(nm)
        wk = np.empty(8 * n_dof + 3 * nx + nm + n_dof)
        Mk = np.empty((coeffs.shape[1], coeffs.shape[2]))
        lin = np.empty(n_dof)
        oth = np.empty(n_dof)
        inv = np.empty(n_dof)
        ds = np.empty(n_dof)
        # measurement delay line (angle, speed)
        buf_th = np.full(delay + 1, _quantise(x[0], tick, enc_offset[r]))
        buf_om = np.full(delay + 1, _quantise(x[1], vel_unit, 0.0))
        head = 0
        ir = 0
        for k in range(n_steps):
            th_now = _quantise(x[0], tick, enc_offset[r])
            om_now = _quantise(x[1], vel_unit, 0.0)
            buf_th[head] = th_now
            buf_om[head] = om_now
            old = head + 1
            if old > delay:
                old = 0
            th_m = buf_th[old] if delay > 0 else th_now
            om_m = buf_om[old] if delay > 0 else om_now
            head = old
            w[0] = th_m
            w[1] = om_m if uses_velocity else 0.0
            w[2] = ref[k, 0]
            w[3] = ref[k, 1]
            w[4] = ref[k, 2]
            w[5] = ref[k, 3]
            w[6] = ref[k, 4]
            u, v = controller_step_row(xc, w, Ad, Bd, C, D, Ld, u_max, xcn)
            for i in range(nc):
                xc[i] = xcn[i]
            for i in range(nm):
                uvec[i] = u
            if k % record_every == 0 and ir < n_rec:
                _record(x, uvec, u, v, th_m, geo, mot, lay, ld, lin, oth, inv, ds, rec[r, ir])
                ir += 1
            for _ in range(substeps):
                step_row(x, uvec, h, coeffs, s_mid, s_half, geo, mot, lay, ld, xn, wk, Mk)
                for i in range(nx):
                    x[i] = xn[i]
            if not math.isfinite(x[0]) or abs(x[0]) > 1e6:
                # an unstable loop diverged: leave the rest of the record as NaN
                break
