"""The device model and its nonlinear plant: one implementation of the physics.

:class:`DeviceModel` gathers the parameters (geometry, motor, driver, load) and gives
the static relations (load torque on each motor, cable tension, required torque and
voltage for a planned motion) and the linearised plant for design.
:class:`NonlinearPlant` integrates the same equations for the simulator and the
emulator.

Mechanics (errata 5, virtual work).  With taut, inextensible cables the forearm and the
motors move together: ``theta = theta(alpha)`` (same for both cables of the symmetric
device), ``theta' = J alpha'`` with ``J = dtheta/dalpha = -l'(alpha)/R > 0``.  The arm
equation ``I_e alpha'' + b alpha' + tau_g(alpha) = R J sum_i T_i`` and the motor equations
``I_m theta'' = k_t i_i - F_m theta' - R T_i`` give, for the shared degree of freedom::

    (n I_m + I_e/J^2) theta'' = sum_i (k_t i_i) - n F_m theta' - b theta'/J^2
                                 - tau_g/J + I_e J_alpha theta'^2 / J^4

so each of the ``n`` motors carries ``tau_g/(n J) = m g l_c l R / (n L M)`` of gravity (thesis
geometry), largest at full extension (errata 5), and the tension of cable ``i`` is
``T_i = (k_t i_i - F_m theta' + tau_f(theta') - I_m theta'') / R``.  A tension below the
pretension means the real cable would go slack: it is reported, not simulated.

One law per effect, whatever the entry point: the friction ``tau_f`` of each shaft is
:func:`cadel.model._kernels.friction_torque` (the coulomb-viscous, Stribeck and
load-dependent laws of Rhoban's BAM, :attr:`DeviceModel.friction`, with a linear zone
:attr:`DeviceModel.coulomb_zone_rad_s`, a model parameter, not a function of the
integration step); the gravity uses the load's local ``g``
(:attr:`~cadel.model.load.ForearmLoad.gravity_m_s2`); the motor's damping, gain and time
constant come from :class:`~cadel.model.motor.MotorParams`; the XL430's Present Load is
:meth:`DeviceModel.present_load`.

Long module: the device's equations in one place on purpose -- the parameters and
static relations (:class:`DeviceModel`), the linearisation for design and the nonlinear
plant (:class:`NonlinearPlant`) must not drift apart; the compiled arithmetic is in
:mod:`cadel.model._kernels`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from cadel.errors import ConfigError, GeometryError
from cadel.model import _friction

if TYPE_CHECKING:
    from types import ModuleType
# numba (cadel.model._kernels) is imported when a kernel is first used
# (NonlinearPlant._k), not with the model
from cadel.model.geometry import CableGeometry
from cadel.model.linear import LinearPlant
from cadel.model.load import ForearmLoad
from cadel.model.motor import (
    DriverParams,
    FrictionParams,
    MotorParams,
    friction_law,
    friction_torque,
    present_load_fraction,
)
from cadel.units import GAIN_DIVISORS, deg_to_rad, rpm_to_rad_s

if TYPE_CHECKING:
    from cadel.config import Scenario

FloatArray = NDArray[np.float64]

#: Upper bound of a forearm + hand inertia about the elbow [kg*m^2] (5 kg at 0.45 m).
MAX_FOREARM_INERTIA_KG_M2 = 1.0


def _friction_fields(scenario: Scenario) -> dict[str, Any]:
    """The friction fields of :class:`DeviceModel` from a validated scenario.

    ``device.friction.coulomb_nm`` and the older ``simulation.coulomb_friction_nm`` are one
    parameter, ``tau_c``: the one that is set gives it (the scenario refuses both
    non-zero, :meth:`cadel.config.schema.ScenarioModel._one_coulomb_key`).
    """
    fr = scenario.device.friction
    return {
        "coulomb_friction_nm": fr.coulomb_nm or scenario.simulation.coulomb_friction_nm,
        "friction_model": fr.model,
        "stribeck_friction_nm": fr.stribeck_nm,
        "stribeck_speed_rad_s": fr.stribeck_speed_rad_s,
        "stribeck_exponent": fr.stribeck_exponent,
        "load_friction_coefficient": fr.load_coefficient,
        "load_stribeck_coefficient": fr.load_stribeck_coefficient,
    }


@dataclass(frozen=True)
class DeviceModel:
    """All physical parameters of the device and patient, SI.

    Parameters
    ----------
    geometry : CableGeometry
        Cable geometry shared by the (symmetric) cables.
    motor : MotorParams
        Each servo's motor, output-shaft frame, pulley inertia included.
    driver : DriverParams
        Each servo's driver lag.
    load : ForearmLoad
        The patient's forearm + hand.
    n_motors : int
        Number of motors (cables) sharing the load.
    supply_voltage_v : float
        Supply voltage, the saturation of the command [V].
    pretension_n : float
        Minimum cable tension [N]; below it a cable counts as slack.
    mount_signs : tuple of int
        +1 (normal) or -1 (mirrored) per motor: the servo's CCW angle is
        ``mount_sign * theta``.
    range_of_motion_rad : tuple of float
        The patient's range of motion of the elbow angle [rad].
    max_speed_rad_s, max_accel_rad_s2 : float
        The patient's limits of elbow speed and acceleration.
    coulomb_friction_nm : float
        Dry (Coulomb, kinetic) friction ``tau_c`` of each motor's output shaft [N*m],
        >= 0 (0 = none): ``device.friction.coulomb_nm`` or, in older files,
        ``simulation.coulomb_friction_nm``.
    coulomb_zone_rad_s : float
        Half-width ``w_c`` of the friction's linear zone [rad/s], > 0; default 0.05 rad/s,
        chosen in :func:`cadel.model._kernels.coulomb_friction_torque`.
    friction_model : str
        The friction law (``device.friction.model``, a
        :class:`~cadel.model._friction.FrictionLaw` value): ``"coulomb-viscous"``
        (default: today's law, ``-tau_c`` with the linear zone, plus the motor's viscous
        ``F_m omega``), ``"stribeck"``, ``"load-dependent"`` or
        ``"stribeck-load-dependent"`` (BAM M1-M4; the equations in
        :func:`cadel.model._kernels.friction_torque`).
    stribeck_friction_nm : float
        Static (breakaway) level ``tau_s`` at standstill [N*m], >= ``coulomb_friction_nm``
        (Stribeck laws only; 0 otherwise).
    stribeck_speed_rad_s : float
        Stribeck speed ``w_s`` [rad/s of the output shaft], > 0.
    stribeck_exponent : float
        Stribeck exponent ``alpha``, in [1, 10].
    load_friction_coefficient : float
        ``K_l`` >= 0: friction [N*m] per N*m of BAM's gearbox torque
        ``|k_t i_a - tau_e|`` (load laws only; 0 otherwise).
    load_stribeck_coefficient : float
        ``K_ls`` >= 0: the Stribeck part of the load term (``stribeck-load-dependent``
        only; 0 otherwise).
    position_gain_divisors : tuple of int
        ``(P, I, D)``: what the servos' firmware divides its Position PID table values by
        (``device.servo``; the e-manual's 128, 65536, 16 by default), read by the servo
        loop of :mod:`cadel.model.servo` wherever a position-mode servo is predicted.

    The local gravity is the load's (:attr:`ForearmLoad.gravity_m_s2`, also
    :attr:`gravity_m_s2` here).
    """

    geometry: CableGeometry
    motor: MotorParams
    driver: DriverParams
    load: ForearmLoad
    n_motors: int = 2
    supply_voltage_v: float = 12.0
    pretension_n: float = 2.0
    mount_signs: tuple[int, ...] = (1, -1)
    range_of_motion_rad: tuple[float, float] = (math.radians(-65), math.radians(65))
    max_speed_rad_s: float = math.radians(60)
    max_accel_rad_s2: float = math.radians(120)
    coulomb_friction_nm: float = 0.0
    coulomb_zone_rad_s: float = _friction.COULOMB_ZONE_RAD_S
    friction_model: str = _friction.FrictionLaw.COULOMB_VISCOUS.value
    stribeck_friction_nm: float = 0.0
    stribeck_speed_rad_s: float = _friction.STRIBECK_SPEED_RAD_S
    stribeck_exponent: float = _friction.STRIBECK_EXPONENT
    load_friction_coefficient: float = 0.0
    load_stribeck_coefficient: float = 0.0
    position_gain_divisors: tuple[int, int, int] = (
        GAIN_DIVISORS["position_p_gain"],
        GAIN_DIVISORS["position_i_gain"],
        GAIN_DIVISORS["position_d_gain"],
    )

    def __post_init__(self) -> None:
        if not (math.isfinite(self.coulomb_friction_nm) and self.coulomb_friction_nm >= 0):
            raise ConfigError(
                "device.friction.coulomb_nm (simulation.coulomb_friction_nm in older files) "
                f"must be a finite number >= 0, got {self.coulomb_friction_nm!r}"
            )
        if not (math.isfinite(self.coulomb_zone_rad_s) and self.coulomb_zone_rad_s > 0):
            raise ConfigError(
                f"coulomb_zone_rad_s must be a finite number > 0, got {self.coulomb_zone_rad_s!r}"
            )
        _ = self.friction  # validates the friction law's fields (ConfigError)
        if self.n_motors < 1:
            raise ConfigError(f"device.n_motors must be >= 1, got {self.n_motors}")
        if len(self.mount_signs) != self.n_motors:
            raise ConfigError(
                f"device.motor_mounting must list {self.n_motors} entries, got {len(self.mount_signs)}"
            )
        self.geometry.check_range(*self.range_of_motion_rad, what="patient's range of motion")

    # -- construction ------------------------------------------------------------------
    @classmethod
    def from_scenario(cls, scenario: Scenario) -> DeviceModel:
        """Build the model from a validated scenario (edge units -> SI here, once)."""
        dev, pat = scenario.device, scenario.patient
        m = dev.motor
        extra = dev.pulley.inertia_kg_m2
        if m.estimate == "datasheet":
            motor = MotorParams.from_datasheet(
                stall_torque_nm=m.stall_torque_nm,
                stall_current_a=m.stall_current_a,
                no_load_speed_rad_s=float(rpm_to_rad_s(m.no_load_speed_rpm)),
                voltage_v=m.datasheet_voltage_v,
                rotor_inertia_kg_m2=m.rotor_inertia_kg_m2,
                gear_ratio=dev.gearbox.ratio,
                extra_inertia_kg_m2=extra,
                inductance_h=m.armature_inductance_h,
            )
        else:
            motor = MotorParams(
                torque_constant_nm_per_a=m.torque_constant_nm_per_a,
                back_emf_v_s_per_rad=m.torque_constant_nm_per_a,
                resistance_ohm=m.resistance_ohm,
                friction_nm_s_per_rad=m.friction_nm_s_per_rad,
                inertia_kg_m2=dev.gearbox.ratio**2 * m.rotor_inertia_kg_m2 + extra,
                inductance_h=m.armature_inductance_h,
                gear_ratio=dev.gearbox.ratio,
            )
        cab = dev.cable
        geometry = CableGeometry(
            exit_point_m=(float(cab.exit_point_m[0]), float(cab.exit_point_m[1])),
            anchor_distance_m=cab.anchor_distance_m,
            anchor_offset_m=cab.anchor_offset_m,
            pulley_radius_m=dev.pulley.radius_m,
            zero_elbow_angle_rad=float(deg_to_rad(cab.zero_elbow_angle_deg)),
        )
        load = ForearmLoad(
            mass_kg=pat.forearm_mass_kg,
            com_distance_m=pat.com_distance_m,
            gyration_radius_m=pat.gyration_radius_m,
            joint_damping_nm_s_per_rad=pat.joint_damping_nm_s_per_rad,
            gravity_m_s2=dev.gravity_m_s2,
        )
        lo, hi = pat.range_of_motion_deg
        return cls(
            geometry=geometry,
            motor=motor,
            driver=DriverParams(dev.driver.gain, dev.driver.time_constant_s),
            load=load,
            n_motors=dev.n_motors,
            supply_voltage_v=dev.supply_voltage_v,
            pretension_n=cab.pretension_n,
            mount_signs=tuple(1 if s == "normal" else -1 for s in dev.motor_mounting),
            range_of_motion_rad=(float(deg_to_rad(lo)), float(deg_to_rad(hi))),
            max_speed_rad_s=float(deg_to_rad(pat.max_speed_deg_s)),
            max_accel_rad_s2=float(deg_to_rad(pat.max_acceleration_deg_s2)),
            position_gain_divisors=(
                dev.servo.position_p_gain_divisor,
                dev.servo.position_i_gain_divisor,
                dev.servo.position_d_gain_divisor,
            ),
            **_friction_fields(scenario),
        )

    @property
    def friction(self) -> FrictionParams:
        """The friction law of each output shaft and its parameters (validated), SI."""
        return FrictionParams(
            law=friction_law(self.friction_model),
            coulomb_nm=self.coulomb_friction_nm,
            zone_rad_s=self.coulomb_zone_rad_s,
            stribeck_nm=self.stribeck_friction_nm,
            stribeck_speed_rad_s=self.stribeck_speed_rad_s,
            stribeck_exponent=self.stribeck_exponent,
            load_coefficient=self.load_friction_coefficient,
            load_stribeck_coefficient=self.load_stribeck_coefficient,
        )

    def with_load(self, **changes: float) -> DeviceModel:
        """A copy with load parameters changed, e.g. ``with_load(mass_kg=1.8)`` or
        ``with_load(gravity_m_s2=9.78)``."""
        return replace(self, load=replace(self.load, **changes))

    @property
    def gravity_m_s2(self) -> float:
        """The local gravity every gravity torque of this model uses [m/s^2] (the load's)."""
        return self.load.gravity_m_s2

    # -- the servo's view ----------------------------------------------------------------
    def stall_torque_nm(self, supply_voltage_v: float) -> float:
        """Stall torque of one servo at a supply voltage, ``k_t k_drv V / R_a`` [N*m]: full
        duty applies ``k_drv V`` to the armature (the full scale of Present Load)."""
        return float(self.motor.stall_torque_nm(supply_voltage_v * self.driver.gain))

    def present_load(
        self, motor_torque_nm: ArrayLike, supply_voltage_v: float
    ) -> FloatArray | float:
        """Present Load of each servo as a signed fraction of full scale (-1 .. 1).

        The motor torque over :meth:`stall_torque_nm` at the *present* supply, clipped
        (:func:`cadel.model.motor.present_load_fraction`, where the scaling is cited).
        """
        return present_load_fraction(motor_torque_nm, self.stall_torque_nm(supply_voltage_v))

    def cable_tension_from_load(
        self,
        load_fraction: ArrayLike,
        supply_voltage_v: ArrayLike,
        motor_speed_rad_s: ArrayLike,
        elbow_angle_rad: ArrayLike = math.nan,
        motor_accel_rad_s2: ArrayLike = 0.0,
    ) -> FloatArray:
        """Each cable's tension inferred from its servo's Present Load [N].

        The shaft balance of :meth:`NonlinearPlant.outputs` (module docstring,
        ``R T_i = k_t i_i - F_m theta' + tau_f(theta') - I_m theta''``) with the motor
        torque read back from Present Load, ``k_t i = load x`` :meth:`stall_torque_nm` at
        the present supply (the inverse of :meth:`present_load`).  No acceleration is
        measured: give the shaft's (a filtered derivative of Present Velocity, or the
        reference's); the rotor's ``I_m theta''`` is about 1.5 N of tension RMS on the
        default 4.5 s cycle, so leaving it out (0) is a quasi-static estimate, off by that
        much while the arm accelerates.  The friction is the
        model's law (:attr:`friction`), with BAM's gearbox torque taken against the
        forearm's share at ``elbow_angle_rad``.  A value at or below
        :attr:`pretension_n` means that cable is slack or about to be.  What the servo
        reports is an inference from its output stage (``xl430-protocol2.md`` §1), so this
        is an estimate, to 0.1 % of the stall torque over the pulley radius.

        Parameters
        ----------
        load_fraction : array_like, shape (n,) or (rows, n)
            Present Load of each servo as a signed fraction of full scale (-1 .. 1).
        supply_voltage_v : array_like, broadcast with ``load_fraction``
            Present Input Voltage [V].
        motor_speed_rad_s : array_like, broadcast with ``load_fraction``
            Output-shaft speed [rad/s].
        elbow_angle_rad : float or array_like, broadcast with ``load_fraction``
            The elbow angle [rad] (NaN: not known; only the load-dependent friction laws
            read it).
        motor_accel_rad_s2 : array_like, broadcast with ``load_fraction``
            Output-shaft acceleration [rad/s^2] (0: quasi-static).

        Returns
        -------
        ndarray, the broadcast shape [N]
        """
        frac, v, w, acc = np.broadcast_arrays(
            np.asarray(load_fraction, dtype=float),
            np.asarray(supply_voltage_v, dtype=float),
            np.asarray(motor_speed_rad_s, dtype=float),
            np.asarray(motor_accel_rad_s2, dtype=float),
        )
        stall = np.asarray(self.motor.stall_torque_nm(1.0) * self.driver.gain) * v
        tau_m = frac * stall
        a = np.asarray(elbow_angle_rad, dtype=float)
        known = np.isfinite(a)
        tau_e = np.where(known, self.motor_load_torque(np.where(known, a, 0.0)), 0.0)
        tau_f = friction_torque(w, np.abs(tau_m - tau_e), self.friction)
        load = tau_m - self.motor.friction_nm_s_per_rad * w + tau_f - self.motor.inertia_kg_m2 * acc
        return np.asarray(load / self.geometry.pulley_radius_m, dtype=float)

    # -- static relations ------------------------------------------------------------
    def reflected_inertia(self, elbow_angle_rad: ArrayLike) -> FloatArray:
        """Forearm inertia reflected to each motor's shaft, ``I_e / (n J^2)`` [kg*m^2]."""
        _, J, _, _ = self.geometry.motor_angle_derivatives(elbow_angle_rad)
        return self.load.inertia_kg_m2 / (self.n_motors * J * J)

    def motor_load_torque(
        self,
        elbow_angle_rad: ArrayLike,
        elbow_speed_rad_s: ArrayLike = 0.0,
        elbow_accel_rad_s2: ArrayLike = 0.0,
    ) -> FloatArray:
        """Torque the arm puts on each motor's shaft through its cable, ``R T`` [N*m].

        At rest this is the gravity load ``tau_g / (n J)`` (errata 5).
        """
        _, J, _, _ = self.geometry.motor_angle_derivatives(elbow_angle_rad)
        tau = self.load.elbow_torque(elbow_angle_rad, elbow_speed_rad_s, elbow_accel_rad_s2)
        return tau / (self.n_motors * J)

    def cable_tension(
        self,
        elbow_angle_rad: ArrayLike,
        elbow_speed_rad_s: ArrayLike = 0.0,
        elbow_accel_rad_s2: ArrayLike = 0.0,
    ) -> FloatArray:
        """Tension each cable needs for a motion, ``tau_elbow / (n |dl/dalpha|)`` [N]."""
        return (
            self.motor_load_torque(elbow_angle_rad, elbow_speed_rad_s, elbow_accel_rad_s2)
            / self.geometry.pulley_radius_m
        )

    def motor_kinematics(
        self,
        elbow_angle_rad: ArrayLike,
        elbow_speed_rad_s: ArrayLike,
        elbow_accel_rad_s2: ArrayLike,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Motor angle, speed and acceleration for an elbow motion (chain rule)."""
        th, J, Ja, _ = self.geometry.motor_angle_derivatives(elbow_angle_rad)
        ad = np.asarray(elbow_speed_rad_s, dtype=float)
        add = np.asarray(elbow_accel_rad_s2, dtype=float)
        return th, J * ad, J * add + Ja * ad * ad

    def required_motor_torque(
        self,
        elbow_angle_rad: ArrayLike,
        elbow_speed_rad_s: ArrayLike,
        elbow_accel_rad_s2: ArrayLike,
    ) -> FloatArray:
        """Torque each motor must produce for a motion, ``I_m theta'' + F_m theta' + R T`` [N*m]."""
        _, thd, thdd = self.motor_kinematics(elbow_angle_rad, elbow_speed_rad_s, elbow_accel_rad_s2)
        m = self.motor
        return (
            m.inertia_kg_m2 * thdd
            + m.friction_nm_s_per_rad * thd
            + self.motor_load_torque(elbow_angle_rad, elbow_speed_rad_s, elbow_accel_rad_s2)
        )

    def required_voltage(
        self,
        elbow_angle_rad: ArrayLike,
        elbow_speed_rad_s: ArrayLike,
        elbow_accel_rad_s2: ArrayLike,
    ) -> FloatArray:
        """Command voltage each motor needs for a motion (quasi-static electrical part) [V]."""
        _, thd, _ = self.motor_kinematics(elbow_angle_rad, elbow_speed_rad_s, elbow_accel_rad_s2)
        tau = self.required_motor_torque(elbow_angle_rad, elbow_speed_rad_s, elbow_accel_rad_s2)
        m = self.motor
        u_arm = m.resistance_ohm * tau / m.torque_constant_nm_per_a + m.back_emf_v_s_per_rad * thd
        return u_arm / self.driver.gain

    @property
    def volts_per_nm(self) -> float:
        """Command voltage that holds 1 N*m at standstill, ``R_a / (k_drv k_t)`` [V/(N*m)]."""
        return self.motor.resistance_ohm / (self.driver.gain * self.motor.torque_constant_nm_per_a)

    # -- linearisation ---------------------------------------------------------------
    def linearise(
        self,
        elbow_angle_rad: float | None = None,
        *,
        include_driver: bool = True,
        include_load: bool = True,
    ) -> LinearPlant:
        """The linearised plant of one motor with its share of the arm, at rest at ``alpha``.

        Same parameters as :class:`NonlinearPlant`.  Per motor: inertia
        ``I_m + I_e/(n J^2)``, viscous friction ``F_m + b/(n J^2)``, and the slope of the
        gravity load with the motor angle as a (softening) stiffness; the gravity load
        itself enters through ``E``.  With ``include_driver`` the driver lag is a state.
        The armature inductance, when set, is neglected here (its pole is far faster).

        The dry friction of every law (:attr:`DeviceModel.friction`: Coulomb, Stribeck,
        load-dependent) is left out, as the Coulomb friction always was: it is
        non-smooth at standstill, where a design model is taken (its slope there,
        ``tau_fm / w_c`` inside the linear zone, is the regulariser's, not the device's
        damping), and away from it a level ``-tau_fm sign(omega)`` that is constant in
        the speed (the Stribeck term's slope has died out beyond ``w_s``).  The design
        treats it as part of the load torque ``d`` (input ``E``), the disturbance the
        controller rejects; only the motor's viscous ``F_m`` enters the matrices.

        Parameters
        ----------
        elbow_angle_rad : float, optional
            Operating point; default the reference pose ``alpha_0``.
        include_driver : bool
            Keep the driver lag ``u_drv`` as a third state.
        include_load : bool
            Include the reflected arm inertia, damping and gravity stiffness.
        """
        a = (
            self.geometry.zero_elbow_angle_rad
            if elbow_angle_rad is None
            else float(elbow_angle_rad)
        )
        m = self.motor
        load_inertia, load_damping, stiff = 0.0, 0.0, 0.0
        if include_load:
            _, J_a, Ja_a, _ = self.geometry.motor_angle_derivatives(a)
            J, Ja = float(J_a), float(Ja_a)
            n = self.n_motors
            # the arm's share reflected to one motor: I_e/(n J^2), b/(n J^2)
            load_inertia = self.load.inertia_kg_m2 / (n * J * J)
            load_damping = self.load.joint_damping_nm_s_per_rad / (n * J * J)
            # C_r(alpha) = tau_g / (n J); dC_r/dtheta = (dC_r/dalpha) / J
            tg = float(self.load.gravity_torque(a))
            dtg = float(self.load.gravity_torque_slope(a))
            stiff = ((dtg * J - tg * Ja) / (n * J * J)) / J
        inertia = m.inertia_kg_m2 + load_inertia
        # the motor's own derivation (errata 2), with the reflected joint damping
        km = m.gain_rad_per_v_s(self.driver, load_damping)
        tm = m.time_constant_s(inertia, load_damping)
        from cadel.model.linear import motor_plant

        return motor_plant(
            km,
            tm,
            volts_per_nm=self.volts_per_nm,
            inertia_kg_m2=inertia,
            load_stiffness_nm_per_rad=stiff,
            driver_time_constant_s=self.driver.time_constant_s if include_driver else 0.0,
            operating_elbow_angle_rad=a,
            load_inertia_kg_m2=load_inertia,
            load_damping_nm_s_per_rad=load_damping,
        )


@dataclass(frozen=True)
class PlantOutputs:
    """Physical signals of a plant state, batched.

    Attributes (shapes ``(batch, n_motors)`` unless noted)
    ------------------------------------------------------
    motor_angle_rad, motor_speed_rad_s, motor_accel_rad_s2
        Output-shaft motion of each motor, winding positive.
    armature_voltage_v, current_a, motor_torque_nm
        Driver output, armature current and electromagnetic torque of each motor.
    load_torque_nm
        Torque of the cable on each shaft, ``R T`` [N*m].
    cable_tension_n
        Tension of each cable [N] (coupled plant; zero when uncoupled).
    elbow_angle_rad, elbow_speed_rad_s : shape (batch,)
        The forearm (coupled plant; NaN when uncoupled).
    """

    motor_angle_rad: FloatArray
    motor_speed_rad_s: FloatArray
    motor_accel_rad_s2: FloatArray
    armature_voltage_v: FloatArray
    current_a: FloatArray
    motor_torque_nm: FloatArray
    load_torque_nm: FloatArray
    cable_tension_n: FloatArray
    elbow_angle_rad: FloatArray
    elbow_speed_rad_s: FloatArray


@dataclass
class _Layout:
    n_dof: int
    n_motors: int
    has_driver: bool
    has_current: bool
    dof_of_motor: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def theta(self) -> slice:
        return slice(0, self.n_dof)

    @property
    def omega(self) -> slice:
        return slice(self.n_dof, 2 * self.n_dof)

    @property
    def udrv(self) -> slice:
        s = 2 * self.n_dof
        return slice(s, s + (self.n_motors if self.has_driver else 0))

    @property
    def current(self) -> slice:
        s = self.udrv.stop
        return slice(s, s + (self.n_motors if self.has_current else 0))

    @property
    def n_states(self) -> int:
        return self.current.stop


def fit_in_inverse_inertia(
    blocks: Any, s_lo: float, s_hi: float, tol: float = 1e-13
) -> tuple[FloatArray, float, float]:
    """Polynomial fit of exact step blocks over the inverse inertia ``s`` in [s_lo, s_hi].

    ``blocks(s)`` returns an array (an entire function of ``s``: a matrix exponential);
    the fit is interpolation at Chebyshev nodes of growing degree until it matches
    ``blocks`` to ``tol`` (relative) at check points.

    Returns
    -------
    coeffs : ndarray, shape (K, *blocks(s).shape)
        Monomial coefficients in the normalised ``z = (s - s_mid) / s_half``.
    s_mid, s_half : float
    """
    s_mid, s_half = 0.5 * (s_lo + s_hi), 0.5 * (s_hi - s_lo)
    if s_half <= 0:
        return np.asarray(blocks(s_mid))[None], s_mid, s_half
    for deg in (6, 9, 12, 16, 20):
        nodes = np.cos(np.pi * (np.arange(deg + 1) + 0.5) / (deg + 1))
        vals = np.stack([blocks(s_mid + s_half * z) for z in nodes])
        V = np.vander(nodes, deg + 1, increasing=True)
        coeffs = np.linalg.solve(V, vals.reshape(deg + 1, -1)).reshape((deg + 1, *vals.shape[1:]))
        worst = 0.0
        for z in np.linspace(-1, 1, 7):
            exact = blocks(s_mid + s_half * z)
            approx = np.tensordot(z ** np.arange(deg + 1), coeffs, axes=1)
            worst = max(
                worst, float(np.max(np.abs(approx - exact)) / max(1.0, np.max(np.abs(exact))))
            )
        if worst < tol:
            break
    return coeffs, s_mid, s_half


def split_blocks(coeffs: FloatArray) -> tuple[FloatArray, NDArray[np.int64], FloatArray]:
    """Split a fit of :func:`fit_in_inverse_inertia` for the kernel: ``(c0, var, cvar)``.

    Entries that do not change over the range (driver and electrical rows, the angle
    column: about half of them) form one constant ``c0`` (n, m); the others are kept
    as indices ``var`` (n_var, 2) with their monomial coefficients ``cvar`` (K, n_var),
    so a step evaluates only the polynomials that matter.
    """
    scale = np.maximum(1.0, np.abs(coeffs[0]))
    varying = np.max(np.abs(coeffs[1:]), axis=0, initial=0.0) > 1e-15 * scale
    c0 = np.ascontiguousarray(np.where(varying, 0.0, coeffs[0]))
    var = np.ascontiguousarray(np.argwhere(varying).astype(np.int64).reshape(-1, 2))
    cvar = np.ascontiguousarray(coeffs[:, varying]).reshape(coeffs.shape[0], -1)
    return c0, var, cvar


#: Most equal plant steps a period is cut into for the dry friction's zone
#: (:meth:`NonlinearPlant.friction_substeps`): 1000 in a 1 ms period is a 1 us step,
#: beyond it a simulation takes hours and the friction is refused instead.
MAX_FRICTION_SUBSTEPS = 1000


class NonlinearPlant:
    """The device's nonlinear dynamics, batched, integrated exactly in its linear part.

    Parameters
    ----------
    model : DeviceModel
        Parameters (nominal).
    coupled : bool
        ``True``: the motors wind cables on one forearm (one mechanical degree of
        freedom, gravity and inertia shared).  ``False``: independent unloaded motors
        (a servo on the bench).
    n_motors : int, optional
        Number of motors; default ``model.n_motors``.
    loads : sequence of ForearmLoad, optional
        One load per batch row (e.g. forearm-mass variants); default the model's load
        for every row.  Motor, driver and geometry are common to the batch.

    Notes
    -----
    State per row: ``[theta (n_dof), omega (n_dof), u_drv (n_motors, if T_drv > 0),
    i_a (n_motors, if L_a > 0)]`` with ``n_dof = 1`` coupled, ``n_motors`` uncoupled.
    The part that is linear with constant coefficients (motor, driver, nominal inertia)
    is integrated exactly with the matrix exponential over a step with the input held
    (zero-order hold); the rest (gravity, the variation of the reflected inertia, the
    centripetal term, the dry friction of :attr:`DeviceModel.friction`) is an
    acceleration ``N(x)`` held to first order
    across the step (ETD2: predictor-corrector for a lone :meth:`step`, the multistep
    form in the simulator's loop), so the scheme is exact for the linear motor and
    second order in the nonlinear terms.
    """

    def __init__(
        self,
        model: DeviceModel,
        *,
        coupled: bool = True,
        n_motors: int | None = None,
        loads: Any = None,
    ) -> None:
        self.model = model
        self.coupled = coupled
        self.n_motors = model.n_motors if n_motors is None else int(n_motors)
        if self.n_motors < 1:
            raise ConfigError(f"n_motors must be >= 1, got {self.n_motors}")
        m = model.motor
        n_dof = 1 if coupled else self.n_motors
        self._lay = _Layout(
            n_dof=n_dof,
            n_motors=self.n_motors,
            has_driver=model.driver.time_constant_s > 0,
            has_current=m.inductance_h > 0,
            dof_of_motor=np.zeros(self.n_motors, dtype=np.int64)
            if coupled
            else np.arange(self.n_motors),
        )
        loads = [model.load] if loads is None else list(loads)
        if not loads:
            raise ConfigError("loads must hold at least one ForearmLoad")
        for ld in loads:
            if ld.inertia_kg_m2 > MAX_FOREARM_INERTIA_KG_M2:
                raise ConfigError(
                    f"the forearm inertia {ld.inertia_kg_m2:.3g} kg*m^2 (mass * gyration radius^2) "
                    f"exceeds {MAX_FOREARM_INERTIA_KG_M2} kg*m^2, beyond any human forearm"
                )
        self._loads = loads
        self._mass = np.array([ld.mass_kg for ld in loads])
        self._lc = np.array([ld.com_distance_m for ld in loads])
        self._ie = np.array([ld.inertia_kg_m2 for ld in loads])
        self._b = np.array([ld.joint_damping_nm_s_per_rad for ld in loads])
        self._g = np.array([ld.gravity_m_s2 for ld in loads])
        self._cache: dict[tuple[float, object], tuple] = {}
        self._params: tuple | None = None
        self._rhs: tuple[FloatArray, FloatArray] | None = None
        #: step arguments by step length (friction checked): the per-step cost of a lone
        #: row (the emulator, the simulated device) is then the kernel call itself
        self._step_args: dict[float, tuple] = {}
        self._kern: ModuleType | None = None
        #: any dry friction (the outputs' cable balance then asks the kernels for it)
        self._friction_on = model.friction.active

    # -- layout --------------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        """Number of states per batch row."""
        return self._lay.n_states

    @property
    def batch_params(self) -> int:
        """Number of load variants (1 = the same load for every row)."""
        return len(self._loads)

    @property
    def state_names(self) -> tuple[str, ...]:
        lay = self._lay
        dofs = [""] if self.coupled else [str(i + 1) for i in range(lay.n_dof)]
        mots = [str(i + 1) for i in range(self.n_motors)]
        names = [f"theta{d}" for d in dofs] + [f"omega{d}" for d in dofs]
        if lay.has_driver:
            names += [f"u_drv{i}" for i in mots]
        if lay.has_current:
            names += [f"i_a{i}" for i in mots]
        return tuple(names)

    def initial_state(
        self,
        batch: int = 1,
        elbow_angle_rad: float | None = None,
        motor_angle_rad: float | None = None,
        *,
        hold: bool = False,
    ) -> FloatArray:
        """A state at rest, shape ``(batch, n_states)``.

        Coupled: at the elbow angle given (default ``alpha_0``, motor angle 0).
        Uncoupled: every motor at ``motor_angle_rad`` (default 0).
        With ``hold`` the driver output (and current) start at the values that hold
        the gravity load, as when the device was already holding the arm; otherwise
        they start at 0 and the arm begins to sag until the controller acts.
        """
        self._check_batch(batch)
        x = np.zeros((batch, self.n_states))
        lay = self._lay
        if self.coupled:
            a = (
                self.model.geometry.zero_elbow_angle_rad
                if elbow_angle_rad is None
                else elbow_angle_rad
            )
            x[:, lay.theta] = float(self.model.geometry.motor_angle(a))
            if hold:
                m = self.model.motor
                c_r = self._mass * self._g * self._lc * np.cos(a)
                _, J, _, _ = self.model.geometry.motor_angle_derivatives(a)
                cur = c_r / (self.n_motors * float(J)) / m.torque_constant_nm_per_a
                cur = np.broadcast_to(cur, (batch,))[:, None]
                if lay.has_driver:
                    x[:, lay.udrv] = cur * m.resistance_ohm
                if lay.has_current:
                    x[:, lay.current] = cur
        elif motor_angle_rad is not None:
            x[:, lay.theta] = motor_angle_rad
        return x

    def _check_batch(self, batch: int) -> None:
        if self.batch_params not in (1, batch):
            raise ConfigError(
                f"batch must be {self.batch_params} (one row per load variant), got {batch}"
            )

    # -- exact discretisation ------------------------------------------------------------
    def linear_matrices(self, inv_inertia: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Continuous ``A`` (n_x, n_x), ``B`` (n_x, n_motors), ``G`` (n_x, n_dof) for a
        frozen inverse inertia ``s = 1/I_dof`` of every dof.

        ``omega' = s * (sum_i k_t i_i - F_m omega) + N`` is the linear part; ``N`` (gravity,
        joint damping, centripetal term, friction and the change of ``s`` within a step)
        enters through ``G``.
        """
        lay, m, drv = self._lay, self.model.motor, self.model.driver
        nx, nd, nm = lay.n_states, lay.n_dof, self.n_motors
        A = np.zeros((nx, nx))
        B = np.zeros((nx, nm))
        G = np.zeros((nx, nd))
        kt, ke, ra = m.torque_constant_nm_per_a, m.back_emf_v_s_per_rad, m.resistance_ohm
        th, om, ud, cu = lay.theta, lay.omega, lay.udrv, lay.current
        for d in range(nd):
            A[th.start + d, om.start + d] = 1.0
            G[om.start + d, d] = 1.0
        for i in range(nm):
            w = om.start + int(lay.dof_of_motor[i])
            # the applied voltage, either the driver state or k_drv u directly
            if lay.has_driver:
                A[ud.start + i, ud.start + i] = -1.0 / drv.time_constant_s
                B[ud.start + i, i] = drv.gain / drv.time_constant_s
            if lay.has_current:
                c = cu.start + i
                A[c, c] = -ra / m.inductance_h
                A[c, w] += -ke / m.inductance_h
                if lay.has_driver:
                    A[c, ud.start + i] = 1.0 / m.inductance_h
                else:
                    B[c, i] = drv.gain / m.inductance_h
                A[w, c] += kt * inv_inertia
            else:
                A[w, w] += -kt * ke / ra * inv_inertia
                if lay.has_driver:
                    A[w, ud.start + i] += kt / ra * inv_inertia
                else:
                    B[w, i] += drv.gain * kt / ra * inv_inertia
            A[w, w] += -m.friction_nm_s_per_rad * inv_inertia
        return A, B, G

    def _exact_blocks(self, inv_inertia: float, dt_s: float) -> FloatArray:
        """``[Phi, Gamma_B, Gamma1_G, Gamma2_G/h]`` side by side, shape (n_x, n_x + n_u + 2 n_g).

        ``x+ = Phi x + Gamma_B u + Gamma1_G N0 + Gamma2_G/h (N1 - N0)`` integrates
        ``x' = A x + B u + G N(t)`` exactly for ``u`` constant and ``N`` linear in time
        (one augmented matrix exponential).
        """
        A, B, G = self.linear_matrices(inv_inertia)
        nx, nu, ng = A.shape[0], B.shape[1], G.shape[1]
        size = nx + nu + 2 * ng
        M = np.zeros((size, size))
        M[:nx, :nx] = A
        M[:nx, nx : nx + nu] = B
        M[:nx, nx + nu : nx + nu + ng] = G
        M[nx + nu : nx + nu + ng, nx + nu + ng :] = np.eye(ng)
        E = scipy.linalg.expm(M * dt_s)
        out = E[:nx, :].copy()
        out[:, nx + nu + ng :] /= dt_s
        return out

    def inv_inertia_range(self) -> tuple[float, float]:
        """Bounds of ``s = 1/I_dof`` over the reachable poses of every load variant."""
        m = self.model
        mot_per_dof = self.n_motors if self.coupled else 1
        s_hi = 1.0 / (mot_per_dof * m.motor.inertia_kg_m2)
        if not self.coupled:
            return s_hi, s_hi
        lo, hi = m.geometry.monotone_range_rad
        a = np.linspace(lo + 0.02 * (hi - lo), hi - 0.02 * (hi - lo), 400)
        _, J, _, _ = m.geometry.motor_angle_derivatives(a)
        # a bound that does not depend on the batch's loads, so that every batch uses the
        # same fit and a row equals its single run bit for bit
        i_max = (
            mot_per_dof * m.motor.inertia_kg_m2 + MAX_FOREARM_INERTIA_KG_M2 / float(np.min(J)) ** 2
        )
        return 1.0 / i_max, s_hi

    def discretise(self, dt_s: float) -> tuple[FloatArray, float, float]:
        """Polynomial fit in the inverse inertia of the exact step blocks.

        The exact step for a frozen inertia is an entire function of ``s = 1/I_dof``;
        a Chebyshev fit over the reachable range (checked to 1e-13 relative) lets a batch
        of rows with different poses use exact exponentials at the cost of a few
        matrix products.

        Returns
        -------
        coeffs : ndarray, shape (K, n_x, n_x + n_u + 2 n_g)
            Monomial coefficients in the normalised ``z = (s - s_mid) / s_half``.
        s_mid, s_half : float
        """
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ConfigError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        key = (float(dt_s), 0)
        if key in self._cache:
            c, s_mid, s_half = self._cache[key]
            return c, float(s_mid), float(s_half)
        s_lo, s_hi = self.inv_inertia_range()
        coeffs, s_mid, s_half = fit_in_inverse_inertia(
            lambda s: self._exact_blocks(s, dt_s), s_lo, s_hi
        )
        self._cache[key] = (coeffs, s_mid, s_half)
        return coeffs, s_mid, s_half

    def cache_get(self, key: tuple) -> Any:
        """A discretisation cached on this plant (``None`` if absent): the step blocks
        depend only on the plant, the step and, for a closed loop, the controller."""
        return self._cache.get(key)

    def cache_put(self, key: tuple, value: tuple) -> None:
        self._cache[key] = value

    # -- the compiled kernels (cadel.model._kernels) -------------------------------------
    def _kernel_params(self) -> tuple[FloatArray, FloatArray, NDArray[np.int64], FloatArray]:
        if self._params is None:
            g, m, drv = self.model.geometry, self.model.motor, self.model.driver
            geo = np.array(
                [
                    g._c0,
                    g._rho,
                    g._psi,
                    g.length_at_zero_m,
                    g.pulley_radius_m,
                    math.cos(g._psi),
                    math.sin(g._psi),
                ]
            )
            mot = np.array(
                [
                    m.torque_constant_nm_per_a,
                    m.back_emf_v_s_per_rad,
                    m.resistance_ohm,
                    m.inductance_h,
                    m.friction_nm_s_per_rad,
                    m.inertia_kg_m2,
                    drv.gain,
                    drv.time_constant_s,
                    # the friction block mot[8:16] (cadel.model._friction.FRICTION_BLOCK)
                    *self.model.friction.vector(),
                ]
            )
            lay = np.array(
                [
                    self._lay.n_dof,
                    self.n_motors,
                    int(self._lay.has_driver),
                    int(self._lay.has_current),
                    int(self.coupled),
                ],
                dtype=np.int64,
            )
            load = np.stack([self._mass, self._lc, self._ie, self._b, self._g], axis=1)
            self._params = (geo, mot, lay, np.ascontiguousarray(load))
        return self._params

    def kernel_args(self, dt_s: float) -> tuple:
        """Arguments after ``(x, u, dt)`` of :func:`cadel.model._kernels.step_rows`.

        ``(c0, var, cvar, s_mid, s_half, geo, mot, lay, load)`` for a step of ``dt_s``; the
        simulator's compiled loop calls the same kernel with them.
        """
        self.check_friction_step(dt_s)
        c0, var, cvar, s_mid, s_half = self._split_blocks(dt_s)
        geo, mot, lay, load = self._kernel_params()
        # the same parameter vectors as acceleration() / derivatives() / outputs(): one
        # friction law (its zone is the model's, not the step's) and one g
        return (c0, var, cvar, s_mid, s_half, geo, mot.copy(), lay, load)

    def gearbox_torque_bound_nm(self) -> float:
        """A bound of BAM's gearbox torque ``G = |k_t i_a - tau_e|`` near standstill [N*m].

        ``|k_t i_a| <= k_t (k_drv V + k_e w_c) / R_a`` with at most the supply ``V`` on
        the armature (the simulator's and the emulator's commands saturate there) and a
        speed inside the friction's linear zone ``w_c``; ``|tau_e|`` the forearm's share
        per motor, ``(|tau_g| / J + b w_c / J^2 + I_e |J_alpha| w_c^2 / J^4) / n``, at
        most over 400 poses of the range :meth:`inv_inertia_range` covers and over every
        load of the batch (0 uncoupled).  The arm's weight is the small part: 0.10 N*m
        of the default device against its 1.5 N*m of stall torque.
        """
        m, mot, drv = self.model, self.model.motor, self.model.driver
        w = m.coulomb_zone_rad_s
        motor = (
            mot.torque_constant_nm_per_a
            * (drv.gain * m.supply_voltage_v + mot.back_emf_v_s_per_rad * w)
            / mot.resistance_ohm
        )
        if not self.coupled:
            return float(motor)
        lo, hi = m.geometry.monotone_range_rad
        a = np.linspace(lo + 0.02 * (hi - lo), hi - 0.02 * (hi - lo), 400)
        _, J, Ja, _ = m.geometry.motor_angle_derivatives(a)
        gravity = np.abs(np.cos(a)) / J  # tau_g / J per unit of m g l_c
        arm = 0.0
        for mass, lc, ie, b, g in zip(
            self._mass, self._lc, self._ie, self._b, self._g, strict=True
        ):
            tau = mass * g * lc * gravity + b * w / J**2 + ie * np.abs(Ja) * w * w / J**4
            arm = max(arm, float(np.max(tau)) / self.n_motors)
        return float(motor + arm)

    def friction_step_limit_s(self) -> float:
        """The longest plant step the friction's linear zone allows [s] (inf: no friction).

        Inside the zone the friction is a damping of at most ``c`` per motor (``tau_c /
        w_c`` for the Coulomb law; for the others the largest slope of
        :func:`~cadel.model._kernels.friction_torque` with the speed,
        :meth:`FrictionParams.slope_bound_nm` at the gearbox torques up to
        :meth:`gearbox_torque_bound_nm`), integrated explicitly with the rest of ``N``:
        stable while ``h c / I_m <= 1/2``
        (:data:`cadel.model._friction.COULOMB_STEP_LIMIT`; ``I_m`` bounds the inertia per
        motor from below).
        """
        fr = self.model.friction
        if not fr.active:
            return math.inf
        g_max = self.gearbox_torque_bound_nm() if fr.law.load_dependent else 0.0
        peak = fr.slope_bound_nm(g_max)
        if peak <= 0.0:
            return math.inf
        w, im = fr.zone_rad_s, self.model.motor.inertia_kg_m2
        return _friction.COULOMB_STEP_LIMIT * w * im / peak

    def friction_substeps(self, dt_s: float) -> int:
        """Equal plant steps within ``dt_s`` that the friction's linear zone needs.

        ``ceil(dt_s / h_max)`` with ``h_max`` :meth:`friction_step_limit_s`; 1 without
        friction or when ``dt_s`` is short enough.  A caller stepping a period longer
        than the limit (a host loop's 10 ms, the simulator's sample) integrates it in
        that many steps instead of refusing it.

        Raises
        ------
        ConfigError
            When that is more than :data:`MAX_FRICTION_SUBSTEPS` (a friction far beyond
            the motor's inertia: hours of integration), with
            :meth:`check_friction_step`'s sentence.
        """
        h_max = self.friction_step_limit_s()
        if dt_s <= h_max * (1.0 + 1e-12):
            return 1
        n = int(math.ceil(dt_s / h_max * (1.0 - 1e-12)))
        if n > MAX_FRICTION_SUBSTEPS:
            self.check_friction_step(
                dt_s / MAX_FRICTION_SUBSTEPS,
                hint=f"a {dt_s * 1e3:.3g} ms period cut into {MAX_FRICTION_SUBSTEPS} steps is "
                "still too long: lower the friction or check the motor's inertia",
            )
        return n

    def substepped(self, dt_s: float) -> Callable[[FloatArray, FloatArray], FloatArray]:
        """:meth:`stepper` over ``dt_s`` in :meth:`friction_substeps` equal steps.

        The one way a fixed period longer than the friction allows is stepped (the
        emulator's 1 ms tick, the simulated device's and the nominal prediction's host
        period): the input held, ``n`` plant steps of ``dt_s / n``; ``n = 1`` is
        :meth:`stepper` itself.
        """
        n = self.friction_substeps(float(dt_s))
        step = self.stepper(float(dt_s) / n)
        if n == 1:
            return step

        def steps(x: FloatArray, u: FloatArray) -> FloatArray:
            for _ in range(n):
                x = step(x, u)
            return x

        return steps

    def check_friction_step(
        self, dt_s: float, *, hint: str = "raise simulation.plant_substeps or lower the friction"
    ) -> None:
        """Refuse a plant step too long for the friction's linear zone.

        Inside the zone the friction is a damping (``tau_c / w_c`` per motor for the
        Coulomb law), integrated explicitly with the rest of ``N``: stable while
        ``h c / I_m <= 1/2`` (:meth:`friction_step_limit_s`).  A longer step would leave
        a spurious creeping speed instead of standstill.

        Raises
        ------
        ConfigError
            If ``dt_s`` exceeds that bound.
        """
        h_max = self.friction_step_limit_s()
        if dt_s <= h_max * (1.0 + 1e-12):
            return
        fr = self.model.friction
        w, im = fr.zone_rad_s, self.model.motor.inertia_kg_m2
        stable = (
            f"its linear zone of {w:g} rad/s on a motor inertia of {im:.3g} kg*m^2 is integrated "
            "explicitly, stable while step * friction / (zone * inertia) <= "
            f"{_friction.COULOMB_STEP_LIMIT:g}"
        )
        if fr.law is _friction.FrictionLaw.COULOMB_VISCOUS:
            what = (
                "device.friction.coulomb_nm or simulation.coulomb_friction_nm = "
                f"{fr.coulomb_nm:g} N*m"
            )
        else:
            g_max = self.gearbox_torque_bound_nm() if fr.law.load_dependent else 0.0
            what = f"device.friction.model = {fr.law.value!r} with up to {fr.slope_bound_nm(g_max):.3g} N*m"
            if fr.law.load_dependent:
                what += f" at a gearbox torque of {g_max:.3g} N*m"
            stable += " (friction: the largest slope of the law times the zone)"
        raise ConfigError(
            f"{what} needs a plant step of at most {h_max * 1e3:.3g} ms ({stable}), got "
            f"{dt_s * 1e3:.3g} ms; {hint}"
        )

    def _split_blocks(self, dt_s: float) -> tuple:
        """The fit of :meth:`discretise` split for the kernel: ``(c0, var, cvar, s_mid, s_half)``.

        Entries of the blocks that do not change over the inverse-inertia range (the
        driver and electrical rows, the angle column: about half of them) are kept as
        one constant ``c0`` (n_x, n_c); the others as indices ``var`` (n_var, 2) with
        their monomial coefficients ``cvar`` (K, n_var), so a step evaluates only the
        polynomials that matter.
        """
        key = (float(dt_s), "split")
        if key not in self._cache:
            coeffs, s_mid, s_half = self.discretise(dt_s)
            self._cache[key] = (*split_blocks(coeffs), s_mid, s_half)
        c0, var, cvar, s_mid, s_half = self._cache[key]
        return c0, var, cvar, float(s_mid), float(s_half)

    def _k(self) -> Any:  # the kernel module: its dispatchers are untyped to mypy
        """The compiled kernels (:mod:`cadel.model._kernels`), imported on first use and
        then held here: the lazy module's attribute lookup costs more than a lone row's
        kernel call."""
        if self._kern is None:
            from cadel.model import _kernels as kernels

            self._kern = kernels
        return self._kern

    def acceleration(self, x: ArrayLike, u_v: ArrayLike) -> FloatArray:
        """The full acceleration of every dof, shape (batch, n_dof) [rad/s^2]."""
        x = np.ascontiguousarray(np.atleast_2d(np.asarray(x, dtype=float)))
        u = np.ascontiguousarray(self._as_input(u_v, x.shape[0]))
        self._check_batch(x.shape[0])
        geo, mot, lay, load = self._kernel_params()
        acc, _, _ = self._k().forces_rows(x, u, geo, mot, lay, load)
        return acc

    # -- integration ---------------------------------------------------------------------
    def step(self, x: ArrayLike, u_v: ArrayLike, dt_s: float) -> FloatArray:
        """Advance the state by ``dt_s`` with the voltage commands held constant.

        The inertia is frozen at its value at the predicted mid-step pose; the motor,
        driver and that inertia are integrated exactly (matrix exponential, fitted in
        the inverse inertia), the remaining accelerations to second order (ETD2).

        Parameters
        ----------
        x : array_like, shape (batch, n_states)
        u_v : array_like, shape (batch, n_motors) or (batch,)
            Command voltage of each motor [V] (before the driver; not saturated here).
        dt_s : float
            Step [s].

        Returns
        -------
        ndarray, shape (batch, n_states)
        """
        x = np.ascontiguousarray(np.asarray(x, dtype=float))
        if x.ndim != 2 or x.shape[1] != self.n_states:
            raise ConfigError(f"x must have shape (batch, {self.n_states}), got {x.shape}")
        self._check_batch(x.shape[0])
        u = np.ascontiguousarray(self._as_input(u_v, x.shape[0]))
        return self.stepper(dt_s)(x, u)

    def stepper(self, dt_s: float) -> Callable[[FloatArray, FloatArray], FloatArray]:
        """:meth:`step` of ``dt_s`` prepared once: ``f(x, u) -> x+`` without the checks.

        For a caller that steps the same plant every period with arrays it owns (the
        emulator): ``x`` must be a C-contiguous float64 array of shape
        ``(batch, n_states)`` and ``u`` one of ``(batch, n_motors)``, batch as the loads
        allow.  The same kernel and arguments as :meth:`step`, so the same result.

        Raises
        ------
        ConfigError
            For a step the Coulomb friction's linear zone does not allow
            (:meth:`check_friction_step`) or a non-finite or non-positive ``dt_s``.
        """
        h = float(dt_s)
        args = self._step_args.get(h)
        if args is None:
            args = (h, *self.kernel_args(h))
            self._step_args[h] = args
        kernel = self._k().step_rows

        def step(x: FloatArray, u: FloatArray) -> FloatArray:
            return kernel(x, u, *args)

        return step

    def _as_input(self, u_v: ArrayLike, batch: int) -> FloatArray:
        u = np.asarray(u_v, dtype=float)
        if u.ndim == 1 and self.n_motors == 1 and u.shape[0] == batch:
            u = u[:, None]
        elif u.ndim == 1 and u.shape[0] == batch:
            u = np.repeat(u[:, None], self.n_motors, axis=1)
        elif u.ndim == 0:
            u = np.full((batch, self.n_motors), float(u))
        if u.shape != (batch, self.n_motors):
            raise ConfigError(
                f"u_v must have shape ({batch}, {self.n_motors}) or ({batch},), got {u.shape}"
            )
        return u

    def derivatives(self, x: ArrayLike, u_v: ArrayLike) -> FloatArray:
        """The continuous right-hand side ``x'`` (for reference integrators and tests)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        u = self._as_input(u_v, x.shape[0])
        # the electrical and driver rows are linear (any inertia); the omega rows are the
        # full acceleration of the kernel
        if self._rhs is None:
            A, B, _ = self.linear_matrices(0.0)
            self._rhs = (A.T.copy(), B.T.copy())
        At, Bt = self._rhs
        dx = x @ At + u @ Bt
        dx[:, self._lay.omega] = self.acceleration(x, u)
        return dx

    # -- outputs -----------------------------------------------------------------------------
    def armature(self, x: ArrayLike, u_v: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Armature voltage [V] and current [A] of every motor, shapes (batch, n_motors).

        The driver state (or ``k_drv u``) and the current state (or
        ``(u_a - k_e omega) / R_a``): the same as :meth:`outputs`, without the rest.
        """
        x = np.ascontiguousarray(np.atleast_2d(np.asarray(x, dtype=float)))
        u = np.ascontiguousarray(self._as_input(u_v, x.shape[0]))
        return self.armature_fn()(x, u)

    def armature_fn(
        self,
    ) -> Callable[[FloatArray, FloatArray], tuple[FloatArray, FloatArray]]:
        """:meth:`armature` prepared once: ``f(x, u) -> (voltage, current)`` without the
        checks, for C-contiguous float64 ``x`` (batch, n_states) and ``u``
        (batch, n_motors) (the emulator reads its servos' currents every period)."""
        _, mot, klay, _ = self._kernel_params()
        kernel = self._k().armature_rows

        def armature(x: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
            return kernel(x, u, mot, klay)

        return armature

    def _check_motor_angles(self, theta: FloatArray) -> None:
        """Raise the geometry's :class:`~cadel.errors.GeometryError` unless every motor
        angle [rad] (shape (batch,)) maps to a reachable cable length (NaN does not)."""
        g = self.model.geometry
        lmin, lmax = g._length_bounds_m
        l0, R = g.length_at_zero_m, g.pulley_radius_m
        if theta.shape[0] == 1:
            v = l0 - R * float(theta[0])
            ok = lmin - 1e-12 <= v <= lmax + 1e-12
        else:
            l = l0 - R * theta
            ok = bool(np.all((l >= lmin - 1e-12) & (l <= lmax + 1e-12)))
        if not ok:
            g.elbow_angle(theta)  # raises, naming the motor angle
            raise GeometryError(f"motor angles {theta.tolist()} leave the cable geometry")

    def outputs(self, x: ArrayLike, u_v: ArrayLike) -> PlantOutputs:
        """Physical signals of a state under the commands ``u_v`` (see :class:`PlantOutputs`).

        Raises
        ------
        GeometryError
            Coupled, for a motor angle outside the cable geometry (or NaN).
        """
        x = np.ascontiguousarray(np.atleast_2d(np.asarray(x, dtype=float)))
        u = np.ascontiguousarray(self._as_input(u_v, x.shape[0]))
        self._check_batch(x.shape[0])
        lay, m, k = self._lay, self.model.motor, self._k()
        geo, mot, klay, kload = self._kernel_params()
        u_arm, cur = k.armature_rows(x, u, mot, klay)
        # one pass of the forces: the full acceleration (as acceleration()) and, coupled,
        # the elbow angle (the closed form of CableGeometry.elbow_angle)
        full, _, alpha = k.forces_rows(x, u, geo, mot, klay, kload)
        idx = lay.dof_of_motor
        th = x[:, idx]  # the dof of each motor (state layout: theta first, then omega)
        om = x[:, idx + lay.n_dof]
        acc = full[:, idx]
        tau = m.torque_constant_nm_per_a * cur
        # R T_i = k_t i_i - F_m omega + tau_f - I_m omega' (the shaft's balance; tau_f is
        # the kernels' friction law of each shaft, the same the acceleration used)
        load = tau - m.friction_nm_s_per_rad * om - m.inertia_kg_m2 * acc
        if self._friction_on:
            load = load + k.shaft_friction_rows(x, u, geo, mot, klay, kload)
        if self.coupled:
            self._check_motor_angles(x[:, 0])
            g = self.model.geometry
            R = g.pulley_radius_m
            tension = load / R
            # J = dtheta/dalpha = rho cos(alpha + psi) / (l R) (motor_angle_derivatives)
            ap = alpha + g._psi
            l = np.sqrt(g._c0 - 2.0 * g._rho * np.sin(ap))
            J = g._rho * np.cos(ap) / l / R
            elbow, elbow_speed = alpha, x[:, 1] / J
        else:
            tension = np.zeros_like(load)
            elbow = elbow_speed = np.full(x.shape[0], np.nan)
        return PlantOutputs(
            motor_angle_rad=th,
            motor_speed_rad_s=om,
            motor_accel_rad_s2=acc,
            armature_voltage_v=u_arm,
            current_a=cur,
            motor_torque_nm=tau,
            load_torque_nm=load,
            cable_tension_n=tension,
            elbow_angle_rad=elbow,
            elbow_speed_rad_s=elbow_speed,
        )
