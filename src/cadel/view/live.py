"""``cadel run --view``: the live view of one session (the feed, the server, the buttons).

:class:`LiveView` is made from the session's plan before it runs; its :attr:`listener`
goes to :func:`cadel.session.run_session` (``log_listeners``), with its stop request,
stop reason and torque-off request.  The buttons only set events the control loop reads
at its next period: the browser never touches the loop.  A refused request is written
to the session log (``view-refused``) by the loop's own thread, at its next row.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

from cadel.view.feed import ViewFeed
from cadel.view.server import ViewControl, ViewServer
from cadel.view.signals import ViewContext

__all__ = ["LiveView", "STOP_REASON", "TORQUE_OFF_REASON"]

#: What the log's end says after the view's buttons.
STOP_REASON = "stopped from the view (its Stop button)"
TORQUE_OFF_REASON = "torque off from the view (its Torque off button)"


class LiveView:
    """The live view of a session about to run.

    Parameters
    ----------
    plan : SessionPlan
    host : str
        127.0.0.1 (loopback) by default.
    port : int
        0: a free port.
    """

    def __init__(self, plan: Any, host: str = "127.0.0.1", port: int = 0) -> None:
        self.context = ViewContext.from_plan(plan)
        self.feed = ViewFeed(self.context)
        self.stop_request = threading.Event()
        self.torque_off_request = threading.Event()
        self.stop_reason: list[str] = []
        self._pending: list[dict[str, Any]] = []
        self._pending_lock = threading.Lock()
        self.log: Any = None
        self.control = ViewControl(
            stop=self._stop, torque_off=self._torque_off, on_refused=self._refused
        )
        self.server = ViewServer(self.feed, self.control, host, port)

    # the buttons (the server's thread): events the loop reads, nothing more
    def _stop(self) -> None:
        if not self.stop_request.is_set():
            self.stop_reason.append(STOP_REASON)
            self.stop_request.set()

    def _torque_off(self) -> None:
        self.torque_off_request.set()
        if not self.stop_request.is_set():
            self.stop_reason.append(TORQUE_OFF_REASON)
        self.stop_request.set()

    def _refused(self, action: str, reason: str) -> None:
        with self._pending_lock:
            self._pending.append({"action": action, "reason": reason})

    # the log's side (the loop's thread)
    def bind(self, log: Any) -> None:
        """Called by the runner with the session's log once it is open (before the first
        row): the header's sensor streams join the view's context."""
        self.log = log
        heads = _header_of(getattr(log, "path", None)).get("sensors")
        if isinstance(heads, list) and heads:
            self.context.sensor_heads = [h for h in heads if isinstance(h, dict)]
            self.feed.set_context(self.context)

    def listener(self, kind: str, payload: Any) -> None:
        """The session log's listener: the feed, and the refusals written at each row."""
        self.feed(kind, payload)
        if kind == "row" and self._pending and self.log is not None:
            with self._pending_lock:
                pending, self._pending = self._pending, []
            for p in pending:
                self.log.event("view-refused", **p)

    def start(self) -> LiveView:
        self.server.start()
        return self

    def stop(self) -> None:
        self.server.stop()

    def run_session_arguments(self) -> dict[str, Any]:
        """The keywords of :func:`cadel.session.run_session` this view needs."""
        listener = _Bound(self)
        return {
            "log_listeners": (listener,),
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


def _header_of(path: Any) -> dict[str, Any]:
    """The first line of a log file as a dict (empty if it cannot be read)."""
    if path is None:
        return {}
    try:
        with Path(path).open("rb") as fh:
            head = json.loads(fh.readline())
    except (OSError, ValueError):
        return {}
    return head if isinstance(head, dict) else {}
