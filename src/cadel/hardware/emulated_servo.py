"""One emulated XL430-W250-T: the firmware behind its control table.

:class:`EmulatedServo` extends the control table (:class:`~cadel.hardware.register_table.
RegisterTable`: the bytes and the rules of host access) with everything the firmware computes
from them (profile generator, position PID with feed-forward, velocity PI, PWM limit,
hardware-error latch, bus watchdog, thermal state).  It does no I/O and no physics: the
emulator (:mod:`cadel.hardware.emulator`) calls :meth:`EmulatedServo.control` once per
control period to get the armature voltage, steps the shared plant
(:mod:`cadel.hardware.physics`, i.e. :mod:`cadel.model`), and hands the measured motor
state back with :meth:`EmulatedServo.sense`.

Assumptions where the e-manual is silent (fact sheet "Items I could not verify"):

* Control period 1 ms (:data:`CONTROL_PERIOD_S`); the gains' "constant includes the
  sampling time" is taken to mean the laws below are evaluated per 1 ms tick.
* Position modes (3, 4)::

      e   = Position Trajectory - Present Position                [tick]
      PWM = KPP e + KPI sum(e) + KPD (e - e_prev)
            + KFF1st v_des + KFF2nd a_des                         [PWM counts]

  with ``v_des`` in tick/ms and ``a_des`` in tick/ms^2 from the profile generator,
  KPP = KPP(TBL)/128 etc. (:data:`cadel.hardware.xl430.GAIN_DIVISORS`), and the
  integrator clamped so that ``KPI sum(e)`` stays within the PWM limit (the anti-windup
  Ka is not published).  The divisors are the servo's own (``gain_divisors``): the
  e-manual's by default, another firmware's when the emulator is told so (the
  scenario's ``[emulator]`` table; BAM measured KPP(TBL)/256 on an XL330).
* Velocity mode (1): ``PWM = KVP e_v + KVI sum(e_v)`` with ``e_v`` in velocity units
  (0.229 rpm) against the velocity trajectory; the same anti-windup clamp.
* The output is limited by Goal PWM, itself within PWM Limit, then applied as
  ``duty * supply voltage`` (the H-bridge).  With torque off the armature is driven at
  0 V (the plant has no open-circuit state, so a free servo is braked by its back-emf).
* Present Load (XL430 has no current sensor): ``1000 * motor torque / stall torque at
  the present supply``, in the servo's positive direction (positive = CCW load, negated
  in reverse mode like position, velocity and PWM); the fraction is
  :func:`cadel.model.motor.present_load_fraction` (the simulated device's too), the
  stall torque the emulator's (``PlantPhysics.stall_torque_nm``, i.e. the model's).
* Temperature: first-order thermal model ``C dT/dt = i^2 R - (T - T_amb)/R_th``
  (:class:`~cadel.hardware.physics.ThermalParams`, with the rest of the emulated physics).
* Overload: ``|Present Load| >= 950`` for 1 s continuously (the firmware's threshold and
  time are not published).
* Errors latch in Hardware Error Status whatever the Shutdown mask; only masked ones
  turn the torque off.  The alert bit is set while any bit is latched.  Only a reboot
  clears them.
* Bus watchdog: a trip stops the servo (hold position, hold velocity 0, or PWM 0 by mode)
  and leaves the goal registers as the host wrote them; after the host clears it with 0
  the stop holds until it writes a new goal (:meth:`EmulatedServo.watchdog`).
* A write through Indirect Data is a write of its targets, checks and reactions included
  (:meth:`~cadel.hardware.register_table.RegisterTable.plan_write`).
* REBOOT is a power cycle for the encoder: the multi-turn count is lost and Present
  Position comes back within one turn (ROBOTIS: "the internal turn count will be reset
  when mode is changed or power is turned off"); the encoder angle itself is absolute
  and continuous.  A servo that is off or restarting drives its armature at 0 V.
* Output stage: the firmware's limited PWM goes through :meth:`EmulatedServo._output_stage`,
  where injected hardware faults (:class:`cadel.hardware.faults.OutputFaults`: torque
  stuck on, torque lost, swapped leads) act.  Present PWM reports the duty the output
  stage really applies (0 when it is dead, the latched duty when it is stuck); swapped
  leads are outside the servo, so Present PWM does not see them.

Long module: one servo's firmware, whose parts (the profile generator, the position and
velocity loops, the output stage, the error latch and shutdown, the watchdog, reboot and
power-up) read and write the same control table every 1 ms; the table and its access
rules (:mod:`~cadel.hardware.register_table`), the protocol rules
(:mod:`~cadel.hardware.packet_rules`) and the physics (:mod:`~cadel.hardware.physics`)
are outside it.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field

from cadel import units
from cadel.errors import ConfigError
from cadel.hardware import profile as prof
from cadel.hardware import xl430
from cadel.hardware.faults import OutputFaults
from cadel.hardware.physics import ThermalParams, winding_temperature_step
from cadel.hardware.protocol import ErrorCode
from cadel.hardware.register_table import (
    A_BUS_WATCHDOG,
    A_DRIVE_MODE,
    A_HARDWARE_ERROR_STATUS,
    A_MOVING,
    A_MOVING_STATUS,
    A_OPERATING_MODE,
    A_SHUTDOWN,
    WATCHDOG_TRIPPED,
    RegisterTable,
    WritePlan,
)
from cadel.hardware.xl430 import HardwareErrorBit, MovingStatusBit, OperatingMode
from cadel.model.motor import present_load_fraction
from cadel.model.servo import clamp_integral, position_loop

#: Control period of the emulated firmware [s] (assumption, not published).
CONTROL_PERIOD_S = 0.001
#: Present Load magnitude that counts as overload [0.1 %].
OVERLOAD_LOAD = 950
#: Time the overload must persist before the error latches [s].
OVERLOAD_TIME_S = 1.0
#: Following error [tick] above which Moving Status bit 3 is set.
FOLLOWING_ERROR_TICKS = 256
#: In-position window [tick] for Moving Status bit 0.
IN_POSITION_TICKS = 4

#: Drive Mode(10) reverse bit as a plain int (an IntFlag operation costs a microsecond).
_REVERSE_BIT = int(xl430.DriveModeBit.REVERSE)
_IN_POSITION = int(MovingStatusBit.IN_POSITION)
_PROFILE_ONGOING = int(MovingStatusBit.PROFILE_ONGOING)
_PROFILE_TRAPEZOIDAL = int(MovingStatusBit.PROFILE_TRAPEZOIDAL)
_FOLLOWING_ERROR = int(MovingStatusBit.FOLLOWING_ERROR)
A_PRESENT_PWM = xl430.ITEMS["present_pwm"].address
A_PRESENT_INPUT_VOLTAGE = xl430.ITEMS["present_input_voltage"].address
#: Present PWM(124, 2), Present Load(126, 2), Present Velocity(128, 4), Present
#: Position(132, 4): one pack of four signed little-endian values.
_PRESENT_BLOCK = struct.Struct("<hhii")
#: Present Input Voltage(144, 2), Present Temperature(146, 1).
_SUPPLY_BLOCK = struct.Struct("<HB")


def _check_block(names: tuple[str, ...], start: int) -> None:
    """The packed blocks must match the control table (guards a table edit)."""
    at = start
    for name in names:
        it = xl430.ITEMS[name]
        if it.address != at:
            raise RuntimeError(f"{name} must follow at address {at}, it is at {it.address}")
        at = it.end


_check_block(("present_pwm", "present_load", "present_velocity", "present_position"), 124)
_check_block(("present_input_voltage", "present_temperature"), 144)


@dataclass
class MotorReading:
    """Measured state of one motor in the servo's CCW-positive frame (SI)."""

    angle_rad: float = 0.0
    speed_rad_s: float = 0.0
    current_a: float = 0.0
    torque_nm: float = 0.0


