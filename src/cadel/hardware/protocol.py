"""DYNAMIXEL Protocol 2.0 packets as pure bytes: CRC, byte stuffing, encode and decode.

No I/O happens here; transports (a serial port, the emulator's pty) sit below this
module and call it.  Every fact comes from ``../shared/reference/xl430-protocol2.md``
section 4 (the e-manual's Protocol 2.0 page and the ``dynamixel-sdk`` 4.1.0 source).

Packet layout (instruction; a status packet inserts an ERR byte after INST = 0x55)::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAM ... | CRC_L CRC_H

``LEN`` counts INST, the parameters (after stuffing) and the two CRC bytes.  The CRC
(CRC-16/BUYPASS: polynomial 0x8005, initial value 0, no reflection) covers every byte
from the first header byte through the last parameter, after stuffing.

Examples
--------
>>> encode_instruction(ping(1)).hex(" ")
'ff ff fd 00 01 03 00 01 19 4e'
>>> decode_status(bytes.fromhex("ff ff fd 00 01 04 00 55 00 a1 0c"))
StatusPacket(id=1, error=0, params=b'')

Long module: the whole byte layer of Protocol 2.0 (header, stuffing, CRC, every
instruction's parameter layout, status and fast-status packets, the frame parser), pure
functions with no state, each tested byte for byte against the e-manual.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from cadel.errors import BusError

HEADER = b"\xff\xff\xfd\x00"
#: Broadcast ID: every servo executes the instruction.
BROADCAST_ID = 0xFE
#: Largest unicast ID.
MAX_ID = 0xFC
#: Alert bit of the status ERR byte: a hardware error is latched (read address 70).
ALERT_BIT = 0x80
#: Largest LEN the SDK accepts in a status packet (``RXPACKET_MAX_LEN``).
MAX_LEN = 1024
#: Instruction code of a status packet.
STATUS_INSTRUCTION = 0x55


class Instruction(enum.IntEnum):
    """Instruction codes (EM-P2; SDK ``robotis_def.py``)."""

    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    CONTROL_TABLE_BACKUP = 0x20
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93
    FAST_BULK_READ = 0x9A


class ErrorCode(enum.IntEnum):
    """Error numbers in bits 6..0 of the status ERR byte (EM-P2)."""

    NONE = 0x00
    RESULT_FAIL = 0x01
    INSTRUCTION = 0x02
    CRC = 0x03
    DATA_RANGE = 0x04
    DATA_LENGTH = 0x05
    DATA_LIMIT = 0x06
    ACCESS = 0x07


class FactoryResetOption(enum.IntEnum):
    """Parameter of FACTORY RESET."""

    ALL = 0xFF
    EXCEPT_ID = 0x01
    EXCEPT_ID_AND_BAUD = 0x02


#: Parameters of the CLEAR instruction that clear the multi-turn count.
CLEAR_MULTI_TURN_PARAMS = bytes([0x01, 0x44, 0x58, 0x4C, 0x22])


class PacketError(BusError, ValueError):
    """Bytes that are not a valid Protocol 2.0 packet (bad header, length, CRC or layout)."""


# --------------------------------------------------------------------------- CRC


def _make_crc_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


#: The 256-entry table of polynomial 0x8005 (identical to the SDK's ``crc_table``).
CRC_TABLE = _make_crc_table()


def crc16(data: bytes | bytearray | Iterable[int], crc: int = 0) -> int:
    """CRC-16 of Protocol 2.0 (polynomial 0x8005, initial 0, not reflected).

    Parameters
    ----------
    data : bytes
        The bytes to cover, normally header through last parameter after stuffing.
    crc : int
        Running value to continue from (0 starts a new CRC).

    Examples
    --------
    >>> hex(crc16(b"123456789"))
    '0xfee8'
    """
    table = CRC_TABLE
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ b) & 0xFF]
    return crc


# ----------------------------------------------------------------------- stuffing


def stuff(body: bytes) -> bytes:
    """Byte-stuff the INST..last-parameter region: every ``FF FF FD`` gets an extra ``FD``.

    The scan starts after the header and ID/LEN, so a pattern is only found inside
    ``body`` (the header ends in ``FD 00``, and ``LEN_H`` is never ``FF`` for valid
    lengths, so no pattern can straddle the boundary).
    """
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-2] == 0xFF and out[-3] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Remove the stuffing :func:`stuff` added: ``FF FF FD FD`` becomes ``FF FF FD``."""
    out = bytearray()
    i = 0
    n = len(body)
    while i < n:
        b = body[i]
        out.append(b)
        if (
            b == 0xFD
            and len(out) >= 3
            and out[-2] == 0xFF
            and out[-3] == 0xFF
            and i + 1 < n
            and body[i + 1] == 0xFD
        ):
            i += 1  # skip the stuffed FD
        i += 1
    return bytes(out)


