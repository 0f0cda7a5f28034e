"""``cadel view LOG``: the page of a session log, finished, still being written, or cut off.

:class:`LogFollower` reads the log from its first line on, line by line, as a tail
would: each complete line goes to a :class:`~cadel.view.feed.ViewFeed` (a row, or an
event), a line not yet ended by its newline waits for the rest (the writer may be in the
middle of it), and once the end of the file is reached the follower polls for more
until the log's ``end`` event arrives.  So one code shows a finished log, one still
being written (the page follows it) and one cut off by a crash (it shows all its
complete lines, and says that the ``end`` never came and the file stopped growing).
Lines that are not JSON, rows of the wrong width and values that are neither rows nor
events are skipped and counted, as :func:`cadel.hardware.log.read_log` does.

:class:`ReplayView` serves it: the same page as the live view, with a time slider and
no buttons (one read-only token; the action endpoints answer 403).
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Any

from cadel.errors import ConfigError
from cadel.view.feed import PAGE_RATE_HZ, RING_ROWS, ViewFeed
from cadel.view.server import ViewServer
from cadel.view.signals import ViewContext

__all__ = ["LogFollower", "ReplayView", "read_header", "replay_feed"]

#: Page rows a replay keeps at most (the page rate is lowered for a longer log).
REPLAY_ROWS = 200_000
#: How often the follower looks for new lines at the end of the file [s].
POLL_S = 0.2
#: No growth for this long and no ``end``: the page says the session may have crashed [s].
STALE_S = 5.0
#: Lines read before the feed is drained (its inbox is bounded).
BATCH_LINES = 1000


def read_header(path: str | Path) -> dict[str, Any]:
    """The header (first line) of a session log.

    Raises
    ------
    ConfigError
        One sentence: the file is missing, a folder, empty, or its first line is not a
        cadel session log's header.
    """
    p = Path(path)
    where = f"session log {str(p)!r}"
    if not p.exists():
        raise ConfigError(f"{where} does not exist")
    if p.is_dir():
        raise ConfigError(f"{where} is a folder, not a file")
    try:
        with p.open("rb") as fh:
            first = fh.readline()
    except OSError as err:
        raise ConfigError(f"{where} cannot be read: {err.strerror}") from err
    if not first:
        raise ConfigError(f"{where} is empty")
    if not first.endswith(b"\n"):
        raise ConfigError(f"{where}: its header line is cut off (nothing of it can be shown)")
    try:
        head = json.loads(first)
    except ValueError as err:
        raise ConfigError(f"{where}: its first line is not JSON, so not a cadel log") from err
    if not isinstance(head, dict) or not isinstance(head.get("columns"), list):
        raise ConfigError(f"{where}: its first line is not a cadel session log's header")
    return head


class LogFollower:
    """Reads a log into a feed, and follows it while it grows (a thread).

    Parameters
    ----------
    path : str or Path
    feed : ViewFeed
    width : int
        The rows' width (the header's columns).
    offset : int
        Where the rows start (after the header line) [bytes].
    poll_s : float
        How often to look for more at the end of the file [s].
    """

    def __init__(
        self, path: str | Path, feed: ViewFeed, width: int, offset: int, poll_s: float = POLL_S
    ) -> None:
        self.path = Path(path)
        self.poll_s = float(poll_s)
        self.feed, self.width = feed, int(width)
        self._pos = int(offset)
        self._partial = b""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.rows = 0
        self.events = 0
        self.bad_lines = 0
        self.complete = False
        self._last_growth = time.monotonic()
        self._size = -1
        self._fd: int | None = None

    def start(self) -> LogFollower:
        self._thread = threading.Thread(target=self._run, name="cadel-view-follow", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.close()

    def close(self) -> None:
        """Close the file (a later read opens it again)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def state(self) -> str:
        """``complete``, ``growing`` or ``stale`` (no ``end`` and no growth for STALE_S)."""
        if self.complete:
            return "complete"
        if time.monotonic() - self._last_growth > STALE_S:
            return "stale"
        return "growing"

    def note(self) -> str:
        """One sentence on the log for the page."""
        s = self.state()
        what = f"{self.rows} rows, {self.events} events"
        if self.bad_lines:
            what += f", {self.bad_lines} damaged lines skipped"
        if s == "complete":
            return f"the log is complete ({what})"
        if s == "growing":
            return f"the log is being written; the page follows it ({what})"
        cut = " and its last line is cut off" if self._partial else ""
        return (
            f"the log ends without its end event and has not grown for {STALE_S:g} s{cut}: "
            f"the session was cut off (a crash, a kill or a power loss), or is paused ({what})"
        )

    def read_available(self) -> int:
        """Read what the file holds beyond the last read; the complete lines taken."""
        try:
            if self._fd is None:
                self._fd = _open_quietly(self.path)
            size = os.fstat(self._fd).st_size
        except OSError:
            return 0
        if size != self._size:
            self._size = size
            self._last_growth = time.monotonic()
        if size <= self._pos:
            return 0
        try:
            chunk = os.pread(self._fd, min(size - self._pos, 8 << 20), self._pos)
        except OSError:
            return 0
        self._pos += len(chunk)
        data = self._partial + chunk
        lines = data.split(b"\n")
        self._partial = lines.pop()  # b"" after a newline; else a line still being written
        n = 0
        for raw in lines:
            self._line(raw)
            n += 1
            if n % BATCH_LINES == 0:
                self.feed.pump()
        self.feed.pump()
        return n

    def _line(self, raw: bytes) -> None:
        if not raw.strip():
            return
        try:
            v = json.loads(raw)
        except ValueError:
            self.bad_lines += 1
            return
        if isinstance(v, list):
            if len(v) != self.width or not isinstance(v[self.feed.columns.index("phase")], str):
                self.bad_lines += 1
                return
            self.rows += 1
            self.feed("row", v)
        elif isinstance(v, dict) and isinstance(v.get("event"), str):
            self.events += 1
            if v["event"] == "end":
                self.complete = True
            self.feed("event", v)
        else:
            self.bad_lines += 1

    def _run(self) -> None:
        while not self._stop.is_set():
            n = self.read_available()
            self.feed.extra_status = {"log": self.note(), "log_state": self.state()}
            if self.complete:
                return
            if n == 0:
                self._stop.wait(self.poll_s)