@dataclass
class _Firmware:
    """Internal firmware state that is not in the control table."""

    profile: prof.Profile = field(default_factory=lambda: prof.Profile((), 0.0, 0))
    vprofile: prof.Profile = field(default_factory=lambda: prof.Profile((), 0.0, 0))
    vprofile_goal: float = 0.0
    integ: float = 0.0
    e_prev: float = 0.0
    overload_s: float = 0.0
    last_rx_s: float = 0.0
    turn_offset_ticks: float = 0.0
    registered: tuple[int, bytes] | None = None
    rebooting_until_s: float = -1.0
    #: simulated time at which a restarting servo reads its absolute encoder again
    #: (the turn count is folded then); None: running
    power_up_s: float | None = None
    #: stopped by the bus watchdog and not given a new goal since (see
    #: :meth:`EmulatedServo.watchdog`)
    halted: bool = False


class EmulatedServo(RegisterTable):
    """Control table and firmware of one XL430-W250-T.

    Parameters
    ----------
    dxl_id : int
        Initial ID (0..252).
    initial_position : int
        Present Position at power-up [tick] (absolute encoder reading, 0..4095).
    baud_code : int
        Initial Baud Rate(8) value (0..7).
    thermal : ThermalParams
        Thermal model.
    gain_divisors : mapping of str to int, optional
        Divisor of each gain item of this servo's firmware, by item name (internal gain =
        table value / divisor); the names not given keep the e-manual's
        (:data:`cadel.hardware.xl430.GAIN_DIVISORS`).  Only the emulated loops use them:
        the host's conversions stay the e-manual's.

    Notes
    -----
    All methods take the simulated time ``now_s`` explicitly; the emulator owns the clock.
    """

    def __init__(
        self,
        dxl_id: int = 1,
        initial_position: int = 2048,
        baud_code: int = 1,
        thermal: ThermalParams | None = None,
        gain_divisors: Mapping[str, int] | None = None,
    ) -> None:
        super().__init__()
        divisors = {**xl430.GAIN_DIVISORS, **(gain_divisors or {})}
        unknown = sorted(set(divisors) - set(xl430.GAIN_DIVISORS))
        if unknown:
            raise ConfigError(
                f"gain_divisors names must be among {sorted(xl430.GAIN_DIVISORS)}, got {unknown[0]!r}"
            )
        bad = {
            k: v
            for k, v in divisors.items()
            if isinstance(v, bool) or not (isinstance(v, int) and v >= 1)
        }
        if bad:
            name, value = next(iter(bad.items()))
            raise ConfigError(f"gain divisor of {name} must be a whole number >= 1, got {value!r}")
        #: the firmware's gain divisors (internal gain = table value / divisor)
        self.gain_divisors: dict[str, int] = divisors
        self.thermal = thermal or ThermalParams()
        self.temperature_c = self.thermal.ambient_c
        self.supply_voltage_v = 12.0
        self.stall_torque_nm = 1.5
        self.resistance_ohm = 8.6
        self.reading = MotorReading()
        self.fw = _Firmware()
        self.injected_errors = 0
        self.pwm_out = 0.0
        #: injected hardware faults of the output stage (kept across reboots)
        self.output = OutputFaults()
        self._load_key: tuple[float, float] | None = None
        self._load_frac = 0.0
        self._initial = (dxl_id, baud_code)
        self._encoder_zero_rad = 0.0
        self._load_defaults(keep_id=False, keep_baud=False)
        self.set(xl430.ITEMS["id"], dxl_id)
        self.set(xl430.ITEMS["baud_rate"], baud_code)
        # the absolute encoder reads initial_position at angle 0 of the motor reading
        self._encoder_zero_rad = -initial_position * units.RAD_PER_TICK
        self._refresh_present()
        self.set(xl430.ITEMS["goal_position"], self.get(xl430.ITEMS["present_position"]))
        self._hold_here(0.0)

    def rebooting(self, now_s: float) -> bool:
        """True while the servo restarts after REBOOT (it does not listen)."""
        return now_s < self.fw.rebooting_until_s

    def write(self, address: int, data: bytes, now_s: float) -> int:
        """Host WRITE: check, store, apply side effects; return the error number.

        A write through Indirect Data is a write of its targets, with their checks and
        their side effects (:meth:`RegisterTable.plan_write`).
        """
        code, plan = self.plan_write(address, data)
        if code or plan is None:
            return code
        self.apply_write(plan, now_s)
        return ErrorCode.NONE

    def apply_write(self, plan: WritePlan, now_s: float) -> None:
        """Store an accepted write and run the firmware's reaction to each item it sets."""
        before = [(it.name, self.get(it)) for it in plan.items]
        mem = self.mem
        for a, b in plan.stores:
            mem[a] = b
        for name, old in before:
            self._on_written(name, old, now_s)

    def _on_written(self, name: str, old: int, now_s: float) -> None:
        new = self[name]
        if name == "torque_enable":
            if old and self.output.torque_stuck == "on":
                self["torque_enable"] = 1  # acknowledged, never applied (injected fault)
                return
            if new and self.hardware_error & self.mem[A_SHUTDOWN]:
                self["torque_enable"] = 0  # only a reboot brings torque back
                return
            if new != old:
                if new:
                    self.output.latched_pwm = None
                else:
                    self._latch_output()
                self._fold_turns()
                self._hold_here(now_s)
        elif name == "operating_mode" and new != old:
            self._on_mode_change(now_s)
        elif name == "goal_position":
            self.fw.halted = False
            self._maybe_torque_on_by_goal(now_s)
            self._start_position_profile(now_s)
        elif name == "goal_velocity":
            self.fw.halted = False
            self._maybe_torque_on_by_goal(now_s)
            self._start_velocity_ramp(now_s)
        elif name == "goal_pwm":
            self.fw.halted = False
            self._maybe_torque_on_by_goal(now_s)
            if (
                self.output.latched_pwm is not None
                and self.mem[A_OPERATING_MODE] == OperatingMode.PWM
            ):
                # a stuck output stage still obeys Goal PWM (in PWM mode it is the output)
                self.output.latched_pwm = float(self["goal_pwm"])
        elif name == "bus_watchdog":
            self.fw.last_rx_s = now_s
        elif name == "drive_mode" and (new ^ old) & 0x01:
            self._refresh_present()
            self._hold_here(now_s)

    def _maybe_torque_on_by_goal(self, now_s: float) -> None:
        if (
            self.mem[A_DRIVE_MODE] & xl430.DriveModeBit.TORQUE_ON_BY_GOAL_UPDATE
            and not self.torque_on
            and not self.hardware_error & self.mem[A_SHUTDOWN]
        ):
            self["torque_enable"] = 1

    def _on_mode_change(self, now_s: float) -> None:
        # EM-INC x/operating_mode_xl: gains back to defaults, profiles 0, Goal PWM = limit.
        for name in (
            "velocity_i_gain",
            "velocity_p_gain",
            "position_d_gain",
            "position_i_gain",
            "position_p_gain",
            "feedforward_2nd_gain",
            "feedforward_1st_gain",
        ):
            self[name] = xl430.ITEMS[name].default  # type: ignore[assignment]
        self["profile_velocity"] = 0
        self["profile_acceleration"] = 0
        self["goal_pwm"] = self["pwm_limit"]
        self["goal_velocity"] = 0
        self._fold_turns()
        self._hold_here(now_s)

    # --------------------------------------------------------- positions and frames
    @property
    def _dir(self) -> int:
        return -1 if self.mem[A_DRIVE_MODE] & _REVERSE_BIT else 1

    def _actual_ticks(self) -> float:
        """Continuous CCW encoder count [tick], multi-turn, before homing and reverse."""
        return (
            self.reading.angle_rad - self._encoder_zero_rad
        ) / units.RAD_PER_TICK - self.fw.turn_offset_ticks

    def _present_ticks_f(self) -> float:
        return self._dir * self._actual_ticks() + self["homing_offset"]

    def _fold_turns(self) -> None:
        """Reset the multi-turn count (Present Position back within one turn)."""
        raw = self._actual_ticks()
        self.fw.turn_offset_ticks += math.floor(raw / units.TICKS_PER_REV) * units.TICKS_PER_REV
        self._refresh_present()

    def _hold_here(self, now_s: float) -> None:
        """Trajectory = present position at rest; reset the integrators."""
        p = float(self["present_position"])
        self.fw.profile = prof.Profile((), p, 0)
        self.fw.vprofile = prof.Profile((), 0.0, 0)
        self.fw.vprofile_goal = 0.0
        self.fw.integ = 0.0
        self.fw.e_prev = 0.0
        self["position_trajectory"] = int(p)
        self["velocity_trajectory"] = 0

    def _trajectory_state(self, now_ms: float) -> tuple[float, float]:
        p, v, _ = self.fw.profile.at(now_ms)
        return p, v

    def _start_position_profile(self, now_s: float) -> None:
        now_ms = now_s * 1e3
        p0, v0 = self._trajectory_state(now_ms)
        if not self.fw.profile.ongoing(now_ms):
            p0, v0 = float(self["position_trajectory"]), 0.0
        goal = float(self["goal_position"])
        time_based = bool(self.mem[A_DRIVE_MODE] & xl430.DriveModeBit.TIME_BASED_PROFILE)
        pv = self["profile_velocity"]
        if not time_based and pv:
            pv = min(pv, self["velocity_limit"]) if self["velocity_limit"] else pv
        v_max, a_max = prof.limits_from_registers(
            pv, self["profile_acceleration"], abs(goal - p0), time_based
        )
        self.fw.profile = prof.plan(now_ms, p0, v0, goal, v_max, a_max)
        if (
            self.torque_on
            and self.mem[A_OPERATING_MODE] != OperatingMode.PWM
            and self.fw.profile.ongoing(now_ms)
        ):
            # the profile starts with the write: Moving and "profile ongoing" read 1 at once,
            # not only after the next control period
            self.mem[A_MOVING_STATUS] = int(
                (self.mem[A_MOVING_STATUS] & ~0x31)
                | MovingStatusBit.PROFILE_ONGOING
                | self.fw.profile.kind
            )
            self.mem[A_MOVING] = 1

    def _start_velocity_ramp(self, now_s: float) -> None:
        now_ms = now_s * 1e3
        v0 = self._velocity_trajectory(now_ms)
        goal = self["goal_velocity"] * units.RAD_S_PER_VELOCITY_UNIT / units.RAD_PER_TICK * 1e-3
        time_based = bool(self.mem[A_DRIVE_MODE] & xl430.DriveModeBit.TIME_BASED_PROFILE)
        a = prof.velocity_accel_limit(self["profile_acceleration"], goal, v0, time_based)
        self.fw.vprofile = prof.plan_velocity(now_ms, v0, goal, a)
        self.fw.vprofile_goal = goal

    def _velocity_trajectory(self, now_ms: float) -> float:
        vp = self.fw.vprofile
        if vp.segments and now_ms < vp.end_ms:
            return vp.segments[0].at(now_ms)[1]
        return self.fw.vprofile_goal

    # --------------------------------------------------------------- firmware loop
    def sense(
        self, reading: MotorReading, supply_voltage_v: float, now_s: float, dt_s: float
    ) -> None:
        """Take the measured motor state after a plant step and update the feedback items."""
        self.reading = reading
        self.supply_voltage_v = supply_voltage_v
        self.temperature_c = winding_temperature_step(
            self.temperature_c, reading.current_a, self.resistance_ohm, self.thermal, dt_s
        )
        self._refresh_present()
        self._check_errors(now_s, dt_s)

    def _refresh_present(self) -> None:
        """Present Position/Velocity/PWM/Load/Input Voltage/Temperature from the reading.

        The four items at 124..135 and the two at 144..146 are contiguous: each group is
        one precomputed pack (:data:`_PRESENT_BLOCK`, :data:`_SUPPLY_BLOCK`), the same
        bytes as six item writes; a value outside a block's signed range (never in
        practice) takes the item-by-item path, with its wrap-around and its error.
        """
        d = self._dir
        pos = int(math.floor(self._present_ticks_f() + 0.5))
        vel = int(round(d * self.reading.speed_rad_s / units.RAD_S_PER_VELOCITY_UNIT))
        pwm = int(round(self.pwm_out))
        load = xl430.fraction_to_load(self._load_fraction(d * self.reading.torque_nm))
        volt = xl430.v_to_voltage_units(self.supply_voltage_v)
        temp = xl430.c_to_temperature_units(self.temperature_c)
        if (
            -0x8000 <= pwm < 0x8000
            and -0x80000000 <= vel < 0x80000000
            and -0x80000000 <= pos < 0x80000000
            and 0 <= volt < 0x10000
        ):
            # load is clipped to +-1000 and temp to 0..255 by their codecs
            _PRESENT_BLOCK.pack_into(self.mem, A_PRESENT_PWM, pwm, load, vel, pos)
            _SUPPLY_BLOCK.pack_into(self.mem, A_PRESENT_INPUT_VOLTAGE, volt, temp)
            return
        self["present_position"] = pos
        self["present_velocity"] = vel
        self["present_pwm"] = pwm
        self["present_load"] = load
        self["present_input_voltage"] = volt
        self["present_temperature"] = temp

    def _load_fraction(self, torque_nm: float) -> float:
        """:func:`cadel.model.motor.present_load_fraction` of ``torque_nm``, memoised for
        the last input (the function is pure; the torque often repeats at rest)."""
        key = (torque_nm, self.stall_torque_nm)
        if key != self._load_key:
            self._load_key = key
            self._load_frac = float(present_load_fraction(torque_nm, self.stall_torque_nm))
        return self._load_frac

    def _check_errors(self, now_s: float, dt_s: float) -> None:
        bits = self.injected_errors
        v = self["present_input_voltage"]
        if not self["min_voltage_limit"] <= v <= self["max_voltage_limit"]:
            bits |= HardwareErrorBit.INPUT_VOLTAGE
        if self["present_temperature"] > self["temperature_limit"]:
            bits |= HardwareErrorBit.OVERHEATING
        if abs(self["present_load"]) >= OVERLOAD_LOAD and self.torque_on:
            self.fw.overload_s += dt_s
        else:
            self.fw.overload_s = 0.0
        if self.fw.overload_s >= OVERLOAD_TIME_S:
            bits |= HardwareErrorBit.OVERLOAD
        if bits:
            self.mem[A_HARDWARE_ERROR_STATUS] |= int(bits) & 0xFF
        if (
            self.mem[A_HARDWARE_ERROR_STATUS] & self.mem[A_SHUTDOWN]
            and self.torque_on
            and self.output.torque_stuck != "on"
        ):
            self._latch_output()
            self["torque_enable"] = 0
            self._hold_here(now_s)

    def watchdog(self, now_s: float) -> None:
        """Trip the bus watchdog if no instruction arrived within its time.

        As the e-manual's example (``control_table_buswatchdog``, steps 4-8): the servo
        stops, with Profile Acceleration(108) and Profile Velocity(112) applied as 0 (set
        to 0: the stop is immediate, and so is the first move after it), and Bus
        Watchdog(98) reads -1; meanwhile the goal items are locked (Data Range Error,
        :meth:`RegisterTable._check_value`) and writing 0 clears the error.  The goal
        registers keep what the host wrote: Goal PWM still caps every mode, so a Goal
        Velocity written after the clear moves the servo (step 8).

        Stop: position modes hold the present position, velocity mode holds velocity 0,
        PWM mode outputs 0.  Choice (the e-manual is silent on it): the stop holds after
        the clear until the host writes a new goal (Goal PWM, Goal Velocity or Goal
        Position); clearing the watchdog never resumes motion by itself.  That is the
        example's step 8 (motion again only once a goal is written) and the safe reading:
        a host that clears a tripped watchdog has not yet said what the servo should do.
        """
        wd = self.mem[A_BUS_WATCHDOG]
        if wd == 0 or wd == WATCHDOG_TRIPPED or not self.torque_on:
            return
        if now_s - self.fw.last_rx_s > xl430.watchdog_s(wd):
            self.mem[A_BUS_WATCHDOG] = WATCHDOG_TRIPPED  # reads -1
            self["profile_velocity"] = 0
            self["profile_acceleration"] = 0
            self.fw.halted = True
            self._hold_here(now_s)

    def heard(self, now_s: float) -> None:
        """An instruction packet for this servo arrived (feeds the watchdog)."""
        self.fw.last_rx_s = now_s

    def control(self, now_s: float) -> float:
        """Run one control period; return the armature voltage in the CCW frame [V]."""
        if self.fw.power_up_s is not None and now_s >= self.fw.power_up_s - 1e-9:
            self._power_up(now_s)
        now_ms = now_s * 1e3
        mode = self.mem[A_OPERATING_MODE]
        d = self._dir
        pwm_cap = min(abs(self["goal_pwm"]), self["pwm_limit"])
        moving_status = 0
        pos = float(self["present_position"])
        if not self.torque_on:
            pwm = 0.0
            self._hold_here(now_s)
        elif mode == OperatingMode.PWM:
            pwm = 0.0 if self.fw.halted else float(self["goal_pwm"])
            pwm_cap = self["pwm_limit"]
        elif mode == OperatingMode.VELOCITY:
            v_des = self._velocity_trajectory(now_ms)  # tick/ms
            v_units = v_des * units.RAD_PER_TICK * 1e3 / units.RAD_S_PER_VELOCITY_UNIT
            self["velocity_trajectory"] = int(round(v_units))
            e_v = v_units - self["present_velocity"]
            kvp = self._gain("velocity_p_gain")
            kvi = self._gain("velocity_i_gain")
            self.fw.integ = clamp_integral(self.fw.integ + e_v, kvi, pwm_cap)
            pwm = kvp * e_v + kvi * self.fw.integ
            if self.fw.vprofile.segments and now_ms < self.fw.vprofile.end_ms:
                moving_status |= _PROFILE_ONGOING | _PROFILE_TRAPEZOIDAL
        else:
            p_des, v_des, a_des = self.fw.profile.at(now_ms)
            self["position_trajectory"] = int(round(p_des))
            ongoing = self.fw.profile.ongoing(now_ms)
            self["velocity_trajectory"] = (
                int(round(v_des * units.RAD_PER_TICK * 1e3 / units.RAD_S_PER_VELOCITY_UNIT))
                if ongoing
                else 0
            )
            e = p_des - pos
            kpp = self._gain("position_p_gain")
            kpi = self._gain("position_i_gain")
            kpd = self._gain("position_d_gain")
            kff1 = self._gain("feedforward_1st_gain")
            kff2 = self._gain("feedforward_2nd_gain")
            # the one firmware law (cadel.model.servo), as the replays of a log run it
            pwm, self.fw.integ = position_loop(
                e,
                self.fw.e_prev,
                self.fw.integ,
                kpp,
                kpi,
                kpd,
                pwm_cap,
                kff1 * v_des + kff2 * a_des,
            )
            self.fw.e_prev = e
            if ongoing:
                moving_status |= _PROFILE_ONGOING | int(self.fw.profile.kind)
            elif abs(self["goal_position"] - pos) <= IN_POSITION_TICKS:
                moving_status |= _IN_POSITION
            if abs(e) > FOLLOWING_ERROR_TICKS:
                moving_status |= _FOLLOWING_ERROR
        pwm = self._output_stage(max(-pwm_cap, min(pwm_cap, pwm)))
        self.pwm_out = pwm
        self["present_pwm"] = int(round(pwm))
        moving = abs(self["present_velocity"]) > self["moving_threshold"] or bool(
            moving_status & _PROFILE_ONGOING
        )
        self.mem[A_MOVING] = int(moving)
        self.mem[A_MOVING_STATUS] = int(moving_status)
        self["realtime_tick"] = int(now_ms) % 32768
        leads = -1 if self.output.leads_reversed else 1
        return leads * d * pwm / units.PWM_FULL_SCALE * self.supply_voltage_v

    def _gain(self, name: str) -> float:
        """Internal gain of a gain item with this firmware's divisor (e-manual: KPP =
        KPP(TBL)/128 ..., :func:`cadel.hardware.xl430.gain_from_table`)."""
        return self[name] / self.gain_divisors[name]

    # ---------------------------------------------------------------- output stage
    def _output_stage(self, pwm: float) -> float:
        """Duty the H-bridge applies [PWM counts] for the firmware's limited output ``pwm``."""
        out = self.output
        if out.welded_pwm is not None:
            return out.welded_pwm  # a welded stage: nothing the host writes matters
        if out.latched_pwm is not None and self.torque_on:
            out.latched_pwm = None  # torque back on (e.g. by a goal update): firmware rules
        if out.torque_lost is not None:
            return 0.0
        if out.latched_pwm is not None:
            # stuck stage: the last output, never more than Goal PWM allows (Goal PWM = 0
            # stops it for good, in every mode)
            cap = min(abs(self["goal_pwm"]), self["pwm_limit"])
            out.latched_pwm = max(-cap, min(cap, out.latched_pwm))
            return out.latched_pwm
        return pwm

    def _latch_output(self) -> None:
        """Torque is going off: a stuck-"off" stage keeps its present output."""
        if self.output.torque_stuck == "off":
            self.output.latched_pwm = self.pwm_out

    def stick_torque(self, reads_back: str | None) -> None:
        """Inject (``"on"``/``"off"``) or remove (None) a torque-stuck-on fault.

        See :meth:`cadel.hardware.emulator.Emulator.stick_torque`.
        """
        self.output.torque_stuck = reads_back
        if reads_back != "off":
            self.output.latched_pwm = None
        if reads_back is None:
            self.output.welded = False
            self.output.welded_pwm = None

    def lose_torque(self, reads_back: str | None, now_s: float) -> None:
        """Inject (``"on"``/``"off"``) or remove (None) a dead output stage.

        See :meth:`cadel.hardware.emulator.Emulator.lose_torque`.
        """
        self.output.torque_lost = reads_back
        if reads_back is None:
            return
        self.pwm_out = 0.0
        self["present_pwm"] = 0
        if reads_back == "off" and self.torque_on:
            # the firmware notices and turns torque off (no Hardware Error bit); like any
            # Torque Enable change this re-bases Present Position within one turn
            self["torque_enable"] = 0
            self.output.latched_pwm = None
            self._fold_turns()
            self._hold_here(now_s)

    # ------------------------------------------------------------------ lifecycle
    def reboot(self, now_s: float, downtime_s: float) -> None:
        """REBOOT: RAM back to defaults, errors cleared, EEPROM kept, turn count lost.

        The servo is deaf for ``downtime_s`` and drives 0 V meanwhile.  As after a power
        cycle, Present Position comes back within one turn: the multi-turn count is
        folded away at the reboot and again when the servo starts (the motor may have
        moved while it was down); the encoder angle itself stays continuous.
        """
        eeprom = bytes(self.mem[:64])
        self._load_defaults(keep_id=True, keep_baud=True)
        self.mem[:64] = eeprom
        self.injected_errors = 0
        self.fw = _Firmware(
            rebooting_until_s=now_s + downtime_s,
            last_rx_s=now_s,
            turn_offset_ticks=self.fw.turn_offset_ticks,
            power_up_s=now_s + downtime_s,
        )
        self.output.latched_pwm = None
        self.output.welded_pwm = None  # the driver lost power: a welded stage lets go
        self.pwm_out = 0.0
        self._fold_turns()
        self["goal_position"] = self["present_position"]
        self._hold_here(now_s)

    def power_cycle(self, now_s: float, off_s: float) -> None:
        """Power lost for ``off_s`` and back: the same restart as :meth:`reboot`.

        RAM back to defaults, EEPROM kept, errors cleared, turn count lost, deaf (and
        at 0 V) while off.  Injected output-stage faults stay, but a stuck stage's
        latched output is gone (the driver lost power).
        """
        self.reboot(now_s, off_s)

    def _power_up(self, now_s: float) -> None:
        """End of a restart: read the absolute encoder (within one turn) again."""
        self.fw.power_up_s = None
        self._fold_turns()
        self["goal_position"] = self["present_position"]
        self._hold_here(now_s)

    def factory_reset(self, option: int, now_s: float) -> None:
        """FACTORY RESET: 0xFF all, 0x01 all but ID, 0x02 all but ID and baud rate."""
        self._load_defaults(keep_id=option in (0x01, 0x02), keep_baud=option == 0x02)
        self.fw = _Firmware(last_rx_s=now_s, turn_offset_ticks=self.fw.turn_offset_ticks)
        self.injected_errors = 0
        self._refresh_present()
        self["goal_position"] = self["present_position"]
        self._hold_here(now_s)

    def clear_multi_turn(self, now_s: float) -> int:
        """CLEAR: fold Present Position into one turn; Result Fail while moving."""
        if self.mem[A_MOVING]:
            return ErrorCode.RESULT_FAIL
        self._fold_turns()
        self._hold_here(now_s)
        return ErrorCode.NONE
