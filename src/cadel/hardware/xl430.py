"""The XL430-W250-T control table as data, and codecs between its units and SI.

Every row comes from the fact sheet ``../shared/reference/xl430-protocol2.md`` section 2
(the current XL430 e-manual page).  Unit factors that :mod:`cadel.units` already has
(ticks, velocity units, PWM counts) are used from there; the remaining register units
(load, voltage, temperature, profile units, controller gains) are defined here, so every
factor is written once.

Long module: the control table is data, one row per register (the formatter writes each
row's fields on their own lines), kept in one file beside the codecs that read it.

Examples
--------
>>> ITEMS["present_position"].address, ITEMS["present_position"].size
(132, 4)
>>> position_p_gain_from_table(640)
5.0
>>> to_signed(4294967291, 4)
-5
"""

from __future__ import annotations

import enum
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field

from cadel import units
from cadel.errors import ConfigError

#: Model number the servo answers to PING and at address 0.
MODEL_NUMBER = 1060
#: Firmware version the emulator reports (the fact sheet's ping example uses 52).
FIRMWARE_VERSION = 52
#: Size of the addressable control table [bytes] (0 ~ 661).
TABLE_SIZE = 662
#: Gear ratio of the XL430-W250 (EM-DATA); the 2XL430 is 257.4 and must not be mixed up.
GEAR_RATIO = 258.5
#: Baud rate for each value of Baud Rate(8) (EM X-series baud include, XMAN).
BAUD_RATES: dict[int, int] = {
    0: 9_600,
    1: 57_600,
    2: 115_200,
    3: 1_000_000,
    4: 2_000_000,
    5: 3_000_000,
    6: 4_000_000,
    7: 4_500_000,
}
#: Seconds per Return Delay Time unit.
RETURN_DELAY_S_PER_UNIT = 2e-6
#: Seconds per Bus Watchdog unit.
WATCHDOG_S_PER_UNIT = 0.020
#: Load register units per 100 % (0.1 % per unit).
LOAD_FULL_SCALE = 1000


class Access(enum.Enum):
    """Who may write an item."""

    R = "R"
    RW = "RW"


class Area(enum.Enum):
    """Where an item lives: EEPROM items are locked while torque is on."""

    EEPROM = "EEPROM"
    RAM = "RAM"


class OperatingMode(enum.IntEnum):
    """Values of Operating Mode(11) the XL430 supports."""

    VELOCITY = 1
    POSITION = 3
    EXTENDED_POSITION = 4
    PWM = 16


class DriveModeBit(enum.IntFlag):
    """Bits of Drive Mode(10)."""

    REVERSE = 0x01
    TIME_BASED_PROFILE = 0x04
    TORQUE_ON_BY_GOAL_UPDATE = 0x08


class HardwareErrorBit(enum.IntFlag):
    """Bits of Shutdown(63) and Hardware Error Status(70)."""

    INPUT_VOLTAGE = 0x01
    OVERHEATING = 0x04
    MOTOR_ENCODER = 0x08
    ELECTRICAL_SHOCK = 0x10
    OVERLOAD = 0x20


class MovingStatusBit(enum.IntFlag):
    """Bits of Moving Status(123)."""

    IN_POSITION = 0x01
    PROFILE_ONGOING = 0x02
    FOLLOWING_ERROR = 0x08
    PROFILE_RECTANGULAR = 0x10
    PROFILE_TRIANGULAR = 0x20
    PROFILE_TRAPEZOIDAL = 0x30


@dataclass(frozen=True)
class ControlItem:
    """One item of the control table.

    Attributes
    ----------
    name : str
        snake_case name, e.g. ``"goal_position"``.
    address : int
        First byte.
    size : int
        1, 2 or 4 bytes, little-endian.
    access : Access
        ``R`` (read-only) or ``RW``.
    area : Area
        EEPROM (0..63, locked while torque is on) or RAM.
    default : int or None
        Value after power-up / factory reset; None where the e-manual gives none.
    minimum, maximum : int or None
        Static range; None where the range depends on other items (Goal PWM/Velocity/
        Position) or is not documented.  Writes outside it get Data Range Error.
    unit : str
        The register unit, as the e-manual writes it.
    signed : bool
        True if the value is two's complement.
    """

    name: str
    address: int
    size: int
    access: Access
    area: Area
    default: int | None
    minimum: int | None
    maximum: int | None
    unit: str = ""
    signed: bool = False

    @property
    def end(self) -> int:
        """One past the last byte."""
        return self.address + self.size

    @property
    def writable(self) -> bool:
        """True for RW items."""
        return self.access is Access.RW


