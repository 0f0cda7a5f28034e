"""Loop rate of sync read + sync write through dynamixel-sdk against the emulator.

Runs ``cadel emulate --ids 1,2 --baud 1000000 --wire-timing`` in a subprocess (so the
emulator does not share the GIL with the SDK's busy-waiting receive loop), then times
cycles of

* GroupSyncRead of Present PWM, Load, Velocity and Position (addresses 124..135,
  12 bytes) from two servos, and
* GroupSyncWrite of Goal Position (4 bytes) to both,

at Return Delay Time 250 (default, 500 us) and 0.  Printed beside each measured rate is
the bus-limited rate: wire time of all packets (10 bits per byte at 1 Mbps) plus one
return delay per answering servo, and the ratio measured / bus-limited.

Usage::

    /work/venv/bin/python benchmarks/bench_bus_rate.py [--cycles 2000]
"""

from __future__ import annotations

import argparse
import sys
import time

from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler, PortHandler

from cadel.hardware import protocol as p
from cadel.hardware import xl430
from cadel.hardware.emulator import spawn_emulator_process

BAUD = 1_000_000
IDS = (1, 2)
READ_ADDR, READ_LEN = 124, 12  # PWM(124,2) Load(126,2) Velocity(128,4) Position(132,4)


def bus_limited_rate_hz(return_delay: int) -> tuple[float, int]:
    """Cycles/s if only wire time and return delays counted, and bytes per cycle."""
    sync_read = len(p.encode_instruction(p.sync_read(READ_ADDR, READ_LEN, IDS)))
    status = len(p.encode_status(p.StatusPacket(1, 0, bytes(READ_LEN))))
    sync_write = len(
        p.encode_instruction(p.sync_write(116, 4, [(i, (2048).to_bytes(4, "little")) for i in IDS]))
    )
    n_bytes = sync_read + len(IDS) * status + sync_write
    cycle_s = n_bytes * 10 / BAUD + len(IDS) * xl430.return_delay_s(return_delay)
    return 1.0 / cycle_s, n_bytes


def measure(port: PortHandler, ph: PacketHandler, cycles: int) -> tuple[float, int]:
    gsr = GroupSyncRead(port, ph, READ_ADDR, READ_LEN)
    gsw = GroupSyncWrite(port, ph, 116, 4)
    for i in IDS:
        gsr.addParam(i)
        gsw.addParam(i, list((2048).to_bytes(4, "little")))
    fails = 0
    t0 = time.perf_counter()
    for _ in range(cycles):
        fails += gsr.txRxPacket() != COMM_SUCCESS
        gsw.txPacket()
    return cycles / (time.perf_counter() - t0), fails


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=2000)
    args = ap.parse_args()
    proc, port_name = spawn_emulator_process(IDS, baud=BAUD, wire_timing=True, coupled=False)
    try:
        port = PortHandler(port_name)
        if not port.setBaudRate(BAUD):
            raise SystemExit(f"could not open {port_name}")
        ph = PacketHandler(2.0)
        print(
            f"emulator {port_name}, 2 x XL430 at {BAUD} baud, wire timing on, {args.cycles} cycles"
        )
        print(
            f"{'RDT':>5} {'measured Hz':>12} {'bus-limited Hz':>15} {'ratio':>6} {'bytes':>6} {'fails':>6}"
        )
        for rdt in (250, 0):
            for i in IDS:
                ph.write1ByteTxRx(port, i, 9, rdt)
            rate, fails = measure(port, ph, args.cycles)
            limit, n_bytes = bus_limited_rate_hz(rdt)
            print(
                f"{rdt:>5} {rate:>12.0f} {limit:>15.0f} {rate / limit:>6.2f} {n_bytes:>6} {fails:>6}"
            )
        port.closePort()
    finally:
        proc.terminate()
        proc.wait(timeout=5)
    return 0


if __name__ == "__main__":
    sys.exit(main())
