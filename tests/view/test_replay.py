"""``cadel view LOG``: a finished log, one still being written, one cut off by a crash.

The log is a real session's (the lock-step emulator); the growing and the truncated
ones are that log written out again in pieces, cut in the middle of lines, as a writer
that has not flushed the rest (or died) leaves it.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "hardware"))
from session_helpers import run_on_emulator, short_scenario

from cadel.errors import ConfigError
from cadel.hardware.log import read_log
from cadel.view import replay
from cadel.view.replay import LogFollower, ReplayView, read_header, replay_feed


@pytest.fixture(scope="module")
def session_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("replay") / "s.jsonl"
    out = run_on_emulator(short_scenario("pwm", "pid-thesis"), path)
    assert out.result.completed
    return path


def _page_rows(feed) -> list[list]:
    return feed.since(0)[1]


def test_a_finished_log_is_shown_whole_and_complete(session_log):
    log = read_log(session_log)
    feed, fol = replay_feed(session_log)
    rows = _page_rows(feed)
    every = feed.every
    assert every == 2  # 100 Hz log, 50 Hz page
    assert len(rows) == math.ceil(log.n_rows / every)
    t = feed.fields.index("t_s")
    assert rows[-1][t] == pytest.approx(log.columns["host_time_s"][(len(rows) - 1) * every])
    assert fol.state() == "complete" and fol.bad_lines == 0
    assert feed.status()["ended"]["reason"] == log.stop_reason
    assert "the log is complete" in feed.status()["log"]


def test_a_log_being_written_is_followed_to_its_end(session_log, tmp_path):
    dst = tmp_path / "growing.jsonl"
    data = session_log.read_bytes()
    dst.write_bytes(data[: data.index(b"\n") + 1])  # the header: the writer has just opened it
    view = ReplayView(dst)
    view.follower.start()
    seen_growing: list[int] = []

    def append() -> None:
        with dst.open("ab") as fh:
            body = data[data.index(b"\n") + 1 :]
            for i in range(0, len(body), 777):
                fh.write(body[i : i + 777])
                fh.flush()
                if i == 777 * 20:
                    time.sleep(0.5)  # the follower catches up mid-file
                    seen_growing.append(len(_page_rows(view.feed)))
                time.sleep(0.002)

    writer = threading.Thread(target=append)
    writer.start()
    writer.join(30)
    t_end = time.monotonic() + 10
    while view.follower.state() != "complete" and time.monotonic() < t_end:
        time.sleep(0.05)
    view.follower.stop()
    whole, _ = replay_feed(session_log)
    assert view.follower.state() == "complete"
    assert 0 < seen_growing[0] < len(_page_rows(whole))  # shown while it grew
    # and nothing lost or doubled: the same page rows (the filters' state carried over the
    # reads' boundaries, equal to the last bits of rounding)
    got, want = _page_rows(view.feed), _page_rows(whole)
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert g[0] == w[0] and g[1:] == pytest.approx(w[1:], rel=1e-9, abs=1e-12)
    assert view.follower.bad_lines == 0


def test_a_log_cut_off_by_a_crash_shows_its_complete_lines_and_says_so(
    session_log, tmp_path, monkeypatch
):
    data = session_log.read_bytes()
    lines = data.split(b"\n")
    # cut in the middle of row 300, with a damaged line (a torn write) at row 100
    cut = sum(len(x) + 1 for x in lines[:301]) + 17
    broken = bytearray(data[:cut])
    start_100 = sum(len(x) + 1 for x in lines[:101])
    broken[start_100 : start_100 + 5] = b"\x00\x00{[\x01"
    dst = tmp_path / "crashed.jsonl"
    dst.write_bytes(bytes(broken))
    monkeypatch.setattr(replay, "STALE_S", 0.2)
    feed, fol = replay_feed(dst)
    time.sleep(0.3)
    log = read_log(dst)  # the library's reader, independently
    assert not log.complete and log.torn_line
    assert fol.rows == log.n_rows and fol.bad_lines == log.bad_rows == 1
    assert fol.state() == "stale"
    note = fol.note()
    assert "ends without its end event" in note and "last line is cut off" in note
    assert "1 damaged lines skipped" in note
    assert feed.status()["ended"] is None


@pytest.mark.parametrize(
    "content,why",
    [
        (None, "does not exist"),
        (b"", "is empty"),
        (b"hello\n", "not JSON"),
        (b'{"columns": ["a"]', "header line is cut off"),
        (b'{"format": "x"}\n', "not a cadel session log's header"),
    ],
)
def test_a_file_that_is_not_a_log_is_refused_in_one_sentence(tmp_path, content, why):
    p = tmp_path / "x.jsonl"
    if content is not None:
        p.write_bytes(content)
    with pytest.raises(ConfigError, match=why):
        read_header(p)


def test_cadel_view_serves_a_log_read_only(session_log):
    httpx = pytest.importorskip("httpx")
    wsc = pytest.importorskip("websockets.sync.client")
    proc = subprocess.Popen(
        [sys.executable, "-m", "cadel", "view", str(session_log), "--for-s", "60"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith(f"view of {session_log}: http://127.0.0.1:"), line
        url = line.split(": ", 1)[1].strip()
        origin, token = url.split("/?token=")
        assert httpx.get(url).status_code == 200
        assert httpx.get(origin + "/").status_code == 403
        h = {"x-cadel-token": token, "origin": origin}
        r = httpx.post(origin + "/api/stop", headers=h)
        assert r.status_code == 403 and "replay" in r.json()["error"]
        with wsc.connect(origin.replace("http", "ws") + "/ws?token=" + token) as w:
            head = json.loads(w.recv())
            assert head["replay"] is True and head["control"] is False
            got = 0
            while got < math.ceil(read_log(session_log).n_rows / 2):
                got += len(json.loads(w.recv())["rows"])
    finally:
        proc.terminate()
        proc.wait(10)


def test_cadel_view_names_a_missing_log(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "cadel", "view", str(tmp_path / "nope.jsonl")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "does not exist" in r.stderr and "Traceback" not in r.stderr


def test_a_follower_ignores_a_partial_line_until_its_newline(session_log, tmp_path):
    from cadel.view.feed import ViewFeed
    from cadel.view.signals import ViewContext

    head = read_header(session_log)
    data = session_log.read_bytes()
    h = data.index(b"\n") + 1
    row_end = data.index(b"\n", h) + 1
    dst = tmp_path / "p.jsonl"
    dst.write_bytes(data[: h + 10])  # ten bytes of the first row
    ctx = ViewContext.from_header(head, str(dst))
    fol = LogFollower(dst, ViewFeed(ctx), len(ctx.columns), h)
    assert fol.read_available() == 0 and fol.rows + fol.events == 0
    with dst.open("ab") as fh:
        fh.write(data[h + 10 : row_end])
    # the line (an event: the monitors the short scenario disables) taken whole, once
    assert fol.read_available() == 1 and fol.events == 1 and fol.bad_lines == 0
