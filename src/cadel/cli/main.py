"""Entry point of the ``cadel`` command.

Each command group lives in its own module and is registered here.  Library errors
(:class:`cadel.errors.CadelError`) become one-line messages with exit status 2; a
``--debug`` flag shows the traceback instead.
"""

from __future__ import annotations

import sys
from importlib import import_module

import click

from cadel import __version__
from cadel.errors import CadelError

#: (module, attribute) of every command registered on the ``cadel`` group.
_COMMANDS: tuple[tuple[str, str], ...] = (
    ("cadel.cli.config_cmd", "config"),
    ("cadel.cli.plan_cmd", "plan"),
    ("cadel.cli.design_cmd", "design"),
    ("cadel.cli.simulate_cmd", "simulate"),
    ("cadel.cli.emulate_cmd", "emulate"),
    ("cadel.cli.calibrate_cmd", "calibrate"),
    ("cadel.cli.run_cmd", "run"),
    ("cadel.cli.log_cmd", "log"),
    ("cadel.cli.report_cmd", "report"),
)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="cadel")
@click.option("--debug", is_flag=True, help="Show full tracebacks instead of one-line errors.")
@click.pass_context
def cli(ctx: click.Context, debug: bool) -> None:
    """cadel: control of a two-cable elbow-rehabilitation device.

    \b
    Example:
      cadel config show --set patient.forearm_mass_kg=1.8
      cadel plan
      cadel simulate --out cadel-out
    """
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug


for _module, _attr in _COMMANDS:
    try:
        cli.add_command(getattr(import_module(_module), _attr))
    except ModuleNotFoundError as _err:  # a command group not built yet
        if _err.name != _module:
            raise


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; return the exit status (0 ok, 2 a cadel error, 130 interrupted)."""
    args = sys.argv[1:] if argv is None else argv
    debug = "--debug" in args
    try:
        cli.main(args=args, prog_name="cadel", standalone_mode=False)
    except CadelError as err:
        if debug:
            raise
        click.echo(f"error: {err}", err=True)
        return int(getattr(err, "exit_code", 2))
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        return 130
    except click.ClickException as err:
        err.show()
        return err.exit_code
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
