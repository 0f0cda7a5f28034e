"""Loop rate and jitter of the pwm-mode session loop against the emulator at 1 Mbps.

Runs ``cadel emulate --ids 1,2 --baud 1000000 --wire-timing --coupled`` in a subprocess
(its own GIL, as a real bus is its own hardware), then runs ``cadel.session``
sessions in pwm mode (controller pid-thesis, a 4.5 s cycle) at several target rates,
and prints per target: the achieved rate, the median and 99th-percentile control period
and the ratio of the achieved rate to the bus-limited rate and to the device layer
alone (DynamixelBus read + write back to back, no control, no log, no sleep).  The
emulator and the SDK's busy-waiting receive loop each want a core: on a loaded 2-core
machine the figures drop accordingly.

Bus-limited rate: the wire time of one period's packets at 1 Mbps (10 bits per byte):
the sync read instruction of the 19-byte feedback block for 2 servos, the 2 status
packets, and the sync write of Goal PWM (2 bytes x 2), with Return Delay Time 0 (the
session sets it).  A real adapter adds its USB latency (1 ms timer at best) on top.

Usage::

    /work/venv/bin/python benchmarks/bench_loop_rate.py [--rates 200,500,1000]
"""

from __future__ import annotations

import argparse
import signal
import tempfile
from pathlib import Path

import numpy as np

from cadel.config import load_scenario
from cadel.hardware import protocol as p
from cadel.hardware.bus import FEEDBACK_LENGTH, INDIRECT_DATA_1, DynamixelBus
from cadel.hardware.calibration import calibrate_bus
from cadel.hardware.emulator import spawn_emulator_process
from cadel.hardware.log import read_log
from cadel.session import prepare_session, run_session

BAUD = 1_000_000
IDS = (1, 2)
SHORT = (
    "trajectory.segments=[{to_deg=20.0, duration_s=2.0, pause_s=0.5},{to_deg=0.0, duration_s=2.0}]"
)


def bus_limited_rate_hz() -> tuple[float, int]:
    """Periods/s if only wire time counted (RDT 0), and bytes per period."""
    read = len(p.encode_instruction(p.sync_read(INDIRECT_DATA_1, FEEDBACK_LENGTH, IDS)))
    status = len(p.encode_status(p.StatusPacket(1, 0, bytes(FEEDBACK_LENGTH))))
    write = len(
        p.encode_instruction(p.sync_write(100, 2, [(i, (0).to_bytes(2, "little")) for i in IDS]))
    )
    n = read + len(IDS) * status + write
    return 1.0 / (n * 10 / BAUD), n


def transaction_rate_hz(port: str, cycles: int = 400) -> float:
    """Back-to-back read + Goal PWM 0 write through DynamixelBus alone (no control, no log)."""
    import time

    import numpy as np

    from cadel.hardware.device import DeviceSetup, PwmCommand

    bus = DynamixelBus(port, BAUD)
    bus.open(DeviceSetup(mode="pwm", ids=IDS, mount_signs=(1, -1)))
    bus.assume_zero_here()  # the emulated arm rests at its zero pose
    bus.enable()
    zero = PwmCommand(np.zeros(len(IDS)))
    t0 = time.perf_counter()
    for _ in range(cycles):
        bus.read()
        bus.write(zero)
    rate = cycles / (time.perf_counter() - t0)
    bus.stop(hold=False)
    bus.close()
    return rate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", default="200,500,1000", help="target loop rates [Hz]")
    args = ap.parse_args()
    emu, port = spawn_emulator_process((1, 2), baud=BAUD, wire_timing=True, coupled=True)
    bus_hz, n_bytes = bus_limited_rate_hz()
    print(f"emulator on {port}, 2 x XL430 at {BAUD} baud with wire timing, Return Delay Time 0")
    print(
        f"bus-limited rate: {bus_hz:.0f} Hz ({n_bytes} bytes per period: sync read of "
        f"{FEEDBACK_LENGTH} bytes x 2 + sync write of Goal PWM)"
    )
    try:
        raw = transaction_rate_hz(port)
        print(
            f"device layer alone (read + write back to back): {raw:.0f} Hz "
            f"= {raw / bus_hz:.3f} x bus-limited"
        )
        print(
            f"{'target':>8} {'achieved':>9} {'median':>9} {'p99':>9} {'max':>9} "
            f"{'ratio to bus':>13} {'to device':>10} {'end':>10}"
        )
        with tempfile.TemporaryDirectory() as tmp:
            for rate in [float(r) for r in args.rates.split(",")]:
                sc = load_scenario(
                    overrides=[
                        SHORT,
                        "session.mode=pwm",
                        "session.controller=pid-thesis",
                        f"session.rate_hz={rate}",
                        'session.safety.disabled_monitors=["overrun"]',
                        f'session.port="{port}"',
                    ]
                )
                plan = prepare_session(sc)
                log = Path(tmp) / f"bench-{rate:g}.jsonl"
                cal_bus = DynamixelBus(port, BAUD)
                cal_bus.open(plan.setup)
                cal = calibrate_bus(
                    cal_bus, sc, plan.model, plan.model.geometry.zero_elbow_angle_rad
                )
                cal_bus.close()
                res = run_session(
                    plan, device=DynamixelBus(port, BAUD), log_path=log, calibration=cal
                )
                lg = read_log(log)
                per = lg.columns["loop_period_s"][lg.columns["phase"] == "cycle"][1:]
                med, p99, mx = np.median(per), np.percentile(per, 99), np.max(per)
                achieved = 1.0 / np.mean(per)
                print(
                    f"{rate:8.0f} {achieved:8.0f}Hz {1e3 * med:7.3f}ms {1e3 * p99:7.3f}ms {1e3 * mx:7.3f}ms "
                    f"{achieved / bus_hz:13.3f} {achieved / raw:10.3f} {'ok' if res.completed else res.violation.monitor:>10}"
                )
    finally:
        emu.send_signal(signal.SIGINT)
        emu.wait(timeout=10)


if __name__ == "__main__":
    main()
