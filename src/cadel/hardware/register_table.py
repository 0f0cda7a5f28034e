"""The control table of one emulated XL430-W250-T: its bytes and the rules of host access.

:class:`RegisterTable` holds the 147 (+ indirect) bytes of the e-manual's control table
and answers what a host may do with them: READ (indirect data read through their
addresses), and whether a WRITE is accepted (access, EEPROM locked while the torque is
on, whole items only, ranges and limits that depend on other items).  It computes
nothing: the firmware (:class:`cadel.hardware.emulated_servo.EmulatedServo`, a
subclass) stores accepted writes and reacts to them.
"""

from __future__ import annotations

from cadel.hardware import xl430
from cadel.hardware.protocol import ALERT_BIT, ErrorCode
from cadel.hardware.xl430 import OperatingMode

__all__ = ["RegisterTable"]

#: Addresses of the one-byte items the firmware reads and writes every period, by name
#: (from :data:`cadel.hardware.xl430.ITEMS`: no raw address in the firmware).
A_ID = xl430.ITEMS["id"].address
A_BAUD_RATE = xl430.ITEMS["baud_rate"].address
A_RETURN_DELAY_TIME = xl430.ITEMS["return_delay_time"].address
A_DRIVE_MODE = xl430.ITEMS["drive_mode"].address
A_OPERATING_MODE = xl430.ITEMS["operating_mode"].address
A_SHUTDOWN = xl430.ITEMS["shutdown"].address
A_TORQUE_ENABLE = xl430.ITEMS["torque_enable"].address
A_STATUS_RETURN_LEVEL = xl430.ITEMS["status_return_level"].address
A_REGISTERED_INSTRUCTION = xl430.ITEMS["registered_instruction"].address
A_HARDWARE_ERROR_STATUS = xl430.ITEMS["hardware_error_status"].address
A_BUS_WATCHDOG = xl430.ITEMS["bus_watchdog"].address
A_MOVING = xl430.ITEMS["moving"].address
A_MOVING_STATUS = xl430.ITEMS["moving_status"].address


