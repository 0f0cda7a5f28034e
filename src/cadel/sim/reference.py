"""Reference integrations for accuracy checks of the engine (slow, tight, independent solvers).

The right-hand side is the plant's own :meth:`NonlinearPlant.derivatives` (one physics)
and the controller's continuous matrices; a general-purpose ODE solver (``solve_ivp``,
python-control) integrates it, so the engine's own integration scheme is checked
against an independent one.  ``derivatives`` evaluates the same compiled forces, with
the same parameter vectors, as the engine's step (:meth:`NonlinearPlant.kernel_args`):
the same Coulomb friction law (its linear zone is the model's
``coulomb_zone_rad_s``, not a function of the step) and the same local gravity, so
the reference integrates the ODE the engine integrates, whatever the step.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from cadel.control.base import LinearController
from cadel.model.plant import NonlinearPlant


def continuous_closed_loop(
    plant: NonlinearPlant, ctrl: LinearController, reference: Callable[[float], np.ndarray]
) -> Callable[[float, np.ndarray], np.ndarray]:
    """``z' = f(t, z)`` of the continuous closed loop: plant states, then controller states.

    ``reference(t)`` returns ``[theta, dtheta, ddtheta, dddtheta, load_torque,
    dload_torque]`` (the reference part of ``w``); the
    controller is ``x' = A x + B w + L (u - v)``, ``v = C x + D w``, ``u = clip(v)`` with
    the same command on every motor.
    """
    A, B, C, D, L, umax = ctrl.A, ctrl.B, ctrl.C[0], ctrl.D[0], ctrl.L[:, 0], ctrl.u_max_v
    nx, nm = plant.n_states, plant.n_motors

    def f(t: float, z: np.ndarray) -> np.ndarray:
        xp, xc = z[:nx], z[nx:]
        r = reference(t)
        w = np.array([xp[0], xp[1] if ctrl.uses_velocity else 0.0, *r])
        v = C @ xc + D @ w
        u = min(max(v, -umax), umax)
        dxp = plant.derivatives(xp[None, :], np.full((1, nm), u))[0]
        dxc = A @ xc + B @ w + L * (u - v)
        return np.concatenate([dxp, dxc])

    return f
