"""``cadel run --view``: the live view of one session, in a process of its own.

The view (its web server, the page's signals, the websockets) runs in a child process,
``python -m cadel.view.child`` (:mod:`cadel.view.child`: a fresh interpreter with its
own interpreter lock, at a lower scheduling priority), so nothing of it competes with
the control loop's thread for the session's interpreter lock.  The child follows the
session log as ``cadel view LOG`` follows a log (:class:`~cadel.view.replay.LogFollower`;
:class:`~cadel.hardware.log.LogWriter` hands every row to the OS at once), so the
session's process does not even serialise anything for it.

What crosses between the processes, all of it bounded and none of it blocking the loop:

* to the child, once: the plan's header (columns, period, scenario) and the tokens on
  its standard input, and the log's path when the runner opens it (:meth:`LiveView.bind`);
* the buttons: bytes of a small shared block (:class:`SharedBlock`, a memory-mapped
  file) the loop reads with its stop request each period, a memory load (no lock, no
  system call);
* the period the loop is in, stored into the block by the log listener at each row, so
  that the child stamps a click with the period it arrived in;
* refusals (a request without the token, from a foreign Origin): lines on the child's
  standard output, taken by a reader thread of the parent (blocked in ``read``, so it
  holds no lock), and written to the session log as ``view-refused`` by the loop's own
  thread at its next row.
"""

from __future__ import annotations

import contextlib
import json
import mmap
import os
import secrets
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

__all__ = ["LiveView", "SharedBlock", "SharedFlag", "STOP_REASON", "TORQUE_OFF_REASON"]

#: What the log's end says after the view's buttons.
STOP_REASON = "stopped from the view (its Stop button)"
TORQUE_OFF_REASON = "torque off from the view (its Torque off button)"
#: How long the view's process may take to start (a fresh interpreter importing the
#: view's stack on a loaded machine) [s].
START_TIMEOUT_S = 60.0

_WHO_STOP, _WHO_TORQUE = 1, 2


class SharedBlock:
    """The bytes the session's process and the view's share (a memory-mapped file).

    Layout (little-endian): the stop flag (byte 0), the torque-off flag (1), who pressed
    (2: 1 Stop, 2 Torque off), then the loop's period (int64 at 8) and the period a
    button press arrived in (int64 at 16; -1 before one).
    """

    SIZE = 24
    STOP, TORQUE, WHO = 0, 1, 2

    def __init__(self, mm: Any) -> None:
        self.mm = mm

    def flag(self, offset: int) -> int:
        return int(self.mm[offset])

    def set_flag(self, offset: int, value: int) -> None:
        self.mm[offset] = value

    @property
    def period(self) -> int:
        return int(struct.unpack_from("<q", self.mm, 8)[0])

    @period.setter
    def period(self, value: int) -> None:
        struct.pack_into("<q", self.mm, 8, value)

    @property
    def click_period(self) -> int:
        return int(struct.unpack_from("<q", self.mm, 16)[0])

    def press(self, torque: bool) -> None:
        """A button (the view's process): who and when first, then the flags."""
        if not self.mm[self.STOP]:
            self.mm[self.WHO] = _WHO_TORQUE if torque else _WHO_STOP
            struct.pack_into("<q", self.mm, 16, self.period)
        if torque:
            self.mm[self.TORQUE] = 1
        self.mm[self.STOP] = 1


class SharedFlag:
    """A :class:`threading.Event`-like flag: one byte of a :class:`SharedBlock`.

    ``is_set`` is one memory load (the control loop reads it each period).  ``on_set``
    is called once, on the first ``is_set`` that finds the flag up (the loop's thread),
    before the caller acts on it.
    """

    def __init__(self, block: SharedBlock, offset: int, on_set: Any = None) -> None:
        self._block, self._offset = block, offset
        self._on_set = on_set
        self._told = False

    def is_set(self) -> bool:
        up = bool(self._block.mm[self._offset])
        if up and not self._told:
            self._told = True
            if self._on_set is not None:
                self._on_set()
        return up

    def set(self) -> None:
        self._block.set_flag(self._offset, 1)

    def clear(self) -> None:
        self._block.set_flag(self._offset, 0)
        self._told = False

    def wait(self, timeout: float | None = None) -> bool:
        t_end = None if timeout is None else time.monotonic() + timeout
        while not self.is_set():
            if t_end is not None and time.monotonic() >= t_end:
                return False
            time.sleep(0.005)
        return True


class _Urls:
    """The view's addresses (``server.url`` ...), known once the child listens."""

    def __init__(self, host: str, token: str, view_token: str) -> None:
        self.host, self.port = host, 0
        self.token, self.view_token = token, view_token

    @property
    def origin(self) -> str:
        return f"http://{self.host}:{self.port}"

    @property
    def url(self) -> str:
        return f"{self.origin}/?token={self.token}"

    @property
    def view_url(self) -> str:
        return f"{self.origin}/?token={self.view_token}"


class _Tokens:
    def __init__(self, token: str, view_token: str) -> None:
        self.token, self.view_token = token, view_token


