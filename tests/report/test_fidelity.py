"""The fidelity report (cadel.report.fidelity): logs beside the calibrated and the
datasheet model.

The logs are sessions on cadel's lock-step emulator carrying a "true" device other than
the scenario's (as in tests/identify/test_fit.py): a pwm-mode log to fit and a
position-stream log of the same truth held out.  The servo-loop prediction of a
position-stream log (the replay's batch through cadel.model.servo's law) is checked
against the emulated servos' Present PWM (the same law run by the emulator's firmware
one tick at a time, with its register table, sensing and goal handling; the law itself
is checked by hand in tests/model/test_servo.py): with the true device it reproduces
the logged PWM.  The metrics are checked against hand calculations and an AR(1)
process's closed-form autocorrelation; the page is parsed with :mod:`html.parser`.
"""

from __future__ import annotations

import base64
import math
from html.parser import HTMLParser

import numpy as np
import pytest
from hardware import log_damage  # tests/ is on sys.path (its conftest.py)
from identify import truth_logs

from cadel.identify.fit import output_error_fit, parse_free
from cadel.identify.logdata import load_logs
from cadel.identify.replay import make_segments, replay_outputs
from cadel.model.plant import DeviceModel
from cadel.report.fidelity import (
    LogComparison,
    SignalError,
    compare_log,
    fidelity_html,
    pooled_errors,
    residual_autocorrelation,
)

TRUTH = {
    "device.motor.rotor_inertia_kg_m2": 3.9e-8,
    "device.motor.no_load_speed_rpm": 50.0,
    "patient.forearm_mass_kg": 2.0,
}


def _emulated_log(path, *overrides):
    return truth_logs.emulated_log(path, TRUTH, log_damage.SHORT, *overrides)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("fidelity")
    fit_log = _emulated_log(d / "fit.jsonl", "session.cycles=3")
    held = _emulated_log(d / "held.jsonl", "session.mode=position-stream")
    return load_logs([fit_log, held])


@pytest.fixture(scope="module")
def fitted(logs):
    sc = logs[0].scenario
    return output_error_fit(logs[:1], [parse_free(k, sc) for k in TRUTH], segment_s=2.0)


@pytest.fixture(scope="module")
def comparisons(logs, fitted):
    models = {
        "calibrated": fitted.model,
        "datasheet": DeviceModel.from_scenario(logs[0].scenario),
    }
    return [
        compare_log(logs[0], models, role="fit", segment_s=2.0),
        compare_log(logs[1], models, role="held-out", segment_s=2.0),
    ]


def test_signal_error_is_mae_and_rms_over_the_measured_range():
    e = SignalError.of(np.array([0.0, 1.0, 2.0, 4.0, np.nan]), np.array([0.0, 1.0, 2.0, 3.0, 5.0]))
    # errors 0, 0, 0, 1 over 4 samples; measured range 3 over the samples compared
    assert e.mae == pytest.approx(0.25)
    assert e.nrmse == pytest.approx(0.5 / 3.0)
    assert (e.n, e.lost) == (4, 1)


def test_the_autocorrelation_of_an_ar1_residual_is_phi_to_the_lag():
    rng = np.random.default_rng(1)
    phi, L, S = 0.6, 400, 50
    r = np.zeros((L, S))
    for k in range(1, L):
        r[k] = phi * r[k - 1] + rng.standard_normal(S)
    z = np.zeros((L, S))
    c = LogComparison(
        "x",
        "fit",
        "pwm",
        _segments_stub(L, S),
        {"calibrated": {"motor_angle": r}},
        {"motor_angle": z},
        {},
        "",
    )
    ac = residual_autocorrelation([c], max_lag=5)
    assert ac[0] == pytest.approx(1.0)
    for k in range(1, 6):
        assert ac[k] == pytest.approx(phi**k, abs=0.02)


def _segments_stub(L, S):
    """A stand-in for a Segments with only what residual_autocorrelation reads."""

    class _S:
        n_segments, length = S, L

    return _S()


def test_the_servo_loop_reproduces_the_emulated_firmwares_pwm_with_the_true_device(logs):
    lg = logs[1]
    segs = make_segments([lg], 2.0)
    rows = segs.start_row[None, :] + 1 + np.arange(segs.length)[:, None]
    measured = lg.pwm_duty[rows].mean(axis=2)
    truth = DeviceModel.from_scenario(
        lg.scenario.with_overrides([f"{k}={v!r}" for k, v in TRUTH.items()])
    )
    true_pwm = replay_outputs(truth, segs).pwm_duty.mean(axis=2)
    data_pwm = replay_outputs(DeviceModel.from_scenario(lg.scenario), segs).pwm_duty.mean(axis=2)
    span = np.ptp(measured)
    nrmse_true = np.sqrt(np.mean((true_pwm - measured) ** 2)) / span
    nrmse_data = np.sqrt(np.mean((data_pwm - measured) ** 2)) / span
    assert np.ptp(measured) > 0.5  # the segments drive the servo hard
    assert nrmse_true < 0.01 < 0.05 < nrmse_data, (nrmse_true, nrmse_data)


