"""Compile PID and servo designs into the runtime :class:`~cadel.control.base.LinearController`.

Every block is written as ``x' = A0 x + B0 w + Bu u`` (``u`` = the saturated command,
which only an observer reads) plus the anti-windup ``L_aw (u - v)``, with
``v = C x + D w``.  Substituting ``u = v + (u - v)`` gives the controller form
``A = A0 + Bu C``, ``B = B0 + Bu D``, ``L = Bu + L_aw``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from cadel.control.base import N_W, W_INDEX, LinearController
from cadel.control.feedforward import Feedforward, feedforward_row
from cadel.control.observer import DerivativeEstimator, LuenbergerObserver
from cadel.control.pid import PidGains
from cadel.control.statefeedback import ServoDesign, acker
from cadel.errors import ConfigError, DesignError
from cadel.model.linear import LinearPlant

__all__ = ["pid_controller", "servo_controller", "servo_anti_windup_gain"]


def _row(**entries: float) -> NDArray[np.float64]:
    r = np.zeros(N_W)
    for k, v in entries.items():
        r[W_INDEX[k]] += v
    return r


def _assemble(
    name: str,
    A0: NDArray[np.float64],
    B0: NDArray[np.float64],
    Bu: NDArray[np.float64],
    C: NDArray[np.float64],
    D: NDArray[np.float64],
    L_aw: NDArray[np.float64],
    *,
    dt_s: float,
    u_max_v: float,
    uses_velocity: bool,
    discretization: str,
    state_names: tuple[str, ...],
) -> LinearController:
    A = A0 + Bu @ C
    B = B0 + Bu @ D
    L = Bu + L_aw
    return LinearController(
        name,
        A,
        B,
        C,
        D,
        L,
        dt_s=dt_s,
        u_max_v=u_max_v,
        uses_velocity=uses_velocity,
        discretization=discretization,
        state_names=state_names,
    )


def pid_controller(
    name: str,
    gains: PidGains,
    plant: LinearPlant,
    *,
    dt_s: float,
    u_max_v: float,
    feedforward: Feedforward = Feedforward(),
    derivative_on: str = "error",
    discretization: str = "zoh",
) -> LinearController:
    """A PID ``u = K_p e + K_i int e + K_d s F(s) e_d + u_ff`` with ``e = theta_ref - theta_meas``.

    Parameters
    ----------
    gains : PidGains
        Gains, filter (None: derivative from the measured velocity) and anti-windup.
    plant : LinearPlant
        Used only by the feed-forward terms.
    derivative_on : {"error", "measurement"}
        ``e_d = e`` (thesis eq. 3.1) or ``e_d = -theta_meas`` (no derivative kick on steps).
    feedforward : Feedforward
        Model inversion / gravity compensation rows added to ``D``.

    States: ``x_I`` (integral action [V], when ``K_i > 0``), then the two filter states
    (when ``K_d > 0`` and filtered).
    """
    if derivative_on not in ("error", "measurement"):
        raise ConfigError(f"derivative_on must be 'error' or 'measurement', got {derivative_on!r}")
    e = _row(theta_ref=1.0, theta_meas=-1.0)
    ed = e if derivative_on == "error" else _row(theta_meas=-1.0)
    blocks_a: list[NDArray[np.float64]] = []
    blocks_b: list[NDArray[np.float64]] = []
    c_parts: list[float] = []
    l_parts: list[float] = []
    names: list[str] = []
    D = gains.kp * e + feedforward_row(plant, feedforward)
    uses_velocity = False
    if gains.ki > 0:
        blocks_a.append(np.zeros((1, 1)))
        blocks_b.append((gains.ki * e).reshape(1, N_W))
        c_parts.append(1.0)
        l_parts.append(gains.effective_anti_windup_gain())
        names.append("integral_v")
    if gains.kd > 0:
        f = gains.derivative_filter
        if f is None:
            uses_velocity = True
            if derivative_on == "error":
                D = D + gains.kd * _row(dtheta_ref=1.0, omega_meas=-1.0)
            else:
                D = D + gains.kd * _row(omega_meas=-1.0)
        else:
            wc, z = f.cutoff_rad_s, f.damping
            blocks_a.append(np.array([[0.0, 1.0], [-wc * wc, -2 * z * wc]]))
            blocks_b.append(np.vstack([np.zeros(N_W), wc * wc * ed]))
            c_parts += [0.0, gains.kd]
            l_parts += [0.0, 0.0]
            names += ["filter_1", "derivative_rad_s"]
    nc = len(c_parts)
    A0 = np.zeros((nc, nc))
    i = 0
    for blk in blocks_a:
        k = blk.shape[0]
        A0[i : i + k, i : i + k] = blk
        i += k
    B0 = np.vstack(blocks_b) if blocks_b else np.zeros((0, N_W))
    return _assemble(
        name,
        A0,
        B0,
        np.zeros((nc, 1)),
        np.array(c_parts).reshape(1, nc),
        D.reshape(1, N_W),
        np.array(l_parts).reshape(nc, 1),
        dt_s=dt_s,
        u_max_v=u_max_v,
        uses_velocity=uses_velocity,
        discretization=discretization,
        state_names=tuple(names),
    )


def servo_anti_windup_gain(design: ServoDesign, rate_rad_s: float) -> NDArray[np.float64]:
    """Back-calculation gain ``L_h`` (q, 1) into the internal model.

    Chosen so that, while saturated, the internal-model states obey
    ``x_h' = (A_h - L_h C_h) x_h + ...`` with all q eigenvalues at ``-rate_rad_s``
    (observer-form anti-windup: Åström & Hägglund; for q = 1 it is the PID's
    ``K_aw (u - v)`` with ``K_aw = rate``).  0 disables it.
    """
    im = design.internal_model
    q = im.A.shape[0]
    if rate_rad_s == 0:
        return np.zeros((q, 1))
    if not (math.isfinite(rate_rad_s) and rate_rad_s > 0):
        raise ConfigError(
            f"anti_windup_rate_rad_s must be a finite number >= 0, got {rate_rad_s!r}"
        )
    try:
        return acker(im.A.T, im.C.T, np.full(q, -rate_rad_s)).T
    except DesignError as err:
        raise DesignError(
            "the internal model is not observable from its output (an error gain k_0 is 0); cannot add anti-windup"
        ) from err


def servo_controller(
    name: str,
    design: ServoDesign,
    plant: LinearPlant,
    *,
    dt_s: float,
    u_max_v: float,
    velocity_source: str = "measured",
    observer: LuenbergerObserver | None = None,
    derivative: DerivativeEstimator | None = None,
    anti_windup_rate_rad_s: float = 0.0,
    feedforward: Feedforward = Feedforward(),
    discretization: str = "zoh",
) -> LinearController:
    """The servo of eq. 3.55: ``u = -K_xi xhat + H(s) e [+ K_xi x_ref + u_ff]``, ``e = theta_meas - theta_ref``.

    Parameters
    ----------
    design : ServoDesign
        Designed on a two-state (theta, omega) plant.
    plant : LinearPlant
        Plant used by the feed-forward terms (may include the driver lag).
    velocity_source : {"measured", "luenberger", "derivative"}
        Where ``omega`` in ``xhat = (theta, omega)`` comes from.
    anti_windup_rate_rad_s : float
        See :func:`servo_anti_windup_gain`.
    feedforward : Feedforward
        With model inversion the state feedback acts on ``xhat - x_ref``,
        ``x_ref = (theta_ref, dtheta_ref)`` (the feed-forward's state), so a perfectly
        inverted reference leaves the feedback idle.  The internal model still removes
        any steady-state error.
    """
    dplant = design.error_space.plant
    if dplant.state_names != ("theta", "omega"):
        raise ConfigError(
            f"servo_controller needs a (theta, omega) design plant, got {dplant.state_names}"
        )
    im = design.internal_model
    q = im.A.shape[0]
    kx = design.K_xi[0]
    e = _row(theta_meas=1.0, theta_ref=-1.0)  # errata 12: e = y - r
    D = feedforward_row(plant, feedforward)
    if feedforward.model_inversion:
        D = D + kx[0] * _row(theta_ref=1.0) + kx[1] * _row(dtheta_ref=1.0)
    a_blocks = [im.A]
    b_rows = [im.B @ e.reshape(1, N_W)]
    bu_rows = [np.zeros((q, 1))]
    c_parts = [im.C[0]]
    l_parts = [servo_anti_windup_gain(design, anti_windup_rate_rad_s)]
    names = [f"internal_model_{i}" for i in range(q)]
    uses_velocity = False
    if velocity_source == "measured":
        D = D - kx[0] * _row(theta_meas=1.0) - kx[1] * _row(omega_meas=1.0)
        uses_velocity = True
    elif velocity_source == "derivative":
        if derivative is None:
            raise ConfigError("velocity_source 'derivative' needs a DerivativeEstimator")
        D = (
            D
            - kx[0] * _row(theta_meas=1.0)
            - kx[1] * float(derivative.D[0, 0]) * _row(theta_meas=1.0)
        )
        k = derivative.A.shape[0]
        a_blocks.append(derivative.A)
        b_rows.append(derivative.B @ _row(theta_meas=1.0).reshape(1, N_W))
        bu_rows.append(np.zeros((k, 1)))
        c_parts.append(-kx[1] * derivative.C[0])
        l_parts.append(np.zeros((k, 1)))
        names += [f"derivative_{i}" for i in range(k)]
    elif velocity_source == "luenberger":
        if observer is None:
            raise ConfigError("velocity_source 'luenberger' needs a LuenbergerObserver")
        ob = observer
        a_blocks.append(ob.A - ob.G @ ob.C)
        # the disturbance input is the part of the load torque the observer's A lacks
        # (its A already holds the arm's inertia, damping and gravity slope)
        b_rows.append(
            ob.G @ _row(theta_meas=1.0).reshape(1, N_W)
            + ob.E @ ob.disturbance_row().reshape(1, N_W)
        )
        bu_rows.append(ob.B)
        c_parts.append(-kx)
        l_parts.append(np.zeros((2, 1)))
        names += ["theta_hat", "omega_hat"]
    else:
        raise ConfigError(
            f"velocity_source must be 'measured', 'luenberger' or 'derivative', got {velocity_source!r}"
        )
    nc = sum(a.shape[0] for a in a_blocks)
    A0 = np.zeros((nc, nc))
    i = 0
    for a in a_blocks:
        k = a.shape[0]
        A0[i : i + k, i : i + k] = a
        i += k
    B0 = np.vstack(b_rows)
    Bu = np.vstack(bu_rows)
    C = np.concatenate(c_parts).reshape(1, nc)
    L_aw = np.vstack(l_parts)
    return _assemble(
        name,
        A0,
        B0,
        Bu,
        C,
        D.reshape(1, N_W),
        L_aw,
        dt_s=dt_s,
        u_max_v=u_max_v,
        uses_velocity=uses_velocity,
        discretization=discretization,
        state_names=tuple(names),
    )