class LiveView:
    """The live view of a session about to run (its own process).

    Parameters
    ----------
    plan : SessionPlan
    host : str
        127.0.0.1 (loopback) by default.
    port : int
        0: a free port.
    """

    def __init__(self, plan: Any, host: str = "127.0.0.1", port: int = 0) -> None:
        from cadel.hardware.log import log_columns

        n = plan.setup.n_motors
        self.header = {
            "columns": list(log_columns(n, plan.mode, experiment=plan.experiment is not None)),
            "scenario": plan.scenario.as_dict(),
            "mode": plan.mode,
            "controller": plan.controller_name,
            "dt_s": plan.dt_s,
            "cycles": plan.cycles,
            "cycle_duration_s": plan.cycle_duration_s,
            "trajectory_duration_s": plan.trajectory.duration_s,
        }
        self._period_idx = self.header["columns"].index("period")
        self.host, self.port = host, int(port)
        token, view_token = secrets.token_urlsafe(24), secrets.token_urlsafe(24)
        self.control = _Tokens(token, view_token)
        self.server = _Urls(host, token, view_token)
        fd, name = tempfile.mkstemp(prefix="cadel-view-", suffix=".block")
        os.write(fd, bytes(SharedBlock.SIZE))
        self._block_path = name
        self.block = SharedBlock(mmap.mmap(fd, SharedBlock.SIZE))
        os.close(fd)
        self.block.period = -1
        struct.pack_into("<q", self.block.mm, 16, -1)
        self.stop_reason: list[str] = []
        self.stop_request = SharedFlag(self.block, SharedBlock.STOP, self._note_reason)
        self.torque_off_request = SharedFlag(self.block, SharedBlock.TORQUE)
        #: The refused requests (action, reason), as the session log records them.
        self.refused: list[dict[str, Any]] = []
        self._refusals: deque[dict[str, Any]] = deque(maxlen=1000)
        self.log: Any = None
        self._proc: subprocess.Popen[str] | None = None
        self._reader: threading.Thread | None = None
        self._in_lock = threading.Lock()

    # -- the process ------------------------------------------------------------------
    def start(self, timeout_s: float = START_TIMEOUT_S) -> LiveView:
        """Start the view's process; returns once its server listens."""
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])  # the folder holding the package
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "cadel.view.child"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
            bufsize=1,
        )
        cfg = {
            "header": self.header,
            "host": self.host,
            "port": self.port,
            "token": self.control.token,
            "view_token": self.control.view_token,
            "block": self._block_path,
        }
        self._tell(cfg)
        first: list[dict[str, Any]] = []
        got = threading.Event()

        def read() -> None:  # the child's lines (blocked in read: holds no lock)
            assert self._proc is not None and self._proc.stdout is not None
            for line in self._proc.stdout:
                with contextlib.suppress(ValueError):
                    msg = json.loads(line)
                    if "refused" in msg:
                        self._refusals.append(msg["refused"])
                    elif not got.is_set():
                        first.append(msg)
                        got.set()
            got.set()

        self._reader = threading.Thread(target=read, name="cadel-view-reader", daemon=True)
        self._reader.start()
        if not got.wait(timeout_s) or not first:
            self.stop()
            raise OSError(
                f"the live view's process did not start within {timeout_s:g} s"
                if not first
                else "the live view's process ended as it started"
            )
        if "error" in first[0]:
            self.stop()
            raise OSError(f"the live view could not start: {first[0]['error']}")
        self.server.port = int(first[0]["port"])
        return self

    def _tell(self, obj: dict[str, Any]) -> None:
        proc = self._proc
        if proc is None or proc.stdin is None:
            return
        with self._in_lock, contextlib.suppress(OSError, ValueError):
            proc.stdin.write(json.dumps(obj) + "\n")
            proc.stdin.flush()

    def stop(self) -> None:
        """End the view's process (the session is not touched)."""
        proc = self._proc
        if proc is not None:
            self._tell({"quit": True})
            with contextlib.suppress(OSError, ValueError):
                if proc.stdin is not None:
                    proc.stdin.close()
            try:
                proc.wait(10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5.0)
            self._proc = None
        if self._reader is not None:
            self._reader.join(5.0)
        with contextlib.suppress(OSError):
            os.unlink(self._block_path)

    # -- the session's side (the loop's thread) ---------------------------------------
    def _note_reason(self) -> None:
        who = self.block.flag(SharedBlock.WHO)
        if not self.stop_reason and who in (_WHO_STOP, _WHO_TORQUE):
            self.stop_reason.append(STOP_REASON if who == _WHO_STOP else TORQUE_OFF_REASON)

    @property
    def loop_period(self) -> int:
        """The period of the loop's newest logged row (-1 before the first)."""
        return self.block.period

    @property
    def click_period(self) -> int | None:
        """The loop's period when the view's first button press arrived (None: none)."""
        v = self.block.click_period
        return None if v < 0 else v

    def bind(self, log: Any) -> None:
        """Called by the runner with the session's log once it is open: the child follows
        that file."""
        self.log = log
        path = getattr(log, "path", None)
        if path is not None:
            self._tell({"log": str(Path(path).resolve())})

    def listener(self, kind: str, payload: Any) -> None:
        """The session log's listener: the loop's period into the shared block, and the
        refusals written to the log (a deque's length read; rarely anything more)."""
        if kind != "row":
            return
        p = payload[self._period_idx]
        if isinstance(p, int):
            self.block.period = p
        while self._refusals:
            r = self._refusals.popleft()
            self.refused.append(r)
            if self.log is not None:
                self.log.event("view-refused", **r)

    def run_session_arguments(self) -> dict[str, Any]:
        """The keywords of :func:`cadel.session.run_session` this view needs."""
        return {
            "log_listeners": (_Bound(self),),
            "stop_request": self.stop_request,
            "stop_reason": self.stop_reason,
            "torque_off_request": self.torque_off_request,
        }


class _Bound:
    """The view's listener with its ``bind`` (the runner binds the log it opens)."""

    def __init__(self, view: LiveView) -> None:
        self.view = view

    def bind(self, log: Any) -> None:
        self.view.bind(log)

    def __call__(self, kind: str, payload: Any) -> None:
        self.view.listener(kind, payload)
