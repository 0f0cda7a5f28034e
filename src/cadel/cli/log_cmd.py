"""``cadel log``: inspect session logs."""

from __future__ import annotations

from pathlib import Path

import click
from rich.table import Table

from cadel.cli.common import console, err_console, scenario_options


@click.group("log")
def log() -> None:
    """Inspect the logs written by ``cadel run``.

    \b
    Example:
      cadel log show cadel-out/sessions/session-20260101T120000.000000Z-pwm.jsonl
    """


def print_warnings(warnings: list[str]) -> None:
    """Print each warning as one ``warning: ...`` line on stderr."""
    for w in warnings:
        err_console.print(f"warning: {w}", markup=False, highlight=False, soft_wrap=True)


@log.command("show")
@click.argument("log_file", type=click.Path(dir_okay=False, path_type=Path))
@scenario_options
def show(log_file: Path, scenario: Path | None, overrides: tuple[str, ...]) -> None:
    """Print the summary of a session LOG and its metrics (the simulation's metrics, both frames).

    The metrics use the scenario logged in LOG's header (what ran on the device).  A
    SCENARIO given (with its --set overrides; --set alone applies to the built-in
    default) is compared with the logged one: a warning names the keys that differ.  It
    is used instead only when this version of cadel cannot read the logged scenario.
    Rows the log holds in a wrong shape are counted in a warning.

    \b
    Example:
      cadel log show cadel-out/sessions/session-20260101T120000.000000Z-pwm.jsonl
      cadel log show cadel-out/sessions/session-20260101T120000.000000Z-pwm.jsonl my-patient.toml
    """
    from cadel.cli.common import load
    from cadel.hardware.log import read_log
    from cadel.report.html import fmt
    from cadel.report.session import (
        read_warnings,
        resolve_scenario,
        session_metrics,
        simulation_scenario,
        summary_lines,
    )
    from cadel.sim.metrics import METRICS

    lg = read_log(log_file)
    given = load(scenario, overrides) if scenario is not None or overrides else None
    sc, warnings = resolve_scenario(lg, given, uses="the metrics use")
    for line in summary_lines(lg):
        console.print(line, highlight=False, markup=False)
    print_warnings(read_warnings(lg))
    if sc is None:
        hint = "no metrics (give the scenario the session ran with: cadel log show LOG SCENARIO)"
        print_warnings([f"{w}; {hint}" for w in warnings])
        return
    print_warnings(warnings)
    try:
        metrics = session_metrics(lg, simulation_scenario(lg, sc))
    except Exception as err:  # noqa: BLE001 - a summary must show even without cycle rows
        console.print(f"no metrics: {err}", highlight=False, markup=False)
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
