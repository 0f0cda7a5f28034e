"""Fault injection for the emulator, scriptable from tests.

Response faults act on the next status packets the emulator would send (optionally only
those of one servo); servo faults (silence, hardware errors, heat, supply sag) are
methods of :class:`cadel.hardware.emulator.Emulator` that use this state.  Faults of a
servo's output stage (torque stuck on, torque lost, swapped motor leads) are kept per
servo in :class:`OutputFaults` (``EmulatedServo.output``), because they change what the
servo's firmware and H-bridge do, not what the bus carries.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

from cadel.kinds import ResponseFault


@dataclass
class _ResponseFault:
    kind: ResponseFault
    remaining: int
    servo_id: int | None
    delay_s: float = 0.0


@dataclass
class FaultState:
    """Pending response faults and the set of servos that do not answer.

    Thread-safe: tests change it while the emulator thread reads it.
    """

    silent_ids: set[int] = field(default_factory=set)
    _pending: list[_ResponseFault] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def add(
        self, kind: ResponseFault | str, count: int, servo_id: int | None, delay_s: float = 0.0
    ) -> None:
        """Queue ``count`` faults of ``kind`` for the next responses (of ``servo_id``)."""
        if count < 1:
            raise ValueError(f"fault count must be >= 1, got {count}")
        with self._lock:
            self._pending.append(_ResponseFault(ResponseFault(kind), count, servo_id, delay_s))

    def clear(self) -> None:
        """Remove every pending response fault and un-silence all servos."""
        with self._lock:
            self._pending.clear()
            self.silent_ids.clear()

    def take(self, servo_id: int) -> _ResponseFault | None:
        """The fault that applies to the next response of ``servo_id`` (consumed)."""
        with self._lock:
            for f in self._pending:
                if f.servo_id in (None, servo_id):
                    f.remaining -= 1
                    if f.remaining <= 0:
                        self._pending.remove(f)
                    return f
        return None

    @property
    def pending(self) -> int:
        """Number of response faults still to apply."""
        with self._lock:
            return sum(f.remaining for f in self._pending)


#: Accepted values of ``reads_back`` for the torque faults.
READS_BACK = ("on", "off")


def check_reads_back(value: object) -> str:
    """``value`` if it is ``"on"`` or ``"off"``; else :class:`ValueError`."""
    if value not in READS_BACK:
        raise ValueError(f"reads_back must be 'on' or 'off', got {value!r}")
    return str(value)


@dataclass
class OutputFaults:
    """Faults of one servo's output stage (motor driver and motor leads).

    They are hardware faults: they survive REBOOT, FACTORY RESET and a power cycle and
    stay until the :class:`~cadel.hardware.emulator.Emulator` method that injected them
    undoes them.  Not thread-safe by itself: the emulator changes it under its lock.

    Attributes
    ----------
    torque_stuck : {"on", "off"} or None
        Torque cannot be turned off (``Emulator.stick_torque``).  ``"on"``: a write of
        Torque Enable = 0 is acknowledged but not applied.  ``"off"``: the firmware turns
        torque off, but the output stage keeps applying its last output
        (:attr:`latched_pwm`).
    torque_lost : {"on", "off"} or None
        The output stage delivers 0 V (``Emulator.lose_torque``); the value is what
        Torque Enable read back when the fault struck.
    leads_reversed : bool
        Motor leads swapped: the armature sees the opposite of the commanded voltage.
    latched_pwm : float or None
        Output [PWM counts] a stuck-``"off"`` stage keeps applying while the firmware
        believes torque is off; None while the output follows the firmware.
    welded : bool
        With ``torque_stuck``: the output stage froze at its output of the moment the
        fault struck (a welded H-bridge, a hung driver): nothing the host writes (Goal
        PWM, torque-off, watchdog) changes it; only a power cycle ends it.
    welded_pwm : float or None
        The frozen output [PWM counts].
    """

    torque_stuck: str | None = None
    torque_lost: str | None = None
    leads_reversed: bool = False
    latched_pwm: float | None = None
    welded: bool = False
    welded_pwm: float | None = None


def corrupt(packet: bytes) -> bytes:
    """The packet with its CRC broken (the host sees COMM_RX_CORRUPT)."""
    b = bytearray(packet)
    b[-1] ^= 0x5A
    return bytes(b)
