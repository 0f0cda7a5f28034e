"""``cadel simulate``: the main job: design, simulate the therapy cycle, report."""

from __future__ import annotations

import math
from pathlib import Path

import click
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from cadel.cli.common import (
    chosen_names,
    console,
    controllers_option,
    load,
    out_option,
    scenario_options,
)
from cadel.errors import ConfigError
from cadel.io import atomic_directory

#: Terminal widths below which :func:`metrics_table` drops the padding in its cells.
NARROW_BELOW = 120


def number_text(v: object) -> str:
    """A metric value for a terminal cell: 4 significant digits, the exponent always kept.

    ``1.235e+07`` is written ``1.235e7`` and ``2.5e-05`` ``2.5e-5`` (short enough to
    fold, never cut); None and non-finite values are an en dash; booleans ``yes`` / ``NO``.
    """
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if isinstance(v, (int, float)):
        x = float(v)
        if not math.isfinite(x):
            return "–"
        text = f"{x:.4g}"
        mantissa, e, exponent = text.partition("e")
        return f"{mantissa}e{int(exponent)}" if e else text
    return str(v)


def metrics_table(rows: list[dict], title: str, width: int | None = None) -> Table:
    """The terminal table of the key metrics of every controller.

    ``sampled stable`` is the linear sampled loop's verdict (spectral radius < 1);
    ``saturated`` the fraction of the run at the supply voltage; ``covers`` the time the
    metrics cover and ``events`` what went wrong and when (the run ended at the
    geometric limit or diverged, left the range of motion, lost tracking).  The
    metrics of a run that ended early cover the part before only: they are marked
    with ``*``.

    On a narrow terminal (80 columns) every cell folds onto more lines: no value loses
    digits or its exponent (:func:`number_text`), nothing is cut with an ellipsis.
    """
    cols = (
        ("peak_error_motor_rad", "peak err\nmotor", "mrad", 1e3),
        ("peak_error_elbow_deg", "peak err\nelbow", "deg", 1.0),
        ("rms_error_elbow_deg", "RMS err\nelbow", "deg", 1.0),
        ("max_reversal_overshoot_elbow_deg", "overshoot\nreversal", "deg", 1.0),
        ("peak_voltage_v", "peak u", "V", 1.0),
        ("saturated_fraction", "saturated", "%", 100.0),
        ("min_tension_n", "min\ntension", "N", 1.0),
    )
    any_partial = any(r.get("partial") is True for r in rows)
    # a terminal narrower than the table's natural width (~140 columns): no padding
    # inside the cells, so that the values get the room
    narrow = width is not None and width < NARROW_BELOW
    table = Table(
        title=title,
        padding=(0, 0) if narrow else (0, 1),
        caption=(
            "* the run ended early: its metrics cover 0 to the time in 'covers' only, not the cycle"
            if any_partial
            else None
        ),
    )
    # every cell folds (wraps, and splits a long number) rather than being cut
    table.add_column("controller", overflow="fold", no_wrap=False)
    table.add_column("sampled\nstable", justify="right", overflow="fold", no_wrap=False)
    for c in cols:
        header = escape(f"{c[1]}\n[{c[2]}]")
        table.add_column(header, justify="right", overflow="fold", no_wrap=False)
    table.add_column(escape("covers\n[s]"), justify="right", overflow="fold", no_wrap=False)
    table.add_column(
        "events\n(run ended, left the\nrange, lost tracking)", overflow="fold", no_wrap=False
    )
    for r in rows:
        partial = r.get("partial") is True
        ss = r.get("sampled_stable")
        cells = ["yes" if ss is True else ("[bold red]UNSTABLE[/]" if ss is False else "–")]
        for c in cols:
            v = r.get(c[0])
            if isinstance(v, float):
                v = v * c[3]
            text = escape(number_text(v))
            cells.append(f"[yellow]{text}*[/]" if partial else text)
        cov = escape(number_text(r.get("covers_s")))
        cells.append(f"[bold red]{cov}*[/]" if partial else cov)
        ev = "\n".join(str(e["short"]) for e in r.get("event_list") or ())
        cells.append(f"[red]{escape(ev)}[/]" if ev else "")
        table.add_row(escape(r["controller"]), *cells)
    return table