def _i(
    name: str,
    address: int,
    size: int,
    access: str,
    default: int | None,
    minimum: int | None,
    maximum: int | None,
    unit: str = "",
    signed: bool = False,
) -> ControlItem:
    area = Area.EEPROM if address < 64 else Area.RAM
    return ControlItem(
        name, address, size, Access(access), area, default, minimum, maximum, unit, signed
    )


_BASE_ITEMS: tuple[ControlItem, ...] = (
    _i("model_number", 0, 2, "R", MODEL_NUMBER, None, None),
    _i("model_information", 2, 4, "R", 0, None, None),
    _i("firmware_version", 6, 1, "R", FIRMWARE_VERSION, None, None),
    _i("id", 7, 1, "RW", 1, 0, 252),
    _i("baud_rate", 8, 1, "RW", 1, 0, 7),
    _i("return_delay_time", 9, 1, "RW", 250, 0, 254, "2 us"),
    _i("drive_mode", 10, 1, "RW", 0, 0, 13),
    _i("operating_mode", 11, 1, "RW", 3, 0, 16),
    _i("secondary_id", 12, 1, "RW", 255, 0, 255),
    _i("protocol_type", 13, 1, "RW", 2, 1, 2),
    _i("homing_offset", 20, 4, "RW", 0, -1_044_479, 1_044_479, "1 pulse", True),
    _i("moving_threshold", 24, 4, "RW", 10, 0, 1023, "0.229 rpm"),
    _i("temperature_limit", 31, 1, "RW", 72, 0, 100, "1 degC"),
    _i("max_voltage_limit", 32, 2, "RW", 140, 60, 140, "0.1 V"),
    _i("min_voltage_limit", 34, 2, "RW", 60, 60, 140, "0.1 V"),
    _i("pwm_limit", 36, 2, "RW", 885, 0, 885, "0.113 %"),
    _i("velocity_limit", 44, 4, "RW", 265, 0, 1023, "0.229 rpm"),
    _i("max_position_limit", 48, 4, "RW", 4095, 0, 4095, "1 pulse"),
    _i("min_position_limit", 52, 4, "RW", 0, 0, 4095, "1 pulse"),
    _i("startup_configuration", 60, 1, "RW", 0, 0, 3),
    _i("shutdown", 63, 1, "RW", 52, 0, 255),
    _i("torque_enable", 64, 1, "RW", 0, 0, 1),
    _i("led", 65, 1, "RW", 0, 0, 1),
    _i("status_return_level", 68, 1, "RW", 2, 0, 2),
    _i("registered_instruction", 69, 1, "R", 0, 0, 1),
    _i("hardware_error_status", 70, 1, "R", 0, None, None),
    _i("velocity_i_gain", 76, 2, "RW", 1000, 0, 16383),
    _i("velocity_p_gain", 78, 2, "RW", 100, 0, 16383),
    _i("position_d_gain", 80, 2, "RW", 4000, 0, 16383),
    _i("position_i_gain", 82, 2, "RW", 0, 0, 16383),
    _i("position_p_gain", 84, 2, "RW", 640, 0, 16383),
    _i("feedforward_2nd_gain", 88, 2, "RW", 0, 0, 16383),
    _i("feedforward_1st_gain", 90, 2, "RW", 0, 0, 16383),
    _i("bus_watchdog", 98, 1, "RW", 0, 0, 127, "20 ms", True),
    # Goal PWM has no documented default; the servo starts with Goal PWM = PWM Limit
    # (the value a change of Operating Mode also sets), so that is the default here.
    _i("goal_pwm", 100, 2, "RW", 885, None, None, "0.113 %", True),
    _i("goal_velocity", 104, 4, "RW", 0, None, None, "0.229 rpm", True),
    _i("profile_acceleration", 108, 4, "RW", 0, 0, 32767, "214.577 rev/min^2 or 1 ms"),
    _i("profile_velocity", 112, 4, "RW", 0, 0, 32767, "0.229 rpm or 1 ms"),
    _i("goal_position", 116, 4, "RW", None, None, None, "1 pulse", True),
    _i("realtime_tick", 120, 2, "R", None, 0, 32767, "1 ms"),
    _i("moving", 122, 1, "R", 0, 0, 1),
    _i("moving_status", 123, 1, "R", 0, None, None),
    _i("present_pwm", 124, 2, "R", None, None, None, "0.113 %", True),
    _i("present_load", 126, 2, "R", None, -1000, 1000, "0.1 %", True),
    _i("present_velocity", 128, 4, "R", None, None, None, "0.229 rpm", True),
    _i("present_position", 132, 4, "R", None, None, None, "1 pulse", True),
    _i("velocity_trajectory", 136, 4, "R", None, None, None, "0.229 rpm", True),
    _i("position_trajectory", 140, 4, "R", None, None, None, "1 pulse", True),
    _i("present_input_voltage", 144, 2, "R", None, None, None, "0.1 V"),
    _i("present_temperature", 146, 1, "R", None, None, None, "1 degC"),
    _i("backup_ready", 147, 1, "R", 0, 0, 1),
)


