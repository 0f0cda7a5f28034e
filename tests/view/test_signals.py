"""What the page derives from a log, checked against what does not come from the view.

* each gauge's use of its limit against the :class:`~cadel.hardware.safety.SafetyMonitor`
  that stopped a session on the emulator: below 1 on every row before the trip, above 1
  at the row that tripped it (the faults are those of ``tests/hardware/test_safety.py``);
* the cable tension the page plots against the emulated cables' own force, with an arm
  40 % heavier than the session's model;
* the EMG envelope the page plots against the report's zero-phase envelope of the same
  samples, and the patient-resists gauge against the monitor's trip.
"""

from __future__ import annotations

import json
import math
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "hardware"))
from session_helpers import (
    calibrate_emulator,
    lockstep_rig,
    run_on_emulator,
    short_scenario,
)
from test_safety import CASES

from cadel.hardware.log import read_log
from cadel.session import prepare_session, run_session
from cadel.view.replay import read_header, replay_feed
from cadel.view.signals import RowDeriver, ViewContext


def per_row(path: Path) -> tuple[dict[str, list[float]], RowDeriver]:
    """Each gauge's use at every row of a log (the rows fed one by one)."""
    d = RowDeriver(ViewContext.from_header(read_header(path), str(path)))
    uses: dict[str, list[float]] = defaultdict(list)
    k = 0
    with path.open() as fh:
        next(fh)
        for line in fh:
            v = json.loads(line)
            if isinstance(v, list):
                d.rows([v], 1, k)
                k += 1
                for g, x in d.gauges.items():
                    uses[g].append(math.nan if x["use"] is None else x["use"])
            elif v.get("event") == "sensor":
                d.sensor_event(v)
    return uses, d


@pytest.mark.parametrize(
    "monitor",
    ["range-of-motion", "speed", "tracking-error", "disagreement", "input-voltage", "temperature"],
)
def test_a_gauge_reaches_1_where_its_monitor_trips_and_not_before(monitor, tmp_path):
    inject, extra, stop = CASES[monitor]
    sc = short_scenario("pwm", "pid-thesis", f"session.stop={stop}", *extra)
    out = run_on_emulator(sc, tmp_path / "s.jsonl", inject=inject, at_s=0.5)
    assert out.result.violation is not None and out.result.violation.monitor == monitor
    det = int(out.log.events_named("safety-stop")[0]["period"])
    uses, _ = per_row(tmp_path / "s.jsonl")
    u = np.asarray(uses[monitor])
    assert np.nanmax(u[:det]) <= 1.0, (np.nanargmax(u[:det]), np.nanmax(u[:det]))
    assert u[det] > 1.0, u[det - 3 : det + 1]
    # the others stayed inside their limits (the monitors check in a fixed order: the
    # tripped one was the first violated)
    for g, other in uses.items():
        if g != monitor and g != "overrun":
            assert np.nanmax(np.asarray(other)[:det]) <= 1.0, g


def test_the_tension_the_page_plots_follows_the_emulated_cables(tmp_path):
    plan = prepare_session(short_scenario("pwm", "pid-thesis"))
    heavy = plan.model.with_load(mass_kg=1.4 * plan.model.load.mass_kg)
    truth: list[tuple[float, float, float]] = []
    with lockstep_rig(plan, model=heavy) as rig:
        phys = rig.emu.physics
        rig.emu.add_tick_listener(
            lambda t, _a: truth.append((t, *map(float, phys.cable_tension_n)))
        )
        cal = calibrate_emulator(rig, plan)
        res = run_session(plan, device=rig.bus(), log_path=tmp_path / "t.jsonl", calibration=cal)
    assert res.completed
    feed, _ = replay_feed(tmp_path / "t.jsonl", page_rate_hz=100.0)
    _, rows, _ = feed.since(0)
    f = list(feed.fields)
    cyc = [r for r in rows if r[0] == "cycle"]
    t = np.array([r[f.index("t_s")] for r in cyc])
    est = np.array([[r[f.index(f"tension_n_{k}")] for k in (1, 2)] for r in cyc], dtype=float)
    tt = np.asarray(truth)
    true = np.column_stack([np.interp(t, tt[:, 0], tt[:, k]) for k in (1, 2)])
    rms = float(np.sqrt(np.mean((est - true) ** 2)))
    # measured 0.69 N RMS of 11.7 N (the velocity's filtered derivative for the rotor's
    # inertia term; 1.0 N without it); a page that predicted from the model's arm would
    # be 40 % low
    print(f"tension: {rms:.2f} N RMS of {np.mean(true):.1f} N")
    assert rms < 0.08 * float(np.mean(true)), rms
    assert abs(np.mean(est) - np.mean(true)) < 0.05 * np.mean(true)


def test_the_emg_envelope_and_the_patient_resists_gauge_follow_the_monitor(tmp_path):
    from cadel.report.session_sensors import analyse_sensors
    from cadel.session.sensors import build_sources, recorded_streams

    sensors = ("sensors.imu.source=emulated", "sensors.emg.source=emulated")
    plan = prepare_session(short_scenario("pwm", "pid-thesis", *sensors))
    with lockstep_rig(plan) as rig:
        cal = calibrate_emulator(rig, plan)
        t_on = rig.emu.clock_s + 0.5 + 1.2  # 1.2 s into the flexion
        patient = plan.scenario.with_overrides(
            [f"sensors.emulated.resist_at_s=[{t_on}]", "sensors.emulated.resist_duration_s=2.0"]
        )
        sources = build_sources(patient, rig.emu, rig.clock)
        res = run_session(
            plan,
            device=rig.bus(),
            log_path=tmp_path / "e.jsonl",
            calibration=cal,
            sensor_sources=sources,
        )
    assert res.violation is not None and res.violation.monitor == "patient-resists"
    path = tmp_path / "e.jsonl"
    uses, d = per_row(path)
    det = int(read_log(path).events_named("safety-stop")[0]["period"])
    u = np.asarray(uses["patient-resists"])
    # above the threshold for the dwell (0.3 s) before the trip, and never before that
    assert np.all(u[det - 25 : det + 1] > 1.0), u[det - 30 : det + 1]
    assert np.nanmax(u[: det - 35]) < 1.0
    assert np.nanmax(np.asarray(uses["sensor-lost"])[:det]) < 1.0
    # the page's causal envelope against the report's zero-phase one of the same samples
    log = read_log(path)
    an = analyse_sensors(recorded_streams(log), log.columns, log.events, plan.scenario)
    peak_report = float(np.max(an.emg_envelope_mvc))
    peak_view = max(d.emg_peaks)
    print(f"EMG peak: view {peak_view:.3f}, report {peak_report:.3f} of MVC")
    assert peak_view == pytest.approx(peak_report, rel=0.15), (peak_view, peak_report)