# ------------------------------------------------------------------------ packets


def _check_id(dxl_id: int, *, allow_broadcast: bool) -> None:
    ok = 0 <= dxl_id <= MAX_ID or (allow_broadcast and dxl_id == BROADCAST_ID)
    if not ok:
        expect = "0..252 or 254 (broadcast)" if allow_broadcast else "0..252"
        raise PacketError(f"packet id must be {expect}, got {dxl_id}")


@dataclass(frozen=True)
class InstructionPacket:
    """An instruction packet before stuffing.

    Attributes
    ----------
    id : int
        Target ID, 0..252 or 254 (broadcast).
    instruction : int
        Instruction code (:class:`Instruction`).
    params : bytes
        Parameters, unstuffed.
    """

    id: int
    instruction: int
    params: bytes = b""

    def __post_init__(self) -> None:
        _check_id(self.id, allow_broadcast=True)
        if not 0 <= self.instruction <= 0xFF or self.instruction == STATUS_INSTRUCTION:
            raise PacketError(
                f"instruction code must be a byte other than 0x55, got {self.instruction:#x}"
            )
        object.__setattr__(self, "params", bytes(self.params))


@dataclass(frozen=True)
class StatusPacket:
    """A status (return) packet before stuffing.

    Attributes
    ----------
    id : int
        ID of the answering servo (0..252); 254 only in a Fast Read response.
    error : int
        The ERR byte: bit 7 is the alert bit, bits 6..0 an :class:`ErrorCode`.
    params : bytes
        Returned data, unstuffed.
    """

    id: int
    error: int = 0
    params: bytes = b""

    def __post_init__(self) -> None:
        _check_id(self.id, allow_broadcast=True)
        if not 0 <= self.error <= 0xFF:
            raise PacketError(f"status error byte must be 0..255, got {self.error}")
        object.__setattr__(self, "params", bytes(self.params))

    @property
    def alert(self) -> bool:
        """True if the alert bit (a latched hardware error) is set."""
        return bool(self.error & ALERT_BIT)

    @property
    def error_code(self) -> ErrorCode:
        """The error number without the alert bit."""
        return error_code(self.error)


def error_byte(code: int = ErrorCode.NONE, alert: bool = False) -> int:
    """Compose a status ERR byte from an error number and the alert bit."""
    if not 0 <= code <= 0x7F:
        raise PacketError(f"status error number must be 0..127, got {code}")
    return code | (ALERT_BIT if alert else 0)


def error_code(err: int) -> ErrorCode:
    """The :class:`ErrorCode` of an ERR byte (alert bit ignored)."""
    try:
        return ErrorCode(err & 0x7F)
    except ValueError as exc:
        raise PacketError(f"status error number must be 0..7, got {err & 0x7F}") from exc


def _frame(dxl_id: int, body: bytes, *, do_stuff: bool = True) -> bytes:
    body = stuff(body) if do_stuff else body
    length = len(body) + 2
    if length > 0xFFFF:
        raise PacketError(f"packet length must be <= 65535 bytes, got {length}")
    head = HEADER + bytes([dxl_id, length & 0xFF, length >> 8])
    crc = crc16(body, crc16(head))
    return head + body + bytes([crc & 0xFF, crc >> 8])


