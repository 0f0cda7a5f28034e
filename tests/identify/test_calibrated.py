"""The calibrated scenario (cadel.identify.calibrated): the fit's values as a scenario file.

The file is read back by ``load_scenario`` from disk and compared, key by key, with
values from outside the writer: the fitted keys with the fit's own floats, every other
key with the scenario the session logged in its header (parsed with plain :mod:`json`),
or with the scenario file given as the base (parsed with :mod:`tomllib`).
"""

from __future__ import annotations

import json
import re
import tomllib

import numpy as np
import pytest
from hardware import log_damage  # tests/ is on sys.path (its conftest.py)
from identify import truth_logs

from cadel.config import default_scenario_text, load_scenario
from cadel.errors import ConfigError
from cadel.identify.calibrated import calibrated_scenario_text, significant_digits, toml_value
from cadel.identify.fit import OutputErrorFit, ParameterEstimate, output_error_fit, parse_free
from cadel.identify.logdata import load_logs
from cadel.model.plant import DeviceModel

#: The emulated ("true") device and the keys the fit is given free.
TRUTH = {
    "device.motor.rotor_inertia_kg_m2": 3.9e-8,
    "device.motor.no_load_speed_rpm": 50.0,
    "patient.forearm_mass_kg": 2.0,
}
IDENTIFIED = re.compile(
    r"^# identified: (\S+) ± (\S+) \(95 % interval (\S+)\.\.(\S+)\) from (.+?) "
    r"\(cadel identify, (\d{4}-\d\d-\d\d)\); was (\S+)$"
)


def _flat(d, prefix=""):
    """Nested plain data as dotted keys (lists of tables by index), written here."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(_flat(v, key))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for i, x in enumerate(v):
                out.update(_flat(x, f"{key}[{i}]"))
        else:
            out[key] = v
    return out


def _comment_of(text, key):
    """The ``# identified`` comment (continuation lines joined) just above ``key``'s line."""
    name = key.rsplit(".", 1)[1]
    lines = text.splitlines()
    i = next(i for i, ln in enumerate(lines) if ln.startswith(f"{name} = "))
    block = []
    j = i - 1
    while lines[j].startswith("#   "):
        block.insert(0, lines[j][4:])
        j -= 1
    block.insert(0, lines[j])
    return " ".join(block)


def _fake_fit(base, values, stderr=0.01):
    """An OutputErrorFit of given values (no optimisation): for the writer alone."""
    flat = dict(base.flat_items())
    params = tuple(
        ParameterEstimate(k, v, stderr * abs(v), float(flat[k]), v / 4, v * 4, False)
        for k, v in values.items()
    )
    sc = base.with_overrides([f"{k}={v!r}" for k, v in values.items()])
    return OutputErrorFit(
        parameters=params,
        scenario=sc,
        model=DeviceModel.from_scenario(sc),
        n_simulations=1,
        n_segments=1,
        n_residuals=10,
        rms_initial_rad=1.0,
        rms_final_rad=0.1,
        residual_autocorrelation=0.0,
        condition_number=1.0,
        correlation=np.eye(len(params)),
        wall_time_s=0.1,
        message="ok",
    )


@pytest.fixture(scope="module")
def truth_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("cal") / "truth.jsonl"
    return truth_logs.emulated_log(path, TRUTH, log_damage.SHORT, "session.cycles=3")


@pytest.fixture(scope="module")
def fitted(truth_log):
    logs = load_logs([truth_log])
    sc = logs[0].scenario
    return logs, output_error_fit(logs, [parse_free(k, sc) for k in TRUTH], segment_s=2.0)


def test_the_calibrated_file_reads_back_to_the_fit_and_keeps_the_logged_values(
    fitted, truth_log, tmp_path
):
    logs, fit = fitted
    text = calibrated_scenario_text(logs[0].scenario, fit, ["truth.jsonl"], date="2026-01-02")
    path = tmp_path / "calibrated.toml"
    path.write_text(text)
    back = load_scenario(path)
    got = dict(back.flat_items())
    logged = _flat(json.loads(truth_log.read_text().splitlines()[0])["scenario"])
    assert set(got) == set(logged)
    for key, value in logged.items():
        if key in TRUTH:
            assert got[key] == fit[key].value  # bit for bit
            assert got[key] != value
        else:
            assert got[key] == value, key
    # the fit found the emulated device (what makes the file worth writing)
    for key, true in TRUTH.items():
        assert got[key] == pytest.approx(true, rel=0.01)


