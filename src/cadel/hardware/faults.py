"""Fault injection for the emulator, scriptable from tests.

Response faults act on the next status packets the emulator would send (optionally only
those of one servo); servo faults (silence, hardware errors, heat, supply sag) are
methods of :class:`cadel.hardware.emulator.Emulator` that use this state.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field


@dataclass
class _ResponseFault:
    kind: str  # "drop", "delay" or "corrupt"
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

    def add(self, kind: str, count: int, servo_id: int | None, delay_s: float = 0.0) -> None:
        """Queue ``count`` faults of ``kind`` for the next responses (of ``servo_id``)."""
        if count < 1:
            raise ValueError(f"fault count must be >= 1, got {count}")
        with self._lock:
            self._pending.append(_ResponseFault(kind, count, servo_id, delay_s))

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


def corrupt(packet: bytes) -> bytes:
    """The packet with its CRC broken (the host sees COMM_RX_CORRUPT)."""
    b = bytearray(packet)
    b[-1] ^= 0x5A
    return bytes(b)
