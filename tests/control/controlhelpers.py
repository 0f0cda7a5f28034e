"""Helpers for the control tests: a local quintic and an exact-ZOH linear plant loop."""

from __future__ import annotations

import numpy as np
import scipy.linalg

from cadel.control.base import LinearController, Measurement, Reference, _rowdot
from cadel.model.linear import LinearPlant


def quintic(t: np.ndarray, duration_s: float, end: float) -> tuple[np.ndarray, ...]:
    """Rest-to-rest quintic and its first three derivatives (a local reference for tests)."""
    s = np.clip(t / duration_s, 0.0, 1.0)
    inside = (t >= 0) & (t <= duration_s)
    p = end * (10 * s**3 - 15 * s**4 + 6 * s**5)
    v = end * (30 * s**2 - 60 * s**3 + 30 * s**4) / duration_s * inside
    a = end * (60 * s - 180 * s**2 + 120 * s**3) / duration_s**2 * inside
    j = end * (60 - 360 * s + 360 * s**2) / duration_s**3 * inside
    return p, v, a, j


def simulate(
    ctrl: LinearController,
    plant: LinearPlant,
    t: np.ndarray,
    ref: tuple[np.ndarray, ...],
    load_torque: float | np.ndarray = 0.0,
    batch: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Sampled loop: the controller's u held over dt on the exactly discretised plant.

    Returns theta (len(t), batch) and u (len(t), batch).  ``ref`` = (theta, dtheta,
    ddtheta, dddtheta), each shape (len(t),) or (len(t), batch).
    """
    dt = ctrl.dt_s
    n = plant.n_states
    m = np.zeros((n + 2, n + 2))
    m[:n, :n] = plant.A * dt
    m[:n, n : n + 1] = plant.B * dt
    m[:n, n + 1 :] = plant.E * dt
    e = scipy.linalg.expm(m)
    ad, bd, ed = e[:n, :n], e[:n, n], e[:n, n + 1]
    iw = plant.state_names.index("omega")
    x = np.zeros((batch, n))
    ctrl.reset(batch)
    th = np.empty((t.size, batch))
    us = np.empty((t.size, batch))
    d = np.broadcast_to(
        np.asarray(load_torque, dtype=float),
        (t.size,) if np.ndim(load_torque) <= 1 else np.shape(load_torque),
    )
    for k in range(t.size):
        r = [np.broadcast_to(np.asarray(c[k], dtype=float), (batch,)) for c in ref]
        dk = np.broadcast_to(np.asarray(d[k], dtype=float), (batch,))
        meas = Measurement(theta=_rowdot(x, plant.C)[:, 0], omega=x[:, iw].copy())
        u = ctrl.step(meas, Reference(r[0], r[1], r[2], r[3], dk))
        th[k] = _rowdot(x, plant.C)[:, 0]
        us[k] = u
        x = _rowdot(x, ad) + np.outer(u, bd) + np.outer(dk, ed)
    return th, us