def test_pwm_is_compared_in_position_stream_mode_only(comparisons):
    fit_c, held_c = comparisons
    assert "pwm" not in fit_c.measured and "pwm is the input in pwm mode" in fit_c.pwm_note.lower()
    assert "pwm" in held_c.measured and held_c.pwm_note == ""
    assert set(held_c.errors["calibrated"]) == {"motor_angle", "motor_speed", "pwm"}


def test_the_calibrated_model_is_closer_on_the_held_out_log(comparisons):
    held = comparisons[1]
    for sig in ("motor_angle", "motor_speed", "pwm"):
        cal, dat = held.errors["calibrated"][sig], held.errors["datasheet"][sig]
        assert cal.nrmse < 0.5 * dat.nrmse, (sig, cal, dat)
    # the metrics as computed by hand from the arrays
    th = held.predicted["calibrated"]["motor_angle"]
    meas = held.segments.theta_rad
    assert held.errors["calibrated"]["motor_angle"].mae == pytest.approx(
        float(np.mean(np.abs(th - meas)))
    )
    assert held.errors["calibrated"]["motor_angle"].nrmse == pytest.approx(
        float(np.sqrt(np.mean((th - meas) ** 2)) / (meas.max() - meas.min()))
    )
    pooled = pooled_errors(comparisons)
    assert pooled["calibrated"]["pwm"].n == held.errors["calibrated"]["pwm"].n


def test_the_residual_lag1_agrees_with_the_fits_own(comparisons, fitted):
    ac = residual_autocorrelation(comparisons[:1])
    assert ac.shape == (51,)
    assert ac[1] == pytest.approx(fitted.residual_autocorrelation, abs=1e-6)


class _Page(HTMLParser):
    """The report's structure: sections, tables, figures and their roles, links."""

    def __init__(self):
        super().__init__()
        self.section = None
        self.sections: dict[str, dict] = {}
        self.rows: list[str] = []
        self.images: list[str] = []
        self.external: list[str] = []
        self.fit_cells: list[str] = []
        self._table = None
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "section":
            self.section = a.get("id")
            self.sections[self.section] = {"figures": [], "tables": []}
        elif tag == "table":
            self._table = a.get("id") or a.get("data-role")
            if self.section:
                self.sections[self.section]["tables"].append(
                    (a.get("id"), a.get("class"), a.get("data-role"))
                )
        elif tag == "tr" and self._table == "parameters" and "data-key" in a:
            self.rows.append(a["data-key"])
        elif tag == "figure" and self.section:
            self.sections[self.section]["figures"].append(a.get("data-role"))
        elif tag == "img":
            self.images.append(a["src"])
        elif tag == "td" and self._table == "fit":
            self._cell = []
        for k in ("src", "href"):
            v = a.get(k)
            if v and not v.startswith("data:"):
                self.external.append(v)

    def handle_endtag(self, tag):
        if tag == "section":
            self.section = None
        elif tag == "table":
            self._table = None
        elif tag == "td" and self._cell is not None:
            self.fit_cells.append("".join(self._cell))
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def test_the_report_holds_the_parameter_table_and_separate_fit_and_held_out_figures(
    comparisons, fitted
):
    page = _Page()
    page.feed(fidelity_html(fitted, comparisons, base_source="the log's"))
    assert page.rows == list(TRUTH)
    assert not page.external  # self-contained
    for src in page.images:
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    fit_s, held_s = page.sections["fit-logs"], page.sections["held-out-logs"]
    assert fit_s["figures"] == ["fit"] and held_s["figures"] == ["held-out"]
    assert [t[2] for t in fit_s["tables"]] == ["fit"]
    assert [t[2] for t in held_s["tables"]] == ["held-out"]
    assert page.sections["fit-section"]["figures"] == ["autocorrelation"]
    # the fit's figures: how many simulations, the RMS before and after
    cells = dict(zip(page.fit_cells[::2], page.fit_cells[1::2], strict=True))
    assert cells["simulations run (each replays every segment)"] == str(fitted.n_simulations)
    assert float(cells["RMS motor-angle residual after [rad]"]) == pytest.approx(
        fitted.rms_final_rad, rel=1e-3
    )
    assert math.isfinite(float(cells["residual lag-1 autocorrelation"]))


def test_a_report_without_held_out_logs_says_so(comparisons, fitted):
    text = fidelity_html(fitted, comparisons[:1], base_source="the log's")
    page = _Page()
    page.feed(text)
    assert page.sections["held-out-logs"]["figures"] == []
    assert "No held-out log" in text
