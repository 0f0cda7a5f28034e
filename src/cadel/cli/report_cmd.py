"""``cadel report``: the HTML report of a session log with the simulated run overlaid."""

from __future__ import annotations

from pathlib import Path

import click

from cadel.cli.common import console
from cadel.io import atomic_directory


@click.command("report")
@click.argument("log_file", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Folder of the report (default: next to the log, LOG without .jsonl + '-report').",
)
@click.option("--no-simulation", is_flag=True, help="Do not simulate the scenario for the overlay.")
def report(log_file: Path, out_dir: Path | None, no_simulation: bool) -> None:
    """Write the self-contained HTML report of a session LOG (as ``cadel simulate`` does).

    The simulated run of the same scenario (same controller, rate and cycles) is
    overlaid and its metrics shown beside the measured ones.

    \b
    Example:
      cadel report cadel-out/sessions/session-20260101T120000.000000Z-pwm.jsonl --out session-report
    """
    from cadel.hardware.log import read_log
    from cadel.report.session import write_session_report

    lg = read_log(log_file)
    out = out_dir or log_file.with_name(log_file.stem + "-report")
    atomic_directory(out, lambda tmp: write_session_report(tmp, lg, simulate=not no_simulation))
    console.print(f"report written to {out}/report.html")
