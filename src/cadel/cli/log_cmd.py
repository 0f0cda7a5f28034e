"""``cadel log``: inspect session logs."""

from __future__ import annotations

from pathlib import Path

import click
from rich.table import Table

from cadel.cli.common import console


@click.group("log")
def log() -> None:
    """Inspect the logs written by ``cadel run``.

    \b
    Example:
      cadel log show cadel-out/sessions/session-20260101T120000.000000Z-pwm.jsonl
    """


@log.command("show")
@click.argument("log_file", type=click.Path(dir_okay=False, path_type=Path))
def show(log_file: Path) -> None:
    """Print the summary of a session LOG and its metrics (the simulation's metrics, both frames).

    \b
    Example:
      cadel log show cadel-out/sessions/session-20260101T120000.000000Z-pwm.jsonl
    """
    from cadel.hardware.log import read_log
    from cadel.report.html import fmt
    from cadel.report.session import session_metrics, summary_lines
    from cadel.sim.metrics import METRICS

    lg = read_log(log_file)
    for line in summary_lines(lg):
        console.print(line, highlight=False, markup=False)
    try:
        metrics = session_metrics(lg)
    except Exception as err:  # noqa: BLE001 - a summary must show even without cycle rows
        console.print(f"no metrics: {err}")
        return
    table = Table(title="metrics of the cycle rows")
    table.add_column("metric", justify="left")
    table.add_column("frame")
    table.add_column("value", justify="right")
    table.add_column("unit")
    for m in METRICS:
        v = metrics.get(m.key)
        if isinstance(v, float) and v != v:
            continue
        table.add_row(m.label, m.frame, fmt(v), m.unit)
    console.print(table)