@click.command()
@scenario_options
@controllers_option
@out_option("cadel-out/simulate")
@click.option(
    "--format",
    "formats",
    default="mat",
    show_default=True,
    metavar="mat|csv|parquet|none[,...]",
    help="Files of the time series in runs/ (a comma list, e.g. mat,csv; none: no runs/).",
)
@click.option(
    "--ideal",
    is_flag=True,
    help="Ideal sensors and shaft: no encoder or speed quantisation, no measurement delay, "
    "no dry friction (the default scenario has the real device's).",
)
@click.option(
    "--population",
    "rank_n",
    type=int,
    default=None,
    metavar="N",
    help="Also rank the controllers by their 95th-percentile patient over the first N "
    "patients of [population] (default population.rank_n; 0: the nominal patient only).",
)
def simulate(
    scenario: Path | None,
    overrides: tuple[str, ...],
    names: str | None,
    out_dir: Path,
    formats: str,
    ideal: bool,
    rank_n: int | None,
) -> None:
    """Design SCENARIO's controllers, simulate the therapy cycle on the nonlinear device, report.

    Prints the metrics table (errors in the motor and the elbow frames) and writes to
    the output folder, atomically: the time series of each controller in the formats
    of --format (runs/NAME.mat: MATLAB N x 1 columns, Ts, the units, the controller's
    state space and gains and the scenario as structs; runs/NAME.csv; runs/NAME.parquet,
    which needs pyarrow), and always metrics.csv, metrics.json, figures/*.png and
    report.html (self-contained).  The simulated device has the real one's encoder
    steps, speed steps, measurement delay and dry friction (the scenario's
    [simulation] and [device.friction]); --ideal turns them off, and the table and the
    report say which were on.

    The controllers are designed for the scenario's patient, but a therapist treats
    others: each controller also runs on the first population.rank_n patients of the
    scenario's [population] (--population N), and the ranking over them, each
    controller at its 95th-percentile patient, is printed and written
    (population.json, and a section of report.html) beside the nominal patient's.

    \b
    Example:
      cadel simulate
      cadel simulate --ideal --out ideal
      cadel simulate --format mat,csv --out study
      cadel simulate --controllers pid-thesis,pid-spec+ff --set patient.forearm_mass_kg=1.8 --out study
    """
    from cadel.report.export import parse_formats, require_parquet
    from cadel.report.simulation import metrics_rows, write_report
    from cadel.sim.study import run_scenario

    chosen_formats = parse_formats(formats)
    if "parquet" in chosen_formats:
        require_parquet()  # before minutes of simulation, not after
    from cadel.sim.imperfections import ideal_scenario, imperfections

    sc = load(scenario, overrides)
    if ideal:
        sc = ideal_scenario(sc)
    chosen = chosen_names(names)
    n_pop = sc.model.population.rank_n if rank_n is None else rank_n
    if n_pop < 0:
        raise ConfigError(f"--population must be >= 0 (0: the nominal patient only), got {n_pop}")
    pop_note = None
    if n_pop and sc.simulation.plant_overrides:
        pop_note = (
            "population ranking skipped: simulation.plant_overrides simulate one given plant "
            "(run cadel study for a population)"
        )
        n_pop = 0
    from cadel.cli.warmup import announce_compiling, warm_in_background

    announce_compiling(["simulate"], console.print)
    warm_in_background(["emulator", "controller"])  # for a later cadel run / emulate
    from cadel.report.pool import prestart

    prestart("cadel.report.simulation")  # the report's processes import while this simulates
    with Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    ) as prog:
        n_total = len(chosen) if chosen else len(sc.controllers)
        task = prog.add_task("designing", total=n_total + 1)

        def tick(name: str) -> None:
            prog.update(task, advance=1, description=f"simulating {name}")

        traj, outcomes = run_scenario(sc, chosen, progress=tick)
        population = None
        if n_pop:
            prog.update(task, description=f"simulating {n_pop} patients of [population]")
            population = _population_ranking(sc, chosen, n_pop, metrics_rows(outcomes))
        prog.update(task, description="writing the report")
        atomic_directory(
            out_dir,
            lambda tmp: write_report(tmp, sc, traj, outcomes, chosen_formats, population),
        )
        prog.update(task, advance=1)
    rows = metrics_rows(outcomes)
    title = f"simulated {traj.duration_s:g} s cycle of {sc.source}"
    console.print(metrics_table(rows, title, console.width))
    console.print(imperfections(sc).line(), markup=False, highlight=False, soft_wrap=True)
    for r in rows:
        if r.get("event_list"):
            console.print(f"[red]{escape(r['controller'])}[/]: {escape(str(r['events']))}")
        if r.get("sampled_stable") is False:
            console.print(
                f"[red]{escape(r['controller'])}[/]: the sampled loop is unstable "
                f"(spectral radius {r['spectral_radius']:.4g} > 1); see cadel design"
            )
    from cadel.report.html import RANKING_CRITERION, ranking, ranking_limits

    best = ranking(rows, limits=ranking_limits(sc))
    if population is not None:
        console.print(_population_table(population, rows, console.width))
    if best:
        where = " on the nominal patient" if population is not None else ""
        console.print(
            f"best{where} (tracking and smoothness, Pareto): [bold]{best[0]['controller']}[/]"
        )
    if population is not None:
        console.print(_population_verdict(population), highlight=False)
    if pop_note:
        console.print(pop_note, markup=False, highlight=False)
    if best or population is not None:
        console.print(
            f"ranking: {RANKING_CRITERION}", markup=False, highlight=False, soft_wrap=True
        )
    console.print(f"report written to {out_dir}/report.html")