class RegisterTable:
    """The bytes of one servo's control table and the rules of host access."""

    def __init__(self) -> None:
        self.mem = bytearray(xl430.TABLE_SIZE)

    # ------------------------------------------------------------ raw table access
    def get(self, it: xl430.ControlItem) -> int:
        """Value of an item (signed items decoded as two's complement)."""
        return int.from_bytes(self.mem[it.address : it.end], "little", signed=it.signed)

    def set(self, it: xl430.ControlItem, value: int) -> None:
        """Store a value without any checks (firmware-side write)."""
        self.mem[it.address : it.end] = xl430.encode_value(int(value), it.size)

    def __getitem__(self, name: str) -> int:
        return self.get(xl430.ITEMS[name])

    def __setitem__(self, name: str, value: int) -> None:
        self.set(xl430.ITEMS[name], value)

    @property
    def id(self) -> int:
        """Present ID."""
        return self.mem[A_ID]

    @property
    def torque_on(self) -> bool:
        """Torque Enable(64) = 1."""
        return self.mem[A_TORQUE_ENABLE] == 1

    @property
    def hardware_error(self) -> int:
        """Hardware Error Status(70)."""
        return self.mem[A_HARDWARE_ERROR_STATUS]

    @property
    def alert(self) -> bool:
        """True while a hardware error is latched (alert bit in every status packet)."""
        return self.mem[A_HARDWARE_ERROR_STATUS] != 0

    def error_byte(self, code: int = ErrorCode.NONE) -> int:
        """Status ERR byte for an error number, with the alert bit if needed."""
        return code | (ALERT_BIT if self.alert else 0)

    def return_delay_s(self) -> float:
        """Return Delay Time [s]."""
        return xl430.return_delay_s(self.mem[A_RETURN_DELAY_TIME])

    def baud(self) -> int:
        """Baud rate of Baud Rate(8) [bit/s]."""
        return xl430.BAUD_RATES.get(self.mem[A_BAUD_RATE], 57_600)

    def _load_defaults(self, keep_id: bool, keep_baud: bool) -> None:
        old_id, old_baud = self.mem[A_ID], self.mem[A_BAUD_RATE]
        for it in xl430.CONTROL_TABLE:
            if it.default is not None:
                self.set(it, it.default)
        if keep_id:
            self.mem[A_ID] = old_id
        if keep_baud:
            self.mem[A_BAUD_RATE] = old_baud

    # ------------------------------------------------------------ host read/write
    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """Host READ: ``(error number, data)``.  Reserved bytes read as 0."""
        if length <= 0 or address < 0 or address + length > xl430.TABLE_SIZE:
            return ErrorCode.ACCESS, b""
        out = bytearray(self.mem[address : address + length])
        for k in range(length):  # indirect data reads the byte its address points at
            a = address + k
            it = xl430.owner(a)
            if it is not None and it.name.startswith("indirect_data_"):
                target = self.get(xl430.ITEMS[it.name.replace("data", "address")])
                out[k] = self.mem[target] if 0 <= target < xl430.TABLE_SIZE else 0
        return ErrorCode.NONE, bytes(out)

    def check_write(self, address: int, data: bytes) -> int:
        """Error number a host WRITE of ``data`` at ``address`` would get (0 = accepted)."""
        length = len(data)
        if length == 0 or address < 0 or address + length > xl430.TABLE_SIZE:
            return ErrorCode.ACCESS
        touched = list(xl430.items_in(address, length))
        if not touched:
            return ErrorCode.ACCESS
        for it in touched:
            if not it.writable:
                return ErrorCode.ACCESS
            if it.area is xl430.Area.EEPROM and self.torque_on:
                return ErrorCode.ACCESS
        for it in touched:
            if it.address < address or it.end > address + length:
                return ErrorCode.DATA_LENGTH
        for it in touched:
            raw = data[it.address - address : it.end - address]
            code = self._check_value(it, xl430.decode_value(raw, it.signed))
            if code:
                return code
        return ErrorCode.NONE

    def _check_value(self, it: xl430.ControlItem, value: int) -> int:
        name = it.name
        if it.minimum is not None and not it.minimum <= value <= it.maximum:  # type: ignore[operator]
            return ErrorCode.DATA_RANGE
        if name == "operating_mode" and value not in set(OperatingMode):
            return ErrorCode.DATA_RANGE
        if name == "secondary_id" and 252 < value < 255:
            return ErrorCode.DATA_RANGE
        if (
            name in ("goal_pwm", "goal_velocity", "goal_position")
            and self.mem[A_BUS_WATCHDOG] == 0xFF
        ):
            return ErrorCode.DATA_RANGE  # bus watchdog tripped: goals are locked
        if name == "profile_acceleration" and self.mem[A_DRIVE_MODE] & 0x04 and value > 32737:
            return ErrorCode.DATA_RANGE
        if name == "profile_velocity" and self.mem[A_DRIVE_MODE] & 0x04 and value > 32737:
            return ErrorCode.DATA_RANGE
        if name == "goal_pwm":
            lim = self["pwm_limit"]
            if not -lim <= value <= lim:
                return ErrorCode.DATA_LIMIT
        if name == "goal_velocity":
            lim = self["velocity_limit"]
            if not -lim <= value <= lim:
                return ErrorCode.DATA_LIMIT
        if name == "goal_position":
            if self.mem[A_OPERATING_MODE] == OperatingMode.POSITION:
                if not self["min_position_limit"] <= value <= self["max_position_limit"]:
                    return ErrorCode.DATA_LIMIT
            elif not -1_048_575 <= value <= 1_048_575:
                return ErrorCode.DATA_RANGE
        return ErrorCode.NONE
