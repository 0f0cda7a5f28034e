"""The live view's web server: a page, a websocket of the session's data, two actions.

A Starlette application served by uvicorn in a thread of the session's process, on
127.0.0.1 and a free port by default.  It reads only :class:`~cadel.view.feed.ViewFeed`
(copies, under a short lock): the control loop never waits for it.

Flow (a page can be slow, hidden, or never read at all): every message is numbered and
the page acknowledges each one it has drawn; at most :data:`MAX_INFLIGHT` wait for their
acknowledgement, a page silent for :data:`SEND_TIMEOUT_S` is disconnected, at most
:data:`MAX_CLIENTS` pages are served at once, and a page's history is sent in pieces of
:data:`CHUNK_ROWS` rows.  What a page costs is thus bounded here, in the server's thread,
whatever the browser does; the control loop only ever appends to the feed's inbox.

Security (a therapist's browser has other tabs open):

* the URL carries a random **control token** (``secrets.token_urlsafe``); a second,
  **read-only token** lets someone else watch without the buttons;
* the actions (``POST /api/stop``, ``POST /api/torque-off``) need the control token in the
  ``X-Cadel-Token`` header (a header a cross-site form cannot set) and, when the request
  has an ``Origin`` header (every browser sends one on a POST), it must be the view's own
  origin: a page of another site open in the same browser cannot stop or start anything;
* every refused request is reported (:attr:`ViewControl.refused`, and the session log's
  ``view-refused`` event) and changes nothing.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cadel.view.feed import ViewFeed

__all__ = ["ViewControl", "ViewServer", "make_app"]

#: The page's files (the page, uPlot 1.6.32 vendored with its MIT licence).
STATIC = Path(__file__).with_name("static")
#: The page.
PAGE = (
    (STATIC / "view.html").read_text(encoding="utf-8") if (STATIC / "view.html").is_file() else ""
)

#: How often a websocket client is sent what is new [s].
PUSH_PERIOD_S = 0.1
#: The most rows in one websocket message: a page that opens late (or a replay) gets
#: its history in pieces (300 rows of 22 fields: about 3 ms of ``json.dumps``, in the
#: view's own process), so that the other pages wait that long at most.
CHUNK_ROWS = 300
#: Pages connected at once at most: each holds at most one copy of the ring while it
#: reads, so the view's memory is bounded whatever connects (one more is refused, 1013).
MAX_CLIENTS = 16
#: A page acknowledges each message it has drawn (``ack N``); at most this many may be
#: unacknowledged, so what waits for a slow page is bounded here, not by the kernel's
#: socket buffers (megabytes on loopback).
MAX_INFLIGHT = 20
#: A page that has acknowledged nothing for this long is disconnected (a stalled or
#: suspended tab frees its place, and what was queued for it) [s].
SEND_TIMEOUT_S = 10.0


@dataclass
class ViewControl:
    """What the page's buttons do, and who may press them.

    Attributes
    ----------
    stop : callable
        The controlled stop (the session's stop request).
    torque_off : callable
        The immediate torque off.
    token, view_token : str
        The control token and the read-only token.
    on_refused : callable or None
        Told ``(action, reason)`` for every refused request (the session logs it).
    """

    stop: Callable[[], None]
    torque_off: Callable[[], None]
    token: str = field(default_factory=lambda: secrets.token_urlsafe(24))
    view_token: str = field(default_factory=lambda: secrets.token_urlsafe(24))
    on_refused: Callable[[str, str], None] | None = None
    refused: list[tuple[str, str]] = field(default_factory=list)

    def refuse(self, action: str, reason: str) -> None:
        self.refused.append((action, reason))
        if self.on_refused is not None:
            self.on_refused(action, reason)


def hello(feed: ViewFeed, control: bool, replay: bool = False) -> dict[str, Any]:
    """The websocket's first message: what the page draws and how."""
    ctx = feed.context
    return {
        "fields": list(feed.fields),
        "control": control,
        "replay": replay,
        "n_motors": ctx.n_motors,
        "emg_labels": list(feed.deriver.emg_labels),
        "summary": ctx.summary,
        "limits": ctx.limits_for_page(),
        "notes": list(ctx.notes),
        "dt_s": ctx.dt_s,
    }


def make_app(
    feed: ViewFeed,
    control: ViewControl | None,
    origin: Callable[[], str],
    page: str = PAGE,
    replay: bool = False,
):
    """The Starlette application of the view.

    Parameters
    ----------
    feed : ViewFeed
    control : ViewControl or None
        None for a replay (``cadel view LOG``): no actions, one read-only token.
    origin : callable
        The view's own origin (``http://127.0.0.1:PORT``), known once the server listens.
    page : str
        The page's HTML.
    replay : bool
    """
    if control is None:
        control = ViewControl(stop=_no_action, torque_off=_no_action)
        control.view_token = control.token  # one token, and it presses nothing
    clients: set[Any] = set()
    stalled = [0]  # the pages disconnected for not reading
    from starlette.applications import Starlette
    from starlette.requests import Request
    from starlette.responses import HTMLResponse, JSONResponse
    from starlette.routing import Mount, Route, WebSocketRoute
    from starlette.staticfiles import StaticFiles
    from starlette.websockets import WebSocket, WebSocketDisconnect

    async def index(request: Request) -> HTMLResponse:
        tok = request.query_params.get("token", "")
        if not (
            secrets.compare_digest(tok, control.token)
            or secrets.compare_digest(tok, control.view_token)
        ):
            return HTMLResponse(
                "a cadel view needs its token: open the URL cadel printed", status_code=403
            )
        return HTMLResponse(page)

    def _check(request: Request, action: str) -> JSONResponse | None:
        if replay:
            return JSONResponse({"ok": False, "error": "a replay has no actions"}, status_code=403)
        tok = request.headers.get("x-cadel-token", "")
        if not secrets.compare_digest(tok, control.token):
            why = (
                "no token"
                if not tok
                else "a wrong token"
                if not secrets.compare_digest(tok, control.view_token)
                else "the read-only token"
            )
            control.refuse(action, f"{why} (from {request.client.host if request.client else '?'})")
            return JSONResponse({"ok": False, "error": f"refused: {why}"}, status_code=403)
        got = request.headers.get("origin")
        if got is not None and got != origin():
            control.refuse(action, f"a foreign Origin {got!r}")
            return JSONResponse({"ok": False, "error": "refused: foreign origin"}, status_code=403)
        return None

    async def stop(request: Request) -> JSONResponse:
        bad = _check(request, "stop")
        if bad is not None:
            return bad
        control.stop()
        return JSONResponse({"ok": True})

    async def torque_off(request: Request) -> JSONResponse:
        bad = _check(request, "torque-off")
        if bad is not None:
            return bad
        control.torque_off()
        return JSONResponse({"ok": True})

    async def status(request: Request) -> JSONResponse:
        """What the view holds and serves now (either token): for the operator and tests."""
        tok = request.query_params.get("token", "")
        if not (
            secrets.compare_digest(tok, control.token)
            or secrets.compare_digest(tok, control.view_token)
        ):
            return JSONResponse({"ok": False, "error": "refused: no token"}, status_code=403)
        return JSONResponse(
            {
                "ok": True,
                "clients": len(clients),
                "stalled": stalled[0],
                "ring_rows": feed.ring_len(),
                "dropped": dict(feed.dropped),
                "rss_mb": _rss_mb(),
                "phase": feed.phase,
            }
        )

    async def ws(websocket: WebSocket) -> None:
        tok = websocket.query_params.get("token", "")
        full = secrets.compare_digest(tok, control.token) and not replay
        if not (
            full
            or secrets.compare_digest(tok, control.view_token)
            or secrets.compare_digest(tok, control.token)
        ):
            await websocket.close(code=1008)
            return
        got = websocket.headers.get("origin")
        if got is not None and got != origin():
            await websocket.close(code=1008)
            return
        if len(clients) >= MAX_CLIENTS:
            await websocket.close(code=1013)  # try again later
            return
        await websocket.accept()
        clients.add(websocket)
        seq = 0
        link = _Link()
        reader = asyncio.create_task(link.read_acks(websocket))
        try:
            version = feed.context_version
            await link.send(websocket, hello(feed, full, replay))
            while True:
                now, seq, rows, events = feed.since_versioned(seq)
                if now != version:  # new fields (the log's header): the page rebuilds first
                    version = now
                    await link.send(websocket, hello(feed, full, replay))
                status = feed.status()
                for i in range(0, max(len(rows), 1), CHUNK_ROWS):
                    msg = {
                        "rows": rows[i : i + CHUNK_ROWS],
                        "events": events if i == 0 else [],
                        "status": status,
                    }
                    await link.send(websocket, msg)
                await asyncio.sleep(PUSH_PERIOD_S)
        except TimeoutError:
            stalled[0] += 1
            with contextlib.suppress(Exception):
                await websocket.close(code=1008)
        except (WebSocketDisconnect, RuntimeError, OSError):
            return
        finally:
            reader.cancel()
            clients.discard(websocket)

    app = Starlette(
        routes=[
            Route("/", index),
            Route("/api/stop", stop, methods=["POST"]),
            Route("/api/torque-off", torque_off, methods=["POST"]),
            Route("/api/status", status),
            WebSocketRoute("/ws", ws),
            # the page's script and style, served by cadel: nothing from a CDN
            Mount("/static", app=StaticFiles(directory=str(STATIC)), name="static"),
        ]
    )
    app.state.clients = clients  # the pages connected now
    app.state.stalled = stalled  # [the pages disconnected for not reading]
    return app


class _Link:
    """One page's flow control: numbered messages, its acknowledgements, its deadline."""

    def __init__(self) -> None:
        self.sent = 0
        self.acked = 0
        self.t_ack = time.monotonic()

    async def read_acks(self, websocket: Any) -> None:
        """Take the page's ``ack N`` messages (anything else is ignored)."""
        with contextlib.suppress(Exception):
            while True:
                text = await websocket.receive_text()
                if text.startswith("ack ") and len(text) < 32:
                    with contextlib.suppress(ValueError):
                        n = int(text[4:])
                        if self.acked < n <= self.sent:
                            self.acked, self.t_ack = n, time.monotonic()

    async def send(self, websocket: Any, msg: dict[str, Any]) -> None:
        """Send ``msg`` numbered, once fewer than MAX_INFLIGHT wait for their ack.

        Raises
        ------
        TimeoutError
            The page acknowledged nothing for SEND_TIMEOUT_S.
        """
        while self.sent - self.acked >= MAX_INFLIGHT:
            if time.monotonic() - self.t_ack > SEND_TIMEOUT_S:
                raise TimeoutError
            await asyncio.sleep(PUSH_PERIOD_S / 2)
        self.sent += 1
        text = json.dumps({**msg, "n": self.sent}, default=str)
        left = SEND_TIMEOUT_S - (time.monotonic() - self.t_ack)
        await asyncio.wait_for(websocket.send_text(text), max(left, PUSH_PERIOD_S))


def _rss_mb() -> float | None:
    """This process's resident memory [MiB] (Linux's /proc; None elsewhere)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _no_action() -> None:
    """A replay's buttons (there are none)."""


class ViewServer:
    """The view's uvicorn server in a daemon thread (:meth:`start`, :meth:`stop`).

    Parameters
    ----------
    feed : ViewFeed
    control : ViewControl
    host : str
        127.0.0.1 by default (loopback only).
    port : int
        0: a free port.
    page : str
    """

    def __init__(
        self,
        feed: ViewFeed,
        control: ViewControl | None,
        host: str = "127.0.0.1",
        port: int = 0,
        page: str = PAGE,
        replay: bool = False,
    ) -> None:
        self.host, self.port = host, int(port)
        if control is None:
            control = ViewControl(stop=_no_action, torque_off=_no_action)
            control.view_token = control.token
        self.control = control
        self.feed = feed
        self.app = make_app(feed, control, lambda: self.origin, page, replay=replay)
        self._server: Any = None
        self._thread: threading.Thread | None = None
        self._pumping = threading.Event()
        self._pump_thread: threading.Thread | None = None

    @property
    def origin(self) -> str:
        return f"http://{self.host}:{self.port}"

    @property
    def url(self) -> str:
        """The page with the control token."""
        return f"{self.origin}/?token={self.control.token}"

    @property
    def view_url(self) -> str:
        """The page with the read-only token."""
        return f"{self.origin}/?token={self.control.view_token}"

    def start(self, timeout_s: float = 10.0) -> ViewServer:
        import uvicorn

        config = uvicorn.Config(
            self.app, host=self.host, port=self.port, log_level="warning", lifespan="off"
        )
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, name="cadel-view", daemon=True)
        self._thread.start()
        t_end = time.monotonic() + timeout_s
        while not self._server.started:
            if time.monotonic() > t_end or not self._thread.is_alive():
                raise OSError(
                    f"the view's server did not start on {self.host} within {timeout_s:g} s"
                )
            time.sleep(0.01)
        self.port = int(self._server.servers[0].sockets[0].getsockname()[1])
        # the feed is drained on the view's side even with no page open (the ring then
        # holds the history a page that opens late is sent)
        self._pumping.set()
        self._pump_thread = threading.Thread(target=self._pump, name="cadel-view-pump", daemon=True)
        self._pump_thread.start()
        return self

    def _pump(self) -> None:
        from cadel.view.feed import PUMP_PERIOD_S

        while self._pumping.is_set():
            self.feed.pump()
            time.sleep(PUMP_PERIOD_S)

    def stop(self) -> None:
        self._pumping.clear()
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._pump_thread is not None:
            self._pump_thread.join(timeout=5.0)
