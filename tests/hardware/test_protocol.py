"""Byte-exact tests of cadel.hardware.protocol against the fact sheet, plus properties."""

from __future__ import annotations

import pytest
from dynamixel_sdk.protocol2_packet_handler import Protocol2PacketHandler
from hypothesis import given, settings
from hypothesis import strategies as st

from cadel.hardware import protocol as p

H = bytes.fromhex


# --- examples of ../shared/reference/xl430-protocol2.md section 4 (and the e-manual) ------
def test_crc_check_value():
    assert p.crc16(b"123456789") == 0xFEE8


def test_ping_instruction():
    assert p.encode_instruction(p.ping(1)) == H("FF FF FD 00 01 03 00 01 19 4E")


def test_ping_status():
    raw = H("FF FF FD 00 01 07 00 55 00 24 04 34 A1 5F")
    assert p.encode_status(p.StatusPacket(1, 0, bytes([0x24, 0x04, 52]))) == raw
    st_ = p.decode_status(raw)
    assert (st_.id, st_.error, int.from_bytes(st_.params[:2], "little")) == (1, 0, 1060)


def test_write_status():
    raw = H("FF FF FD 00 01 04 00 55 00 A1 0C")
    assert p.encode_status(p.StatusPacket(1)) == raw
    assert p.decode_status(raw) == p.StatusPacket(1, 0, b"")


def test_sync_read_instruction():
    raw = H("FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA")
    assert p.encode_instruction(p.sync_read(132, 4, [1, 2])) == raw
    assert p.parse_sync_read(p.decode_instruction(raw).params) == (132, 4, [1, 2])


def test_sync_write_instruction():
    raw = H("FF FF FD 00 FE 11 00 83 74 00 04 00 01 00 08 00 00 02 00 08 00 00 68 4C")
    pkt = p.sync_write(
        116, 4, [(1, (2048).to_bytes(4, "little")), (2, (2048).to_bytes(4, "little"))]
    )
    assert p.encode_instruction(pkt) == raw
    assert p.parse_sync_write(p.decode_instruction(raw).params)[2][1] == (2, H("00 08 00 00"))


def test_byte_stuffed_write():
    raw = H("FF FF FD 00 01 0A 00 03 74 00 FF FF FD FD 00 21 E7")
    pkt = p.write(1, 116, H("FF FF FD 00"))
    assert p.encode_instruction(pkt) == raw
    assert p.decode_instruction(raw) == pkt


def test_fast_sync_read_example():
    # e-manual Protocol 2.0, Fast Sync Read example (IDs 1 and 2, address 0x244, 4 bytes)
    assert p.encode_instruction(p.sync_read(0x244, 4, [1, 2], fast=True)) == H(
        "FF FF FD 00 FE 09 00 8A 44 02 04 00 01 02 72 F2"
    )
    resp = H("FF FF FD 00 FE 11 00 55 00 01 D0 07 00 00 0C 83 00 02 09 00 00 00 11 40")
    blocks = [
        p.FastStatusBlock(1, 0, (2000).to_bytes(4, "little")),
        p.FastStatusBlock(2, 0, (9).to_bytes(4, "little")),
    ]
    assert p.encode_fast_status(blocks) == resp
    assert p.decode_fast_status(resp, [4, 4]) == blocks


def test_error_byte_and_alert():
    s = p.StatusPacket(1, p.error_byte(p.ErrorCode.ACCESS, alert=True))
    assert s.error == 0x87 and s.alert and s.error_code is p.ErrorCode.ACCESS


@pytest.mark.parametrize(
    "raw, fragment",
    [
        (H("FF FF FD 00 01 03 00 01 19 4F"), "CRC"),
        (H("FF FF FD 00 01 04 00 01 19 4E"), "LEN"),
        (H("FF FF FE 00 01 03 00 01 19 4E"), "start"),
        (H("FF FF"), "at least"),
    ],
)
def test_decode_errors_are_clear(raw, fragment):
    with pytest.raises(p.PacketError, match=fragment):
        p.decode_instruction(raw)


def test_status_is_not_an_instruction():
    with pytest.raises(p.PacketError, match="0x55"):
        p.decode_instruction(H("FF FF FD 00 01 04 00 55 00 A1 0C"))