def test_each_identified_value_is_commented_with_its_estimate_interval_and_logs(fitted):
    logs, fit = fitted
    text = calibrated_scenario_text(
        logs[0].scenario, fit, ["truth.jsonl", "other.jsonl"], date="2026-01-02"
    )
    assert text.count("# identified:") == len(TRUTH)
    for key in TRUTH:
        m = IDENTIFIED.match(_comment_of(text, key))
        assert m, _comment_of(text, key)
        value, se, lo, hi, logs_named, date, was = m.groups()
        p = fit[key]
        assert float(value) == pytest.approx(p.value, rel=1e-3)
        assert float(se) == pytest.approx(p.stderr, rel=0.06)  # 2 significant digits
        assert float(lo) == pytest.approx(p.value - 1.96 * p.stderr, rel=1e-4)
        assert float(hi) == pytest.approx(p.value + 1.96 * p.stderr, rel=1e-4)
        assert float(lo) < float(value) < float(hi)  # enough digits to tell them apart
        assert logs_named == "truth.jsonl, other.jsonl" and date == "2026-01-02"
        assert float(was) == pytest.approx(p.initial)
    # the default file's comments are kept above the keys
    assert "# XL430-W250-T at 12.0 V (ROBOTIS e-manual spec data)" in text


@pytest.mark.parametrize(
    "overrides",
    [
        (),
        ("device.friction.coulomb_nm=0.03", "simulation.coulomb_friction_nm=0.0"),
        (
            'trajectory.kind="via-points"',
            "trajectory.via_points=[{at_s=0.0, angle_deg=0.0},{at_s=2.0, angle_deg=20.0}]",
        ),
        (
            'controllers=[{name="my \\"pid\\"", method="pid-frequency", feedforward=true}]',
            'session.controller="my \\"pid\\""',
            'session.safety.disabled_monitors=["overrun"]',
            'simulation.plant_overrides=["patient.forearm_mass_kg=2.0"]',
        ),
    ],
)
def test_any_scenario_round_trips_with_only_the_fitted_values_changed(overrides, tmp_path):
    base = load_scenario(overrides=overrides)
    fit = _fake_fit(base, {"patient.forearm_mass_kg": 1.8712345678901234})
    path = tmp_path / "c.toml"
    path.write_text(calibrated_scenario_text(base, fit, ["a.jsonl"], date="2026-01-02"))
    got, want = dict(load_scenario(path).flat_items()), dict(base.flat_items())
    assert got.pop("patient.forearm_mass_kg") == 1.8712345678901234
    want.pop("patient.forearm_mass_kg")
    assert got == want


def _my_file():
    """The default file as a user edits it: a comment of theirs, a trailing comment, the
    rotor inertia left to its default."""
    text = default_scenario_text()
    text = text.replace(
        "forearm_mass_kg = 1.6\n", "forearm_mass_kg = 1.7   # weighed with the cuff\n"
    )
    text = text.replace(
        "forearm_length_m = 0.26\n", "# a comment of mine\nforearm_length_m = 0.27\n"
    )
    text = re.sub(r"rotor_inertia_kg_m2 = .*\n", "", text)
    return "# my patient, measured on 2026-01-01\n" + text


def test_a_scenario_file_is_edited_in_place_with_its_comments(tmp_path):
    src = _my_file()
    (tmp_path / "mine.toml").write_text(src)
    base = load_scenario(tmp_path / "mine.toml")
    fit = _fake_fit(
        base, {"patient.forearm_mass_kg": 2.05, "device.motor.rotor_inertia_kg_m2": 4.1e-8}
    )
    text = calibrated_scenario_text(src, fit, ["a.jsonl"], date="2026-01-02")
    lines = text.splitlines()
    for line in src.splitlines():
        if not line.startswith("forearm_mass_kg"):
            assert line in lines, line
    assert "forearm_mass_kg = 2.05   # weighed with the cuff" in lines
    # a key the file did not set goes first into its table, under its comment
    at = lines.index("[device.motor]")
    assert lines[at + 1].startswith("# identified: 4.1e-08 ± 4.1e-10")
    assert "rotor_inertia_kg_m2 = 4.1e-08" in lines[at + 2 : at + 4]
    path = tmp_path / "c.toml"
    path.write_text(text)
    got = dict(load_scenario(path).flat_items())
    want = _flat(tomllib.loads(src))
    assert got["patient.forearm_mass_kg"] == 2.05
    assert got["device.motor.rotor_inertia_kg_m2"] == 4.1e-8
    for k in set(want) - {"patient.forearm_mass_kg"}:
        assert got[k] == want[k], k
    assert _flat(tomllib.loads(text)).keys() - want.keys() == {"device.motor.rotor_inertia_kg_m2"}


