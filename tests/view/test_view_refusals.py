"""The view's actions refused while a session runs: nothing stops, every refusal is logged.

A session on the lock-step emulator runs at most at real time (``pace = 1``, 100 Hz, two
4.5 s cycles) with the view; once it is in its cycle phase a client thread POSTs
``/api/stop`` and ``/api/torque-off`` as an intruder would: without the token, with a
wrong one, with the read-only token, and with the control token from a foreign
``Origin``.  Checked: each request gets 403; the session completes as planned (neither
the view's stop nor its torque off); the session log holds one ``view-refused`` event per
request, with its action and the reason, in the order sent.

Time enters only as a margin: the 8 requests take a few tens of milliseconds and the
cycles 9 s of real time; the client checks the session was still in its cycle phase
after the last answer (the refusals are logged by the loop's thread at its next row).
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import pytest

httpx = pytest.importorskip("httpx")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "hardware"))
from session_helpers import calibrate_emulator, lockstep_rig, short_scenario  # noqa: E402

from cadel.hardware.log import log_columns, read_log  # noqa: E402
from cadel.session import prepare_session, run_session  # noqa: E402
from cadel.view.live import STOP_REASON, TORQUE_OFF_REASON, LiveView  # noqa: E402

EVIL = "http://evil.example"
#: (the request's headers, the reason logged): "CONTROL" and "VIEW" stand for the tokens.
INTRUDERS = [
    ({}, "no token"),
    ({"x-cadel-token": "not-the-token"}, "a wrong token"),
    ({"x-cadel-token": "VIEW"}, "the read-only token"),
    ({"x-cadel-token": "CONTROL", "origin": EVIL}, f"a foreign Origin {EVIL!r}"),
]
ACTIONS = ("stop", "torque-off")


@pytest.mark.realtime
def test_refused_actions_change_nothing_in_a_running_session_and_are_logged(tmp_path):
    plan = prepare_session(short_scenario("pwm", "pid-thesis", "session.cycles=2"))
    view = LiveView(plan).start()
    tokens = {"CONTROL": view.control.token, "VIEW": view.control.view_token}
    answers: list[tuple[str, str, int]] = []
    after: dict[str, str] = {}
    i_phase = log_columns(plan.setup.n_motors, plan.mode).index("phase")
    phase = [""]

    def follow(kind: str, payload) -> None:  # the session's phase, row by row
        if kind == "row":
            phase[0] = payload[i_phase]

    def intrude() -> None:
        t_end = time.monotonic() + 60
        while phase[0] != "cycle":
            if time.monotonic() > t_end:
                return
            time.sleep(0.02)
        with httpx.Client(base_url=view.server.origin, timeout=10.0) as client:
            for action in ACTIONS:
                for headers, why in INTRUDERS:
                    h = {k: tokens.get(v, v) for k, v in headers.items()}
                    r = client.post(f"/api/{action}", headers=h)
                    answers.append((action, why, r.status_code))
        after["phase"] = phase[0]

    try:
        with lockstep_rig(plan) as rig:
            cal = calibrate_emulator(rig, plan)
            rig.clock.pace = 1.0  # at most real time, from now on
            args = view.run_session_arguments()
            args["log_listeners"] = (*args["log_listeners"], follow)
            th = threading.Thread(target=intrude)
            th.start()
            res = run_session(
                plan, device=rig.bus(), log_path=tmp_path / "r.jsonl", calibration=cal, **args
            )
            th.join(30)
    finally:
        view.stop()

    sent = [(a, why) for a in ACTIONS for _, why in INTRUDERS]
    assert answers == [(a, why, 403) for a, why in sent]
    assert after.get("phase") == "cycle", after  # all answered while the cycles ran

    assert res.completed and res.violation is None and not res.interrupted, res.reason
    assert res.reason not in (STOP_REASON, TORQUE_OFF_REASON)
    assert not view.stop_request.is_set() and not view.torque_off_request.is_set()
    assert view.stop_reason == []

    log = read_log(tmp_path / "r.jsonl")
    refused = log.events_named("view-refused")
    assert [(e["action"], e["reason"].split(" (from")[0]) for e in refused] == sent, refused
    assert log.events_named("interrupt") == []
