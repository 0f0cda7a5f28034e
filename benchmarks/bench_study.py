"""Benchmark: a population study's chunks, metrics streamed in the loop against the
recorded path, in this process and on a Dask LocalCluster.

Run:  python benchmarks/bench_study.py [--patients 2000] [--controllers pid-spec+ff]
          [--baseline-patients 256] [--chunk-rows 256] [--dask-workers 2] [--repeat 1]
          [--seed 0]

The default scenario's controllers (``--controllers``, comma-separated, default
``pid-spec+ff``) on ``--patients`` patients of its ``[population]`` (the default
50 s cycle), cut into the study's chunk tasks (:class:`cadel.sim.population_study.
ChunkTask`: one anchor group's patients, at most ``--chunk-rows``).

1. Per chunk, on the study's first chunks up to ``--baseline-patients`` patients
   (whole chunks, the same chunks for both), the simulation and its metrics:
     * baseline "recorded": the path before the metrics were streamed,
       ``simulate`` (the full record, one sample in one) then ``run_metrics`` per row;
     * "streamed": ``simulate_metrics`` (the metrics accumulated in the compiled loop).
   Printed: wall time and per-patient cost of each, their ratio, the largest relative
   difference of the peak elbow error between them, and the recorded path's time for
   all ``--patients`` EXTRAPOLATED from its per-patient cost (it is not run on all of
   them: its records take minutes and gigabytes).  Both exclude the linear analysis
   (spectral radius), the same in both paths; it is timed apart, as the chunk task
   ``run_chunk_task`` (streamed metrics + analysis) on the same chunks.  Best of
   ``--repeat`` runs each.  Also printed: the study's set-up before its chunks (the
   designs, the nominal patient's recorded run, building the tasks).
2. The whole study, ``run_study``:
     * "sims only": every chunk's ``simulate_metrics`` on the study's LocalExecutor,
       without the linear analysis (the simulations of the study alone);
     * "streamed, local threads": ``executor=None`` (the chunks in this process, as
       many at a time as cores, each on its share of the engine's threads);
     * "streamed, dask LocalCluster": ``executor=DaskExecutor(local_workers=N)``; the
       cluster's start and its workers' first chunk (imports, the compiled kernels
       read from their cache) are timed apart, before the study.
   Printed: wall time, cycle-simulations per second (``n_simulations``, the nominal
   patient's runs included), the ratios dask / local and recorded (extrapolated) /
   streamed local, and whether the local and dask rows are identical (every key,
   ``==``, NaN equal to NaN).

The compiled kernels are warmed (one row each) before any timing.  On a shared or
2-core machine the Dask figures include the workers' competition with this process.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import replace
from typing import Any

from threadpoolctl import threadpool_limits

from cadel.config import Scenario, load_scenario
from cadel.model import NonlinearPlant
from cadel.sim.engine import simulate, simulate_metrics
from cadel.sim.executors import DaskExecutor, LocalExecutor
from cadel.sim.metrics import run_metrics
from cadel.sim.population import Population, sample_population
from cadel.sim.population_study import DEFAULT_CHUNK_ROWS, ChunkTask, run_chunk_task, run_study


class _Captured(Exception):
    """Raised by :class:`TaskCapture` once it holds the tasks (the study stops there)."""


class TaskCapture:
    """An executor that keeps the study's chunk tasks and runs none of them."""

    description = "capture"
    workers = 1

    def __init__(self) -> None:
        self.events: list[str] = []
        self.tasks: list[ChunkTask] = []

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any], *, progress: Any = None) -> Any:
        self.tasks = list(items)
        raise _Captured


def chunk_tasks(
    sc: Scenario, pop: Population, names: list[str], chunk_rows: int
) -> list[ChunkTask]:
    """The chunk tasks ``run_study`` would run (its designs, chunking and options)."""
    capture = TaskCapture()
    try:
        run_study(sc, population=pop, names=names, chunk_rows=chunk_rows, executor=capture)
    except _Captured:
        pass
    return capture.tasks


def recorded_metrics(task: ChunkTask) -> dict[str, list[dict[str, Any]]]:
    """Baseline: per controller, ``simulate`` (full record) then ``run_metrics`` per row."""
    plant = NonlinearPlant(task.model, loads=list(task.loads))
    kw = {"reference_model": task.reference_model, "options": task.options}
    out = {}
    for name, design in task.designs:
        res = simulate(design.controller, plant, task.trajectory, **kw)
        out[name] = [run_metrics(res, j) for j in range(len(task.rows))]
    return out


def streamed_metrics(task: ChunkTask) -> dict[str, list[dict[str, Any]]]:
    """Per controller, ``simulate_metrics`` (the metrics accumulated in the loop)."""
    plant = NonlinearPlant(task.model, loads=list(task.loads))
    kw = {"reference_model": task.reference_model, "options": task.options}
    out = {}
    for name, design in task.designs:
        ms = simulate_metrics(design.controller, plant, task.trajectory, **kw)
        if ms is None:
            raise SystemExit(f"{name}: the streamed metrics cannot follow this run")
        out[name] = ms
    return out


