"""``cadel view LOG``: the live view's page of a session log, with a time slider.

The library underneath: :class:`cadel.view.replay.ReplayView`.
"""

from __future__ import annotations

import math
import time

import click

from cadel.cli.common import console, err_console


@click.command("view")
@click.argument("log", type=str)
@click.option(
    "--host",
    default="127.0.0.1",
    show_default=True,
    help="Address the page listens on (loopback by default; another address: a warning).",
)
@click.option("--port", default=0, show_default=True, type=int, help="Port (0: a free one).")
@click.option(
    "--for-s",
    "for_s",
    default=None,
    type=float,
    help="Serve for this long, then exit [s] (default: until Ctrl-C).",
)
def view(log: str, host: str, port: int, for_s: float | None) -> None:
    """Open a session log in the live view's page, with a time slider.

    LOG is a log's path, or 'latest' for the newest *.jsonl of the sessions folder.

    The log may be finished, still being written (the page follows it as it grows) or
    cut off by a crash (the page shows every complete line and says that the log ends
    without its end event).  The page shows the reference and measured elbow angle, the
    tracking error with its limit, PWM, cable tension with the slack limit, the EMG
    envelope when sensors were on, each safety monitor's use of its limit, the phases
    and events; it has no buttons (a replay moves nothing).

    \b
    Example:
      cadel view latest
      cadel view cadel-out/sessions/session-20261217T101500.000000Z-pwm.jsonl --for-s 600
    """
    from cadel.errors import ConfigError

    try:
        from cadel.view.replay import ReplayView
    except ImportError as err:  # pragma: no cover - the view's extra not installed
        raise ConfigError(
            "cadel view needs the view's packages: pip install 'cadel[view]'"
        ) from err
    if not 0 <= port <= 65535:
        raise ConfigError(f"--port must be within 0..65535, got {port}")
    if for_s is not None and not (math.isfinite(for_s) and for_s > 0):
        raise ConfigError(f"--for-s must be > 0 s, got {for_s!r}")
    if host not in ("127.0.0.1", "localhost", "::1"):
        err_console.print(
            f"warning: the view listens on {host}: anyone who can reach it and has the URL's "
            "token can read the session's log"
        )
    from cadel.cli.log_cmd import resolve_logs

    path = resolve_logs([log])[0]
    rv = ReplayView(path, host=host, port=port)
    try:
        import uvicorn  # noqa: F401
    except ImportError as err:  # pragma: no cover
        raise ConfigError("cadel view needs uvicorn: pip install 'cadel[view]'") from err
    rv.start()
    console.print(f"view of {path}: {rv.server.url}", highlight=False, markup=False, soft_wrap=True)
    for note in rv.context.notes:
        err_console.print(f"note: {note}", markup=False, highlight=False, soft_wrap=True)
    try:
        t_end = math.inf if for_s is None else time.monotonic() + for_s
        while time.monotonic() < t_end:
            time.sleep(min(0.2, max(0.0, t_end - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        rv.stop()
        console.print(rv.follower.note(), highlight=False, markup=False, soft_wrap=True)