# --- properties ---------------------------------------------------------------------------
ids = st.one_of(st.integers(0, 252), st.just(254))
payload = st.binary(max_size=80) | st.lists(
    st.sampled_from([0xFF, 0xFD, 0x00, 0x55]), max_size=40
).map(bytes)
insts = st.sampled_from([i for i in p.Instruction if i != p.Instruction.STATUS])


@given(ids, insts, payload)
def test_instruction_round_trip(dxl_id, inst, params):
    pkt = p.InstructionPacket(dxl_id, inst, params)
    assert p.decode_instruction(p.encode_instruction(pkt)) == pkt


@given(st.integers(0, 252), st.integers(0, 255), payload)
def test_status_round_trip(dxl_id, err, params):
    pkt = p.StatusPacket(dxl_id, err, params)
    assert p.decode_status(p.encode_status(pkt)) == pkt


@given(payload)
def test_stuffing_round_trip_and_no_header_inside(body):
    stuffed = p.stuff(body)
    assert p.unstuff(stuffed) == body
    i = stuffed.find(b"\xff\xff\xfd")
    while i >= 0:
        assert stuffed[i + 3 : i + 4] == b"\xfd"
        i = stuffed.find(b"\xff\xff\xfd", i + 1)


class _CapturePort:
    def __init__(self):
        self.is_using = False
        self.sent = b""

    def clearPort(self):
        pass

    def writePort(self, packet):
        self.sent = bytes(packet)
        return len(packet)


def _needs_stuffing(dxl_id: int, address: int, data: bytes) -> bool:
    body = bytes([p.Instruction.WRITE]) + address.to_bytes(2, "little") + data
    return p.stuff(body) != body


@settings(max_examples=50)
@given(st.integers(0, 252), st.integers(0, 661), payload.filter(bool))
def test_write_matches_the_sdk_encoder(dxl_id, address, data):
    port = _CapturePort()
    Protocol2PacketHandler().writeTxOnly(port, dxl_id, address, len(data), list(data))
    ours = p.encode_instruction(p.write(dxl_id, address, data))
    if _needs_stuffing(dxl_id, address, data):
        # SDK 4.1.0 bug: txPacket ignores addStuffing's result when the packet grows, so
        # it sends the packet unstuffed; its CRC is still over what it sends.
        body = bytes([p.Instruction.WRITE]) + address.to_bytes(2, "little") + data
        assert port.sent[7:-2] == body and p.crc16(port.sent[:-2]) == int.from_bytes(
            port.sent[-2:], "little"
        )
        assert p.decode_instruction(ours) == p.write(dxl_id, address, data)
    else:
        assert ours == port.sent


@given(
    st.lists(st.tuples(ids, insts, payload), min_size=1, max_size=5),
    st.binary(max_size=8),
    st.integers(1, 7),
)
def test_frame_parser_finds_packets_in_a_chunked_stream(pkts, junk, chunk):
    frames = [p.encode_instruction(p.InstructionPacket(*t)) for t in pkts]
    junk = junk.replace(b"\xff", b"\x00")  # junk without header bytes
    stream = junk + b"".join(frames)
    parser = p.FrameParser()
    found = []
    for k in range(0, len(stream), chunk):
        found += parser.feed(stream[k : k + chunk])
    assert found == frames


def test_frame_parser_drops_a_partial_packet_after_a_gap():
    raw = p.encode_instruction(p.ping(1))
    parser = p.FrameParser(max_gap_s=0.0015)
    assert parser.feed(raw[:5], now_s=0.0) == []
    assert parser.feed(raw[5:], now_s=0.01) == []
    assert parser.feed(raw, now_s=0.011) == [raw]


def test_bulk_layouts_round_trip():
    items = [(1, 144, 2), (2, 146, 1)]
    pkt = p.bulk_read(items)
    # e-manual Bulk Read example
    assert p.encode_instruction(pkt) == H(
        "FF FF FD 00 FE 0D 00 92 01 90 00 02 00 02 92 00 01 00 1A 05"
    )
    assert p.parse_bulk_read(pkt.params) == items
    writes = [(1, 32, H("A0 00")), (2, 31, H("50"))]
    assert p.encode_instruction(p.bulk_write(writes)) == H(
        "FF FF FD 00 FE 10 00 93 01 20 00 02 00 A0 00 02 1F 00 01 00 50 B7 68"
    )
    assert p.parse_bulk_write(p.bulk_write(writes).params) == writes
