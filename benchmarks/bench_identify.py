"""The output-error fit of a 3-minute session: its wall time and its simulations.

A pwm session of 3 minutes of therapy (the built-in trajectory, 4 cycles of 50 s, with
``device.motor.estimate = "direct"``) is run once on cadel's lock-step emulator carrying
a true device other than the scenario's (rotor inertia +30 %, viscous friction +29 %, a
dry friction of 0.02 N*m, forearm mass +25 %); then it is identified
(:func:`cadel.identify.fit.output_error_fit`, 2 s segments, those four values free) and
the benchmark prints

* ``one replay`` -- the named baseline: one replay of every segment with the datasheet
  model (what each simulation of the fit costs);
* ``fit`` -- the whole fit: its wall time, how many replays it ran, the ratio to the
  baseline, and each value's error against the true one.

With ``--mode position-stream`` the session streams the planned motor angle into the
servos' own PID (the scenario's PID design converted into their table), and every
replay runs the servo's position loop around the plant tick by tick
(:func:`cadel.identify.replay.replay_outputs`), which costs more than a pwm replay.

The issue's target: a fit on a 3-minute session within 30 s on a 2-core machine.  The
first replay compiles the plant kernels (unmeasured).

Usage::

    .venv/bin/python benchmarks/bench_identify.py [--repeat 3] [--mode position-stream]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from cadel.config import load_scenario
from cadel.identify.fit import output_error_fit, parse_free
from cadel.identify.logdata import load_logs
from cadel.identify.replay import make_segments, replay
from cadel.model.plant import DeviceModel
from cadel.session import prepare_session, run_session
from cadel.session.emulated import emulated_device

TRUTH = {
    "device.motor.rotor_inertia_kg_m2": 3.9e-8,
    "device.motor.friction_nm_s_per_rad": 0.13,
    "device.friction.coulomb_nm": 0.02,
    "patient.forearm_mass_kg": 2.0,
}
FREE = [k if k != "device.friction.coulomb_nm" else f"{k}=0..0.05" for k in TRUTH]


def make_log(d: Path, mode: str = "pwm") -> Path:
    sc = load_scenario(
        overrides=['device.motor.estimate="direct"', "session.cycles=4", f"session.mode={mode}"]
    )
    dev = emulated_device(sc, overrides=[f"{k}={v!r}" for k, v in TRUTH.items()])
    res = run_session(
        prepare_session(sc),
        log_path=d / "truth.jsonl",
        emulator_pace=0.0,
        emulator_in_process=True,
        emulated_device=dev,
    )
    if not res.completed:
        raise SystemExit(f"the session did not complete: {res.reason}")
    return Path(res.log_path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="repetitions of each measurement")
    ap.add_argument(
        "--mode", choices=("pwm", "position-stream"), default="pwm", help="session.mode"
    )
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        log = make_log(Path(tmp), args.mode)
        logs = load_logs([log])
        print(
            f"log: {args.mode}, {logs[0].n_rows} periods ({logs[0].t_s[-1] / 60:.1f} min) "
            f"made in {time.perf_counter() - t0:.1f} s"
        )
        sc = logs[0].scenario
        segs = make_segments(logs, 2.0)
        model = DeviceModel.from_scenario(sc)
        replay(model, segs)  # compile
        base = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            replay(model, segs)
            base.append(time.perf_counter() - t)
        b = min(base)
        print(f"{'one replay (baseline)':28s} {b * 1e3:9.1f} ms  ({segs.n_segments} segments)")
        free = [parse_free(k, sc) for k in FREE]
        best = None
        for _ in range(args.repeat):
            fit = output_error_fit(logs, free, segment_s=2.0)
            if best is None or fit.wall_time_s < best.wall_time_s:
                best = fit
        assert best is not None
        print(
            f"{'fit':28s} {best.wall_time_s:9.2f} s   {best.n_simulations} replays, "
            f"{best.wall_time_s / b:.0f}x the baseline "
            f"({best.wall_time_s / best.n_simulations / b:.2f}x per replay)"
        )
        for key, true in TRUTH.items():
            e = best[key]
            print(f"  {key:36s} {e.value:.5g} (true {true:g}, {100 * (e.value / true - 1):+.2f} %)")


if __name__ == "__main__":
    main()
