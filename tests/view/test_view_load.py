"""The live view under load: 10 browser tabs and a stalled client beside a running session.

A session on the lock-step emulator runs at most at real time (``pace = 1``, 100 Hz, three
4.5 s cycles) in a thread while headless Chromium (Debian's, driven by Playwright) holds
10 tabs open on the view, and one websocket client connects (its upgrade handshake done
by hand on a raw socket with a 4 KiB receive buffer) and then never reads, nor
acknowledges: if the server queued what it cannot send, its memory would grow with the
session; if a send to it blocked the server, the tabs would stop receiving.  Checked:

* the session completes (no monitor stopped it);
* the loop keeps going at its pace: the cycle phase's rows per wall-clock second (timed
  by a log listener of the test) are at least 0.5 x the 100 Hz target, and no two of its
  rows are more than 2 s apart.  Lock-step time is the emulator's, so the log's
  ``loop_period_s`` is nominal whatever the load; the wall clock is what the view could
  slow down.  On an idle 2-core machine the rate was 0.95-1.0 x the target, and as much
  with one other process busy on a core; with more work beside that (the 10 tabs'
  renderers take 0.75-0.95 of a core, and the lock-step session's receive loop
  busy-waits) it was 0.55-0.65 x, with gaps of at most 0.5 s: 0.5 and 2 s are those
  figures with a margin.  A view that blocked the loop (on a send to the stalled client,
  whose deadline is 10 s) would show as a gap of seconds;
* every tab kept receiving: each tab's count of plotted rows (the page's
  ``#phase[data-rows]``) is at least 0.9 x the rows in the view's ring (0.1: the last
  push, 0.1 s of rows, may still be in flight when the count is read);
* the stalled client is disconnected by the view (it acknowledged nothing for
  :data:`~cadel.view.server.SEND_TIMEOUT_S`; the session outlasts that), the 10 tabs
  are still connected at the end (the view's ``GET /api/status``);
* memory stays bounded: the resident memory (``VmRSS``) of the session's process (from
  the session's start) and of the process serving the view (``/api/status``: the same
  one, or the view's own; from the tabs' first rows, once it has built what it derives
  the signals with) each grow by less than 50 MiB to the session's end (the log, the
  ring and the server's buffers are a few MiB; a queue of everything the stalled client
  did not read would grow with the session), and the view's ring holds at most
  :data:`cadel.view.feed.RING_ROWS` rows.

The stalled client's receive queue is read back from ``/proc/net/tcp``: it must be
non-empty (the view did send to it and it did not read: the stall was real).  The
browser's CPU time and the longest wall-clock gap between two rows of the loop are
printed with the figures checked.
"""

from __future__ import annotations

import base64
import itertools
import math
import os
import shutil
import socket
import sys
import threading
import time
from pathlib import Path

import pytest

httpx = pytest.importorskip("httpx")
sync_api = pytest.importorskip(
    "playwright.sync_api", reason="needs playwright (the view's test extra)"
)
CHROMIUM = shutil.which("chromium")
if CHROMIUM is None:
    pytest.skip("needs Debian's chromium (apt-get install chromium)", allow_module_level=True)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "hardware"))
from session_helpers import RATE_HZ, calibrate_emulator, lockstep_rig, short_scenario  # noqa: E402

from cadel.hardware.log import log_columns  # noqa: E402
from cadel.session import prepare_session, run_session  # noqa: E402
from cadel.view.feed import RING_ROWS  # noqa: E402
from cadel.view.live import LiveView  # noqa: E402
from cadel.view.server import SEND_TIMEOUT_S  # noqa: E402

TABS = 10
#: Tolerances (see the module's docstring).
MIN_RATE_FRACTION = 0.5
MAX_GAP_S = 2.0
MIN_TAB_FRACTION = 0.9
MAX_RSS_GROWTH_MIB = 50.0
#: The page's count of the rows it has drawn.
ROWS_JS = "Number(document.getElementById('phase').dataset.rows || 0)"


def rss_mib() -> float:
    """This process's resident set size [MiB] (``/proc/self/status``)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError("no VmRSS in /proc/self/status")


def cpu_s(comm_part: str) -> float:
    """CPU time [s] of this host's processes whose name holds ``comm_part`` (a diagnostic:
    what the browser took from the session's cores)."""
    total = 0
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        if comm_part in text[text.find("(") + 1 : text.rfind(")")]:
            f = text[text.rfind(")") + 2 :].split()
            total += int(f[11]) + int(f[12])
    return total / os.sysconf("SC_CLK_TCK")


def stalled_client(port: int, token: str) -> socket.socket:
    """A websocket client that completes the upgrade handshake and never reads again.

    The receive buffer is set small before ``connect`` (it bounds the TCP window), and the
    101 response is read byte by byte so that no frame after it leaves the kernel's queue.
    """
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.settimeout(10.0)
    s.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET /ws?token={token} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
            "Upgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while not head.endswith(b"\r\n\r\n"):
        b = s.recv(1)
        assert b, head
        head += b
    assert head.startswith(b"HTTP/1.1 101"), head
    return s


