"""Benchmark: the compiled loop's cost per step against the batch size, with and without
the metrics streamed in the loop, on one engine thread.

Run:  python benchmarks/bench_batch_rows.py [--rows 1,16,64,128,256,384]
          [--controller pid-spec+ff] [--repeat 3]

For each batch size N, a batch of N forearm-mass variants (1.3-1.9 kg) of the default
device, the default scenario's realistic options (encoder and speed steps, 1 ms delay,
0.02 N*m dry friction), one controller over the default 50 s cycle:

* baseline "simulate": the loop alone (:func:`cadel.sim.engine.simulate`, one record in
  1000 samples, so that writing the record costs nothing);
* "simulate_metrics": the same loop with the 23 metrics of a study accumulated at every
  sample (:func:`cadel.sim.engine.simulate_metrics`).

Printed per N: CPU time per step and per row-step of each (best of ``--repeat``, process
CPU time, which a busy neighbour disturbs less than wall time), the metrics' share
(``simulate_metrics / simulate``), and the fixed cost per step and the marginal cost per
row fitted (least squares) over the batch sizes from 32 to 256 rows.  One engine thread
throughout (``engine_thread_limit(1)``), so the figures are a core's.

What the figures say about a study: a chunk of N rows costs ``fixed + N * marginal`` per
step; a study of P patients of S steps costs about ``P * S * (fixed / N + marginal)`` of
CPU, spread over the cores.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import replace
from functools import partial

import numpy as np

from cadel.config import load_scenario
from cadel.control.factory import design_all
from cadel.model import DeviceModel, NonlinearPlant
from cadel.sim.engine import SimOptions, engine_thread_limit, simulate, simulate_metrics
from cadel.trajectory import plan_trajectory


def cpu_time(fn: Callable[[], object], repeat: int) -> float:
    """Best process CPU time of ``repeat`` calls of ``fn()`` [s]."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--rows", default="1,16,64,128,256,384", help="batch sizes, comma-separated")
    ap.add_argument("--controller", default="pid-spec+ff", help="controller design")
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs")
    args = ap.parse_args()
    try:
        sizes = [int(x) for x in args.rows.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--rows must be comma-separated integers, got {args.rows!r}")
    if not sizes or min(sizes) < 1 or args.repeat < 1:
        ap.error("--rows must be >= 1 each, --repeat >= 1")

    sc = load_scenario()
    model = DeviceModel.from_scenario(sc)
    traj = plan_trajectory(sc, model)
    (design,) = design_all(sc, model, [args.controller])
    opts = replace(SimOptions.from_scenario(sc), record_every=1000)
    steps = int(round(traj.duration_s * sc.simulation.controller_rate_hz))
    print(
        f"{args.controller} on the default device, realistic options, {traj.duration_s:g} s "
        f"= {steps} steps; one engine thread; CPU time, best of {args.repeat}"
    )
    print(
        f"{'rows':>5}  {'simulate':>22}  {'simulate_metrics':>22}  {'ratio':>6}\n"
        f"{'':>5}  {'ns/step':>10} {'ns/row-step':>11}  {'ns/step':>10} {'ns/row-step':>11}"
    )
    fit: list[tuple[int, float, float]] = []
    with engine_thread_limit(1):
        for n in sizes:
            loads = [model.with_load(mass_kg=m).load for m in np.linspace(1.3, 1.9, n)]
            plant = NonlinearPlant(model, loads=loads)
            kw = {"reference_model": model, "options": opts}
            run_sim = partial(simulate, design.controller, plant, traj, **kw)
            run_metrics = partial(simulate_metrics, design.controller, plant, traj, **kw)
            run_sim()  # compiled and warm before timing
            run_metrics()
            a = cpu_time(run_sim, args.repeat)
            b = cpu_time(run_metrics, args.repeat)
            sa, sb = a / steps * 1e9, b / steps * 1e9
            print(f"{n:5d}  {sa:10.0f} {sa / n:11.1f}  {sb:10.0f} {sb / n:11.1f}  {b / a:5.2f}x")
            if 32 <= n <= 256:
                fit.append((n, sa, sb))
    if len(fit) >= 2:
        x = np.array([f[0] for f in fit], dtype=float)
        for label, col in (("simulate", 1), ("simulate_metrics", 2)):
            y = np.array([f[col] for f in fit])
            marginal, fixed = np.polyfit(x, y, 1)
            print(
                f"fit 32-256 rows, {label}: fixed {fixed:.0f} ns per step + {marginal:.1f} ns "
                f"per row-step"
            )
    else:
        print("fit: needs two batch sizes between 32 and 256 rows")


if __name__ == "__main__":
    main()