def timed_chunks(
    fn: Callable[[ChunkTask], dict[str, list[dict[str, Any]]]],
    tasks: list[ChunkTask],
    repeat: int,
) -> tuple[float, list[dict[str, list[dict[str, Any]]]]]:
    """Best wall time of ``repeat`` runs of ``fn`` over ``tasks`` (one BLAS thread, as
    ``run_chunk_task``), and the results of the last."""
    best = math.inf
    with threadpool_limits(limits=1, user_api="blas"):
        for _ in range(repeat):
            t0 = time.perf_counter()
            out = [fn(task) for task in tasks]
            best = min(best, time.perf_counter() - t0)
    return best, out


def same_value(a: Any, b: Any) -> bool:
    """``a == b``, with NaN equal to NaN."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(type(a) is type(b) and a == b)


def first_difference(rows: list[dict[str, Any]], reference: list[dict[str, Any]]) -> str | None:
    """The first key where ``rows`` differ from ``reference``, or None if identical."""
    if len(rows) != len(reference):
        return f"{len(rows)} rows against {len(reference)}"
    for n, (row, ref) in enumerate(zip(rows, reference, strict=True)):
        if list(row) != list(ref):
            return f"row {n}: keys {sorted(set(row) ^ set(ref))}"
        for key in ref:
            if not same_value(row[key], ref[key]):
                return f"row {n} {key}: {row[key]!r} != {ref[key]!r}"
    return None


def largest_relative_difference(
    a: list[dict[str, list[dict[str, Any]]]], b: list[dict[str, list[dict[str, Any]]]], key: str
) -> float:
    worst = 0.0
    for ca, cb in zip(a, b, strict=True):
        for name in ca:
            for ra, rb in zip(ca[name], cb[name], strict=True):
                x, y = float(ra[key]), float(rb[key])
                if math.isfinite(x) and math.isfinite(y):
                    worst = max(worst, abs(x - y) / max(abs(y), 1e-300))
    return worst


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--patients", type=int, default=2000, help="patients drawn (default 2000)")
    ap.add_argument(
        "--controllers",
        default="pid-spec+ff",
        help="comma-separated controller designs (default pid-spec+ff)",
    )
    ap.add_argument(
        "--baseline-patients",
        type=int,
        default=256,
        help="patients of the study's first chunks that the recorded baseline runs "
        "(whole chunks; default 256)",
    )
    ap.add_argument(
        "--chunk-rows",
        type=int,
        default=DEFAULT_CHUNK_ROWS,
        help=f"most patients per chunk (default {DEFAULT_CHUNK_ROWS})",
    )
    ap.add_argument(
        "--dask-workers", type=int, default=2, help="LocalCluster worker processes (default 2)"
    )
    ap.add_argument(
        "--repeat",
        type=int,
        default=1,
        help="section 1: best of this many runs of each path (default 1)",
    )
    ap.add_argument(
        "--seed", type=int, default=None, help="seed of the draws (default population.seed)"
    )
    args = ap.parse_args()
    names = [s.strip() for s in args.controllers.split(",") if s.strip()]
    if min(args.patients, args.baseline_patients, args.repeat, args.dask_workers) < 1 or not names:
        ap.error(
            "--patients, --baseline-patients, --repeat and --dask-workers must be >= 1, "
            "--controllers non-empty"
        )

    sc = load_scenario()
    pop = sample_population(sc, n=args.patients, seed=args.seed)
    tasks = chunk_tasks(sc, pop, names, args.chunk_rows)
    n_valid = len(pop.patients)
    print(
        f"population: {pop.drawn} patients drawn (seed {pop.seed}), {n_valid} valid; "
        f"controllers {', '.join(names)}; cycle {tasks[0].trajectory.duration_s:g} s; "
        f"{len(tasks)} chunks of at most {args.chunk_rows} rows; {os.cpu_count()} cores"
        + (
            f", CADEL_ENGINE_THREADS={os.environ['CADEL_ENGINE_THREADS']}"
            if os.environ.get("CADEL_ENGINE_THREADS")
            else ""
        )
    )

    # --- warm the compiled kernels (one row of each path) -------------------------------
    t0 = time.perf_counter()
    first = tasks[0]
    one_row = replace(first, rows=first.rows[:1], loads=first.loads[:1])
    recorded_metrics(one_row)
    streamed_metrics(one_row)
    run_chunk_task(one_row)
    print(f"warm-up    compiled kernels, one row of each path: {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    chunk_tasks(sc, pop, names, args.chunk_rows)
    print(
        f"set-up     run_study before its chunks (designs, the nominal patient's recorded run, "
        f"the chunk tasks): {time.perf_counter() - t0:.2f} s"
    )

    # --- 1. per chunk: recorded (baseline) against streamed, on the same chunks ----------
    subset: list[ChunkTask] = []
    for task in tasks:
        if sum(len(t.rows) for t in subset) >= args.baseline_patients:
            break
        subset.append(task)
    n_sub = sum(len(t.rows) for t in subset)
    sims_sub = n_sub * len(names)
    print()
    print(
        f"chunks     the study's first {len(subset)} chunks, {n_sub} patients x "
        f"{len(names)} controllers = {sims_sub} cycle simulations (linear analysis excluded), "
        f"best of {args.repeat}:"
    )
    t_rec, rec = timed_chunks(recorded_metrics, subset, args.repeat)
    print(
        f"baseline   recorded (simulate, full record + run_metrics per row): {t_rec:8.2f} s = "
        f"{1e3 * t_rec / n_sub:7.1f} ms per patient, {sims_sub / t_rec:7.1f} cycle-simulations/s"
    )
    t_str, streamed = timed_chunks(streamed_metrics, subset, args.repeat)
    print(
        f"streamed   simulate_metrics (metrics in the loop):              {t_str:8.2f} s = "
        f"{1e3 * t_str / n_sub:7.1f} ms per patient, {sims_sub / t_str:7.1f} cycle-simulations/s"
    )
    print(
        f"ratio      recorded / streamed per patient = {t_rec / t_str:.2f}x "
        f"(streamed / recorded = {t_str / t_rec:.3f}); largest relative difference of "
        f"peak_error_elbow_deg {largest_relative_difference(streamed, rec, 'peak_error_elbow_deg'):.1e}"
    )
    t_task, _ = timed_chunks(run_chunk_task, subset, args.repeat)
    print(
        f"chunk task run_chunk_task (streamed + each patient's linear analysis): {t_task:8.2f} s = "
        f"{1e3 * t_task / n_sub:7.1f} ms per patient (the analysis: "
        f"{1e3 * (t_task - t_str) / n_sub:.1f} ms per patient)"
    )
    t_rec_all = t_rec / n_sub * n_valid
    if n_sub < n_valid:
        print(
            f"EXTRAPOLATED recorded path for all {n_valid} patients "
            f"({1e3 * t_rec / n_sub:.1f} ms x {n_valid}, not run): {t_rec_all:.1f} s"
        )
    else:
        print(f"recorded   path ran on all {n_valid} patients (nothing extrapolated)")

    # --- 2. the whole study: local threads, then a dask LocalCluster --------------------
    print()
    with threadpool_limits(limits=1, user_api="blas"):
        t0 = time.perf_counter()
        LocalExecutor().map(streamed_metrics, tasks)
        t_sims = time.perf_counter() - t0
    n_sims = n_valid * len(names)
    print(
        f"sims only  every chunk's simulate_metrics, no linear analysis, on the study's "
        f"LocalExecutor: {t_sims:8.2f} s, {n_sims} cycle simulations = {n_sims / t_sims:7.1f}/s"
    )
    local = run_study(sc, population=pop, names=names, chunk_rows=args.chunk_rows)
    print(
        f"streamed   run_study, {local.executor}: {local.wall_time_s:8.2f} s, "
        f"{local.n_simulations} cycle simulations = "
        f"{local.n_simulations / local.wall_time_s:7.1f}/s ({local.chunks} chunks; the "
        f"simulations alone {t_sims / local.wall_time_s:.0%} of it)"
    )
    t0 = time.perf_counter()
    with DaskExecutor(local_workers=args.dask_workers, connect_timeout_s=120.0) as dx:
        t_start = time.perf_counter() - t0
        t0 = time.perf_counter()
        dx.map(run_chunk_task, [one_row] * max(1, len(dx.client.nthreads())))
        t_first = time.perf_counter() - t0
        print(
            f"dask       {dx.description}: cluster started in {t_start:.1f} s, the workers' "
            f"first one-row chunk (imports, kernel cache) {t_first:.1f} s (neither in the study's time)"
        )
        dask = run_study(sc, population=pop, names=names, chunk_rows=args.chunk_rows, executor=dx)
        events = list(dx.events)
    print(
        f"streamed   run_study, {dask.executor}: {dask.wall_time_s:8.2f} s, "
        f"{dask.n_simulations} cycle simulations = "
        f"{dask.n_simulations / dask.wall_time_s:7.1f}/s ({dask.chunks} chunks)"
    )
    for e in events:
        print(f"           {e}")
    print(
        f"ratio      dask / local wall time = {dask.wall_time_s / local.wall_time_s:.2f}x "
        f"(local / dask = {local.wall_time_s / dask.wall_time_s:.2f}x)"
    )
    label = "EXTRAPOLATED, " if n_sub < n_valid else ""
    print(
        f"ratio      recorded ({label}simulation + metrics only) / streamed local study "
        f"= {t_rec_all / local.wall_time_s:.2f}x"
    )
    diff = first_difference(dask.rows, local.rows)
    nominal_diff = first_difference(dask.nominal, local.nominal)
    print(
        f"identical  local and dask rows ({len(local.rows)} rows, every key, NaN = NaN): "
        + ("yes" if diff is None and nominal_diff is None else f"no ({diff or nominal_diff})")
    )


if __name__ == "__main__":
    main()
