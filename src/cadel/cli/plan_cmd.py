"""``cadel plan``: plan the therapy motion, check it, summarise it and draw it."""

from __future__ import annotations

from pathlib import Path

import click

from cadel.cli.common import console, load, out_option, scenario_options
from cadel.io import atomic_directory


@click.command()
@scenario_options
@out_option("cadel-out/plan")
def plan(scenario: Path | None, overrides: tuple[str, ...], out_dir: Path) -> None:
    """Plan the motion of SCENARIO, refuse it if unsafe, print its summary and write figures.

    The motion is refused, with the segment and value named, if it leaves the
    patient's range of motion, exceeds the speed or acceleration limit, or would
    slacken a cable.  Figures: elbow angle, motor angle, cable length, tension.

    \b
    Example:
      cadel plan --set trajectory.segments[0].duration_s=8 --out plan-out
    """
    from rich.table import Table

    from cadel.model import DeviceModel
    from cadel.trajectory import plan_trajectory
    from cadel.trajectory.summary import summarise

    sc = load(scenario, overrides)
    model = DeviceModel.from_scenario(sc)
    traj = plan_trajectory(sc, model)
    summary, ref = summarise(traj, model)
    table = Table(title=f"plan of {sc.source}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    table.add_column("unit")
    for row in summary.rows():
        table.add_row(*row)
    console.print(table)
    if not summary.feasible:
        console.print(
            f"[bold yellow]warning:[/] the motion needs {summary.peak_voltage_v:.2f} V, above the "
            f"{summary.supply_voltage_v:g} V supply: the motors cannot follow it; lengthen the segments"
        )

    from cadel.report.figures import plan_figures, save_figure

    def fill(tmp: Path) -> None:
        for name, fig in plan_figures(ref, model).items():
            save_figure(fig, tmp / f"{name}.png")

    atomic_directory(out_dir, fill)
    console.print(f"figures written to {out_dir}/")
