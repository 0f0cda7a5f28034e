"""Session logs: JSON lines that are valid at every moment, and their reader.

Layout of a log file (one JSON value per line):

1. a header object: ``{"format": "cadel-session-log", "version": 1, "columns": [...],
   "scenario": {...}, "settings": {...}, ...}``;
2. one JSON array per control period, in the order of ``columns`` (SI units in the
   column names; NaN as ``null``);
3. event objects ``{"event": NAME, ...}`` where they happen (``"safety-stop"``,
   ``"phase"``, ``"interrupt"``), and a final ``{"event": "end", "reason": ...,
   "summary": {...}}``.

:class:`LogWriter` buffers rows and writes them to the file every ``flush_s`` (0.1 s)
with a flush to the operating system, and calls ``fsync`` every ``fsync_s`` (0.5 s) from
a background thread, so the control loop never waits for the disk.  A killed process
loses nothing the OS has (every row older than 0.1 s); a power loss loses at most the
last ``fsync_s``.  :func:`read_log` accepts a torn last line.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cadel.errors import ConfigError

FORMAT = "cadel-session-log"
VERSION = 1


def log_columns(n_motors: int) -> tuple[str, ...]:
    """Column names of a session log's rows for ``n_motors`` motors (SI units in the names)."""
    cols = ["period", "t_ref_s", "host_time_s", "loop_period_s", "phase", "cycle", "ok"]
    for k in range(1, n_motors + 1):
        cols += [
            f"tick_ms_{k}",
            f"theta_rad_{k}",
            f"omega_rad_s_{k}",
            f"pwm_duty_{k}",
            f"load_{k}",
            f"voltage_v_{k}",
            f"temperature_c_{k}",
            f"hw_error_{k}",
            f"command_{k}",
        ]
    cols += [
        "theta_ref_rad",
        "dtheta_ref_rad_s",
        "alpha_ref_rad",
        "alpha_rad",
        "load_torque_ref_nm",
    ]
    return tuple(cols)


def _clean(v: Any) -> Any:
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.bool_,)):
        return bool(v)
    return v