def _indirect_items() -> tuple[ControlItem, ...]:
    items = []
    for n in range(1, 57):
        if n <= 28:
            addr_at, data_at = 168 + 2 * (n - 1), 224 + (n - 1)
        else:
            addr_at, data_at = 578 + 2 * (n - 29), 634 + (n - 29)
        items.append(_i(f"indirect_address_{n}", addr_at, 2, "RW", data_at, 64, 661))
        items.append(_i(f"indirect_data_{n}", data_at, 1, "RW", 0, 0, 255))
    return tuple(items)


#: Every documented item, ordered by address.
CONTROL_TABLE: tuple[ControlItem, ...] = tuple(
    sorted(_BASE_ITEMS + _indirect_items(), key=lambda it: it.address)
)
#: Items by name.
ITEMS: dict[str, ControlItem] = {it.name: it for it in CONTROL_TABLE}
#: Items by first address.
BY_ADDRESS: dict[int, ControlItem] = {it.address: it for it in CONTROL_TABLE}
#: The item covering each byte address (None in the reserved gaps).
_OWNER: list[ControlItem | None] = [None] * TABLE_SIZE
for _it in CONTROL_TABLE:
    for _a in range(_it.address, _it.end):
        _OWNER[_a] = _it


def item(name: str) -> ControlItem:
    """The item called ``name``; raise :class:`ConfigError` for an unknown name."""
    try:
        return ITEMS[name]
    except KeyError as err:
        raise ConfigError(f"xl430 control table has no item {name!r}") from err


def owner(address: int) -> ControlItem | None:
    """The item that covers byte ``address`` (None for a reserved byte)."""
    if 0 <= address < TABLE_SIZE:
        return _OWNER[address]
    return None


def items_in(address: int, length: int) -> Iterator[ControlItem]:
    """Items that overlap ``[address, address + length)``, in address order."""
    for it in CONTROL_TABLE:
        if it.address < address + length and it.end > address:
            yield it


# -------------------------------------------------------------- integer coding


def to_signed(value: int, size: int) -> int:
    """Interpret an unsigned ``size``-byte register value as two's complement.

    The SDK's ``getData`` and ``read4ByteTxRx`` return unsigned values; pass them here.
    """
    bits = 8 * size
    value &= (1 << bits) - 1
    return value - (1 << bits) if value >> (bits - 1) else value


def to_unsigned(value: int, size: int) -> int:
    """The unsigned ``size``-byte pattern of a (possibly negative) value."""
    bits = 8 * size
    if not -(1 << (bits - 1)) <= value < (1 << bits):
        raise ConfigError(f"value must fit in {size} bytes, got {value}")
    return value & ((1 << bits) - 1)


def encode_value(value: int, size: int) -> bytes:
    """Little-endian bytes of a register value (negative values as two's complement)."""
    return to_unsigned(int(value), size).to_bytes(size, "little")


def decode_value(data: bytes, signed: bool = False) -> int:
    """Integer from little-endian register bytes."""
    return int.from_bytes(bytes(data), "little", signed=signed)


# ------------------------------------------------------------------ SI codecs
# Position, velocity and PWM: the factors live in cadel.units; re-exported for one import.
ticks_to_rad = units.ticks_to_rad
rad_to_ticks = units.rad_to_ticks
velocity_units_to_rad_s = units.velocity_units_to_rad_s
rad_s_to_velocity_units = units.rad_s_to_velocity_units
pwm_to_duty = units.pwm_to_duty
duty_to_pwm = units.duty_to_pwm
pwm_to_volts = units.pwm_to_volts
volts_to_pwm = units.volts_to_pwm

