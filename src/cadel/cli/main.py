"""Entry point of the ``cadel`` command.

Each command group lives in its own module and is registered here.  Library errors
(:class:`cadel.errors.CadelError`) become one-line messages with exit status 2; a
``--debug`` flag shows the traceback instead.

Start-up is kept light: a command's module is imported only when that command (or the
help listing every command) needs it, and the command modules import the library
(numpy, numba, python-control, matplotlib ...) inside their functions, so
``cadel --version`` loads click and nothing of the library.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator, MutableMapping
from importlib import import_module

import click

from cadel._version import __version__
from cadel.errors import CadelError

#: (module, attribute) of every command registered on the ``cadel`` group.
_COMMANDS: dict[str, tuple[str, str]] = {
    "config": ("cadel.cli.config_cmd", "config"),
    "plan": ("cadel.cli.plan_cmd", "plan"),
    "design": ("cadel.cli.design_cmd", "design"),
    "simulate": ("cadel.cli.simulate_cmd", "simulate"),
    "study": ("cadel.cli.study_cmd", "study"),
    "emulate": ("cadel.cli.emulate_cmd", "emulate"),
    "calibrate": ("cadel.cli.calibrate_cmd", "calibrate"),
    "servo": ("cadel.cli.servo_cmd", "servo"),
    "run": ("cadel.cli.run_cmd", "run"),
    "log": ("cadel.cli.log_cmd", "log"),
    "report": ("cadel.cli.report_cmd", "report"),
    "identify": ("cadel.cli.identify_cmd", "identify"),
    "sensors": ("cadel.cli.sensors_cmd", "sensors"),
    "view": ("cadel.cli.view_cmd", "view"),
}


class _LazyCommands(MutableMapping[str, click.Command]):
    """The ``commands`` of the ``cadel`` group: each imported from its module on first use.

    Listing the names (``cadel --help`` sorts them, the parser looks one up) imports
    nothing; reading a command imports its module once.  A module that does not exist
    yet (a command group not built) leaves its name out.
    """

    def __init__(self, table: dict[str, tuple[str, str]]) -> None:
        self._table = dict(table)
        self._loaded: dict[str, click.Command] = {}

    def _load(self, name: str) -> click.Command | None:
        if name in self._loaded:
            return self._loaded[name]
        module, attr = self._table[name]
        try:
            cmd = getattr(import_module(module), attr)
        except ModuleNotFoundError as err:
            if err.name != module:
                raise
            del self._table[name]
            return None
        self._loaded[name] = cmd
        return cmd

    def __getitem__(self, name: str) -> click.Command:
        if name not in self._table and name not in self._loaded:
            raise KeyError(name)
        cmd = self._load(name)
        if cmd is None:
            raise KeyError(name)
        return cmd

    def __setitem__(self, name: str, cmd: click.Command) -> None:
        self._table.pop(name, None)
        self._loaded[name] = cmd

    def __delitem__(self, name: str) -> None:
        if name not in self._table and name not in self._loaded:
            raise KeyError(name)
        self._table.pop(name, None)
        self._loaded.pop(name, None)

    def __iter__(self) -> Iterator[str]:
        return iter(dict.fromkeys([*self._table, *self._loaded]))

    def __len__(self) -> int:
        return len(set(self._table) | set(self._loaded))

    def __contains__(self, name: object) -> bool:
        return name in self._table or name in self._loaded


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


cli.commands = _LazyCommands(_COMMANDS)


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
