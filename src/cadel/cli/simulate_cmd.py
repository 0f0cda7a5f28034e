"""``cadel simulate``: the main job: design, simulate the therapy cycle, report."""

from __future__ import annotations

from pathlib import Path

import click
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.markup import escape
from rich.table import Table

from cadel.cli.common import console, load, out_option, scenario_options
from cadel.io import atomic_directory


def metrics_table(rows: list[dict], title: str) -> Table:
    """The terminal table of the key metrics of every controller."""
    from cadel.report.html import fmt

    cols = (
        ("stable", "stable", ""),
        ("peak_error_motor_rad", "peak err\nmotor", "mrad", 1e3),
        ("peak_error_elbow_deg", "peak err\nelbow", "deg", 1.0),
        ("rms_error_elbow_deg", "RMS err\nelbow", "deg", 1.0),
        ("max_reversal_overshoot_elbow_deg", "overshoot\nreversal", "deg", 1.0),
        ("peak_voltage_v", "peak u", "V", 1.0),
        ("saturated_fraction", "saturated", "%", 100.0),
        ("min_tension_n", "min\ntension", "N", 1.0),
    )
    table = Table(title=title)
    table.add_column("controller")
    for c in cols:
        table.add_column(escape(f"{c[1]}\n[{c[2]}]") if c[2] else c[1], justify="right")
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c[0])
            if isinstance(v, float) and len(c) > 3:
                v = v * c[3]
            cells.append(fmt(v) if not isinstance(v, bool) else ("yes" if v else "[bold red]UNSTABLE[/]"))
        table.add_row(r["controller"], *cells)
    return table


@click.command()
@scenario_options
@click.option("--controllers", "names", default=None, metavar="NAME[,NAME...]",
              help="Only these controllers of the scenario (comma-separated names).")
@out_option("cadel-out/simulate")
def simulate(scenario: Path | None, overrides: tuple[str, ...], names: str | None, out_dir: Path) -> None:
    """Design SCENARIO's controllers, simulate the therapy cycle on the nonlinear device, report.

    Prints the metrics table (errors in the motor and the elbow frames) and writes to
    the output folder, atomically: runs/NAME.csv and runs/NAME.mat (time series),
    metrics.csv, metrics.json, figures/*.png and report.html (self-contained).

    \b
    Example:
      cadel simulate
      cadel simulate --controllers pid-thesis,pid-spec+ff --set patient.forearm_mass_kg=1.8 --out study
    """
    from cadel.report.simulation import metrics_rows, write_report
    from cadel.sim.study import run_scenario

    sc = load(scenario, overrides)
    chosen = [n.strip() for n in names.split(",") if n.strip()] if names else None
    with Progress(
        TextColumn("[progress.description]{task.description}"), BarColumn(), TimeElapsedColumn(),
        console=console, transient=True,
    ) as prog:
        n_total = len(chosen) if chosen else len(sc.controllers)
        task = prog.add_task("designing", total=n_total + 1)

        def tick(name: str) -> None:
            prog.update(task, advance=1, description=f"simulating {name}")

        traj, outcomes = run_scenario(sc, chosen, progress=tick)
        prog.update(task, description="writing the report")
        atomic_directory(out_dir, lambda tmp: write_report(tmp, sc, traj, outcomes))
        prog.update(task, advance=1)
    rows = metrics_rows(outcomes)
    console.print(metrics_table(rows, f"simulated {traj.duration_s:g} s cycle of {sc.source}"))
    from cadel.report.html import ranking

    best = ranking(rows)
    if best:
        console.print(f"best (peak elbow error): [bold]{best[0]['controller']}[/]")
    console.print(f"report written to {out_dir}/report.html")
