"""Metrics accumulated in the loop against numpy's metrics of the full record.

:func:`cadel.sim.engine.simulate_metrics` runs the same loop as
:func:`cadel.sim.engine.simulate` without keeping a record; each of its metrics must be
the one :func:`cadel.sim.metrics.run_metrics` computes with numpy from the record of the
same rows (an independent implementation of every definition: coverage, windows, jerk,
tension), for complete, partial and mixed batches.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from cadel.control.factory import design_all
from cadel.model.load import ForearmLoad
from cadel.model.plant import DeviceModel, NonlinearPlant
from cadel.sim._stream import STREAM_METRICS, stream_inputs
from cadel.sim.engine import SimOptions, simulate, simulate_metrics
from cadel.sim.imperfections import ideal_scenario
from cadel.sim.metrics import METRIC_KEYS, run_metrics
from cadel.trajectory.plan import plan_trajectory


def _agree(recorded: dict, streamed: dict) -> list[str]:
    bad = []
    for key in STREAM_METRICS:
        a, b = recorded[key], streamed[key]
        if isinstance(a, bool) or isinstance(b, bool):
            if a is not b:
                bad.append(f"{key}: {a} != {b}")
        elif math.isnan(a) or math.isnan(b):
            if not (math.isnan(a) and math.isnan(b)):
                bad.append(f"{key}: {a} != {b}")
        elif b != pytest.approx(a, rel=1e-9, abs=1e-12):
            bad.append(f"{key}: {a} != {b}")
    return bad


def _both(scenario, name, loads=None, **opt):
    model = DeviceModel.from_scenario(scenario)
    traj = plan_trajectory(scenario, model)
    design = design_all(scenario, model, [name])[0]
    plant = NonlinearPlant(model, loads=loads) if loads else NonlinearPlant(model)
    opts = SimOptions.from_scenario(scenario, **opt)
    res = simulate(design.controller, plant, traj, options=opts)
    streamed = simulate_metrics(design.controller, plant, traj, options=opts)
    assert streamed is not None
    return [run_metrics(res, j) for j in range(res.rows)], streamed


def _loads(model: DeviceModel, masses_kg) -> list[ForearmLoad]:
    return [replace(model.load, mass_kg=float(m)) for m in masses_kg]


def test_a_batch_of_realistic_runs_streams_numpys_metrics(scenario):
    # the default device: quantised encoder and speed, 1 ms delay, dry friction
    model = DeviceModel.from_scenario(scenario)
    masses = model.load.mass_kg * np.array([0.7, 1.0, 1.25, 1.6])
    recorded, streamed = _both(scenario, "pid-spec+ff", _loads(model, masses))
    for r, s in zip(recorded, streamed, strict=True):
        assert r["partial"] is False and r["stable"] is True
        assert _agree(r, s) == []
    # and the rows differ (the comparison is not of four copies of one run)
    peaks = [s["peak_error_elbow_deg"] for s in streamed]
    assert len(set(peaks)) == len(peaks)


def test_a_run_that_ends_at_the_geometric_limit_streams_its_covered_part(scenario):
    # as tests/sim/test_run_events.py: the PID sampled at 10 Hz is unstable and ends at
    # 39 s, having lost tracking on the way
    sc = ideal_scenario(scenario).with_overrides(["simulation.controller_rate_hz=10"])
    (r,), (s,) = _both(sc, "pid-spec")
    assert r["partial"] is True and s["partial"] is True
    assert s["stable"] is False
    assert s["covers_s"] == pytest.approx(r["covers_s"])
    assert s["lost_tracking_at_s"] == r["lost_tracking_at_s"]
    assert math.isfinite(s["lost_tracking_at_s"])
    assert _agree(r, s) == []


def test_rows_of_one_batch_end_apart(scenario):
    # the unstable 10 Hz loop on two forearms: the nominal one ends at the geometric
    # limit, the lighter one does not; each row's metrics cover its own part of the cycle
    sc = ideal_scenario(scenario).with_overrides(["simulation.controller_rate_hz=10"])
    model = DeviceModel.from_scenario(sc)
    masses = model.load.mass_kg * np.array([1.0, 0.5])
    recorded, streamed = _both(sc, "pid-spec", _loads(model, masses))
    assert [s["partial"] for s in streamed] == [True, False]
    assert streamed[0]["covers_s"] < streamed[1]["covers_s"]
    for r, s in zip(recorded, streamed, strict=True):
        assert _agree(r, s) == []


def test_metrics_it_does_not_stream_are_nan_not_guessed(scenario):
    _, (s,) = _both(ideal_scenario(scenario), "pid-spec")
    for key in set(METRIC_KEYS) - set(STREAM_METRICS) - {"events"}:
        v = s[key]
        assert isinstance(v, float) and math.isnan(v), key


def test_overlapping_reversal_windows_fall_back_to_the_record(model):
    # two windows overlap when a moving segment is shorter than a sample (the planner
    # refuses such a motion, a trajectory built by hand need not): the streamed metrics
    # cannot give each sample one window and say so (None)
    from types import SimpleNamespace

    def piece(t0, c):
        return SimpleNamespace(coeffs=c, duration_s=0.01, t_end_s=t0 + 0.01)

    traj = SimpleNamespace(pieces=[piece(0.0, (0.0, 1.0)), piece(0.01, (0.01, -1.0))])
    t = np.arange(0, 4) * 0.02
    assert stream_inputs(t, np.zeros(4), traj, model.geometry) is None
    # one such segment alone is fine
    one = SimpleNamespace(pieces=[piece(0.0, (0.0, 1.0))])
    assert stream_inputs(t, np.zeros(4), one, model.geometry) is not None
