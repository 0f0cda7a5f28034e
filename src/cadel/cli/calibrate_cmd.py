"""``cadel calibrate``: record the servos' encoder ticks at a known elbow angle (homing)."""

from __future__ import annotations

import math
from pathlib import Path

import click

from cadel.cli.common import console, err_console, load, scenario_options


@click.command("calibrate")
@scenario_options
@click.option("--port", default=None, help="Serial port of the servos (default: session.port).")
@click.option("--baud", default=None, type=int, help="Baud rate (default: session.baud).")
@click.option(
    "--elbow-deg",
    "elbow_deg",
    default=None,
    type=float,
    help="The elbow angle the forearm is at now, measured [deg] (default: the device's "
    "zero pose, device.cable.zero_elbow_angle_deg).",
)
@click.option(
    "--out",
    "out_path",
    default=None,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Calibration file (default: session.calibration_file).",
)
@click.option("--yes", is_flag=True, help="Do not ask to confirm the pose (scripts).")
@click.option(
    "--force",
    is_flag=True,
    help="Accept a reading that differs from the last calibration at the same pose.",
)
def calibrate(
    scenario: Path | None,
    overrides: tuple[str, ...],
    port: str | None,
    baud: int | None,
    elbow_deg: float | None,
    out_path: Path | None,
    yes: bool,
    force: bool,
) -> None:
    """Home the device: record where the servos are with the forearm at a known elbow angle.

    The XL430 knows its shaft only within one turn after power-up (and re-bases its
    turn count at every torque change), while the cables wind about five turns over
    the range of motion, so a session needs this calibration to know the elbow angle.
    Put the forearm at a measured elbow angle (e.g. with a goniometer), keep it still,
    then run this command; the torque stays off.  Run it again after the servos lost
    power, after using another program (DYNAMIXEL Wizard) on them, or once a day.

    \b
    Example:
      cadel calibrate my-patient.toml --port /dev/ttyUSB0 --elbow-deg 0
      cadel run my-patient.toml --port /dev/ttyUSB0
    """
    from cadel.errors import ConfigError
    from cadel.hardware.bus import DynamixelBus
    from cadel.hardware.calibration import Calibration, CalibrationError, calibrate_bus
    from cadel.session import prepare_session, session_scenario

    sc = session_scenario(load(scenario, overrides), port=port, baud=baud)
    ses = sc.session
    if not ses.port:
        raise ConfigError(
            "cadel calibrate needs the servos' port (--port or session.port); cadel's built-in "
            "emulator of 'cadel run' calibrates itself"
        )
    plan = prepare_session(sc)
    model = plan.model
    alpha = model.geometry.zero_elbow_angle_rad if elbow_deg is None else math.radians(elbow_deg)
    path = out_path or Path(ses.calibration_file)
    previous = None
    if path.exists():
        try:
            previous = Calibration.load(path)
        except CalibrationError as err:
            err_console.print(f"[yellow]warning:[/] the old calibration is ignored: {err}")
    if not yes:
        click.confirm(
            f"Is the forearm at {math.degrees(alpha):.1f} deg (0 = horizontal, upper arm vertical) "
            "and still?",
            abort=True,
        )
    bus = DynamixelBus(ses.port, ses.baud, latency_timer_ms=ses.latency_timer_ms)
    bus.open(plan.setup)
    try:
        cal = calibrate_bus(bus, sc, model, alpha, path=path, previous=previous, force=force)
    finally:
        bus.close()
    console.print(
        f"calibrated at elbow {math.degrees(alpha):.1f} deg: "
        + ", ".join(f"servo {s.id} zero {s.zero_ticks} ticks" for s in cal.servos)
    )
    console.print(f"calibration written to {path}")
