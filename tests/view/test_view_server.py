"""The live view's server (issue 16, first part): tokens, Origin, the feed over a websocket.

Real components: uvicorn serving the Starlette app on a loopback port, httpx and the
websockets client as a browser's requests would reach it.
"""

from __future__ import annotations

import json
import math

import pytest

httpx = pytest.importorskip("httpx")
wsc = pytest.importorskip("websockets.sync.client")

from cadel.hardware.log import log_columns  # noqa: E402
from cadel.view.feed import INBOX, RING_ROWS, ViewFeed  # noqa: E402
from cadel.view.server import ViewControl, ViewServer  # noqa: E402

COLS = log_columns(2, "pwm")


def _row(k, phase="cycle"):
    row = dict.fromkeys(COLS, 0.0)
    row.update(period=k, host_time_s=k * 0.01, phase=phase, alpha_rad=0.001 * k)
    return [row[c] for c in COLS]


@pytest.fixture
def view():
    feed = ViewFeed(COLS, 0.01, 2)
    pressed: list[str] = []
    ctl = ViewControl(
        stop=lambda: pressed.append("stop"), torque_off=lambda: pressed.append("torque-off")
    )
    srv = ViewServer(feed, ctl, page="<html>cadel view</html>").start()
    yield srv, feed, ctl, pressed
    srv.stop()


def test_the_page_needs_a_token(view):
    srv = view[0]
    assert httpx.get(srv.origin + "/").status_code == 403
    assert httpx.get(srv.origin + "/?token=nope").status_code == 403
    assert httpx.get(srv.url).status_code == 200 and httpx.get(srv.view_url).status_code == 200
    assert srv.host == "127.0.0.1"


@pytest.mark.parametrize(
    "headers,why",
    [
        ({}, "no token"),
        ({"x-cadel-token": "wrong"}, "a wrong token"),
        ({"x-cadel-token": "VIEW"}, "the read-only token"),
        (
            {"x-cadel-token": "CONTROL", "origin": "http://evil.example"},
            "a foreign Origin 'http://evil.example'",
        ),
    ],
)
def test_an_action_without_the_right_token_or_from_another_origin_is_refused(view, headers, why):
    srv, _, ctl, pressed = view
    h = {
        k: (ctl.token if v == "CONTROL" else ctl.view_token if v == "VIEW" else v)
        for k, v in headers.items()
    }
    for path in ("/api/stop", "/api/torque-off"):
        assert httpx.post(srv.origin + path, headers=h).status_code == 403
    assert pressed == []
    assert [r[1].split(" (from")[0] for r in ctl.refused] == [why, why]


def test_the_control_token_from_the_views_own_origin_acts(view):
    srv, _, ctl, pressed = view
    h = {"x-cadel-token": ctl.token, "origin": srv.origin}
    assert httpx.post(srv.origin + "/api/stop", headers=h).json() == {"ok": True}
    assert httpx.post(srv.origin + "/api/torque-off", headers=h).json() == {"ok": True}
    assert pressed == ["stop", "torque-off"] and ctl.refused == []


def test_the_websocket_sends_the_decimated_rows_and_the_events(view):
    srv, feed, ctl, _ = view
    for k in range(100):  # 100 Hz: one row in two reaches the page (50 Hz)
        feed("row", _row(k))
    feed("event", {"event": "phase", "phase": "cycle", "period": 3})
    with wsc.connect(srv.origin.replace("http", "ws") + "/ws?token=" + ctl.view_token) as w:
        head = json.loads(w.recv())
        assert head["control"] is False and head["fields"][:3] == ["phase", "t_s", "cycle"]
        assert head["replay"] is False and head["n_motors"] == 2
        msg = json.loads(w.recv())
    a = head["fields"].index("alpha_deg")
    # SI in the log, degrees on the page (converted once, in cadel.view.signals)
    assert [r[a] for r in msg["rows"]] == pytest.approx(
        [math.degrees(0.001 * k) for k in range(0, 100, 2)]
    )
    assert msg["events"] == [{"event": "phase", "phase": "cycle", "period": 3}]
    assert msg["status"]["phase"] == "cycle" and msg["status"]["dropped"]["inbox"] == 0
    bad = srv.origin.replace("http", "ws") + "/ws?token=nope"
    with pytest.raises(Exception), wsc.connect(bad) as w:  # noqa: B017 - closed: policy violation
        w.recv()


