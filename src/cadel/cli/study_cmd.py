"""``cadel study``: every controller on every patient of the scenario's population."""

from __future__ import annotations

from pathlib import Path

import click
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from cadel.cli.common import (
    chosen_names,
    console,
    controllers_option,
    load,
    out_option,
    scenario_options,
)
from cadel.cli.simulate_cmd import number_text
from cadel.errors import ConfigError
from cadel.io import atomic_directory


@click.command()
@scenario_options
@controllers_option
@out_option("cadel-out/study")
@click.option(
    "-n",
    "--patients",
    "n",
    type=int,
    default=None,
    help="Patients to draw (default population.n); sample mode only.",
)
@click.option("--seed", type=int, default=None, help="Seed of the draws (default population.seed).")
@click.option(
    "--grid", is_flag=True, help="Sweep [population.grid] instead of sampling (population.mode)."
)
@click.option(
    "--imperfections",
    "settings",
    default="real",
    show_default=True,
    metavar="real|ideal|real,ideal",
    help="Imperfection settings to run: the scenario's sensors and friction, ideal, or both.",
)
@click.option(
    "--margins",
    "with_margins",
    is_flag=True,
    help="Also the gain and phase margins of every patient's sampled loop (about 30 ms each).",
)
@click.option(
    "--percentile",
    type=float,
    default=95.0,
    show_default=True,
    help="The summary's percentile on the worse side of each metric, in (0, 100).",
)
@click.option(
    "--chunk-rows",
    type=int,
    default=None,
    help="Patients per chunk (one engine call per controller; the unit a Dask worker gets).",
)
@click.option(
    "--dask-local",
    "dask_local",
    type=int,
    default=None,
    metavar="N",
    help="Run the chunks on a distributed.LocalCluster of N worker processes (cadel[dask]).",
)
@click.option(
    "--scheduler",
    default=None,
    metavar="tcp://HOST:8786",
    help="Run the chunks on the Dask scheduler at this address (cadel[dask]).",
)
def study(
    scenario: Path | None,
    overrides: tuple[str, ...],
    names: str | None,
    out_dir: Path,
    n: int | None,
    seed: int | None,
    grid: bool,
    settings: str,
    with_margins: bool,
    percentile: float,
    chunk_rows: int | None,
    dask_local: int | None,
    scheduler: str | None,
) -> None:
    """Simulate SCENARIO's controllers on every patient of its [population].

    The controllers are designed on the scenario's own patient; each patient of the
    population (sampled with a seed, or the grid of [population.grid]) is the simulated
    plant.  Patients the planner refuses (range of motion, speed, a slack cable) are
    counted and listed, never simulated.  Writes results.csv (and results.parquet with
    pyarrow), nominal.csv, summary.json (median, p95, worst and the fractions stable,
    unsaturated and inside the tension limit per controller, the worst patients with
    the line that re-runs each) and report.html.

    \b
    Example:
      cadel study
      cadel study -n 1000 --seed 3 --controllers pid-spec+ff,lqr-bryson+ff
      cadel study --imperfections real,ideal --out study
      cadel study -n 10000 --dask-local 2
      cadel study -n 100000 --scheduler tcp://10.0.0.5:8786

    By default the chunks run in this process (the engine's threads over the cores)
    and no Dask process is started; with --dask-local or --scheduler they run on Dask
    workers, and the results are the same, bit for bit, in patient order.  A worker
    lost mid-study has its chunks run again elsewhere.
    """
    from cadel.report.study import write_study
    from cadel.sim.executors import open_executor
    from cadel.sim.population import grid_population, sample_population
    from cadel.sim.population_study import (
        DEFAULT_CHUNK_ROWS,
        SETTINGS,
        check_percentile,
        percentile_key,
        run_study,
    )

    check_percentile(percentile, "--percentile")
    if chunk_rows is not None and chunk_rows < 1:
        raise ConfigError(f"--chunk-rows must be >= 1, got {chunk_rows}")
    if dask_local is not None and scheduler is not None:
        raise ConfigError(
            "--dask-local starts a cluster and --scheduler joins one: give one of them, "
            f"got --dask-local {dask_local} and --scheduler {scheduler!r}"
        )

    chosen_settings = [s.strip() for s in settings.split(",") if s.strip()]
    bad = [s for s in chosen_settings if s not in SETTINGS]
    if bad or not chosen_settings:
        raise ConfigError(
            f"--imperfections must list {' and/or '.join(SETTINGS)} (comma-separated), "
            f"got {settings!r}"
        )
    if grid and (n is not None or seed is not None):
        raise ConfigError("--grid sweeps [population.grid]: -n and --seed are for sampling")
    sc = load(scenario, overrides)
    if grid or sc.model.population.mode == "grid":
        pop = grid_population(sc)
    else:
        pop = sample_population(sc, n=n, seed=seed)
    console.print(
        f"population: {pop.drawn} patients ({pop.mode}, seed {pop.seed}), "
        f"{len(pop.patients)} valid, {len(pop.refused)} refused"
    )
    for r in pop.refused[:5]:
        console.print(f"  refused patient {r.patient.index}: {r.reason}", markup=False)
    events: list[str] = []
    executor = open_executor(scheduler=scheduler, local_workers=dask_local, on_event=events.append)
    with (
        executor,
        Progress(
            TextColumn("[progress.description]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=console,
            transient=True,
        ) as prog,
    ):
        task = prog.add_task(f"designing ({executor.description})", total=None)

        def tick(what: str, done: int, total: int) -> None:
            prog.update(task, completed=done, total=total, description=f"simulating: {what}")

        result = run_study(
            sc,
            population=pop,
            names=chosen_names(names),
            settings=chosen_settings,
            with_margins=with_margins,
            percentile=percentile,
            chunk_rows=DEFAULT_CHUNK_ROWS if chunk_rows is None else chunk_rows,
            executor=executor,
            progress=tick,
        )
        prog.update(task, description="writing the report")
        payload: dict = {}

        def fill(tmp: Path) -> None:
            payload.update(write_study(tmp, result))

        atomic_directory(out_dir, fill)
    table = Table(title=f"{len(pop.patients)} patients of {sc.source}")
    for col in ("setting", "controller"):
        table.add_column(col)
    pk = percentile_key(percentile)
    for col in (
        "peak err elbow\nmedian [deg]",
        f"{pk} [deg]",
        "worst [deg]",
        f"min tension\n{pk} [N]",
        f"phase margin\n{pk} [deg]",
        "stable",
        "unsaturated",
        "tension ok",
    ):
        table.add_column(escape(col), justify="right")
    for s in payload["summary"]:
        table.add_row(
            s["setting"],
            escape(s["controller"]),
            number_text(s["peak_error_elbow_deg_median"]),
            number_text(s[f"peak_error_elbow_deg_{pk}"]),
            number_text(s["peak_error_elbow_deg_worst"]),
            number_text(s[f"min_tension_n_{pk}"]),
            number_text(s[f"phase_margin_deg_{pk}"]),
            f"{100 * s['fraction_stable']:.0f} %",
            f"{100 * s['fraction_unsaturated']:.0f} %",
            f"{100 * s['fraction_tension']:.0f} %",
        )
    console.print(table)
    for s, imp in payload["imperfections"].items():
        console.print(f"{s}: {imp['line']}", markup=False, highlight=False, soft_wrap=True)
    first = [w for w in payload["worst"] if w["rank"] == 1]
    for w in first[:3]:
        console.print(
            f"worst patient of {w['controller']} ({w['setting']}): "
            f"{number_text(w['value'])} deg; re-run: {w['command']}",
            markup=False,
            highlight=False,
            soft_wrap=True,
        )
    for e in events:
        console.print(e, markup=False, highlight=False, soft_wrap=True)
    console.print(
        f"{result.n_simulations} cycle simulations in {result.wall_time_s:.1f} s "
        f"({result.chunks} chunks on {result.executor}); report written to "
        f"{out_dir}/report.html"
    )