def encode_instruction(packet: InstructionPacket) -> bytes:
    """Bytes on the wire for an instruction packet (stuffed, with CRC)."""
    return _frame(packet.id, bytes([packet.instruction]) + packet.params)


def encode_status(packet: StatusPacket) -> bytes:
    """Bytes on the wire for a status packet (stuffed, with CRC)."""
    return _frame(packet.id, bytes([STATUS_INSTRUCTION, packet.error]) + packet.params)


def _split_frame(raw: bytes) -> tuple[int, bytes]:
    """Check header, LEN and CRC of one complete frame; return (id, stuffed body)."""
    raw = bytes(raw)
    if len(raw) < 10:
        raise PacketError(f"a packet must be at least 10 bytes long, got {len(raw)}")
    if raw[:4] != HEADER:
        raise PacketError(f"a packet must start with ff ff fd 00, got {raw[:4].hex(' ')}")
    length = raw[5] | (raw[6] << 8)
    if length < 3 or length + 7 != len(raw):
        raise PacketError(
            f"packet LEN field must equal the byte count after it ({len(raw) - 7}), got {length}"
        )
    crc = raw[-2] | (raw[-1] << 8)
    calc = crc16(raw[:-2])
    if crc != calc:
        raise PacketError(f"packet CRC must be {calc:#06x}, got {crc:#06x}")
    return raw[4], raw[7:-2]


def decode_instruction(raw: bytes) -> InstructionPacket:
    """Parse one complete, stuffed instruction packet.

    Raises
    ------
    PacketError
        If the header, LEN, CRC or instruction code is wrong.
    """
    dxl_id, body = _split_frame(raw)
    body = unstuff(body)
    if body[0] == STATUS_INSTRUCTION:
        raise PacketError("an instruction packet must not carry instruction 0x55 (status)")
    return InstructionPacket(dxl_id, body[0], body[1:])


def decode_status(raw: bytes) -> StatusPacket:
    """Parse one complete, stuffed status packet (not a Fast Read response)."""
    dxl_id, body = _split_frame(raw)
    body = unstuff(body)
    if body[0] != STATUS_INSTRUCTION or len(body) < 2:
        raise PacketError(
            f"a status packet must carry instruction 0x55 and an error byte, got {body[:2].hex(' ')}"
        )
    return StatusPacket(dxl_id, body[1], body[2:])


# ------------------------------------------------------------- fast read responses


@dataclass(frozen=True)
class FastStatusBlock:
    """One servo's block of a Fast Sync/Bulk Read response: ``[ERR, ID, data, CRC]``."""

    id: int
    error: int
    data: bytes

    def __post_init__(self) -> None:
        _check_id(self.id, allow_broadcast=False)
        object.__setattr__(self, "data", bytes(self.data))


def encode_fast_status(blocks: Sequence[FastStatusBlock]) -> bytes:
    """One Fast Sync/Bulk Read response packet (ID 0xFE, **not** byte-stuffed).

    Each block's CRC is the CRC of the whole packet so far (header and the earlier
    blocks' CRCs included), so the last one is the packet CRC.  LEN = 1 + sum(len(data_i) + 4).
    """
    if not blocks:
        raise PacketError("a fast read response needs at least one block, got none")
    length = 1 + sum(len(b.data) + 4 for b in blocks)
    out = bytearray(HEADER + bytes([BROADCAST_ID, length & 0xFF, length >> 8, STATUS_INSTRUCTION]))
    for b in blocks:
        out += bytes([b.error, b.id]) + b.data
        crc = crc16(out)  # over everything so far, earlier blocks' CRCs included
        out += bytes([crc & 0xFF, crc >> 8])
    return bytes(out)