#: Position tick that the SDK's model file maps to 0 rad (0..4095 covers -pi..pi).
CENTER_TICK = 2048


def load_to_fraction(load: int) -> float:
    """Present Load (0.1 % units, + = CCW load) to a signed fraction of the maximum."""
    return load / LOAD_FULL_SCALE


def fraction_to_load(fraction: float) -> int:
    """Signed fraction of the maximum load to Present Load units, clipped to +-1000."""
    return int(max(-LOAD_FULL_SCALE, min(LOAD_FULL_SCALE, round(fraction * LOAD_FULL_SCALE))))


def voltage_units_to_v(value: int) -> float:
    """Voltage register units (0.1 V) to volts."""
    return value * units.VOLT_PER_UNIT


def v_to_voltage_units(voltage_v: float) -> int:
    """Volts to the nearest voltage register unit (0.1 V)."""
    return int(round(voltage_v / units.VOLT_PER_UNIT))


def temperature_units_to_c(value: int) -> float:
    """Present Temperature / Temperature Limit (1 degC units) to degC."""
    return float(value)


def c_to_temperature_units(temperature_c: float) -> int:
    """degC to the temperature register unit, clipped to one byte."""
    return int(max(0, min(255, round(temperature_c))))


def accel_units_to_rad_s2(value: float) -> float:
    """Velocity-based Profile Acceleration units (214.577 rev/min^2) to rad/s^2."""
    return value * units.RAD_S2_PER_ACCEL_UNIT


def rad_s2_to_accel_units(accel_rad_s2: float) -> int:
    """rad/s^2 to the nearest velocity-based Profile Acceleration unit."""
    return int(round(accel_rad_s2 / units.RAD_S2_PER_ACCEL_UNIT))


def profile_ms_to_s(value: int) -> float:
    """Time-based Profile Velocity/Acceleration (1 ms units) to seconds."""
    return value * 1e-3


def s_to_profile_ms(duration_s: float) -> int:
    """Seconds to time-based profile units (1 ms)."""
    return int(round(duration_s * 1e3))


def return_delay_s(value: int) -> float:
    """Return Delay Time units (2 us) to seconds."""
    return value * RETURN_DELAY_S_PER_UNIT


def watchdog_s(value: int) -> float:
    """Bus Watchdog units (20 ms) to seconds (0 = off)."""
    return value * WATCHDOG_S_PER_UNIT


def rev_to_ticks(revolutions: float) -> int:
    """Output-shaft revolutions to the nearest position tick (4096 per revolution)."""
    return int(round(revolutions * units.TICKS_PER_REV))


def rev_min2_to_rad_s2(accel_rev_min2: float) -> float:
    """An acceleration in rev/min^2 (the e-manual's profile unit) to rad/s^2."""
    return accel_rev_min2 * units.TWO_PI / 3600.0


def s_to_return_delay_units(delay_s: float) -> int:
    """Seconds to the nearest Return Delay Time unit (2 us), not clipped."""
    return int(round(delay_s / RETURN_DELAY_S_PER_UNIT))


def s_to_watchdog_units(period_s: float) -> int:
    """Seconds to the nearest Bus Watchdog unit (20 ms), not clipped."""
    return int(round(period_s / WATCHDOG_S_PER_UNIT))


def fraction_to_load_units(fraction: float) -> int:
    """Signed fraction of the maximum load to the nearest 0.1 % load unit, not clipped."""
    return int(round(fraction * LOAD_FULL_SCALE))


def c_to_temperature_units_exact(temperature_c: float) -> int:
    """degC to the nearest temperature register unit (1 degC), not clipped."""
    return int(round(temperature_c))


#: Session modes of :func:`session_eeprom` (``cadel.config``'s ``session.mode``).
SESSION_MODES = ("pwm", "position-stream", "profile")


