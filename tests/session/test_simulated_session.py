"""A session on the simulated device runs on a simulated clock: as fast as it computes,
never on the wall clock."""

from __future__ import annotations

import time

import numpy as np
import pytest

from cadel.config import load_scenario
from cadel.hardware.device import SimulatedDevice
from cadel.hardware.log import read_log
from cadel.session import prepare_session, run_session

SHORT = (
    "trajectory.segments=[{to_deg=20.0, duration_s=2.0, pause_s=0.5},{to_deg=0.0, duration_s=2.0}]"
)


def _plan():
    return prepare_session(
        load_scenario(
            overrides=[
                SHORT,
                "session.rate_hz=100",
                "session.controller=pid-thesis",
                "session.stop_duration_s=0.05",
            ]
        )
    )


def test_a_simulated_session_never_sleeps_on_the_wall_clock(tmp_path, monkeypatch):
    plan = _plan()
    slept: list[float] = []
    monkeypatch.setattr(time, "sleep", lambda s: slept.append(s))
    res = run_session(
        plan, device=SimulatedDevice(plan.model, plan.dt_s), log_path=tmp_path / "s.jsonl"
    )
    assert res.completed, res.reason
    assert slept == []  # not one wall-clock sleep in a 5.5 s session
    lg = read_log(tmp_path / "s.jsonl")
    assert lg.header["clock"] == {"kind": "SimulatedClock", "realtime": False}
    # every period is exactly one control period of the clock
    per = lg.columns["loop_period_s"][1:]
    assert np.allclose(per, plan.dt_s, rtol=0, atol=1e-12)
    cyc = lg.columns["phase"] == "cycle"
    assert lg.columns["t_ref_s"][cyc][-1] == pytest.approx(4.5, abs=plan.dt_s)