def decode_fast_status(raw: bytes, data_lengths: Sequence[int]) -> list[FastStatusBlock]:
    """Parse a Fast Read response whose blocks carry ``data_lengths[i]`` bytes each."""
    dxl_id, body = _split_frame(raw)
    if dxl_id != BROADCAST_ID or body[:1] != bytes([STATUS_INSTRUCTION]):
        raise PacketError(f"a fast read response must have id 0xfe and inst 0x55, got id {dxl_id}")
    expected = 1 + sum(n + 4 for n in data_lengths) - 2  # the last CRC is outside body
    if len(body) != expected:
        raise PacketError(
            f"fast read response body must be {expected} bytes for lengths "
            f"{list(data_lengths)}, got {len(body)}"
        )
    blocks = []
    i = 1
    for k, n in enumerate(data_lengths):
        err, bid, data = body[i], body[i + 1], body[i + 2 : i + 2 + n]
        blocks.append(FastStatusBlock(bid, err, data))
        i += n + 2 + (2 if k < len(data_lengths) - 1 else 0)
    return blocks


# ------------------------------------------------------ instruction constructors


def _u16(x: int) -> bytes:
    if not 0 <= x <= 0xFFFF:
        raise PacketError(f"a 16-bit packet field must be 0..65535, got {x}")
    return bytes([x & 0xFF, x >> 8])


def ping(dxl_id: int) -> InstructionPacket:
    """PING (0x01)."""
    return InstructionPacket(dxl_id, Instruction.PING)


def read(dxl_id: int, address: int, length: int) -> InstructionPacket:
    """READ (0x02) of ``length`` bytes from ``address``."""
    return InstructionPacket(dxl_id, Instruction.READ, _u16(address) + _u16(length))


def write(dxl_id: int, address: int, data: bytes) -> InstructionPacket:
    """WRITE (0x03) of ``data`` at ``address``."""
    return InstructionPacket(dxl_id, Instruction.WRITE, _u16(address) + bytes(data))


def reg_write(dxl_id: int, address: int, data: bytes) -> InstructionPacket:
    """REG WRITE (0x04): store a write until ACTION."""
    return InstructionPacket(dxl_id, Instruction.REG_WRITE, _u16(address) + bytes(data))


def action(dxl_id: int = BROADCAST_ID) -> InstructionPacket:
    """ACTION (0x05): execute the registered writes."""
    return InstructionPacket(dxl_id, Instruction.ACTION)


def factory_reset(dxl_id: int, option: int = FactoryResetOption.ALL) -> InstructionPacket:
    """FACTORY RESET (0x06) with option 0xFF, 0x01 or 0x02 (:class:`FactoryResetOption`)."""
    return InstructionPacket(dxl_id, Instruction.FACTORY_RESET, bytes([FactoryResetOption(option)]))


def reboot(dxl_id: int) -> InstructionPacket:
    """REBOOT (0x08)."""
    return InstructionPacket(dxl_id, Instruction.REBOOT)


def clear_multi_turn(dxl_id: int) -> InstructionPacket:
    """CLEAR (0x10) of the multi-turn count."""
    return InstructionPacket(dxl_id, Instruction.CLEAR, CLEAR_MULTI_TURN_PARAMS)


def control_table_backup(dxl_id: int, restore: bool = False) -> InstructionPacket:
    """CONTROL TABLE BACKUP (0x20): 0x01 stores, 0x02 restores, then the key "CTRL"."""
    return InstructionPacket(
        dxl_id, Instruction.CONTROL_TABLE_BACKUP, bytes([0x02 if restore else 0x01]) + b"CTRL"
    )


def sync_read(
    address: int, length: int, ids: Sequence[int], *, fast: bool = False
) -> InstructionPacket:
    """SYNC READ (0x82) or FAST SYNC READ (0x8A) of the same item from ``ids``."""
    for i in ids:
        _check_id(i, allow_broadcast=False)
    inst = Instruction.FAST_SYNC_READ if fast else Instruction.SYNC_READ
    return InstructionPacket(BROADCAST_ID, inst, _u16(address) + _u16(length) + bytes(ids))


