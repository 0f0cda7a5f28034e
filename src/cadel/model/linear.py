"""The linearised plant used for controller design.

:class:`LinearPlant` is the small, array-only description every design function in
:mod:`cadel.control` works on.  It is produced by
:meth:`cadel.model.plant.DeviceModel.linearise` from the same parameters as the
nonlinear plant the simulator runs (one implementation of the physics); it can also be
built by hand (:func:`motor_plant`) for studies and tests.

Frame: the output shaft of one motor, winding positive (thesis eq. 2.3 with the sign of
errata 4).  Input ``u`` is the commanded armature voltage [V] before the driver; the
disturbance input ``d`` is the load torque on that motor's shaft [N*m] (positive opposes
winding, i.e. opposes flexion); output ``y`` is the motor angle [rad].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import control as ct
import numpy as np
from numpy.typing import NDArray

from cadel.errors import ConfigError


@dataclass(frozen=True)
class LinearPlant:
    """State-space model ``x' = A x + B u + E d``, ``y = C x`` of one motor and its share of the load.

    Attributes
    ----------
    A : ndarray, shape (n, n)
        State matrix [1/s and mixed units, see ``state_names``].
    B : ndarray, shape (n, 1)
        Voltage input matrix (per volt of command).
    E : ndarray, shape (n, 1)
        Load-torque input matrix (per N*m on the output shaft, positive opposing winding).
    C : ndarray, shape (1, n)
        Output matrix selecting the motor angle [rad].
    state_names : tuple of str
        Names of the states in order, e.g. ``("theta", "omega")`` or
        ``("theta", "omega", "u_drv")`` (``"i_a"`` with inductance).
    gain_rad_per_v_s : float
        Steady-state speed per volt, ``k_m`` of errata 2 [rad/(V*s)].
    time_constant_s : float
        Mechanical time constant ``T_m`` of errata 2 [s].
    volts_per_nm : float
        Command voltage that holds 1 N*m of load at standstill, ``R_a/(k_drv*k_t)``
        [V/(N*m)]: the gain of gravity compensation.
    driver_time_constant_s : float
        Time constant of the driver lag (eq. 2.12) [s]; 0 when not modelled.
    operating_elbow_angle_rad : float
        Elbow angle of the operating point [rad].
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    E: NDArray[np.float64]
    C: NDArray[np.float64]
    state_names: tuple[str, ...]
    gain_rad_per_v_s: float
    time_constant_s: float
    volts_per_nm: float
    driver_time_constant_s: float = 0.0
    operating_elbow_angle_rad: float = 0.0
    load_stiffness_nm_per_rad: float = field(default=0.0)

    def __post_init__(self) -> None:
        n = len(self.state_names)
        for name, mat, shape in (
            ("A", self.A, (n, n)),
            ("B", self.B, (n, 1)),
            ("E", self.E, (n, 1)),
            ("C", self.C, (1, n)),
        ):
            arr = np.asarray(mat, dtype=float)
            if arr.shape != shape:
                raise ConfigError(f"linear plant {name} must have shape {shape}, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ConfigError(f"linear plant {name} must be finite, got {arr.tolist()}")
            object.__setattr__(self, name, arr)

    @property
    def n_states(self) -> int:
        """Number of states ``n``."""
        return len(self.state_names)

    def to_ss(self) -> ct.StateSpace:
        """The plant from voltage to motor angle as a python-control ``StateSpace``."""
        return ct.ss(self.A, self.B, self.C, np.zeros((1, 1)))

    def reduced(self) -> LinearPlant:
        """The two-state (theta, omega) model of thesis eq. 3.34: driver and inductance neglected.

        The driver lag and the electrical pole are much faster than the mechanical
        pole, so the thesis designs on this model; the simulator still runs the full one.
        """
        if self.state_names[:2] != ("theta", "omega"):
            raise ConfigError(f"cannot reduce a plant with states {self.state_names}")
        if self.n_states == 2:
            return self
        return motor_plant(
            self.gain_rad_per_v_s,
            self.time_constant_s,
            volts_per_nm=self.volts_per_nm,
            load_stiffness_nm_per_rad=self.load_stiffness_nm_per_rad,
            inertia_kg_m2=self._inertia(),
            operating_elbow_angle_rad=self.operating_elbow_angle_rad,
        )

    def _inertia(self) -> float:
        # E[1] = -1/I for the (theta, omega) rows.
        return float(-1.0 / self.E[1, 0])


def motor_plant(
    gain_rad_per_v_s: float,
    time_constant_s: float,
    *,
    volts_per_nm: float = 1.0,
    inertia_kg_m2: float = 1.0,
    load_stiffness_nm_per_rad: float = 0.0,
    driver_time_constant_s: float = 0.0,
    operating_elbow_angle_rad: float = 0.0,
) -> LinearPlant:
    """The motor model of thesis eq. 3.34 (corrected by errata 2) as a :class:`LinearPlant`.

    ``theta' = omega``, ``omega' = -omega/T_m + (k_m/T_m) u_drv - (d + K_l*theta)/I``
    where ``K_l`` is the load stiffness (the slope of the gravity load with the motor
    angle at the operating point, usually negative: a softening spring).

    Parameters
    ----------
    gain_rad_per_v_s : float
        ``k_m`` [rad/(V*s)], > 0.
    time_constant_s : float
        ``T_m`` [s], > 0.
    volts_per_nm : float
        Gravity-compensation gain [V/(N*m)].
    inertia_kg_m2 : float
        Inertia seen by the load torque, output shaft [kg*m^2].
    load_stiffness_nm_per_rad : float
        ``dC_r/dtheta`` at the operating point [N*m/rad].
    driver_time_constant_s : float
        Driver lag ``T_drv`` [s]; > 0 adds the state ``u_drv`` (eq. 2.12, unit gain:
        the driver gain is already inside ``k_m``).
    operating_elbow_angle_rad : float
        Recorded with the model.

    Examples
    --------
    >>> p = motor_plant(0.53, 0.0086)
    >>> p.A.shape
    (2, 2)
    """
    for name, val in (
        ("gain_rad_per_v_s", gain_rad_per_v_s),
        ("time_constant_s", time_constant_s),
        ("inertia_kg_m2", inertia_kg_m2),
    ):
        if not (np.isfinite(val) and val > 0):
            raise ConfigError(f"{name} must be a finite number > 0, got {val!r}")
    if not (np.isfinite(driver_time_constant_s) and driver_time_constant_s >= 0):
        raise ConfigError(f"driver_time_constant_s must be >= 0, got {driver_time_constant_s!r}")
    a, b = 1.0 / time_constant_s, gain_rad_per_v_s / time_constant_s
    kl = load_stiffness_nm_per_rad / inertia_kg_m2
    if driver_time_constant_s > 0:
        td = driver_time_constant_s
        A = np.array([[0.0, 1.0, 0.0], [-kl, -a, b], [0.0, 0.0, -1.0 / td]])
        B = np.array([[0.0], [0.0], [1.0 / td]])
        E = np.array([[0.0], [-1.0 / inertia_kg_m2], [0.0]])
        C = np.array([[1.0, 0.0, 0.0]])
        names: tuple[str, ...] = ("theta", "omega", "u_drv")
    else:
        A = np.array([[0.0, 1.0], [-kl, -a]])
        B = np.array([[0.0], [b]])
        E = np.array([[0.0], [-1.0 / inertia_kg_m2]])
        C = np.array([[1.0, 0.0]])
        names = ("theta", "omega")
    return LinearPlant(
        A=A,
        B=B,
        E=E,
        C=C,
        state_names=names,
        gain_rad_per_v_s=float(gain_rad_per_v_s),
        time_constant_s=float(time_constant_s),
        volts_per_nm=float(volts_per_nm),
        driver_time_constant_s=float(driver_time_constant_s),
        operating_elbow_angle_rad=float(operating_elbow_angle_rad),
        load_stiffness_nm_per_rad=float(load_stiffness_nm_per_rad),
    )