def _open_quietly(path: Path) -> int:
    """The log open for reading, without updating its access time where allowed.

    A log being written has its modification time ahead of its access time at every row,
    so with ``relatime`` every read of it would update the access time, a write to the
    inode the session's writes update too; ``O_NOATIME`` spares it (no difference to the
    loop's timing was measurable on this machine, benchmarks/bench_view_jitter.py).  The
    descriptor stays open: no path lookup per read.
    """
    flags = os.O_RDONLY | getattr(os, "O_CLOEXEC", 0)
    noatime = getattr(os, "O_NOATIME", 0)
    if noatime:
        try:
            return os.open(path, flags | noatime)
        except PermissionError:  # O_NOATIME needs the file's owner
            pass
    return os.open(path, flags)


def replay_feed(path: str | Path, **feed_options: Any) -> tuple[ViewFeed, LogFollower]:
    """A feed holding what a log holds now, read in this thread (no server, no polling).

    ``feed_options`` go to :class:`~cadel.view.feed.ViewFeed` (``ring_rows``,
    ``page_rate_hz``).
    """
    head = read_header(path)
    ctx = ViewContext.from_header(head, str(path))
    opts = {"ring_rows": REPLAY_ROWS, **feed_options}
    feed = ViewFeed(ctx, **opts)
    with Path(path).open("rb") as fh:
        offset = len(fh.readline())
    follower = LogFollower(path, feed, len(ctx.columns), offset)
    while follower.read_available():
        pass
    follower.close()
    feed.extra_status = {"log": follower.note(), "log_state": follower.state()}
    return feed, follower


class ReplayView:
    """The page of a session log (``cadel view LOG``).

    Parameters
    ----------
    path : str or Path
    host : str
        127.0.0.1 (loopback) by default.
    port : int
        0: a free port.

    Raises
    ------
    ConfigError
        For a file that is not a session log (:func:`read_header`).
    """

    def __init__(self, path: str | Path, host: str = "127.0.0.1", port: int = 0) -> None:
        self.path = Path(path)
        head = read_header(self.path)
        self.context = ViewContext.from_header(head, str(self.path))
        if "phase" not in self.context.columns or "host_time_s" not in self.context.columns:
            raise ConfigError(
                f"session log {str(self.path)!r}: its columns lack phase or host_time_s, "
                "so the page cannot place its rows"
            )
        # the page's rate: 50 Hz unless the log would give more than REPLAY_ROWS rows
        size = self.path.stat().st_size
        per_row = 20.0 * max(1, len(self.context.columns))  # bytes, about (numbers as text)
        est_rows = size / per_row
        duration_s = est_rows * self.context.dt_s
        rate = min(PAGE_RATE_HZ, REPLAY_ROWS / max(duration_s, 1.0))
        self.feed = ViewFeed(
            self.context, ring_rows=max(RING_ROWS, REPLAY_ROWS), page_rate_hz=max(rate, 1.0)
        )
        with self.path.open("rb") as fh:
            offset = len(fh.readline())
        self.follower = LogFollower(self.path, self.feed, len(self.context.columns), offset)
        self.server = ViewServer(self.feed, None, host, port, replay=True)

    def start(self) -> ReplayView:
        self.follower.start()
        self.server.start()
        return self

    def stop(self) -> None:
        self.follower.stop()
        self.server.stop()