def session_eeprom(mode: str, mount_sign: int, pwm_limit: float) -> dict[str, int]:
    """The EEPROM a servo holds for a session: item name -> raw table value.

    The one mapping of a session mode to the servo's registers, used by the bus when it
    opens a session (:meth:`cadel.hardware.bus.DynamixelBus.open`) and by ``cadel servo
    prepare`` (:func:`cadel.hardware.setup_prepare.prepare_targets`).

    Parameters
    ----------
    mode : str
        ``"pwm"`` (Operating Mode 16), ``"position-stream"`` or ``"profile"`` (both
        Extended Position, 4; profile also sets the time-based profile bit of Drive Mode).
    mount_sign : int
        +1 normal, -1 mirrored (Drive Mode's reverse bit).
    pwm_limit : float
        PWM Limit as a duty fraction in [0, 1] (885 counts = 1).

    Returns
    -------
    dict of str to int
        ``return_delay_time`` (0), ``drive_mode``, ``operating_mode``, ``pwm_limit``.

    Raises
    ------
    ConfigError
        For an unknown mode, a sign other than +-1 or a PWM limit outside [0, 1].
    """
    mode = str(getattr(mode, "value", mode))
    if mode not in SESSION_MODES:
        raise ConfigError(f"session mode must be one of {list(SESSION_MODES)}, got {mode!r}")
    if mount_sign not in (1, -1):
        raise ConfigError(f"mount_sign must be +1 or -1, got {mount_sign!r}")
    if not 0.0 <= float(pwm_limit) <= 1.0:
        raise ConfigError(f"pwm_limit must be a duty fraction in [0, 1], got {pwm_limit!r}")
    drive = DriveModeBit.REVERSE if mount_sign < 0 else DriveModeBit(0)
    if mode == "profile":
        drive |= DriveModeBit.TIME_BASED_PROFILE
    operating = OperatingMode.PWM if mode == "pwm" else OperatingMode.EXTENDED_POSITION
    return {
        "return_delay_time": 0,
        "drive_mode": int(drive),
        "operating_mode": int(operating),
        "pwm_limit": int(duty_to_pwm(float(pwm_limit))),
    }


#: Divisor of each controller gain: internal gain = table value / divisor
#: (EM-INC ``x/position_pid_gain``, ``x/velocity_pi_gain``; DS2018 p.8); kept in
#: :mod:`cadel.units`, the one place of the servo's units.
GAIN_DIVISORS: dict[str, int] = units.GAIN_DIVISORS


def gain_from_table(name: str, value: int, divisor: int | None = None) -> float:
    """Internal controller gain of a gain item, e.g. KPP = KPP(TBL)/128 (the e-manual's
    divisor, or ``divisor``: a servo's measured one, ``device.servo``)."""
    try:
        emanual = GAIN_DIVISORS[name]
        return value / (emanual if divisor is None else divisor)
    except KeyError as err:
        raise ConfigError(
            f"gain name must be one of {sorted(GAIN_DIVISORS)}, got {name!r}"
        ) from err


def gain_to_table(name: str, gain: float, divisor: int | None = None) -> int:
    """Table value of a gain item for an internal gain (nearest integer), with the
    e-manual's divisor or ``divisor`` (a servo's measured one, ``device.servo``)."""
    try:
        emanual = GAIN_DIVISORS[name]
        return int(round(gain * (emanual if divisor is None else divisor)))
    except KeyError as err:
        raise ConfigError(
            f"gain name must be one of {sorted(GAIN_DIVISORS)}, got {name!r}"
        ) from err


def position_p_gain_from_table(value: int) -> float:
    """KPP = KPP(TBL)/128."""
    return gain_from_table("position_p_gain", value)


def position_i_gain_from_table(value: int) -> float:
    """KPI = KPI(TBL)/65536."""
    return gain_from_table("position_i_gain", value)


def position_d_gain_from_table(value: int) -> float:
    """KPD = KPD(TBL)/16."""
    return gain_from_table("position_d_gain", value)


def feedforward_gain_from_table(value: int) -> float:
    """KFF1st or KFF2nd = KFF(TBL)/4."""
    return value / GAIN_DIVISORS["feedforward_1st_gain"]


#: Control period the position PID is assumed to run at [s] (not published; the
#: emulator uses the same 1 ms, :data:`cadel.hardware.emulated_servo.CONTROL_PERIOD_S`).
ASSUMED_PID_PERIOD_S = 0.001