def _population_ranking(sc, chosen, n: int, nominal_rows: list[dict]) -> dict:
    """The ranking over the first ``n`` patients of ``sc``'s population (``population.json``)."""
    from cadel.report.html import ranking, ranking_limits
    from cadel.report.ranking import population_rows
    from cadel.sim.imperfections import imperfections
    from cadel.sim.population import sample_population
    from cadel.sim.population_study import percentile_key, run_study, summarise

    pop = sample_population(sc, n=n)
    if not pop.patients:
        raise ConfigError(
            f"--population {n}: every patient drawn was refused (the first: "
            f"{pop.refused[0].reason}); set population.rank_n = 0 to rank on the nominal "
            "patient only"
        )
    result = run_study(sc, population=pop, names=chosen)
    pk = percentile_key(result.percentile)
    prows = population_rows(summarise(result), pk)
    limits = ranking_limits(sc)
    nominal_best = ranking(nominal_rows, limits=limits)
    return {
        "patients": len(pop.patients),
        "drawn": pop.drawn,
        "refused": [{"index": r.patient.index, "reason": r.reason} for r in pop.refused],
        "seed": pop.seed,
        "percentile": result.percentile,
        "percentile_key": pk,
        "imperfections": imperfections(sc).line(),
        "rows": prows,
        "ranking": [r["controller"] for r in ranking(prows, limits=limits)],
        "nominal_best": nominal_best[0]["controller"] if nominal_best else None,
        "n_simulations": result.n_simulations,
        "wall_time_s": result.wall_time_s,
    }


def _population_table(pop: dict, rows: list[dict], width: int) -> Table:
    pk = pop["percentile_key"]
    nominal = {r["controller"]: r for r in rows}
    table = Table(
        title=f"over {pop['patients']} patients of \\[population] (each controller at its "
        f"{pk} patient; {pop['n_simulations']} runs in {pop['wall_time_s']:.1f} s)",
        width=min(width, 140),
    )
    table.add_column("controller")
    for col in (
        f"peak err elbow\n{pk} [deg]",
        "worst [deg]",
        "nominal\npatient [deg]",
        f"RMS jerk >1 s\n{pk} [deg/s³]",
        "stable",
        "tension ok",
    ):
        table.add_column(escape(col), justify="right")
    order = {name: i for i, name in enumerate(pop["ranking"])}
    for r in sorted(pop["rows"], key=lambda r: order.get(r["controller"], len(order))):
        table.add_row(
            escape(r["controller"]),
            number_text(r["peak_error_elbow_deg"]),
            number_text(r["peak_error_elbow_deg_worst"]),
            number_text(nominal.get(r["controller"], {}).get("peak_error_elbow_deg")),
            number_text(r["rms_jerk_after_1s_elbow_deg_s3"]),
            f"{100 * r['fraction_stable']:.0f} %",
            f"{100 * r['fraction_tension']:.0f} %",
        )
    return table


def _population_verdict(pop: dict) -> str:
    n, pk = pop["patients"], pop["percentile_key"]
    refused = (
        f"; {len(pop['refused'])} drawn patients refused by the planner" if pop["refused"] else ""
    )
    if not pop["ranking"]:
        return f"over {n} patients: no controller is clean for every patient{refused}"
    return (
        f"best over {n} patients ({pk}, tracking and smoothness, Pareto): "
        f"[bold]{escape(pop['ranking'][0])}[/]{refused}"
    )
