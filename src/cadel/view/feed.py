"""What the view's page shows of a session log, fed row by row, bounded everywhere.

:class:`ViewFeed` takes a log's rows and events as a
:class:`~cadel.hardware.log.LogWriter` listener would (``feed("row", values)``); in
``cadel run --view`` and ``cadel view LOG`` a :class:`~cadel.view.replay.LogFollower`
reading the log file feeds it, in the view's own process for a live session
(:mod:`cadel.view.live`).  Taking a row does one thing: it appends it to a bounded inbox
(a ``deque`` append, no lock of the view's taken).  Everything else runs on the view's
thread
(:meth:`ViewFeed.pump`, called by the server every :data:`PUMP_PERIOD_S`): the page's
signals (:class:`~cadel.view.signals.RowDeriver`: the elbow angle per motor, the cable
tension, each monitor's use of its limit, the EMG envelope, the loop's jitter),
decimated to at most :data:`PAGE_RATE_HZ` into a ring of fixed size, and the events
(phases, monitor trips) into another.  The page's clients read copies of what is new for
them (:meth:`ViewFeed.since`), so a slow, closed or stalled browser delays nothing but its
own reads.  On overflow the view drops (the inbox's oldest entries, the ring's oldest
rows, counted in :attr:`ViewFeed.dropped`); the log drops nothing.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Sequence
from typing import Any

from cadel.view.signals import RowDeriver, ViewContext

__all__ = ["PAGE_RATE_HZ", "PUMP_PERIOD_S", "RING_ROWS", "ViewFeed"]

#: The most rows a second the page receives (a 500 Hz session is decimated by 10).
PAGE_RATE_HZ = 50.0
#: The rows the ring keeps (at PAGE_RATE_HZ: 2 minutes of history for a page that opens late).
RING_ROWS = 6000
RING_EVENTS = 1000
#: The inbox between the loop's thread and the view's: 4 s at 1 kHz.
INBOX = 4000
#: How often the view's thread drains the inbox [s].
PUMP_PERIOD_S = 0.05


class ViewFeed:
    """The signals and events of a session, for the page (thread-safe).

    Parameters
    ----------
    context : ViewContext or sequence of str
        What the log's header says of the session (:class:`ViewContext`); or, for a
        bare feed, the log's row columns (then ``dt_s`` and ``n_motors`` are needed).
    dt_s : float
        The control period [s] (with a sequence of columns).
    n_motors : int
        (with a sequence of columns).
    ring_rows : int
        The page rows kept (:data:`RING_ROWS`; a replay keeps its whole log).
    page_rate_hz : float
    """

    def __init__(
        self,
        context: ViewContext | Sequence[str],
        dt_s: float | None = None,
        n_motors: int | None = None,
        *,
        ring_rows: int = RING_ROWS,
        page_rate_hz: float = PAGE_RATE_HZ,
    ) -> None:
        if not isinstance(context, ViewContext):
            if dt_s is None or n_motors is None:
                raise TypeError("ViewFeed(columns, dt_s, n_motors) needs dt_s and n_motors")
            context = ViewContext(tuple(context), float(dt_s), int(n_motors))
        self.page_rate_hz = float(page_rate_hz)
        self._inbox: deque[tuple[str, Any]] = deque(maxlen=INBOX)
        self._lock = threading.Lock()
        self._rows: deque[tuple[int, list[Any]]] = deque(maxlen=ring_rows)
        self._events: deque[tuple[int, dict[str, Any]]] = deque(maxlen=RING_EVENTS)
        self._seq = 0
        self._n = 0
        self._received = 0
        self._taken = 0
        self.phase = ""
        self.phase_info: dict[str, Any] = {}
        self.dropped = {"inbox": 0, "ring": 0}
        self.ended: dict[str, Any] | None = None
        self.last_row: list[Any] | None = None
        #: Merged into :meth:`status` (a replay's follower says how the log stands).
        self.extra_status: dict[str, Any] = {}
        self.set_context(context)

    def set_context(self, context: ViewContext) -> None:
        """What the page derives from (the log's header adds the sensors to the plan's).

        The page's fields may change: the rows kept so far are dropped, and
        :attr:`context_version` tells the server to send its pages the new fields."""
        with self._lock:
            self.context_version = getattr(self, "context_version", -1) + 1
            self._rows.clear()
            self.context = context
            self.columns = context.columns
            self.n_motors = context.n_motors
            self.every = max(1, int(round(1.0 / (context.dt_s * self.page_rate_hz))))
            self.deriver = RowDeriver(context)
            self.fields = ("phase", *self.deriver.fields)
            self._phase_idx = self.columns.index("phase") if "phase" in self.columns else None
            self._t_idx = (
                self.columns.index("host_time_s") if "host_time_s" in self.columns else None
            )

    # -- the loop's thread: one append ------------------------------------------------
    def __call__(self, kind: str, payload: Any) -> None:
        """A :class:`~cadel.hardware.log.LogWriter` listener (the loop's thread)."""
        self._received += 1
        self._inbox.append((kind, payload))
        if kind == "row":
            self.last_row = payload  # the loop's newest row, as it was logged

    # -- the view's thread ------------------------------------------------------------
    def pump(self) -> int:
        """Drain the inbox into the page's rows and events; the entries taken."""
        with self._lock:
            return self._pump()

    def _pump(self) -> int:
        got: list[tuple[str, Any]] = []
        pop = self._inbox.popleft
        while True:
            try:
                got.append(pop())
            except IndexError:
                break
        if not got:
            return 0
        self._taken += len(got)
        self.dropped["inbox"] = self._received - self._taken - len(self._inbox)
        batch: list[list[Any]] = []
        for kind, payload in got:
            if kind == "row":
                batch.append(payload)
                continue
            self._rows_out(batch)
            batch = []
            self._event(payload)
        self._rows_out(batch)
        return len(got)

    def _rows_out(self, batch: list[list[Any]]) -> None:
        if not batch:
            return
        if self._phase_idx is not None:
            ph = batch[-1][self._phase_idx]
            if isinstance(ph, str):
                self.phase = ph
        phases = [r[self._phase_idx] if self._phase_idx is not None else "" for r in batch]
        if self._t_idx is not None and self.phase_info.get("start_t_s") is None:
            t0 = batch[0][self._t_idx]
            if isinstance(t0, int | float):
                self.phase_info["start_t_s"] = float(t0)
        out = self.deriver.rows(batch, self.every, self._n)
        kept = [i for i in range(len(batch)) if (self._n + i) % self.every == 0]
        self._n += len(batch)
        for i, vals in zip(kept, out, strict=True):
            self._seq += 1
            if len(self._rows) == self._rows.maxlen:
                self.dropped["ring"] += 1
            self._rows.append((self._seq, [str(phases[i]), *vals]))
        if out and self._t_idx is not None:
            t = batch[-1][self._t_idx]
            if isinstance(t, int | float):
                self.phase_info["t_s"] = float(t)

    def _event(self, ev: dict[str, Any]) -> None:
        name = ev.get("event")
        if name == "sensor":
            self.deriver.sensor_event(ev)
            return  # the blocks stay in the log; the page gets their envelope
        if name == "phase":
            self.phase_info = {
                "phase": ev.get("phase"),
                "duration_s": ev.get("duration_s"),
                "start_t_s": None,  # the next row's time
                "seen_cycle": self.phase_info.get("seen_cycle", False)
                or ev.get("phase") == "cycle",
            }
        if name == "end":
            self.ended = {k: v for k, v in ev.items() if k != "summary"}
        self._seq += 1
        self._events.append((self._seq, {k: v for k, v in ev.items() if k != "summary"}))

    def status(self) -> dict[str, Any]:
        """The phase, its remaining and the session's planned remaining time [s], the
        loop's jitter [ms], the gauges, and what the view dropped."""
        info = self.phase_info
        t, t0, dur = info.get("t_s"), info.get("start_t_s"), info.get("duration_s")
        left = None
        if isinstance(t, float) and isinstance(t0, float) and isinstance(dur, int | float):
            left = max(0.0, t0 + float(dur) - t)
        total = left
        motion = self.context.summary.get("motion_duration_s")
        if (
            total is not None
            and not info.get("seen_cycle")
            and info.get("phase") in ("settle", "home")
            and isinstance(motion, int | float)
        ):
            total += float(motion)  # the cycles are still ahead
        return {
            "phase": self.phase,
            "phase_left_s": left,
            "planned_left_s": total,
            "jitter": self.deriver.jitter(),
            "gauges": self.deriver.gauges,
            "dropped": dict(self.dropped),
            "ended": self.ended,
            **self.extra_status,
        }

    def since(self, seq: int) -> tuple[int, list[list[Any]], list[dict[str, Any]]]:
        """``(last, rows, events)`` newer than ``seq`` (copies; ``last`` for the next call)."""
        return self.since_versioned(seq)[1:]

    def since_versioned(self, seq: int) -> tuple[int, int, list[list[Any]], list[dict[str, Any]]]:
        """``(context_version, last, rows, events)``: :meth:`since` with the version of the
        context the rows were derived in (taken together, under the lock)."""
        with self._lock:
            self._pump()
            v = self.context_version
            return v, self._seq, _newer(self._rows, seq), _newer(self._events, seq)

    @property
    def dropped_rows(self) -> int:
        """Page rows dropped by the ring (its oldest, for a page that opens late)."""
        return self.dropped["ring"]

    def ring_len(self) -> int:
        with self._lock:
            return len(self._rows)


def _newer(ring: deque[tuple[int, Any]], seq: int) -> list[Any]:
    """The items of ``ring`` (in sequence order) newer than ``seq``: O(new ones)."""
    out = []
    for s, item in reversed(ring):
        if s <= seq:
            break
        out.append(item)
    out.reverse()
    return out
