"""The continuous-time controller option: the controller integrated with the plant.

For comparisons with continuous designs (and with general-purpose ODE solvers), the
controller ``x_c' = A x_c + B w + L (u - v)``, ``v = C x_c + D w`` runs in continuous
time: its states join the plant's and the closed loop's linear part is integrated
exactly, with

* the reference entering as the cubic through four neighbouring samples (so a step
  may be much longer than the controller's sample period),
* the plant's nonlinear terms (gravity, the inertia's variation, friction) to second
  order by the plant's own kernel (:func:`cadel.model._kernels.step_lanes`), with the
  plant's own parameters (:meth:`NonlinearPlant.kernel_args`: one friction law, one
  ``g``; with Coulomb friction the step is bounded by
  :meth:`NonlinearPlant.check_friction_step`),
* the saturation ``u - v`` held over a step (zero when the command is inside the
  supply, as in every run of the default scenario).

The blocks are fitted in the plant's inverse inertia like the plant's own
(:func:`cadel.model.plant.fit_in_inverse_inertia`), so the frozen-inertia exponential
stays exact at every pose.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from cadel.control.base import LinearController
from cadel.errors import ConfigError
from cadel.model.plant import NonlinearPlant, fit_in_inverse_inertia, split_blocks

FloatArray = NDArray[np.float64]

#: Reference components (``theta, dtheta, ddtheta, dddtheta, load_torque, dload_torque``:
#: the reference part of ``w``, :data:`cadel.control.base.W_LAYOUT` after the two
#: measurements) and the Taylor coefficients of their cubic over a step.
N_REF = 6
N_TAYLOR = 4


def closed_loop_matrices(
    plant: NonlinearPlant, ctrl: LinearController, inv_inertia: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``z' = F z + H r + E (u - v) + G N`` of the closed loop, ``z = [x, x_c]``.

    Returns ``F`` (n_z, n_z), ``H`` (n_z, N_REF), ``E`` (n_z, 1), ``G`` (n_z, n_dof).
    """
    A, B, G = plant.linear_matrices(inv_inertia)
    nx, nd = A.shape[0], G.shape[1]
    Ac, Bc, Cc, Dc, Lc = ctrl.A, ctrl.B, ctrl.C, ctrl.D, ctrl.L
    nc = Ac.shape[0]
    S = np.zeros((2, nx))  # the measurement [theta, omega] of the state
    S[0, 0] = 1.0
    if ctrl.uses_velocity:
        S[1, nd] = 1.0
    b1 = B.sum(axis=1, keepdims=True)  # every motor gets the same command
    F = np.zeros((nx + nc, nx + nc))
    F[:nx, :nx] = A + b1 @ Dc[:, :2] @ S
    F[:nx, nx:] = b1 @ Cc
    F[nx:, :nx] = Bc[:, :2] @ S
    F[nx:, nx:] = Ac
    H = np.vstack([b1 @ Dc[:, 2:], Bc[:, 2:]])
    E = np.vstack([b1, Lc])
    Gz = np.vstack([G, np.zeros((nc, nd))])
    return F, H, E, Gz


def closed_loop_blocks(
    plant: NonlinearPlant, ctrl: LinearController, inv_inertia: float, h: float
) -> FloatArray:
    """Exact step blocks ``[Phi, Psi_0..Psi_3, Gamma_E, Gamma1_G, Gamma2_G/h]`` of the
    closed loop, shape (n_z, n_z + 4 N_REF + 1 + 2 n_dof).

    ``z+ = Phi z + sum_m Psi_m c_m + Gamma_E (u - v) + Gamma1_G N0 + Gamma2_G/h dN``
    for a reference ``r(tau) = sum_m c_m tau^m / m!`` and ``N`` linear in time.
    """
    F, H, E, Gz = closed_loop_matrices(plant, ctrl, inv_inertia)
    nz, nd = F.shape[0], Gz.shape[1]
    nq = N_REF * N_TAYLOR
    size = nz + nq + 1 + 2 * nd
    M = np.zeros((size, size))
    M[:nz, :nz] = F
    M[:nz, nz : nz + N_REF] = H
    for m in range(N_TAYLOR - 1):  # q_m' = q_{m+1}: the polynomial's derivatives
        a = nz + m * N_REF
        M[a : a + N_REF, a + N_REF : a + 2 * N_REF] = np.eye(N_REF)
    M[:nz, nz + nq] = E[:, 0]
    g = nz + nq + 1
    M[:nz, g : g + nd] = Gz
    M[g : g + nd, g + nd :] = np.eye(nd)
    out = scipy.linalg.expm(M * h)[:nz, :].copy()
    out[:, g + nd :] /= h
    return out


def continuous_kernel_args(plant: NonlinearPlant, ctrl: LinearController, h: float) -> tuple:
    """``(c0, var, cvar, s_mid, s_half)`` of the closed loop's blocks for a step ``h``."""
    if not plant.coupled or plant.model.driver.time_constant_s <= 0:
        raise ConfigError(
            "the continuous-controller option needs the coupled plant with a driver "
            "state (driver.time_constant_s > 0)"
        )
    key = (
        "closed-loop",
        float(h),
        bool(ctrl.uses_velocity),
        *(
            np.ascontiguousarray(a, dtype=float).tobytes()
            for a in (ctrl.A, ctrl.B, ctrl.C, ctrl.D, ctrl.L)
        ),
    )
    cached = plant.cache_get(key)
    if cached is None:
        s_lo, s_hi = plant.inv_inertia_range()
        coeffs, s_mid, s_half = fit_in_inverse_inertia(
            lambda s: closed_loop_blocks(plant, ctrl, s, h), s_lo, s_hi
        )
        cached = (*split_blocks(coeffs), float(s_mid), float(s_half))
        plant.cache_put(key, cached)
    return cached


def reference_taylor(samples: FloatArray, h: float) -> FloatArray:
    """Taylor coefficients at each step's start of the cubic through four samples.

    Parameters
    ----------
    samples : ndarray, shape (n + 3, N_REF)
        The reference at ``t = (k - 1) h`` for ``k = 0 .. n + 2``.
    h : float
        Step [s].

    Returns
    -------
    ndarray, shape (n, 4 N_REF)
        ``[c_0, c_1, c_2, c_3]`` (N_REF components each) of step ``k``: the cubic through
        the samples at ``t_k - h, t_k, t_k + h, t_k + 2h`` is
        ``sum_m c_m tau^m / m!``.
    """
    y0, y1, y2, y3 = samples[:-3], samples[1:-2], samples[2:-1], samples[3:]
    a1 = -y0 / 3.0 - y1 / 2.0 + y2 - y3 / 6.0
    a2 = y0 / 2.0 - y1 + y2 / 2.0
    a3 = -y0 / 6.0 + y1 / 2.0 - y2 / 2.0 + y3 / 6.0
    c = np.concatenate([y1, a1 / h, 2.0 * a2 / h**2, 6.0 * a3 / h**3], axis=1)
    return np.ascontiguousarray(c)
