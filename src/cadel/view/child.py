"""The live view's own process: ``python -m cadel.view.child`` (started by :class:`LiveView`).

A fresh interpreter, started as a module (never a re-run of the caller's script, as
``multiprocessing``'s *spawn* would do to an unguarded ``__main__``: a user's script that
drives the motors at its top level must not run twice).  It reads its configuration as
the first line of its standard input (JSON: the plan's header, the address, the tokens,
the shared block's file), serves the page, and follows the session log once told its path.

Its standard input carries the parent's commands, one JSON object a line: ``{"log":
PATH}`` (follow this log) and ``{"quit": true}``; at the end of its input (the parent
ended) it stops.  Its standard output carries one JSON object a line: ``{"port": N}`` once
it listens, ``{"error": "..."}`` if it cannot, and ``{"refused": {"action", "reason"}}``
for each refused request.  The buttons go through the shared block
(:mod:`cadel.view.live`), not through the pipes.
"""

from __future__ import annotations

import contextlib
import json
import mmap
import os
import sys
import threading
from typing import Any

#: The child's niceness added to the session's, where the idle class is not available.
CHILD_NICE = 19
#: How often the child follows the log [s]: each read costs about 0.5 ms of fixed work
#: (numpy on a few rows); so, with no page open, the view's process takes about 3 % of a
#: core at 100 Hz and 7 % at 500 Hz (measured on the lock-step emulator at real time).
FOLLOW_POLL_S = 0.1


def main() -> int:
    """The child's life: configure, serve, follow, stop at the end of its input."""
    lower_priority()
    out_lock = threading.Lock()

    def say(obj: dict[str, Any]) -> None:
        with out_lock, contextlib.suppress(OSError, ValueError):
            sys.stdout.write(json.dumps(obj) + "\n")
            sys.stdout.flush()

    try:
        cfg = json.loads(sys.stdin.readline())
        from cadel.view.feed import ViewFeed
        from cadel.view.live import SharedBlock
        from cadel.view.replay import LogFollower, read_header
        from cadel.view.server import ViewControl, ViewServer
        from cadel.view.signals import ViewContext

        fh = open(cfg["block"], "r+b")  # noqa: SIM115 - kept open for the process's life
        block = SharedBlock(mmap.mmap(fh.fileno(), SharedBlock.SIZE))

        def refused(action: str, reason: str) -> None:
            say({"refused": {"action": action, "reason": reason}})

        ctx = ViewContext.from_header(cfg["header"])
        _warm_up(ctx)
        feed = ViewFeed(ctx)
        control = ViewControl(
            stop=lambda: block.press(torque=False),
            torque_off=lambda: block.press(torque=True),
            token=cfg["token"],
            view_token=cfg["view_token"],
            on_refused=refused,
        )
        server = ViewServer(feed, control, cfg["host"], int(cfg["port"])).start()
    except Exception as err:  # noqa: BLE001 - told to the parent in one line
        say({"error": f"{type(err).__name__}: {err}"})
        return 1
    say({"port": server.port})
    follower = None
    try:
        for line in sys.stdin:
            cmd = json.loads(line)
            if cmd.get("quit"):
                break
            path = cmd.get("log")
            if path and follower is None:
                head = read_header(path)
                if head.get("sensors"):  # the streams' channels: the page's EMG fields
                    feed.set_context(ViewContext.from_header(head, path))
                with open(path, "rb") as lf:
                    offset = len(lf.readline())
                follower = LogFollower(
                    path, feed, len(feed.columns), offset, poll_s=FOLLOW_POLL_S
                ).start()
    except (OSError, ValueError) as err:
        say({"error": f"{type(err).__name__}: {err}"})
    finally:
        if follower is not None:
            follower.stop()
        server.stop()
    return 0


def lower_priority() -> str:
    """Run this process in the scheduler's idle class (Linux ``SCHED_IDLE``): it runs on
    what the session and the emulator leave of the cores and never preempts them when it
    wakes (a nice level does: a woken task that has slept is placed ahead, and the
    view's bursts of work then delayed 1 % of a 500 Hz loop's periods by milliseconds,
    measured with benchmarks/bench_view_jitter.py).  Lowering one's own priority needs no
    privilege.  Elsewhere: the lowest nice level.  Returns what was done."""
    idle = getattr(os, "SCHED_IDLE", None)
    if idle is not None:
        try:
            os.sched_setscheduler(0, idle, os.sched_param(0))
            return "SCHED_IDLE"
        except OSError:
            pass
    with contextlib.suppress(OSError):
        os.nice(CHILD_NICE)
        return f"nice +{CHILD_NICE}"
    return "unchanged"


def _warm_up(ctx: Any) -> None:
    """Derive one made-up row, so that the first real one is not slowed by loading the
    model's compiled kernels (the page then has the session's first rows at once)."""
    from cadel.view.signals import RowDeriver

    row: list[Any] = [0.0] * len(ctx.columns)
    if "phase" in ctx.columns:
        row[ctx.columns.index("phase")] = "settle"
    with contextlib.suppress(Exception):
        RowDeriver(ctx).rows([row, row], 1, 0)


if __name__ == "__main__":
    sys.exit(main())