class LogWriter:
    """Append-only JSON-lines writer, flushed in small blocks (see the module docstring).

    Parameters
    ----------
    path : str or Path
        The log file (created; its folder too).
    header : dict
        Written as the first line; must hold ``columns``.
    flush_s, fsync_s : float
        Flush and fsync intervals [s].
    """

    def __init__(
        self, path: str | Path, header: dict[str, Any], flush_s: float = 0.1, fsync_s: float = 0.5
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._fh = open(self.path, "x", encoding="utf-8")  # noqa: SIM115 - closed in close()
        except OSError as err:
            raise ConfigError(
                f"session log {str(self.path)!r} cannot be created: {err.strerror}"
            ) from err
        self.columns = tuple(header["columns"])
        self._buf: list[str] = []
        self._flush_s, self._fsync_s = flush_s, fsync_s
        self._last_flush = time.monotonic()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.rows_written = 0
        self._write_line({"format": FORMAT, "version": VERSION, **header})
        self.flush(sync=True)
        self._syncer = threading.Thread(target=self._sync_loop, name="cadel-log-fsync", daemon=True)
        self._syncer.start()

    def _write_line(self, obj: Any) -> None:
        self._buf.append(json.dumps(obj, allow_nan=False, separators=(",", ":")))

    def row(self, values: list[Any]) -> None:
        """Add one period's row (in the order of ``columns``)."""
        if len(values) != len(self.columns):
            raise ConfigError(f"log row must have {len(self.columns)} values, got {len(values)}")
        self._write_line([_clean(v) for v in values])
        self.rows_written += 1
        if time.monotonic() - self._last_flush >= self._flush_s:
            self.flush()

    def event(self, name: str, **data: Any) -> None:
        """Add an event object and flush it at once (events are rare and important)."""
        self._write_line({"event": name, **{k: _clean(v) for k, v in data.items()}})
        self.flush()

    def flush(self, sync: bool = False) -> None:
        """Write the buffered lines and flush them to the OS (and fsync with ``sync``)."""
        if self._fh.closed:
            return
        if self._buf:
            text = "\n".join(self._buf) + "\n"
            self._buf.clear()
            with self._lock:
                self._fh.write(text)
                self._fh.flush()
        self._last_flush = time.monotonic()
        if sync:
            with self._lock:
                os.fsync(self._fh.fileno())

    def _sync_loop(self) -> None:
        while not self._stop.wait(self._fsync_s):
            with self._lock:
                if self._fh.closed:
                    return
                fd = self._fh.fileno()
            try:
                os.fsync(fd)
            except OSError:
                return

    def close(self) -> None:
        """Flush, fsync and close (idempotent)."""
        if self._fh.closed:
            return
        self._stop.set()
        self.flush(sync=True)
        self._syncer.join(timeout=2.0)
        with self._lock:
            self._fh.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class SessionLog:
    """A log read back.

    Attributes
    ----------
    header : dict
        The first line (scenario, settings, columns ...).
    columns : dict of str to ndarray
        Every column over the rows (numbers as float, NaN for null; ``phase`` as str).
    events : list of dict
        The event objects in order.
    complete : bool
        True if the log ends with its ``"end"`` event (False after a crash or a kill).
    torn_line : bool
        True if the last line was cut off (and skipped).
    """

    path: Path
    header: dict[str, Any]
    columns: dict[str, NDArray[Any]]
    events: list[dict[str, Any]] = field(default_factory=list)
    complete: bool = False
    torn_line: bool = False

    @property
    def n_rows(self) -> int:
        return int(len(self.columns["period"])) if "period" in self.columns else 0

    @property
    def end(self) -> dict[str, Any] | None:
        """The final ``"end"`` event, or None."""
        ends = [e for e in self.events if e.get("event") == "end"]
        return ends[-1] if ends else None

    @property
    def stop_reason(self) -> str:
        """Why the session ended (or that the log is incomplete)."""
        e = self.end
        if e is None:
            return "log incomplete: the session process ended without closing it (crash, kill or power loss)"
        return str(e.get("reason", ""))

    def events_named(self, name: str) -> list[dict[str, Any]]:
        return [e for e in self.events if e.get("event") == name]


def read_log(path: str | Path) -> SessionLog:
    """Read a session log; a torn last line (a crash mid-write) is skipped.

    Raises
    ------
    ConfigError
        If the file is missing, is not a cadel session log, or is corrupt before its last line.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise ConfigError(f"session log {str(p)!r} does not exist") from err
    except OSError as err:
        raise ConfigError(f"session log {str(p)!r} cannot be read: {err.strerror}") from err
    lines = [ln for ln in text.split("\n") if ln.strip()]
    torn = False
    header: dict[str, Any] | None = None
    rows: list[list[Any]] = []
    events: list[dict[str, Any]] = []
    for i, line in enumerate(lines):
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as err:
            if i == len(lines) - 1:
                torn = True
                break
            raise ConfigError(
                f"session log {str(p)!r} is corrupt at line {i + 1}: {err.msg}"
            ) from err
        if header is None:
            if not (isinstance(obj, dict) and obj.get("format") == FORMAT):
                raise ConfigError(f"{str(p)!r} is not a cadel session log (no {FORMAT!r} header)")
            header = obj
        elif isinstance(obj, list):
            rows.append(obj)
        else:
            events.append(obj)
    if header is None:
        raise ConfigError(f"session log {str(p)!r} is empty")
    names = header["columns"]
    width = len(names)
    rows = [r for r in rows if len(r) == width]
    cols: dict[str, NDArray[Any]] = {}
    for j, name in enumerate(names):
        vals = [r[j] for r in rows]
        if name == "phase":
            cols[name] = np.array([str(v) for v in vals], dtype=object)
        else:
            cols[name] = np.array([math.nan if v is None else float(v) for v in vals], dtype=float)
    complete = any(e.get("event") == "end" for e in events)
    return SessionLog(p, header, cols, events, complete, torn)