def receive_queue(local_port: int) -> int | None:
    """The bytes waiting in the receive queue of this host's TCP socket on ``local_port``
    (``/proc/net/tcp``'s ``rx_queue``); None if no such socket."""
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        f = line.split()
        if int(f[1].split(":")[1], 16) == local_port:
            return int(f[4].split(":")[1], 16)
    return None


def view_status(view: LiveView) -> dict:
    """The view's ``GET /api/status``: its clients, the stalled ones it dropped, its ring's
    rows, the resident memory of the process serving it [MiB]."""
    r = httpx.get(
        view.server.origin + "/api/status", params={"token": view.control.view_token}, timeout=10
    )
    assert r.status_code == 200, r.text
    return r.json()


@pytest.mark.realtime
def test_ten_tabs_and_a_stalled_client_slow_neither_the_loop_nor_the_other_tabs(tmp_path):
    plan = prepare_session(short_scenario("pwm", "pid-thesis", "session.cycles=3"))
    cols = log_columns(plan.setup.n_motors, plan.mode, experiment=plan.experiment is not None)
    i_phase = cols.index("phase")
    cycle_wall: list[float] = []  # the wall clock at each row of the cycle phase

    def timing(kind: str, payload) -> None:
        if kind == "row" and payload[i_phase] == "cycle":
            cycle_wall.append(time.monotonic())

    view = LiveView(plan).start()
    out: dict = {}
    stalled = None
    try:
        with lockstep_rig(plan) as rig:
            cal = calibrate_emulator(rig, plan)
            args = view.run_session_arguments()
            args["log_listeners"] = (*args["log_listeners"], timing)

            def session() -> None:
                rig.clock.pace = 1.0  # at most real time, from the session's start
                out["res"] = run_session(
                    plan,
                    device=rig.bus(),
                    log_path=tmp_path / "load.jsonl",
                    calibration=cal,
                    **args,
                )

            th = threading.Thread(target=session)
            try:
                with sync_api.sync_playwright() as pw:
                    browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
                    ctx = browser.new_context(viewport={"width": 1200, "height": 900})
                    pages = [ctx.new_page() for _ in range(TABS)]
                    for page in pages:
                        page.goto(view.server.url)
                    stalled = stalled_client(view.server.port, view.control.view_token)
                    t_stalled = time.monotonic()
                    rss0, cpu0 = rss_mib(), cpu_s("chrom")
                    t0 = time.monotonic()
                    th.start()
                    for page in pages:
                        page.wait_for_function(f"{ROWS_JS} > 0", timeout=20000)
                    # the view's memory from its first rows on (it has then read the log's
                    # header and built what it derives the page's signals with)
                    before = view_status(view)
                    th.join(120)
                    assert not th.is_alive(), "the session did not end within 120 s"
                    session_s = time.monotonic() - t0
                    rss1, browser_s = rss_mib(), cpu_s("chrom") - cpu0
                    time.sleep(0.5)  # the last push (every 0.1 s) reaches the tabs
                    tab_rows = [int(p.evaluate(ROWS_JS)) for p in pages]
                    unread = receive_queue(stalled.getsockname()[1])
                    after = view_status(view)
                    while (
                        not after["stalled"] and time.monotonic() < t_stalled + 2 * SEND_TIMEOUT_S
                    ):
                        time.sleep(0.2)
                        after = view_status(view)
                    browser.close()
            finally:
                if th.is_alive():
                    view.stop_request.set()
                    th.join(30)
    finally:
        if stalled is not None:
            stalled.close()
        view.stop()
    res = out["res"]
    n = len(cycle_wall)
    rate = (n - 1) / (cycle_wall[-1] - cycle_wall[0]) if n > 1 else 0.0
    gap = max((b - a for a, b in itertools.pairwise(cycle_wall)), default=math.inf)
    view_growth = after["rss_mb"] - before["rss_mb"]
    print(
        f"session {session_s:.1f} s (the browser's CPU {browser_s:.1f} s, load "
        f"{os.getloadavg()[0]:.1f}), cycle phase {rate:.1f} rows/s (target {RATE_HZ:g}, "
        f"longest gap {gap:.3f} s), RSS: session {rss0:.1f} -> {rss1:.1f} MiB, view "
        f"{before['rss_mb']:.1f} -> {after['rss_mb']:.1f} MiB; ring {after['ring_rows']} rows, "
        f"tabs {tab_rows}; stalled client: {unread} bytes unread, view {after}"
    )
    assert res.completed and res.violation is None, res.reason
    assert n > 3 * 4.5 * RATE_HZ * 0.95, n
    assert rate >= MIN_RATE_FRACTION * RATE_HZ, f"{rate:.1f} rows/s over the cycle phase"
    assert gap < MAX_GAP_S, f"the loop stood still for {gap:.2f} s"

    assert 0 < after["ring_rows"] <= RING_ROWS
    assert min(tab_rows) >= MIN_TAB_FRACTION * after["ring_rows"], tab_rows

    assert rss1 - rss0 < MAX_RSS_GROWTH_MIB, f"the session's RSS grew by {rss1 - rss0:.1f} MiB"
    assert view_growth < MAX_RSS_GROWTH_MIB, f"the view's RSS grew by {view_growth:.1f} MiB"
    assert unread is not None and unread > 0, unread  # the server did send to it
    assert after["stalled"] == 1, "the stalled client was not disconnected"
    assert after["clients"] == TABS
