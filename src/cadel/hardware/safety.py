"""Safety monitors of a session: each returns one clear reason, or None.

:class:`SafetyMonitor` checks every control period's :class:`~cadel.hardware.device.DeviceState`
against :class:`SafetyLimits` (from the scenario's ``[session.safety]`` and the patient's
limits).  The checks, in the order they are evaluated (the first that fails is the reason):

1. communication failure: ``max_failed_transactions`` consecutive failed transactions;
2. a hardware error bit (which also sets the alert), then a tripped bus watchdog;
   then a servo that stopped obeying (``torque``): Torque Enable reads 0 while the
   session drives it, or, in pwm mode, its Present PWM matches none of the last
   :data:`DISOBEY_HISTORY` commanded Goal PWMs for :data:`DISOBEY_PERIODS` periods in a row (a dead
   output stage, a servo that dropped its torque; the cables keep the two shafts
   together, so the disagreement monitor cannot see it);
3. input voltage outside ``[min_input_voltage_v, max_input_voltage_v]``;
4. temperature above ``max_temperature_c``;
5. motor disagreement: ``|theta_1 - theta_2|`` above ``max_motor_disagreement_deg``;
6. elbow angle, estimated from the mean motor angle through the cable geometry, outside
   the patient's range of motion widened by ``range_margin_deg``;
7. elbow speed (motor speed over the cable Jacobian) above ``speed_limit_factor`` times
   the patient's limit;
8. elbow tracking error above ``max_tracking_error_deg``;
9. control-loop overrun: a period longer than ``overrun_factor`` nominal periods
   (periods that follow a failed transaction are left to check 1: the SDK's own
   timeout is part of them).

The monitor is pure (no I/O): the session decides how to stop.  A monitor named in
``session.safety.disabled_monitors`` is skipped (the schema allows only the ones that
do not protect the patient directly; the session logs and prints the list at start).
The start-pose checks of the session (``start-pose``) live in
:func:`cadel.session` (they need the settle phase), but share the name list.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cadel.config.schema import MONITOR_NAMES
from cadel.errors import GeometryError
from cadel.hardware.device import DeviceState
from cadel.hardware.xl430 import HardwareErrorBit
from cadel.kinds import Monitor

FloatArray = NDArray[np.float64]

#: Machine-readable names of the monitors (the ``monitor`` field of a stop in the log);
#: one list, the schema's (``session.safety.disabled_monitors`` names them).
MONITORS: tuple[Monitor, ...] = tuple(Monitor)
assert tuple(MONITORS) == MONITOR_NAMES  # one list: the schema's names are the enum's
#: Periods in a row a servo's Present PWM may disagree with the command before it
#: counts as not obeying.
DISOBEY_PERIODS = 2
#: Commands a Present PWM may match: a real servo applies a Goal PWM within its 1 ms
#: control period, but a read may reach it before that tick (and an emulator thread on
#: a loaded machine may be a period late).
DISOBEY_HISTORY = 3
#: Position modes: a servo at 0 % while the other drives at least this duty is dead.
#: Two position loops on shafts tied by the cables fight a little (each holds its own
#: goal against the other's encoder offset): healthy sessions show one servo at 0 while
#: the other drives 8 %, so the margin is 3x that.  Below it, a dead stage that still
#: reads Torque Enable 1 is left to the tracking-error monitor.
DEAD_PARTNER_DUTY = 0.25
#: An elbow-speed limit may be at most this multiple of the motors' no-load reach.
SPEED_LIMIT_REACH_FACTOR = 10.0
#: Allowed |Present PWM - commanded PWM| [fraction of full duty]: 2 counts of
#: quantisation plus 5 % of the command (margin: that the real XL430 reports Goal PWM
#: exactly as Present PWM in PWM mode is not verified).
DISOBEY_ABS_DUTY = 2.0 / 885.0
DISOBEY_REL = 0.05


@dataclass(frozen=True)
class SafetyLimits:
    """Thresholds of the monitors (SI).

    Parameters
    ----------
    range_rad : tuple of float
        Allowed elbow angles [rad] (the patient's range widened by the margin).
    max_elbow_speed_rad_s : float
        Largest elbow speed [rad/s].
    max_tracking_error_rad : float
        Largest elbow tracking error [rad].
    max_disagreement_rad : float
        Largest difference between the motor angles [rad].
    input_voltage_v : tuple of float
        Allowed input voltage window [V].
    max_temperature_c : float
        Highest temperature [degC].
    max_failed_transactions : int
        Consecutive failed transactions that stop the session.
    max_period_s : float
        Longest control period [s].
    """

    range_rad: tuple[float, float]
    max_elbow_speed_rad_s: float
    max_tracking_error_rad: float
    max_disagreement_rad: float
    input_voltage_v: tuple[float, float]
    max_temperature_c: float
    max_failed_transactions: int
    max_period_s: float
    disabled: frozenset[str] = frozenset()

    @classmethod
    def from_scenario(cls, scenario, model, dt_s: float) -> SafetyLimits:
        """Limits of a scenario's ``[session.safety]`` for a loop of period ``dt_s``."""
        s = scenario.session.safety
        lo, hi = model.range_of_motion_rad
        m = math.radians(s.range_margin_deg)
        max_speed = s.speed_limit_factor * model.max_speed_rad_s
        # an elbow-speed limit far above what the device can do disables the monitor:
        # bound it by 10x the no-load speed through the smallest cable Jacobian over the
        # range (the monitor must also catch what the motors cannot do: an arm pushed by
        # the patient through the gearbox, or falling after a cable broke)
        alphas = np.linspace(lo - m, hi + m, 241)
        _, J, _, _ = model.geometry.motor_angle_derivatives(alphas)
        reach = model.motor.no_load_speed_rad_s(model.supply_voltage_v) / float(np.min(np.abs(J)))
        if max_speed > SPEED_LIMIT_REACH_FACTOR * reach:
            from cadel.errors import ConfigError

            raise ConfigError(
                f"the elbow-speed limit patient.max_speed_deg_s x session.safety.speed_limit_factor "
                f"= {math.degrees(max_speed):.0f} deg/s is above {SPEED_LIMIT_REACH_FACTOR:g} x the "
                f"{math.degrees(reach):.0f} deg/s the motors can reach at no load, so the speed "
                "monitor would never fire; lower it"
            )
        return cls(
            range_rad=(lo - m, hi + m),
            max_elbow_speed_rad_s=max_speed,
            max_tracking_error_rad=math.radians(s.max_tracking_error_deg),
            max_disagreement_rad=math.radians(s.max_motor_disagreement_deg),
            input_voltage_v=(s.min_input_voltage_v, s.max_input_voltage_v),
            max_temperature_c=s.max_temperature_c,
            max_failed_transactions=s.max_failed_transactions,
            max_period_s=s.overrun_factor * dt_s,
            disabled=frozenset(getattr(s, "disabled_monitors", ()) or ()),
        )


@dataclass(frozen=True)
class Violation:
    """Why a monitor stopped the session.

    Attributes
    ----------
    monitor : Monitor
        The monitor (a name from :class:`cadel.kinds.Monitor`; a plain string is
        converted, an unknown one refused).
    reason : str
        One sentence for the operator.
    """

    monitor: Monitor
    reason: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "monitor", Monitor(self.monitor))