def sync_write(address: int, length: int, data: Sequence[tuple[int, bytes]]) -> InstructionPacket:
    """SYNC WRITE (0x83): ``data`` is ``[(id, bytes of exactly length), ...]``."""
    params = bytearray(_u16(address) + _u16(length))
    for dxl_id, d in data:
        _check_id(dxl_id, allow_broadcast=False)
        if len(d) != length:
            raise PacketError(
                f"sync write data for id {dxl_id} must be {length} bytes, got {len(d)}"
            )
        params += bytes([dxl_id]) + bytes(d)
    return InstructionPacket(BROADCAST_ID, Instruction.SYNC_WRITE, bytes(params))


def bulk_read(items: Sequence[tuple[int, int, int]], *, fast: bool = False) -> InstructionPacket:
    """BULK READ (0x92) or FAST BULK READ (0x9A): ``items`` is ``[(id, address, length), ...]``."""
    params = bytearray()
    for dxl_id, address, length in items:
        _check_id(dxl_id, allow_broadcast=False)
        params += bytes([dxl_id]) + _u16(address) + _u16(length)
    inst = Instruction.FAST_BULK_READ if fast else Instruction.BULK_READ
    return InstructionPacket(BROADCAST_ID, inst, bytes(params))


def bulk_write(items: Sequence[tuple[int, int, bytes]]) -> InstructionPacket:
    """BULK WRITE (0x93): ``items`` is ``[(id, address, data), ...]``."""
    params = bytearray()
    for dxl_id, address, data in items:
        _check_id(dxl_id, allow_broadcast=False)
        params += bytes([dxl_id]) + _u16(address) + _u16(len(data)) + bytes(data)
    return InstructionPacket(BROADCAST_ID, Instruction.BULK_WRITE, bytes(params))


# ------------------------------------------------------------ parameter parsers


def _need(params: bytes, n: int, what: str) -> None:
    if len(params) < n:
        raise PacketError(f"{what} parameters must be at least {n} bytes, got {len(params)}")


def parse_address_length(params: bytes) -> tuple[int, int]:
    """``(address, length)`` of READ, SYNC READ and FAST SYNC READ parameters."""
    _need(params, 4, "read")
    return params[0] | (params[1] << 8), params[2] | (params[3] << 8)


def parse_write(params: bytes) -> tuple[int, bytes]:
    """``(address, data)`` of WRITE and REG WRITE parameters."""
    _need(params, 2, "write")
    return params[0] | (params[1] << 8), bytes(params[2:])


def parse_sync_read(params: bytes) -> tuple[int, int, list[int]]:
    """``(address, length, ids)`` of SYNC READ / FAST SYNC READ parameters."""
    address, length = parse_address_length(params)
    return address, length, list(params[4:])


def parse_sync_write(params: bytes) -> tuple[int, int, list[tuple[int, bytes]]]:
    """``(address, length, [(id, data), ...])`` of SYNC WRITE parameters."""
    address, length = parse_address_length(params)
    rest = params[4:]
    if length == 0 or len(rest) % (length + 1):
        raise PacketError(
            f"sync write blocks must be {length + 1} bytes each, got {len(rest)} bytes in all"
        )
    return (
        address,
        length,
        [(rest[i], bytes(rest[i + 1 : i + 1 + length])) for i in range(0, len(rest), length + 1)],
    )


def parse_bulk_read(params: bytes) -> list[tuple[int, int, int]]:
    """``[(id, address, length), ...]`` of BULK READ / FAST BULK READ parameters."""
    if len(params) % 5:
        raise PacketError(f"bulk read parameters must be 5 bytes per servo, got {len(params)}")
    return [
        (params[i], params[i + 1] | (params[i + 2] << 8), params[i + 3] | (params[i + 4] << 8))
        for i in range(0, len(params), 5)
    ]


