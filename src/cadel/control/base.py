"""The runtime controller interface shared by the simulator and the hardware loop.

Every design compiles into one linear form (continuous matrices plus their
discretisation), fed by the 8-vector ``w`` of :data:`W_LAYOUT`::

    v = C x + D w
    u = clip(v, -u_max_v, u_max_v)
    x' = A x + B w + L (u - v)                    (continuous)
    x[k+1] = Ad x[k] + Bd w[k] + Ld (u[k] - v[k])  (discrete, period dt_s)

``L`` carries the anti-windup (back-calculation into integrators and internal-model
states) and the observer's correction for the saturated ``u`` (the observer sees the
command actually applied).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from cadel.control._kernel import controller_step_rows
from cadel.errors import ConfigError

__all__ = [
    "W_LAYOUT",
    "W_INDEX",
    "Reference",
    "Measurement",
    "Controller",
    "LinearController",
    "discretize",
]

#: Layout of the controller input vector ``w`` (SI units, motor shaft, per motor).
W_LAYOUT = (
    "theta_meas",
    "omega_meas",
    "theta_ref",
    "dtheta_ref",
    "ddtheta_ref",
    "dddtheta_ref",
    "load_torque_ref",
    "dload_torque_ref",
)
#: Index of each name of :data:`W_LAYOUT`.
W_INDEX = {name: i for i, name in enumerate(W_LAYOUT)}
N_W = len(W_LAYOUT)

DISCRETIZATIONS = ("zoh", "tustin")


@dataclass(frozen=True)
class Reference:
    """The reference at one sample, per batch row (SI, motor shaft).

    Attributes
    ----------
    theta : ndarray, shape (batch,)
        Reference angle [rad].
    dtheta, ddtheta, dddtheta : ndarray, shape (batch,)
        Its first three time derivatives [rad/s, rad/s^2, rad/s^3] (from the planner).
    load_torque : ndarray, shape (batch,)
        Load torque the model predicts along the reference motion [N*m] (gravity
        compensation, the observer's disturbance input).
    dload_torque : ndarray, shape (batch,), optional
        Its time derivative [N*m/s] (the driver lead of the gravity compensation);
        default 0 (a reference at rest).
    """

    theta: NDArray[np.float64]
    dtheta: NDArray[np.float64]
    ddtheta: NDArray[np.float64]
    dddtheta: NDArray[np.float64]
    load_torque: NDArray[np.float64]
    dload_torque: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        if self.dload_torque is None:
            object.__setattr__(
                self, "dload_torque", np.zeros_like(np.asarray(self.load_torque, dtype=float))
            )

    @classmethod
    def constant(cls, theta: ArrayLike, load_torque: ArrayLike = 0.0) -> Reference:
        """A resting reference (zero derivatives, so a load torque with zero rate)."""
        th = np.atleast_1d(np.asarray(theta, dtype=float))
        z = np.zeros_like(th)
        return cls(
            th, z, z, z, np.broadcast_to(np.asarray(load_torque, dtype=float), th.shape).copy(), z
        )


@dataclass(frozen=True)
class Measurement:
    """What the servo reports, per batch row.

    Attributes
    ----------
    theta : ndarray, shape (batch,)
        Measured motor angle [rad] (quantised by the encoder).
    omega : ndarray, shape (batch,) or None
        Measured speed [rad/s]; required only by controllers with ``uses_velocity``.
    """

    theta: NDArray[np.float64]
    omega: NDArray[np.float64] | None = None


@runtime_checkable
class Controller(Protocol):
    """What the simulator and the hardware loop need from a controller."""

    name: str
    dt_s: float

    def reset(self, batch: int = 1) -> None:
        """Start a run of ``batch`` independent rows."""

    def step(self, meas: Measurement, ref: Reference) -> NDArray[np.float64]:
        """One sample: the saturated command [V], shape (batch,)."""


def discretize(
    A: NDArray[np.float64],
    B: NDArray[np.float64],
    L: NDArray[np.float64],
    dt_s: float,
    method: str = "zoh",
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Discretise ``x' = A x + B w + L d`` with ``w, d`` held over a period.

    ``"zoh"``: exact (``Ad = e^{A dt}``, so the internal model's poles map exactly to
    ``e^{s dt}``).  ``"tustin"``: ``Ad = (I - A dt/2)^{-1} (I + A dt/2)``,
    ``[Bd, Ld] = (I - A dt/2)^{-1} [B, L] dt`` (the output map ``C, D`` is kept).

    Returns
    -------
    (Ad, Bd, Ld) with shapes (nc, nc), (nc, N_W), (nc, 1)
    """
    nc = A.shape[0]
    nw, nl = B.shape[1], L.shape[1]
    if nc == 0:
        return A.copy(), B.copy(), L.copy()
    if method == "zoh":
        m = np.zeros((nc + nw + nl, nc + nw + nl))
        m[:nc, :nc] = A * dt_s
        m[:nc, nc : nc + nw] = B * dt_s
        m[:nc, nc + nw :] = L * dt_s
        e = scipy.linalg.expm(m)
        # contiguous copies: the compiled step sees one array type for every design
        return (
            np.ascontiguousarray(e[:nc, :nc]),
            np.ascontiguousarray(e[:nc, nc : nc + nw]),
            np.ascontiguousarray(e[:nc, nc + nw :]),
        )
    if method == "tustin":
        i = np.eye(nc)
        lhs = i - A * dt_s / 2.0
        ad = np.linalg.solve(lhs, i + A * dt_s / 2.0)
        bl = np.linalg.solve(lhs, np.hstack([B, L]) * dt_s)
        return (
            np.ascontiguousarray(ad, dtype=np.float64),
            np.ascontiguousarray(bl[:, :nw], dtype=np.float64),
            np.ascontiguousarray(bl[:, nw:], dtype=np.float64),
        )
    raise ConfigError(f"discretization must be one of {DISCRETIZATIONS}, got {method!r}")


def _matrix(value: ArrayLike, name: str, shape: tuple[int, int]) -> NDArray[np.float64]:
    arr = (
        np.array(value, dtype=float).reshape(shape)
        if np.size(value) == shape[0] * shape[1]
        else None
    )
    if arr is None:
        raise ConfigError(f"controller {name} must have shape {shape}, got {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"controller {name} must be finite")
    return arr


def _rowdot(x: NDArray[np.float64], m: NDArray[np.float64]) -> NDArray[np.float64]:
    """``x @ m.T`` row by row with the same rounding for every batch size.

    BLAS picks different kernels for different batch sizes, so a row's result would
    depend (in the last bit) on how many rows run with it; an explicit product-and-sum
    over the last axis makes a batch of N runs bit-identical to N single runs.
    """
    return np.sum(x[:, None, :] * m[None, :, :], axis=-1)


class LinearController:
    """A linear controller with saturation, anti-windup and exact discretisation.

    Parameters
    ----------
    name : str
        Label shown in tables and logs.
    A, B, C, D, L : array_like
        Continuous matrices of shapes (nc, nc), (nc, N_W), (1, nc), (1, N_W), (nc, 1); see
        the module docstring.  ``nc = 0`` (a pure P controller) is allowed.
    dt_s : float
        Sample period [s], > 0.
    u_max_v : float
        Saturation [V], > 0 (the supply voltage).
    uses_velocity : bool
        True when ``D`` or ``B`` read ``omega_meas``; ``step`` then needs ``meas.omega``.
    discretization : {"zoh", "tustin"}
        Default ``"zoh"`` (exact).
    state_names : tuple of str, optional
        Names of the nc states.

    Notes
    -----
    ``reset`` sets every state to zero: integrators and internal models start empty,
    filters at rest.  This is bumpless when the motion starts at rest at the measured
    angle (the start of every planned cycle), because the feed-forward and gravity
    terms act through ``D`` from the first sample.
    """

    def __init__(
        self,
        name: str,
        A: ArrayLike,
        B: ArrayLike,
        C: ArrayLike,
        D: ArrayLike,
        L: ArrayLike,
        *,
        dt_s: float,
        u_max_v: float,
        uses_velocity: bool = False,
        discretization: str = "zoh",
        state_names: tuple[str, ...] | None = None,
    ) -> None:
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
            raise ConfigError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        if not (isinstance(u_max_v, (int, float)) and math.isfinite(u_max_v) and u_max_v > 0):
            raise ConfigError(f"u_max_v must be a finite number > 0, got {u_max_v!r}")
        nc = int(np.shape(A)[0]) if np.size(A) else 0
        self.name = str(name)
        self.dt_s = float(dt_s)
        self.u_max_v = float(u_max_v)
        self.uses_velocity = bool(uses_velocity)
        self.discretization = discretization
        self.A = _matrix(A, "A", (nc, nc))
        self.B = _matrix(B, "B", (nc, N_W))
        self.C = _matrix(C, "C", (1, nc))
        self.D = _matrix(D, "D", (1, N_W))
        self.L = _matrix(L, "L", (nc, 1))
        self.state_names = (
            tuple(state_names) if state_names is not None else tuple(f"x{i}" for i in range(nc))
        )
        if len(self.state_names) != nc:
            raise ConfigError(f"state_names must hold {nc} names, got {len(self.state_names)}")
        self.Ad, self.Bd, self.Ld = discretize(self.A, self.B, self.L, self.dt_s, discretization)
        for m in (self.A, self.B, self.C, self.D, self.L, self.Ad, self.Bd, self.Ld):
            m.setflags(write=False)
        self._x = np.zeros((1, nc))

    @property
    def n_states(self) -> int:
        """``nc``."""
        return self.A.shape[0]

    @property
    def state(self) -> NDArray[np.float64]:
        """Current state, shape (batch, nc) (a copy)."""
        return self._x.copy()

    def reset(self, batch: int = 1) -> None:
        """Zero the state for ``batch`` rows (see Notes of the class)."""
        if not (isinstance(batch, (int, np.integer)) and batch >= 1):
            raise ConfigError(f"batch must be an integer >= 1, got {batch!r}")
        self._x = np.zeros((int(batch), self.n_states))

    def inputs(self, meas: Measurement, ref: Reference) -> NDArray[np.float64]:
        """Assemble ``w`` of :data:`W_LAYOUT`, shape (batch, 8)."""
        batch = self._x.shape[0]
        if self.uses_velocity and meas.omega is None:
            raise ConfigError(
                f"controller {self.name!r} needs measurement.omega (it uses the measured velocity)"
            )
        omega = meas.omega if meas.omega is not None else 0.0
        cols = (
            meas.theta,
            omega,
            ref.theta,
            ref.dtheta,
            ref.ddtheta,
            ref.dddtheta,
            ref.load_torque,
            ref.dload_torque,
        )
        try:
            return np.stack(
                [np.broadcast_to(np.asarray(c, dtype=float), (batch,)) for c in cols], axis=1
            )
        except ValueError as err:
            raise ConfigError(
                f"measurement and reference arrays must have shape ({batch},) after reset"
            ) from err

    def output(self, w: NDArray[np.float64]) -> NDArray[np.float64]:
        """Unsaturated command ``v`` [V], shape (batch,)."""
        return (_rowdot(self._x, self.C) + _rowdot(w, self.D))[:, 0]

    def step(self, meas: Measurement, ref: Reference) -> NDArray[np.float64]:
        """Advance one sample and return the saturated command ``u`` [V], shape (batch,)."""
        w = np.ascontiguousarray(self.inputs(meas, ref))
        self._x, u, _ = controller_step_rows(
            np.ascontiguousarray(self._x),
            w,
            self.Ad,
            self.Bd,
            self.C,
            self.D,
            self.Ld,
            self.u_max_v,
        )
        return u

    def kernel_args(self) -> tuple:
        """``(Ad, Bd, C, D, Ld, u_max_v)`` for :func:`cadel.control._kernel.controller_step_row`."""
        return (self.Ad, self.Bd, self.C, self.D, self.Ld, self.u_max_v)

    def __repr__(self) -> str:
        return f"LinearController(name={self.name!r}, nc={self.n_states}, dt_s={self.dt_s}, u_max_v={self.u_max_v})"