def _hw_names(bits: int) -> str:
    names = [str(b.name).lower().replace("_", " ") for b in HardwareErrorBit if bits & b]
    return ", ".join(names) if names else f"0x{bits:02x}"


class SafetyMonitor:
    """Checks each period's state; see the module docstring for the order.

    Parameters
    ----------
    limits : SafetyLimits
    geometry : CableGeometry
        Motor angle -> elbow angle (and the Jacobian for the elbow speed).
    ids : sequence of int
        Servo IDs, to name them in reasons.
    """

    def __init__(self, limits: SafetyLimits, geometry, ids) -> None:
        self.limits = limits
        self.geometry = geometry
        self.ids = tuple(ids)
        self.failed_in_a_row = 0
        self._last_failed = False
        self._commands: list[FloatArray] = []  # the last commanded duties (pwm)
        self._disobey = np.zeros(len(self.ids), dtype=np.int64)
        self.driving = False  # the session expects the torque on

    def commanded_duty(self, duty: FloatArray | None) -> None:
        """Record the duty cycle sent this period (pwm mode; None: no PWM command)."""
        if duty is None:
            self._commands.clear()
            self._disobey[:] = 0
            return
        self._commands.append(np.asarray(duty, dtype=float).copy())
        del self._commands[:-DISOBEY_HISTORY]

    def _on(self, name: str) -> bool:
        return name not in self.limits.disabled

    def transaction_failed(self, message: str, port_lost: bool = False) -> Violation | None:
        """Count a failed transaction; a violation once the limit is reached.

        ``port_lost``: the serial port itself failed (no retry can help): a violation at once.
        """
        self.failed_in_a_row += 1
        self._last_failed = True
        n = self.limits.max_failed_transactions
        if port_lost:
            return Violation(Monitor.COMMUNICATION, f"communication lost: {message}")
        if self.failed_in_a_row >= n:
            return Violation(
                Monitor.COMMUNICATION,
                f"communication failure: {self.failed_in_a_row} consecutive failed "
                f"transactions (limit {n}); last: {message}",
            )
        return None

    def elbow_angle(self, state: DeviceState) -> float:
        """Elbow angle estimated from the mean motor angle [rad] (NaN if unreachable)."""
        try:
            return float(self.geometry.elbow_angle(float(np.mean(state.position_rad))))
        except GeometryError:
            return math.nan

    def check(
        self, state: DeviceState, theta_ref: float, alpha_ref: float, period_s: float
    ) -> Violation | None:
        """The first violated monitor for this period's state, or None."""
        after_failure = self._last_failed
        self.failed_in_a_row = 0
        self._last_failed = False
        lim = self.limits
        for k, bits in enumerate(state.hardware_error):
            if bits:
                return Violation(
                    Monitor.HARDWARE_ERROR,
                    f"servo {self.ids[k]} reports hardware error 0x{int(bits):02x} "
                    f"({_hw_names(int(bits))}); alert set, its torque is off",
                )
        for k, tripped in enumerate(state.watchdog_tripped):
            if tripped:
                return Violation(
                    Monitor.WATCHDOG,
                    f"servo {self.ids[k]} bus watchdog tripped (the host fell silent)",
                )
        v_torque = self._check_torque(state)
        if v_torque is not None:
            return v_torque
        vlo, vhi = lim.input_voltage_v
        for k, v in enumerate(state.input_voltage_v):
            if not self._on("input-voltage"):
                break
            if not vlo <= v <= vhi:
                return Violation(
                    Monitor.INPUT_VOLTAGE,
                    f"servo {self.ids[k]} input voltage {v:.1f} V is outside [{vlo:g}, {vhi:g}] V",
                )
        for k, t in enumerate(state.temperature_c):
            if t > lim.max_temperature_c and self._on("temperature"):
                return Violation(
                    Monitor.TEMPERATURE,
                    f"servo {self.ids[k]} temperature {t:.0f} degC is above {lim.max_temperature_c:g} degC",
                )
        pos = state.position_rad
        if len(pos) > 1 and self._on("disagreement"):
            diff = float(np.max(pos) - np.min(pos))
            if diff > lim.max_disagreement_rad:
                return Violation(
                    Monitor.DISAGREEMENT,
                    f"the motors disagree by {math.degrees(diff):.1f} deg "
                    f"(limit {math.degrees(lim.max_disagreement_rad):g} deg)",
                )
        alpha = self.elbow_angle(state)
        lo, hi = lim.range_rad
        if not lo <= alpha <= hi:
            return Violation(
                Monitor.RANGE_OF_MOTION,
                f"elbow angle {math.degrees(alpha):.1f} deg is outside the allowed range "
                f"[{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg",
            )
        _, J, _, _ = self.geometry.motor_angle_derivatives(alpha)
        speed = abs(float(np.mean(state.velocity_rad_s)) / float(J))
        if speed > lim.max_elbow_speed_rad_s and self._on("speed"):
            return Violation(
                Monitor.SPEED,
                f"elbow speed {math.degrees(speed):.1f} deg/s is above the limit "
                f"{math.degrees(lim.max_elbow_speed_rad_s):.1f} deg/s",
            )
        err = abs(alpha_ref - alpha)
        if err > lim.max_tracking_error_rad and self._on("tracking-error"):
            return Violation(
                Monitor.TRACKING_ERROR,
                f"elbow tracking error {math.degrees(err):.2f} deg is above "
                f"{math.degrees(lim.max_tracking_error_rad):g} deg",
            )
        if period_s > lim.max_period_s and not after_failure and self._on("overrun"):
            return Violation(
                Monitor.OVERRUN,
                f"control-loop overrun: a period of {1e3 * period_s:.1f} ms exceeds "
                f"{1e3 * lim.max_period_s:.1f} ms",
            )
        return None

    def _check_torque(self, state: DeviceState) -> Violation | None:
        """A servo that stopped obeying: torque dropped, or Present PWM off the command."""
        if not self.driving:
            return None
        te = state.torque_enabled
        if te is not None:
            for k, on in enumerate(te):
                if not on:
                    return Violation(
                        Monitor.TORQUE,
                        f"servo {self.ids[k]} dropped its torque mid-motion (Torque Enable reads 0, "
                        "no hardware error): it no longer drives its cable",
                    )
        duty = np.asarray(state.pwm_duty, dtype=float)
        if not self._commands:
            return self._check_dead_output(duty)
        ok = np.zeros(len(duty), dtype=bool)
        for c in self._commands:
            ok |= np.abs(duty - c) <= DISOBEY_ABS_DUTY + DISOBEY_REL * np.abs(c)
        self._disobey = np.where(ok, 0, self._disobey + 1)
        for k in range(len(duty)):
            if self._disobey[k] >= DISOBEY_PERIODS:
                want = self._commands[-1][k]
                return Violation(
                    Monitor.TORQUE,
                    f"servo {self.ids[k]} does not obey: Present PWM {100 * duty[k]:.1f} % of duty "
                    f"against {100 * want:.1f} % commanded for {int(self._disobey[k])} periods "
                    "(a dead output stage or a lost torque)",
                )
        return None

    def _check_dead_output(self, duty: FloatArray) -> Violation | None:
        """Position modes (no PWM command to compare): the servos share the arm's load
        through the cables, so one whose Present PWM stays at 0 while another drives
        hard has a dead output stage."""
        if len(duty) < 2:
            return None
        a = np.abs(duty)
        dead = (a <= DISOBEY_ABS_DUTY) & (np.max(a) >= DEAD_PARTNER_DUTY)
        self._disobey = np.where(dead, self._disobey + 1, 0)
        for k in range(len(duty)):
            if self._disobey[k] >= DISOBEY_PERIODS:
                return Violation(
                    Monitor.TORQUE,
                    f"servo {self.ids[k]} does not drive: Present PWM 0 for {int(self._disobey[k])} "
                    f"periods while servo {self.ids[int(np.argmax(a))]} drives at "
                    f"{100 * float(np.max(a)):.0f} % of duty (a dead output stage)",
                )
        return None