def parse_bulk_write(params: bytes) -> list[tuple[int, int, bytes]]:
    """``[(id, address, data), ...]`` of BULK WRITE parameters."""
    out = []
    i = 0
    while i < len(params):
        _need(params[i:], 5, "bulk write block")
        dxl_id = params[i]
        address = params[i + 1] | (params[i + 2] << 8)
        length = params[i + 3] | (params[i + 4] << 8)
        data = params[i + 5 : i + 5 + length]
        if len(data) != length:
            raise PacketError(
                f"bulk write block for id {dxl_id} must carry {length} bytes, got {len(data)}"
            )
        out.append((dxl_id, address, bytes(data)))
        i += 5 + length
    return out


# -------------------------------------------------------------- stream parser


@dataclass
class FrameParser:
    """Find complete frames in a byte stream (what a servo's receiver does).

    Feed it whatever arrives; it returns the complete frames (header through CRC,
    still stuffed and not CRC-checked, so the caller can answer a CRC error) and keeps
    a partial one for the next call.  Garbage before a header is discarded.  If
    ``max_gap_s`` is set and more than that passes between two feeds while a frame is
    incomplete, the partial frame is dropped (the 1.5 ms byte-to-byte rule of EM-P2).

    Examples
    --------
    >>> p = FrameParser()
    >>> raw = encode_instruction(ping(1))
    >>> p.feed(b"junk" + raw[:4]), p.feed(raw[4:]) == [raw]
    ([], True)
    >>> [decode_instruction(f) for f in FrameParser().feed(b"\\x00" + raw)]
    [InstructionPacket(id=1, instruction=1, params=b'')]
    """

    max_gap_s: float | None = None
    max_len: int = MAX_LEN
    _buf: bytearray = field(default_factory=bytearray, repr=False)
    _last_t: float | None = field(default=None, repr=False)

    def reset(self) -> None:
        """Drop any partial frame."""
        self._buf.clear()

    @property
    def pending(self) -> int:
        """Bytes held for an incomplete frame."""
        return len(self._buf)

    def feed(self, data: bytes, now_s: float | None = None) -> list[bytes]:
        """Add bytes; return the complete frames now available, in order."""
        if (
            self.max_gap_s is not None
            and now_s is not None
            and self._last_t is not None
            and self._buf
            and now_s - self._last_t > self.max_gap_s
        ):
            self._buf.clear()
        if now_s is not None:
            self._last_t = now_s
        buf = self._buf
        buf += data
        frames: list[bytes] = []
        while True:
            start = _find_header(buf)
            if start < 0:
                # keep a possible header prefix (up to 3 bytes) for the next call
                keep = 0
                for k in (3, 2, 1):
                    if len(buf) >= k and bytes(buf[-k:]) == HEADER[:k]:
                        keep = k
                        break
                del buf[: len(buf) - keep]
                break
            del buf[:start]
            if len(buf) < 7:
                break
            length = buf[5] | (buf[6] << 8)
            if buf[3] != 0 or length < 3 or length > self.max_len:
                del buf[0]
                continue
            if len(buf) < length + 7:
                break
            frames.append(bytes(buf[: length + 7]))
            del buf[: length + 7]
        return frames


def _find_header(buf: bytearray) -> int:
    """Index of ``FF FF FD`` not followed by ``FD`` (a stuffed sequence), or -1."""
    i = buf.find(b"\xff\xff\xfd")
    while i >= 0:
        if i + 3 < len(buf) and buf[i + 3] == 0xFD:
            i = buf.find(b"\xff\xff\xfd", i + 1)
            continue
        return i
    return -1


def status_length(data_length: int) -> int:
    """Bytes of an unstuffed status packet carrying ``data_length`` bytes (11 + n)."""
    return 11 + data_length


def instruction_length(n_params: int) -> int:
    """Bytes of an unstuffed instruction packet with ``n_params`` parameters (10 + n)."""
    return 10 + n_params