@dataclass(frozen=True)
class PositionGainConversion:
    """A cadel PID design in the servo's Position PID table units.

    The cadel PID acts in SI on the motor shaft, ``u [V] = K_p e + K_i int e dt + K_d de/dt``
    with ``e`` in rad.  The servo computes, once per control period ``T`` (assumed
    1 ms), ``PWM [counts] = KPP e + KPI sum(e) + KPD (e - e_prev)`` with ``e`` in ticks
    and ``KPP = KPP(TBL)/128``, ``KPI = KPI(TBL)/65536``, ``KPD = KPD(TBL)/16``.  With
    ``c = RAD_PER_TICK * 885 / V_supply`` (one tick of error in PWM counts per V/rad):

    * ``KPP = K_p c``;
    * ``KPI = K_i T c`` (the sum of ticks times T is the integral);
    * ``KPD = K_d c / T`` (the difference per period over T is the derivative).

    The derivative filter of the design has no counterpart in the servo and is dropped.

    Attributes
    ----------
    kp_v_per_rad, ki_v_per_rad_s, kd_v_s_per_rad : float
        The design's gains (SI, motor shaft).
    supply_voltage_v : float
        Supply voltage that turns duty into volts [V].
    period_s : float
        Assumed servo control period [s].
    table : dict of str to int
        ``position_p_gain``, ``position_i_gain``, ``position_d_gain`` table values,
        rounded and clipped to 0..16383.
    divisors : dict of str to int
        The divisor of each of them the conversion assumed (the e-manual's unless the
        scenario's ``device.servo`` says otherwise).
    """

    kp_v_per_rad: float
    ki_v_per_rad_s: float
    kd_v_s_per_rad: float
    supply_voltage_v: float
    period_s: float
    table: dict[str, int]
    divisors: dict[str, int] = field(
        default_factory=lambda: {
            k: GAIN_DIVISORS[k] for k in ("position_p_gain", "position_i_gain", "position_d_gain")
        }
    )

    def lines(self) -> list[str]:
        """Human-readable conversion, one line per gain."""
        c = units.RAD_PER_TICK * units.PWM_FULL_SCALE / self.supply_voltage_v
        t = self.period_s
        rows = [
            ("position_p_gain", "K_p", self.kp_v_per_rad, "V/rad", self.kp_v_per_rad * c),
            (
                "position_i_gain",
                "K_i",
                self.ki_v_per_rad_s,
                "V/(rad*s)",
                self.ki_v_per_rad_s * t * c,
            ),
            ("position_d_gain", "K_d", self.kd_v_s_per_rad, "V*s/rad", self.kd_v_s_per_rad * c / t),
        ]
        return [
            f"{sym} = {val:.4g} {unit} -> {name} internal {internal:.4g} = table "
            f"{self.table[name]} / {self.divisors[name]}"
            for name, sym, val, unit, internal in rows
        ]


def position_gains_from_pid(
    kp_v_per_rad: float,
    ki_v_per_rad_s: float,
    kd_v_s_per_rad: float,
    supply_voltage_v: float,
    period_s: float = ASSUMED_PID_PERIOD_S,
    divisors: Mapping[str, int] | None = None,
) -> PositionGainConversion:
    """Convert SI PID gains (motor shaft, volts) into Position PID table values.

    See :class:`PositionGainConversion` for the equations.  ``divisors`` (by gain item
    name) replaces the e-manual's divisors where given: a servo whose loop was measured
    to divide its P gain by 256 needs twice the table value for the same gain.

    Examples
    --------
    >>> g = position_gains_from_pid(20.0, 0.0, 0.0, 12.0)
    >>> g.table["position_p_gain"]
    290
    """
    for name, v in (("kp", kp_v_per_rad), ("ki", ki_v_per_rad_s), ("kd", kd_v_s_per_rad)):
        if not (isinstance(v, (int, float)) and v == v and abs(v) != float("inf") and v >= 0):
            raise ConfigError(f"pid gain {name} must be a finite number >= 0, got {v!r}")
    if not supply_voltage_v > 0:
        raise ConfigError(f"supply_voltage_v must be > 0, got {supply_voltage_v!r}")
    c = units.RAD_PER_TICK * units.PWM_FULL_SCALE / supply_voltage_v
    internal = {
        "position_p_gain": kp_v_per_rad * c,
        "position_i_gain": ki_v_per_rad_s * period_s * c,
        "position_d_gain": kd_v_s_per_rad * c / period_s,
    }
    given = {k: (divisors or {}).get(k, GAIN_DIVISORS[k]) for k in internal}
    for k, d in given.items():
        if isinstance(d, bool) or not isinstance(d, int) or d < 1:
            raise ConfigError(f"the divisor of {k} must be a whole number >= 1, got {d!r}")
    div = {k: int(d) for k, d in given.items()}
    table = {k: max(0, min(16383, gain_to_table(k, v, div[k]))) for k, v in internal.items()}
    return PositionGainConversion(
        float(kp_v_per_rad),
        float(ki_v_per_rad_s),
        float(kd_v_s_per_rad),
        float(supply_voltage_v),
        float(period_s),
        table,
        div,
    )