def test_a_file_without_the_table_gets_it_at_its_end_with_its_comments_kept(tmp_path):
    src = "# a comment of mine\n" + default_scenario_text()
    src = src[: src.index("[device.motor]")] + src[src.index("[device.gearbox]") :]
    (tmp_path / "mine.toml").write_text(src)
    base = load_scenario(tmp_path / "mine.toml")
    fit = _fake_fit(base, {"device.motor.no_load_speed_rpm": 55.5})
    text = calibrated_scenario_text(src, fit, ["a.jsonl"])
    lines = text.splitlines()
    assert "# a comment of mine" in lines
    at = lines.index("[device.motor]")
    assert at > lines.index("[emulator]")  # appended after the file's last table
    assert lines[at + 1].startswith("# identified: 55.5")
    path = tmp_path / "c.toml"
    path.write_text(text)
    got, want = dict(load_scenario(path).flat_items()), dict(base.flat_items())
    assert got.pop("device.motor.no_load_speed_rpm") == 55.5
    want.pop("device.motor.no_load_speed_rpm")
    assert got == want


def test_a_fitted_key_outside_device_and_patient_is_refused():
    base = load_scenario()
    fit = _fake_fit(base, {"simulation.measurement_delay_s": 0.002})
    with pytest.raises(ConfigError, match=r"simulation.measurement_delay_s is not a device or"):
        calibrated_scenario_text(base, fit, ["a.jsonl"])


def test_a_fit_made_on_another_scenario_is_refused():
    fit = _fake_fit(load_scenario(), {"patient.forearm_mass_kg": 2.0})
    other = load_scenario(overrides=["patient.forearm_length_m=0.3"])
    with pytest.raises(ConfigError, match=r"differs from the base scenario in patient"):
        calibrated_scenario_text(other, fit, ["a.jsonl"])


def test_values_are_written_as_toml_that_reads_back_exactly():
    values = [0.1, 1e-300, 3.911060171830097e-08, -0.0, 12, True, 'a"b\\c\n\x7f', [1.5, [2]]]
    for v in values:
        assert tomllib.loads(f"x = {toml_value(v)}")["x"] == v
    assert tomllib.loads(f"x = {toml_value(float('inf'))}")["x"] == float("inf")


def test_significant_digits_tell_the_interval_ends_apart():
    for value, se in [(50.006, 0.00034), (3.9e-8, 1.4e-11), (2.0, 0.3), (1.0, 1e-9)]:
        d = significant_digits(value, value - 1.96 * se, value + 1.96 * se)
        lo, hi = f"{value - 1.96 * se:.{d}g}", f"{value + 1.96 * se:.{d}g}"
        assert lo != hi and 4 <= d <= 15
    assert significant_digits(1.0, 1.0, 1.0) == 4


def test_the_default_file_keeps_its_comments_when_written_whole():
    text = calibrated_scenario_text(
        load_scenario(), _fake_fit(load_scenario(), {"patient.forearm_mass_kg": 1.9}), ["a"]
    )
    default = default_scenario_text()
    kept = [ln for ln in default.splitlines()[1:] if ln.startswith("#")]
    missing = [ln for ln in kept if ln not in text]
    # only comments that stand on their own (not above a key or a table) are left out
    assert len(missing) <= 3, missing


def test_a_measured_servo_divisor_is_written_into_an_older_file_without_the_table(tmp_path):
    """A scenario file from before [device.servo]: the divisor cadel identify measured
    is added with its comment, and the file's own comments and values stay."""
    src = "# my device\n" + default_scenario_text()
    src = src[: src.index("[device.servo]")] + src[src.index("[patient]") :]
    (tmp_path / "old.toml").write_text(src)
    base = load_scenario(tmp_path / "old.toml")
    key = "device.servo.position_p_gain_divisor"
    fit = _fake_fit(base.with_overrides([f"{key}=256"]), {"patient.forearm_mass_kg": 2.0})
    why = "measured: the servos' position loop divides KPP(TBL) by 256; was 128"
    text = calibrated_scenario_text(src, fit, ["bam.jsonl"], measured={key: why})
    lines = text.splitlines()
    assert "# my device" in lines
    at = lines.index("[device.servo]")
    assert lines[at + 1] == f"# {why}" and lines[at + 2] == "position_p_gain_divisor = 256"
    path = tmp_path / "c.toml"
    path.write_text(text)
    sc = load_scenario(path)
    assert sc.device.servo.position_p_gain_divisor == 256
    assert sc.device.servo.position_d_gain_divisor == 16  # the rest of the table: defaults