def test_the_feed_is_bounded_and_counts_what_it_drops():
    feed = ViewFeed(COLS, 0.01, 2)
    for k in range(2 * (RING_ROWS + 10)):
        feed("row", _row(k))
        if k % 100 == 99:
            feed.pump()  # the view's thread, as ViewServer runs it
    _, rows, _ = feed.since(0)
    assert len(rows) == RING_ROWS and feed.dropped_rows == 10
    # nobody draining the inbox (a stalled view thread): the loop's appends stay bounded
    stalled = ViewFeed(COLS, 0.01, 2)
    for k in range(INBOX + 500):
        stalled("row", _row(k))
    assert len(stalled._inbox) == INBOX
    stalled.pump()
    assert stalled.dropped["inbox"] == 500


def test_cadel_run_view_prints_the_urls_and_the_session_completes(tmp_path, capsys, monkeypatch):
    from cadel.cli.main import main

    monkeypatch.chdir(tmp_path)
    short = "trajectory.segments=[{to_deg=10.0, duration_s=1.0},{to_deg=0.0, duration_s=1.0}]"
    assert main(["run", "--fast", "--view", "--set", short]) == 0
    out = capsys.readouterr().out
    assert "live view: http://127.0.0.1:" in out and "/?token=" in out
    assert "read-only view: http://127.0.0.1:" in out and "completed" in out


def test_a_view_on_another_address_warns(tmp_path, capsys, monkeypatch):
    from cadel.cli.main import main

    monkeypatch.chdir(tmp_path)
    short = "trajectory.segments=[{to_deg=10.0, duration_s=1.0},{to_deg=0.0, duration_s=1.0}]"
    assert main(["run", "--fast", "--view", "--view-host", "0.0.0.0", "--set", short]) == 0
    assert "warning: the live view listens on 0.0.0.0" in capsys.readouterr().err


def _raw_websocket(origin: str, token: str):
    """A client that completes the websocket handshake and then never reads: a stalled tab
    (a tiny receive buffer, so the server's sends back up at once)."""
    import base64
    import os
    import socket

    host, port = origin.removeprefix("http://").split(":")
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect((host, int(port)))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET /ws?token={token} HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    assert b"101" in s.recv(200).split(b"\r\n")[0]  # switched protocols; then nothing read
    return s


def test_a_client_that_never_reads_is_disconnected_and_bounds_nothing(view, monkeypatch):
    import time

    from cadel.view import server as srv_mod

    monkeypatch.setattr(srv_mod, "SEND_TIMEOUT_S", 1.0)
    srv, feed, ctl, _ = view
    sock = _raw_websocket(srv.origin, ctl.view_token)
    try:
        t_end = time.monotonic() + 5
        while not srv.app.state.clients and time.monotonic() < t_end:
            time.sleep(0.01)
        assert len(srv.app.state.clients) == 1
        # rows flow (a 100 Hz session); the stalled client's socket fills, its send waits
        k = 0
        t_end = time.monotonic() + 15
        while srv.app.state.clients and time.monotonic() < t_end:
            for _ in range(20):
                feed("row", _row(k))
                k += 1
            time.sleep(0.02)
        assert not srv.app.state.clients and srv.app.state.stalled == [1]
        # a reading client is served as before
        with wsc.connect(srv.origin.replace("http", "ws") + "/ws?token=" + ctl.view_token) as w:
            assert json.loads(w.recv())["fields"][0] == "phase"
            assert json.loads(w.recv())["rows"]
    finally:
        sock.close()


def test_more_pages_than_the_limit_are_turned_away(view, monkeypatch):
    from cadel.view import server as srv_mod

    monkeypatch.setattr(srv_mod, "MAX_CLIENTS", 2)
    srv, _, ctl, _ = view
    url = srv.origin.replace("http", "ws") + "/ws?token=" + ctl.view_token
    with wsc.connect(url) as a, wsc.connect(url) as b:
        a.recv()
        b.recv()
        with pytest.raises(Exception), wsc.connect(url) as c:  # noqa: B017 - closed: 1013
            c.recv()
