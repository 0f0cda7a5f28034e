"""``cadel run --view`` on the lock-step emulator: the page's Stop reaches the loop.

The session runs at most at real time (``pace = 1``) so that a client thread acts while
it runs; the check counts control periods from the moment the view's process received
the click (it stamps it with the loop's period, shared in memory) to the loop's stop, so
it does not depend on the machine's load.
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

from cadel.hardware.log import read_log  # noqa: E402
from cadel.session import prepare_session, run_session  # noqa: E402
from cadel.view.live import STOP_REASON, LiveView  # noqa: E402


@pytest.mark.realtime
def test_stop_from_the_view_ends_the_motion_through_the_controlled_stop(tmp_path):
    plan = prepare_session(short_scenario("pwm", "pid-thesis"))
    view = LiveView(plan).start()

    def click() -> None:
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end:
            if view.loop_period > 100:  # the cycle phase (settle: 50 periods)
                time.sleep(0.5)
                h = {"x-cadel-token": view.control.token, "origin": view.server.origin}
                httpx.post(view.server.origin + "/api/stop", headers=h)
                return
            time.sleep(0.02)

    try:
        with lockstep_rig(plan) as rig:
            cal = calibrate_emulator(rig, plan)
            rig.clock.pace = 1.0
            th = threading.Thread(target=click)
            th.start()
            res = run_session(
                plan,
                device=rig.bus(),
                log_path=tmp_path / "v.jsonl",
                calibration=cal,
                **view.run_session_arguments(),
            )
            th.join(10)
    finally:
        view.stop()
    assert res.reason == STOP_REASON and res.interrupted
    log = read_log(tmp_path / "v.jsonl")
    stop = log.events_named("interrupt")[0]
    assert stop["reason"] == STOP_REASON
    # the view's process stamps the click with the loop's period at its arrival
    clicked = view.click_period
    assert clicked is not None and 0 <= stop["period"] - clicked <= 2, (stop["period"], clicked)
    assert set(log.columns["phase"][stop["period"] + 1 :]) == {"stop"}  # the controlled stop
    assert res.stop.ok
