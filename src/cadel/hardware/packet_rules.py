"""The Protocol 2.0 rules of an emulated bus: which servos answer what, and with what.

Pure: an instruction packet and the servos that heard it in, the status packets out
(in the order the e-manual gives: ascending ID for a broadcast ping, the asked order for
sync and bulk reads, one packet for a fast read).  No time, no thread, no transport:
:class:`cadel.hardware.emulator.Emulator` owns those and calls :func:`execute`.
"""

from __future__ import annotations

from collections.abc import Iterable

from cadel.hardware import protocol as p
from cadel.hardware import xl430
from cadel.hardware.emulated_servo import EmulatedServo
from cadel.hardware.protocol import ErrorCode, Instruction
from cadel.hardware.register_table import A_REGISTERED_INSTRUCTION, A_STATUS_RETURN_LEVEL

__all__ = ["execute", "group_read", "status", "answers_awaited"]


def status(
    s: EmulatedServo, code: int = ErrorCode.NONE, data: bytes = b""
) -> tuple[EmulatedServo, bytes]:
    return s, p.encode_status(p.StatusPacket(s.id, s.error_byte(code), data))


def execute(
    pkt: p.InstructionPacket,
    targets: list[EmulatedServo],
    bcast: bool,
    now_s: float,
    reboot_time_s: float,
) -> list[tuple[EmulatedServo, bytes]]:
    inst, prm = pkt.instruction, pkt.params
    out: list[tuple[EmulatedServo, bytes]] = []

    def answer(
        s: EmulatedServo, code: int = ErrorCode.NONE, data: bytes = b"", level: int = 2
    ) -> None:
        if not bcast and s.mem[A_STATUS_RETURN_LEVEL] >= level:
            out.append(status(s, code, data))

    if inst == Instruction.PING:
        for s in sorted(targets, key=lambda s: s.id):
            data = xl430.encode_value(xl430.MODEL_NUMBER, 2) + bytes([xl430.FIRMWARE_VERSION])
            out.append(status(s, ErrorCode.NONE, data))  # PING is always answered
        return out
    if inst == Instruction.READ:
        for s in targets:
            try:
                address, length = p.parse_address_length(prm)
            except p.PacketError:
                answer(s, ErrorCode.DATA_LENGTH, level=1)
                continue
            code, data = s.read(address, length)
            answer(s, code, data, level=1)
        return out
    if inst in (Instruction.WRITE, Instruction.REG_WRITE):
        for s in targets:
            try:
                address, data = p.parse_write(prm)
            except p.PacketError:
                answer(s, ErrorCode.DATA_LENGTH)
                continue
            if inst == Instruction.WRITE:
                code = s.write(address, data, now_s)
            else:
                code = s.check_write(address, data)
                if not code:
                    s.fw.registered = (address, data)
                    s.mem[A_REGISTERED_INSTRUCTION] = 1
            answer(s, code)
        return out
    if inst == Instruction.ACTION:
        for s in targets:
            if s.fw.registered is None:
                answer(s, ErrorCode.INSTRUCTION)
                continue
            address, data = s.fw.registered
            s.fw.registered = None
            s.mem[A_REGISTERED_INSTRUCTION] = 0
            code = s.write(address, data, now_s)
            answer(s, code)
        return out
    if inst == Instruction.REBOOT:
        for s in targets:
            answer(s)
            s.reboot(now_s, reboot_time_s)
        return out
    if inst == Instruction.FACTORY_RESET:
        option = prm[0] if len(prm) == 1 else None
        for s in targets:
            if option not in (0xFF, 0x01, 0x02):
                answer(s, ErrorCode.DATA_RANGE)
                continue
            if bcast and option == 0xFF:
                continue  # ignored by firmware >= 42
            answer(s)
            s.factory_reset(option, now_s)
        return out
    if inst == Instruction.CLEAR:
        for s in targets:
            if prm != p.CLEAR_MULTI_TURN_PARAMS:
                answer(s, ErrorCode.DATA_RANGE)
                continue
            answer(s, s.clear_multi_turn(now_s))
        return out
    if inst in (Instruction.SYNC_READ, Instruction.FAST_SYNC_READ):
        if not bcast:
            return out
        try:
            address, length, ids = p.parse_sync_read(prm)
        except p.PacketError:
            return out
        items = [(i, address, length) for i in ids]
        return group_read(items, targets, inst == Instruction.FAST_SYNC_READ)
    if inst in (Instruction.BULK_READ, Instruction.FAST_BULK_READ):
        if not bcast:
            return out
        try:
            items = p.parse_bulk_read(prm)
        except p.PacketError:
            return out
        return group_read(items, targets, inst == Instruction.FAST_BULK_READ)
    if inst in (Instruction.SYNC_WRITE, Instruction.BULK_WRITE):
        if not bcast:
            return out
        try:
            if inst == Instruction.SYNC_WRITE:
                address, _, blocks = p.parse_sync_write(prm)
                writes = [(i, address, d) for i, d in blocks]
            else:
                writes = p.parse_bulk_write(prm)
        except p.PacketError:
            return out
        by_id = {s.id: s for s in targets}
        for i, address, d in writes:
            if i in by_id:
                by_id[i].write(address, d, now_s)
        return out
    for s in targets:  # undefined instruction (or Control Table Backup, not emulated)
        answer(s, ErrorCode.INSTRUCTION)
    return out


def group_read(
    items: Iterable[tuple[int, int, int]], targets: list[EmulatedServo], fast: bool
) -> list[tuple[EmulatedServo, bytes]]:
    """Answers of a sync/bulk read, in the order the IDs were asked."""
    by_id = {s.id: s for s in targets}
    seen: set[int] = set()
    answers: list[tuple[EmulatedServo, int, bytes]] = []
    for i, address, length in items:
        s = by_id.get(i)
        if s is None or i in seen or s.mem[A_STATUS_RETURN_LEVEL] < 1:
            continue
        seen.add(i)
        code, data = s.read(address, length)
        if code:
            data = bytes(length)
        answers.append((s, code, data))
    if not answers:
        return []
    if not fast:
        return [status(s, code, data) for s, code, data in answers]
    blocks = [p.FastStatusBlock(s.id, s.error_byte(code), data) for s, code, data in answers]
    # one packet for all; its wire time is accounted to the first servo, the other
    # servos' return delays are added by a zero-length pseudo answer each
    packet = p.encode_fast_status(blocks)
    return [(answers[0][0], packet)]


def answers_awaited(pkt: p.InstructionPacket) -> int:
    """Status packets a dynamixel-sdk host waits for after ``pkt`` (an estimate: a
    unicast instruction one, a sync/bulk read one per ID asked, a fast read one)."""
    inst = pkt.instruction
    if pkt.id != p.BROADCAST_ID:
        return 1
    try:
        if inst == Instruction.SYNC_READ:
            return len(p.parse_sync_read(pkt.params)[2])
        if inst == Instruction.BULK_READ:
            return len(p.parse_bulk_read(pkt.params))
    except p.PacketError:
        return 0
    return 1 if inst in (Instruction.FAST_SYNC_READ, Instruction.FAST_BULK_READ) else 0
