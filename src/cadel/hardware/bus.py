"""The real servo bus: two XL430-W250-T through the official ``dynamixel-sdk``.

:class:`DynamixelBus` implements :class:`cadel.hardware.device.Device` with one
GroupSyncRead and (at most) one GroupSyncWrite per control period for all motors.

The feedback block: the SDK's GroupSyncRead drops each status packet's error byte (so
the alert bit is invisible), and the items a session needs are scattered over
addresses 70..146.  :meth:`DynamixelBus.open` therefore maps them into Indirect Data
1..19 (address 224) with the Indirect Address items, and one 19-byte sync read returns
Realtime Tick, Present PWM, Load, Velocity, Position, Input Voltage, Temperature,
Hardware Error Status and Bus Watchdog of every servo.

At open, per servo: PING (model number 1060), Firmware Version (>= 38 for Drive Mode,
>= 42 for time-based profiles), torque off, a latched hardware error refuses the
session, Return Delay Time 0, Operating Mode (16 PWM or 4 Extended Position), Drive
Mode (reverse bit for a mirrored servo, time-based profile bit in profile mode), PWM
Limit, the indirect map and, for position streaming, the Position PID gains.  Extended
Position mode ignores Min/Max Position Limit, so every goal is clamped to the setup's
position limits here.  :meth:`DynamixelBus.enable` writes a safe goal (Goal PWM 0 or
Goal Position = present), turns the torque on and arms the Bus Watchdog: if the host
dies the servos stop by themselves.

A plain name (``/dev/ttyUSB0``, ``/dev/pts/N``) opens that port; the USB latency timer
of an FTDI adapter is read from ``/sys/bus/usb-serial/devices/<tty>/latency_timer``
and a warning with the fix is returned when it exceeds 1 ms.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from cadel import units
from cadel.errors import BusError, ConfigError
from cadel.hardware import xl430
from cadel.hardware.device import Command, DeviceInfo, DeviceSetup, DeviceState, StopReport
from cadel.hardware.xl430 import DriveModeBit, OperatingMode

#: Items of the feedback block, in the order they are mapped into Indirect Data.
FEEDBACK_ITEMS: tuple[str, ...] = (
    "realtime_tick",
    "present_pwm",
    "present_load",
    "present_velocity",
    "present_position",
    "present_input_voltage",
    "present_temperature",
    "hardware_error_status",
    "bus_watchdog",
)
#: First Indirect Data address (Indirect Data 1).
INDIRECT_DATA_1 = xl430.ITEMS["indirect_data_1"].address
#: First Indirect Address item (Indirect Address 1).
INDIRECT_ADDRESS_1 = xl430.ITEMS["indirect_address_1"].address
#: Oldest firmware with Drive Mode (EM-INC x/drive_mode) and with time-based profiles.
MIN_FIRMWARE = 38
MIN_FIRMWARE_TIME_PROFILE = 42
#: dynamixel_sdk's COMM_PORT_BUSY result code.
COMM_PORT_BUSY = -1000
#: Attempts of a configuration write or a stop write before giving up.
RETRIES = 3


def _feedback_layout() -> tuple[dict[str, tuple[int, int]], int]:
    """``{item: (offset in the block, size)}`` and the block length [bytes]."""
    out, off = {}, 0
    for name in FEEDBACK_ITEMS:
        size = xl430.ITEMS[name].size
        out[name] = (off, size)
        off += size
    return out, off


FEEDBACK_LAYOUT, FEEDBACK_LENGTH = _feedback_layout()


def usb_latency_timer_ms(
    port: str, sys_root: str | Path = "/sys/bus/usb-serial/devices"
) -> int | None:
    """The USB latency timer of a usb-serial port [ms], or None where the system has none.

    Reads ``<sys_root>/<tty>/latency_timer`` (FTDI adapters such as the U2D2); a pty or
    an adapter without the attribute returns None.
    """
    try:
        tty = Path(os.path.realpath(port)).name
    except OSError:
        return None
    path = Path(sys_root) / tty / "latency_timer"
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


def latency_warning(port: str, timer_ms: int | None) -> str | None:
    """The warning (with the fix) for a latency timer above 1 ms, or None."""
    if timer_ms is None or timer_ms <= 1:
        return None
    tty = Path(port).name
    return (
        f"the USB latency timer of {port} is {timer_ms} ms, which limits the loop to about "
        f"{1000 // (2 * timer_ms)} Hz; set it to 1 ms with "
        f"'echo 1 | sudo tee /sys/bus/usb-serial/devices/{tty}/latency_timer' or the udev rule "
        'ACTION=="add", SUBSYSTEM=="usb-serial", DRIVER=="ftdi_sio", ATTR{latency_timer}="1"'
    )


class DynamixelBus:
    """XL430-W250-T servos on a serial port through ``dynamixel-sdk`` (see the module doc).

    Parameters
    ----------
    port : str
        Device path, e.g. ``/dev/ttyUSB0`` or an emulator's ``/dev/pts/N``.
    baud : int
        Baud rate [bit/s] the servos are set to (the SDK's default is 1 M).
    """

    def __init__(self, port: str, baud: int = 1_000_000) -> None:
        self.port_name = str(port)
        self.baud = int(baud)
        self.n_motors = 0
        self.setup: DeviceSetup | None = None
        self.zero_ticks: tuple[int, ...] = ()
        self._port = None
        self._ph = None
        self._gsr = None
        self._gsw: dict[str, object] = {}
        self._pwm_limit_counts = units.PWM_FULL_SCALE
        self.last_error = ""

    # ------------------------------------------------------------------ helpers
    def _sdk(self):  # noqa: ANN202
        import dynamixel_sdk

        return dynamixel_sdk

    def _unstick(self, res: int) -> None:
        """Clear the SDK's "port in use" flag left set by an interrupted transaction.

        ``txPacket`` sets it and ``rxPacket`` clears it; a KeyboardInterrupt between the
        two leaves every later transaction refused with COMM_PORT_BUSY.  Only this
        thread uses the port, so clearing it is safe.
        """
        if res == COMM_PORT_BUSY and self._port is not None:
            self._port.is_using = False

    def _result(self, res: int, err: int = 0) -> str:
        if res != 0:
            return self._ph.getTxRxResult(res)
        if err & 0x7F:
            return self._ph.getRxPacketError(err)
        return ""

    def _write(self, dxl_id: int, name: str, value: int, retries: int = RETRIES) -> None:
        it = xl430.ITEMS[name]
        raw = xl430.to_unsigned(int(value), it.size)
        fn = {1: self._ph.write1ByteTxRx, 2: self._ph.write2ByteTxRx, 4: self._ph.write4ByteTxRx}[
            it.size
        ]
        problem = ""
        for _ in range(retries):
            res, err = fn(self._port, dxl_id, it.address, raw)
            self._unstick(res)
            problem = self._result(res, err)
            if not problem:
                return
        raise BusError(
            f"servo {dxl_id} refused writing {name} = {value} at {self.baud} baud ({problem}); "
            "check power, ID, baud rate and that the torque is off for EEPROM items"
        )

    def _read(self, dxl_id: int, name: str, retries: int = RETRIES) -> int:
        it = xl430.ITEMS[name]
        fn = {1: self._ph.read1ByteTxRx, 2: self._ph.read2ByteTxRx, 4: self._ph.read4ByteTxRx}[
            it.size
        ]
        problem = ""
        for _ in range(retries):
            value, res, err = fn(self._port, dxl_id, it.address)
            self._unstick(res)
            problem = self._result(res, err)
            if not problem:
                return xl430.to_signed(value, it.size) if it.signed else int(value)
        raise BusError(
            f"servo {dxl_id} did not answer a read of {name} at {self.baud} baud ({problem}); "
            "check power, ID and baud rate"
        )

    # ------------------------------------------------------------------ Device
    def open(self, setup: DeviceSetup) -> DeviceInfo:
        """Connect and configure every servo for ``setup``; torque stays off."""
        sdk = self._sdk()
        self.setup = setup
        self.n_motors = setup.n_motors
        port = sdk.PortHandler(self.port_name)
        try:
            ok = port.setBaudRate(self.baud)
        except Exception as err:  # noqa: BLE001 - pyserial raises several types
            raise BusError(f"serial port {self.port_name!r} cannot be opened: {err}") from err
        if not ok:
            raise BusError(
                f"serial port {self.port_name!r} cannot be opened at {self.baud} baud; "
                "check the path, permissions (dialout group) and the baud rate"
            )
        self._port, self._ph = port, sdk.PacketHandler(2.0)
        models, firmware = [], []
        try:
            for dxl_id in setup.ids:
                model, res, err = self._ph.ping(self._port, dxl_id)
                if res != 0:
                    raise BusError(
                        f"servo {dxl_id} did not answer a ping at {self.baud} baud "
                        f"({self._ph.getTxRxResult(res)}); check power, ID and baud rate"
                    )
                if model != xl430.MODEL_NUMBER:
                    raise BusError(
                        f"servo {dxl_id} has model number {model}, expected {xl430.MODEL_NUMBER} (XL430-W250-T)"
                    )
                fw = self._read(dxl_id, "firmware_version")
                need = MIN_FIRMWARE_TIME_PROFILE if setup.mode == "profile" else MIN_FIRMWARE
                if fw < need:
                    raise BusError(
                        f"servo {dxl_id} has firmware {fw}, mode {setup.mode!r} needs >= {need}; "
                        "update it with DYNAMIXEL Wizard"
                    )
                models.append(model)
                firmware.append(fw)
            for dxl_id, sign in zip(setup.ids, setup.mount_signs, strict=False):
                self._configure(dxl_id, sign, setup)
        except BaseException:
            self.close()
            raise
        self._make_groups()
        warnings = []
        w = latency_warning(self.port_name, usb_latency_timer_ms(self.port_name))
        if w:
            warnings.append(w)
        return DeviceInfo(
            "bus", self.port_name, self.baud, tuple(models), tuple(firmware), tuple(warnings)
        )

    def _configure(self, dxl_id: int, sign: int, setup: DeviceSetup) -> None:
        self._write(dxl_id, "torque_enable", 0)
        if self._read(dxl_id, "bus_watchdog") != 0:
            self._write(dxl_id, "bus_watchdog", 0)  # clears a tripped watchdog
        hw = self._read(dxl_id, "hardware_error_status")
        if hw:
            names = ", ".join(b.name.lower() for b in xl430.HardwareErrorBit if hw & b) or hex(hw)
            raise BusError(
                f"servo {dxl_id} reports hardware error 0x{hw:02x} ({names}); remove the cause, "
                "then power-cycle or reboot the servo"
            )
        self._write(dxl_id, "return_delay_time", 0)
        mode = OperatingMode.PWM if setup.mode == "pwm" else OperatingMode.EXTENDED_POSITION
        self._write(dxl_id, "operating_mode", int(mode))
        drive = DriveModeBit.REVERSE if sign < 0 else 0
        if setup.mode == "profile":
            drive |= DriveModeBit.TIME_BASED_PROFILE
        self._write(dxl_id, "drive_mode", int(drive))
        self._pwm_limit_counts = int(round(setup.pwm_limit * units.PWM_FULL_SCALE))
        self._write(dxl_id, "pwm_limit", self._pwm_limit_counts)
        for k, name in enumerate(self._feedback_bytes()):
            self._write(dxl_id, f"indirect_address_{k + 1}", name)
        if setup.mode == "position-stream" and setup.position_gains:
            for name, value in setup.position_gains.items():
                self._write(dxl_id, name, int(value))
            self._write(dxl_id, "feedforward_1st_gain", 0)
            self._write(dxl_id, "feedforward_2nd_gain", 0)
        if setup.mode != "pwm":
            self._write(dxl_id, "profile_velocity", 0)
            self._write(dxl_id, "profile_acceleration", 0)

    @staticmethod
    def _feedback_bytes() -> list[int]:
        """The byte address behind each Indirect Data byte of the feedback block."""
        out = []
        for name in FEEDBACK_ITEMS:
            it = xl430.ITEMS[name]
            out += list(range(it.address, it.end))
        return out

    def _make_groups(self) -> None:
        sdk = self._sdk()
        self._gsr = sdk.GroupSyncRead(self._port, self._ph, INDIRECT_DATA_1, FEEDBACK_LENGTH)
        for dxl_id in self.setup.ids:  # type: ignore[union-attr]
            self._gsr.addParam(dxl_id)
        self._gsw = {
            "pwm": sdk.GroupSyncWrite(self._port, self._ph, xl430.ITEMS["goal_pwm"].address, 2),
            "position": sdk.GroupSyncWrite(
                self._port, self._ph, xl430.ITEMS["goal_position"].address, 4
            ),
            # Profile Acceleration(108), Profile Velocity(112), Goal Position(116): one block
            "profile": sdk.GroupSyncWrite(
                self._port, self._ph, xl430.ITEMS["profile_acceleration"].address, 12
            ),
        }

    def enable(self) -> None:
        """Zero position (if not given), a safe goal, torque on, watchdog armed."""
        s = self._require()
        present = [self._read(i, "present_position") for i in s.ids]
        self.zero_ticks = tuple(s.zero_ticks) if s.zero_ticks else tuple(present)
        for dxl_id, pos in zip(s.ids, present, strict=False):
            if s.mode == "pwm":
                self._write(dxl_id, "goal_pwm", 0)  # a mode change set it to the PWM Limit
            else:
                self._write(dxl_id, "goal_position", pos)
        for dxl_id in s.ids:
            self._write(dxl_id, "torque_enable", 1)
        if not s.zero_ticks:
            # Present Position is re-based within one turn when the torque changes
            # (EM-INC x/torque_enable): take the zero again with the torque on
            self.zero_ticks = tuple(self._read(i, "present_position") for i in s.ids)
            if s.mode != "pwm":
                for dxl_id, z in zip(s.ids, self.zero_ticks, strict=False):
                    self._write(dxl_id, "goal_position", z)
        units_wd = max(1, min(127, int(round(s.watchdog_s / xl430.WATCHDOG_S_PER_UNIT))))
        for dxl_id in s.ids:
            self._write(dxl_id, "bus_watchdog", units_wd)

    def _require(self) -> DeviceSetup:
        if self.setup is None or self._port is None:
            raise BusError(f"bus on {self.port_name!r} is not open; call open() first")
        return self.setup

    def read(self) -> DeviceState:
        """One sync read of the feedback block of every servo."""
        s = self._require()
        res = self._gsr.txRxPacket()  # type: ignore[union-attr]
        if res == COMM_PORT_BUSY:
            self._unstick(res)
            res = self._gsr.txRxPacket()  # type: ignore[union-attr]
        if res != 0:
            self.last_error = self._ph.getTxRxResult(res)
            raise BusError(
                f"sync read of servos {list(s.ids)} failed at {self.baud} baud ({self.last_error})"
            )
        n = s.n_motors
        vals: dict[str, list[int]] = {name: [] for name in FEEDBACK_ITEMS}
        for dxl_id in s.ids:
            for name, (off, size) in FEEDBACK_LAYOUT.items():
                raw = self._gsr.getData(dxl_id, INDIRECT_DATA_1 + off, size)  # type: ignore[union-attr]
                it = xl430.ITEMS[name]
                vals[name].append(xl430.to_signed(raw, size) if it.signed else int(raw))
        pos = np.array(vals["present_position"], dtype=float) - np.array(
            self.zero_ticks, dtype=float
        )
        return DeviceState(
            position_rad=pos * units.RAD_PER_TICK,
            velocity_rad_s=np.asarray(
                units.velocity_units_to_rad_s(np.array(vals["present_velocity"]))
            ),
            pwm_duty=np.asarray(units.pwm_to_duty(np.array(vals["present_pwm"]))),
            load=np.array([xl430.load_to_fraction(v) for v in vals["present_load"]]),
            input_voltage_v=np.array(
                [xl430.voltage_units_to_v(v) for v in vals["present_input_voltage"]]
            ),
            temperature_c=np.array(
                [xl430.temperature_units_to_c(v) for v in vals["present_temperature"]]
            ),
            hardware_error=np.array(vals["hardware_error_status"], dtype=np.int64),
            watchdog_tripped=np.array(vals["bus_watchdog"], dtype=np.int64) < 0,
            realtime_tick_ms=np.array(vals["realtime_tick"], dtype=np.int64)[:n],
        )

    def _goal_ticks(self, theta_rad: float, k: int) -> int:
        s = self._require()
        lo, hi = s.position_limits_rad
        th = min(max(float(theta_rad), lo), hi)
        return int(units.rad_to_ticks(th, self.zero_ticks[k]))

    def write(self, command: Command) -> None:
        """One sync write of the command to every servo."""
        s = self._require()
        value = np.asarray(command.value, dtype=float)
        if value.shape != (s.n_motors,):
            raise ConfigError(f"command value must have shape ({s.n_motors},), got {value.shape}")
        gsw = self._gsw.get(command.kind)
        if gsw is None:
            raise ConfigError(
                f"command kind must be one of {sorted(self._gsw)}, got {command.kind!r}"
            )
        gsw.clearParam()  # type: ignore[attr-defined]
        for k, dxl_id in enumerate(s.ids):
            if command.kind == "pwm":
                counts = int(units.volts_to_pwm(value[k], s.supply_voltage_v))
                counts = max(-self._pwm_limit_counts, min(self._pwm_limit_counts, counts))
                data = xl430.encode_value(counts, 2)
            elif command.kind == "position":
                data = xl430.encode_value(self._goal_ticks(value[k], k), 4)
            else:
                total = max(0, min(32737, xl430.s_to_profile_ms(command.total_time_s)))
                accel = max(0, min(total // 2, xl430.s_to_profile_ms(command.accel_time_s)))
                data = (
                    xl430.encode_value(accel, 4)
                    + xl430.encode_value(total, 4)
                    + xl430.encode_value(self._goal_ticks(value[k], k), 4)
                )
            gsw.addParam(dxl_id, list(data))  # type: ignore[attr-defined]
        res = gsw.txPacket()  # type: ignore[attr-defined]
        if res == COMM_PORT_BUSY:
            self._unstick(res)
            res = gsw.txPacket()  # type: ignore[attr-defined]
        if res != 0:
            raise BusError(
                f"sync write to servos {list(s.ids)} failed ({self._ph.getTxRxResult(res)})"
            )

    def stop(self, hold: bool) -> StopReport:
        """Torque off, or hold the present position (Extended Position mode, torque on).

        Every servo is tried even if another fails; the watchdog is disarmed last (with
        ``hold`` the servo must keep its goal writable after the host leaves).
        """
        s = self._require()
        msgs: list[str] = []
        torque: list[bool | None] = []
        for dxl_id in s.ids:
            try:
                self._write(dxl_id, "torque_enable", 0)
                if hold:
                    if s.mode == "pwm":
                        self._write(dxl_id, "operating_mode", int(OperatingMode.EXTENDED_POSITION))
                    self._write(dxl_id, "bus_watchdog", 0)
                    self._write(dxl_id, "goal_position", self._read(dxl_id, "present_position"))
                    self._write(dxl_id, "torque_enable", 1)
                else:
                    self._write(dxl_id, "bus_watchdog", 0)
                on = bool(self._read(dxl_id, "torque_enable"))
                torque.append(on)
                if hold and not on:
                    msgs.append(
                        f"servo {dxl_id} cannot hold: its torque stays off (hardware error latched)"
                    )
            except BusError as err:
                torque.append(None)
                msgs.append(str(err) + "; its bus watchdog stops it")
                try:  # a last unconfirmed attempt: the servo may hear without answering
                    self._ph.write1ByteTxOnly(
                        self._port, dxl_id, xl430.ITEMS["torque_enable"].address, 0
                    )
                except Exception:  # noqa: BLE001
                    pass
        return StopReport("hold" if hold else "torque-off", tuple(torque), tuple(msgs))

    def close(self) -> None:
        if self._port is not None:
            try:
                self._port.closePort()
            finally:
                self._port = None
