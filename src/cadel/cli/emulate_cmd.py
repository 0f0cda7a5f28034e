"""``cadel emulate``: run emulated XL430-W250-T servos on a pseudo-terminal."""

from __future__ import annotations

import click

from cadel.errors import ConfigError

#: Printed on stderr before the physics is built (and so before the port line).
PREPARING = (
    "cadel emulate: preparing the servo physics (the first run after an install compiles "
    "its kernels: up to a minute) ..."
)


def _parse_ids(text: str) -> list[int]:
    try:
        ids = [int(t) for t in text.split(",") if t.strip()]
    except ValueError as err:
        raise ConfigError(
            f"--ids must be a comma-separated list of integers, got {text!r}"
        ) from err
    if not ids:
        raise ConfigError(f"--ids must name at least one servo, got {text!r}")
    return ids


@click.command("emulate")
@click.option("--ids", default="1,2", show_default=True, help="Comma-separated servo IDs.")
@click.option(
    "--baud",
    default=1_000_000,
    show_default=True,
    type=int,
    help="Baud rate the servos start at (an XL430 rate; set the same in the host).",
)
@click.option(
    "--wire-timing",
    is_flag=True,
    help="Add wire time (10 bits/byte) and Return Delay Time to every answer.",
)
@click.option(
    "--coupled", is_flag=True, help="Couple the servos through the forearm of the default scenario."
)
def emulate(ids: str, baud: int, wire_timing: bool, coupled: bool) -> None:
    """Emulate XL430-W250-T servos on a pty; print the port path and run until Ctrl-C.

    \b
    Example:
      cadel emulate --ids 1,2 --baud 1000000 --wire-timing
      # then, in Python: PortHandler('/dev/pts/N').openPort()
    """
    id_list = _parse_ids(ids)
    # the port line waits for the servo physics, whose compiled kernels are built on the
    # first run after an install (up to a minute on a loaded machine): say so at once
    click.echo(PREPARING, err=True)
    from cadel.hardware.emulator import Emulator, serve

    emu = Emulator(id_list, baud=baud, wire_timing=wire_timing, coupled=coupled)

    def announce(port: str) -> None:
        click.echo(port)
        click.echo(f"emulating XL430-W250-T ids {emu.ids} at {baud} baud; Ctrl-C to stop", err=True)

    # Ctrl-C and SIGTERM are a normal stop from the moment the port exists (a client may
    # stop us as soon as it has read the port), even when started with SIGINT ignored
    serve(emu, announce=announce)
