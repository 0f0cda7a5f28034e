"""Helpers shared by the hardware tests: the real dynamixel-sdk on an emulator."""

from __future__ import annotations

import time
from dataclasses import dataclass

from dynamixel_sdk import PacketHandler, PortHandler

from cadel.hardware.emulator import Emulator

BAUD = 1_000_000


@dataclass
class Sdk:
    """An open SDK port and packet handler on an emulator."""

    emu: Emulator
    port: PortHandler
    ph: PacketHandler

    def w1(self, dxl_id: int, addr: int, value: int) -> tuple[int, int]:
        return self.ph.write1ByteTxRx(self.port, dxl_id, addr, value)

    def w2(self, dxl_id: int, addr: int, value: int) -> tuple[int, int]:
        return self.ph.write2ByteTxRx(self.port, dxl_id, addr, value & 0xFFFF)

    def w4(self, dxl_id: int, addr: int, value: int) -> tuple[int, int]:
        return self.ph.write4ByteTxRx(self.port, dxl_id, addr, value & 0xFFFFFFFF)

    def r(self, dxl_id: int, addr: int, size: int, signed: bool = False) -> int:
        fn = {1: self.ph.read1ByteTxRx, 2: self.ph.read2ByteTxRx, 4: self.ph.read4ByteTxRx}[size]
        value, res, _err = fn(self.port, dxl_id, addr)
        assert res == 0, self.ph.getTxRxResult(res)
        if signed and value >> (8 * size - 1):
            value -= 1 << (8 * size)
        return value

    def wait_sim(self, duration_s: float) -> None:
        """Wait until ``duration_s`` of simulated time has passed (robust under load)."""
        end = self.emu.time_s + duration_s
        while self.emu.time_s < end:
            time.sleep(0.005)


def open_sdk(emu: Emulator, baud: int = BAUD) -> Sdk:
    port = PortHandler(emu.port)
    assert port.setBaudRate(baud)
    return Sdk(emu, port, PacketHandler(2.0))
