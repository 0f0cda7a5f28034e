"""``cadel identify``: calibrated.toml, report.html and fit.json from session logs.

End to end on cadel's lock-step emulator carrying a "true" device other than the
scenario's (rotor inertia +30 %, no-load speed -18 %, forearm +25 %): a pwm-mode log of
three short cycles to fit, and a position-stream log of the same truth held out.  Every
bad input is exactly one ``error:`` line on stderr, exit status 2, and nothing written
(an earlier output folder is left as it was).
"""

from __future__ import annotations

import json
import re
import tomllib

import pytest
from hardware import log_damage  # tests/ is on sys.path (its conftest.py)
from identify import truth_logs

from cadel.cli.main import main
from cadel.config import load_scenario
from cadel.errors import ConfigError
from cadel.session.emulated import emulated_device

TRUTH = {
    "device.motor.rotor_inertia_kg_m2": 3.9e-8,
    "device.motor.no_load_speed_rpm": 50.0,
    "patient.forearm_mass_kg": 2.0,
}


def _emulated_log(path, *overrides):
    return truth_logs.emulated_log(path, TRUTH, log_damage.SHORT, *overrides)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("identify")
    return (
        _emulated_log(d / "fit.jsonl", "session.cycles=3"),
        _emulated_log(d / "held.jsonl", "session.mode=position-stream"),
    )


@pytest.fixture(scope="module")
def steps_log(tmp_path_factory):
    """The pwm-steps experiment (doublets of 1.5 V and 3 V) on the same true device."""
    from cadel.session.experiments import plan_experiment, run_experiment

    sc = load_scenario(overrides=["session.stop_duration_s=0.05"])
    dev = emulated_device(sc, overrides=[f"{k}={v!r}" for k, v in TRUTH.items()])
    plan = plan_experiment(
        sc, "pwm-steps", ["amplitudes_v=1.5,3", "step_s=0.6", "coast_s=0.2", "rest_s=0.3"]
    )
    (res,) = run_experiment(
        plan,
        log_path=tmp_path_factory.mktemp("steps") / "steps.jsonl",
        emulator_pace=0.0,
        emulator_in_process=True,
        emulated_device=dev,
    )
    assert res.completed, res.reason
    return res.log_path


def _run(capsys, *argv):
    rc = main(["identify", *map(str, argv)])
    cap = capsys.readouterr()
    assert "Traceback" not in cap.out + cap.err
    return rc, cap.out, [ln for ln in cap.err.splitlines() if ln.strip()]


@pytest.fixture(scope="module")
def identified(logs, tmp_path_factory):
    """One run of the command: a log to fit and one held out (given among the LOGs)."""
    out = tmp_path_factory.mktemp("run") / "identify"
    fit_log, held = logs
    rc = main(["identify", str(fit_log), str(held), "--holdout", str(held), "--out", str(out)])
    assert rc == 0
    return out


def test_the_three_files_are_written(identified, logs):
    assert sorted(p.name for p in identified.iterdir()) == [
        "calibrated.toml",
        "fit.json",
        "report.html",
    ]
    assert not list(identified.parent.glob(".identify.*"))  # no temporary sibling left


def test_the_calibrated_scenario_holds_the_emulated_device(identified, logs):
    sc = load_scenario(identified / "calibrated.toml")
    flat = dict(sc.flat_items())
    logged = json.loads(logs[0].read_text().splitlines()[0])["scenario"]
    raw = tomllib.loads((identified / "calibrated.toml").read_text())
    for key, true in TRUTH.items():
        assert flat[key] == pytest.approx(true, rel=0.01), key
    assert raw["patient"]["forearm_length_m"] == logged["patient"]["forearm_length_m"]
    assert raw["device"]["motor"]["stall_torque_nm"] == logged["device"]["motor"]["stall_torque_nm"]
    assert raw["session"]["cycles"] == 3  # the logged session's, not the default's
    text = (identified / "calibrated.toml").read_text()
    assert text.count("# identified:") == 3 and "from fit.jsonl" in text


def test_fit_json_holds_the_parameters_logs_metrics_and_costs(identified, logs):
    fit = json.loads((identified / "fit.json").read_text())
    assert [p["key"] for p in fit["parameters"]] == list(TRUTH)
    for p in fit["parameters"]:
        assert p["value"] == pytest.approx(TRUTH[p["key"]], rel=0.01)
        lo, hi = p["interval_95"]
        assert lo == pytest.approx(p["value"] - 1.96 * p["stderr"])
        assert hi == pytest.approx(p["value"] + 1.96 * p["stderr"])
    assert fit["logs"]["fit"] == [str(logs[0])] and fit["logs"]["held_out"] == [str(logs[1])]
    assert 4 <= fit["n_simulations"] <= 400
    assert 0 < fit["wall_time_s"] <= 30.0  # the bound (for a 3-minute session)
    assert fit["cadel_version"]
    assert len(fit["residual_autocorrelation_lags"]) == 51
    per_log = {m["log"]: m for m in fit["metrics"]["per_log"]}
    assert per_log["fit.jsonl"]["role"] == "fit"
    assert per_log["held.jsonl"]["role"] == "held-out"
    held = fit["metrics"]["held_out"]
    for sig in ("motor_angle", "motor_speed", "pwm"):
        cal, dat = held["calibrated"][sig]["nrmse"], held["datasheet"][sig]["nrmse"]
        assert cal < 0.5 * dat, (sig, cal, dat)
    assert "pwm" not in fit["metrics"]["fit"]["calibrated"]  # the input in pwm mode


def test_the_report_names_the_simulations_and_shows_both_roles(identified):
    text = (identified / "report.html").read_text()
    fit = json.loads((identified / "fit.json").read_text())
    assert re.search(
        rf"simulations run \(each replays every segment\)</td><td>{fit['n_simulations']}<", text
    )
    assert '<section id="fit-logs">' in text and '<section id="held-out-logs">' in text
    assert '<figure data-role="held-out">' in text


def test_the_summary_gives_each_parameter_and_the_held_out_nrmse(logs, tmp_path, capsys):
    rc, out, err = _run(capsys, logs[0], "--holdout", logs[1], "--out", tmp_path / "o")
    assert rc == 0, err
    for key in TRUTH:
        assert re.search(rf"^  {re.escape(key)} = \S+ ± \S+", out, flags=re.M), out
    assert re.search(r"^\d+ simulations in \d+\.\d s", out, flags=re.M)
    assert "held-out NRMSE of the calibrated model: motor angle" in out
    # an extra --holdout path (not among the LOGs) is held out too
    fit = json.loads((tmp_path / "o" / "fit.json").read_text())
    assert fit["logs"]["fit"] == [str(logs[0])] and fit["logs"]["held_out"] == [str(logs[1])]


def test_one_amplitude_of_an_experiment_is_held_out_by_its_phases(steps_log, tmp_path, capsys):
    out = tmp_path / "o"
    held = ("phase=doublet+3V", "phase=doublet-3V")
    rc, _, err = _run(
        capsys,
        steps_log,
        "--holdout",
        held[0],
        "--holdout",
        held[1],
        "--segment-s",
        "0.5",
        "--out",
        out,
    )
    assert rc == 0, err
    fit = json.loads((out / "fit.json").read_text())
    assert fit["logs"]["held_out_phases"] == ["doublet+3V", "doublet-3V"]
    assert "doublet+3V" not in fit["logs"]["fit_phases"]
    assert "doublet+1.5V" in fit["logs"]["fit_phases"]
    roles = {m["log"]: m["role"] for m in fit["metrics"]["per_log"]}
    assert roles == {"steps.jsonl": "fit", "steps.jsonl [doublet+3V, doublet-3V]": "held-out"}
    held_m = fit["metrics"]["held_out"]
    assert (
        held_m["calibrated"]["motor_angle"]["nrmse"]
        < 0.1 * held_m["datasheet"]["motor_angle"]["nrmse"]
    )
    for p in fit["parameters"]:
        assert p["value"] == pytest.approx(TRUTH[p["key"]], rel=0.05), p


def test_one_run_of_an_experiment_is_held_out_by_its_parameter(steps_log, logs, tmp_path, capsys):
    out = tmp_path / "o"
    rc, _, err = _run(
        capsys, logs[0], steps_log, "--holdout", "step_s=0.6", "--segment-s", "0.5", "--out", out
    )
    assert rc == 0, err
    fit = json.loads((out / "fit.json").read_text())
    assert fit["logs"]["fit"] == [str(logs[0])] and fit["logs"]["held_out"] == [str(steps_log)]


def test_an_experiment_is_held_out_by_its_name(steps_log, logs, tmp_path, capsys):
    out = tmp_path / "o"
    rc, _, err = _run(
        capsys,
        logs[0],
        steps_log,
        "--holdout",
        "name=pwm-steps",
        "--segment-s",
        "0.5",
        "--out",
        out,
    )
    assert rc == 0, err
    fit = json.loads((out / "fit.json").read_text())
    assert fit["logs"]["held_out"] == [str(steps_log)]


def test_a_base_scenario_file_keeps_its_comments(logs, tmp_path, capsys):
    from cadel.config import default_scenario_text

    mine = tmp_path / "mine.toml"
    mine.write_text("# the patient of room 3\n" + default_scenario_text())
    out = tmp_path / "o"
    rc, _, err = _run(capsys, logs[0], "--scenario", mine, "--out", out)
    assert rc == 0, err
    text = (out / "calibrated.toml").read_text()
    assert "# the patient of room 3" in text.splitlines()
    got = dict(load_scenario(out / "calibrated.toml").flat_items())
    base = dict(load_scenario(mine).flat_items())
    for key, value in base.items():
        if key in TRUTH:
            assert got[key] == pytest.approx(TRUTH[key], rel=0.01)
        else:
            assert got[key] == value, key  # the file's, not the log's (its trajectory)
    assert json.loads((out / "fit.json").read_text())["base_scenario"] == str(mine)


# --- bad input: one line, exit 2, nothing written ------------------------------------------


def _empty(path):
    path.write_bytes(b"")
    return path


def _without_pwm(src, dst):
    lines = src.read_text().splitlines()
    cols = json.loads(lines[0])["columns"]
    idx = [i for i, c in enumerate(cols) if c.startswith("pwm_duty_")]
    out = [lines[0]]
    for ln in lines[1:]:
        row = json.loads(ln)
        if isinstance(row, list):
            for i in idx:
                row[i] = None
            ln = json.dumps(row)
        out.append(ln)
    dst.write_text("\n".join(out) + "\n")
    return dst


BAD = {
    "empty log": (
        lambda logs, d: [_empty(d / "empty.jsonl")],
        r"session log '.*empty\.jsonl' is empty",
    ),
    "log without signals": (
        lambda logs, d: [_without_pwm(logs[0], d / "nopwm.jsonl")],
        r"session log '.*nopwm\.jsonl' lacks signals an identification needs: pwm_duty_1",
    ),
    "logs of different patients": (
        lambda logs, d: [
            logs[0],
            log_damage.real_log(d / "other.jsonl", "patient.forearm_mass_kg=1.8"),
        ],
        r"were recorded with different device or patient values \(patient\.forearm_mass_kg",
    ),
    "a parameter the logs cannot identify": (
        lambda logs, d: [
            logs[0],
            "--free",
            "patient.max_speed_deg_s",
            "--free",
            "patient.forearm_mass_kg",
            "--max-simulations",
            "20",
        ],
        r"free parameter patient\.max_speed_deg_s cannot be identified from these logs",
    ),
    "a holdout that leaves no log to fit": (
        lambda logs, d: [logs[0], logs[1], "--holdout", logs[0], "--holdout", logs[1]],
        r"--holdout keeps all 2 logs out of the fit",
    ),
    "a free value outside device and patient": (
        lambda logs, d: [logs[0], "--free", "session.rate_hz"],
        r"free parameter session\.rate_hz is not a device or patient value",
    ),
    "a held-out phase the logs lack": (
        lambda logs, d: [logs[0], "--holdout", "phase=doublet+9V"],
        r"--holdout phase=doublet\+9V is not a phase of the logs to fit",
    ),
    "no log": (lambda logs, d: [], r"an identification needs at least one session log"),
    "a holdout selector that matches no log": (
        lambda logs, d: [logs[0], "--holdout", "step_s=0.6"],
        r"--holdout step_s=0\.6 matches no log",
    ),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_one_error_line_and_writes_nothing(case, logs, tmp_path, capsys):
    make, message = BAD[case]
    args = make(logs, tmp_path)
    out = tmp_path / "out"
    rc, _, err = _run(capsys, *args, "--out", out)
    assert rc == 2 and len(err) == 1, err
    assert re.match(rf"^error: .*{message}", err[0]), err[0]
    assert not out.exists() and not list(tmp_path.glob(".out.*"))


def test_a_failed_run_leaves_an_earlier_output_as_it_was(identified, logs, capsys):
    before = {p.name: p.read_bytes() for p in identified.iterdir()}
    rc, _, err = _run(capsys, logs[0], "--holdout", logs[0], "--out", identified)
    assert rc == 2 and len(err) == 1
    assert {p.name: p.read_bytes() for p in identified.iterdir()} == before


def test_a_failure_while_writing_leaves_no_half_folder(logs, tmp_path, capsys, monkeypatch):
    import cadel.io

    real = cadel.io.atomic_write_text
    calls = []

    def flaky(path, text):
        calls.append(path)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        real(path, text)

    monkeypatch.setattr(cadel.io, "atomic_write_text", flaky)
    out = tmp_path / "out"
    with pytest.raises(OSError):
        main(["identify", str(logs[0]), "--out", str(out)])
    assert len(calls) == 2
    assert not out.exists() and not list(tmp_path.glob(".out.*"))


def test_an_out_folder_with_other_files_is_refused(logs, tmp_path, capsys):
    out = tmp_path / "cadel-out"
    (out / "sessions").mkdir(parents=True)
    rc, _, err = _run(capsys, logs[0], "--out", out)
    assert rc == 2 and len(err) == 1
    assert "holds other files than cadel identify's (sessions" in err[0]
    assert (out / "sessions").is_dir()


def test_the_motor_constants_line_is_errata_2_by_hand():
    """k_m = k_t / (R_a F_m + k_t k_e), T_m = R_a I / (R_a F_m + k_t k_e) (errata 2), with
    the datasheet estimate's output-shaft constants at 12 V (1.5 N*m, 1.4 A, 61 rpm):
    k_t = k_e = 1.5/1.4, R_a = 12/1.4, F_m = k_t i_0 / w0."""
    import math

    from cadel.cli.identify_cmd import motor_constants_line
    from cadel.model.plant import DeviceModel

    kt, r = 1.5 / 1.4, 12 / 1.4
    w0 = 61 * 2 * math.pi / 60
    fm = kt * (12 - kt * w0) / r / w0
    inertia = 3.0e-8 * 258.5**2 + 2e-6  # rotor through the gearbox + pulley
    den = r * fm + kt * kt
    sc = load_scenario()
    m = DeviceModel.from_scenario(sc)
    grav = sc.patient.forearm_mass_kg * 9.80665 * sc.patient.com_distance_m  # standard g
    line = motor_constants_line(m, m)
    assert line.startswith(
        f"k_m = {kt / den:.5g} rad/(V*s), T_m = {r * inertia / den * 1e3:.4g} ms, "
        f"m g l_c = {grav:.5g} N*m"
    ), line


def test_servos_of_two_firmwares_in_the_logs_to_fit_are_refused():
    """One device has one firmware: logs whose servos measure 128 and 256 cannot be
    fitted together (the replay through the servo's loop needs the one divisor)."""
    from cadel.cli.identify_cmd import _with_measured_divisor

    servo = [
        {"log": "a.jsonl", "motor": 1, "divisor_exact": 256},
        {"log": "b.jsonl", "motor": 1, "divisor_exact": 128},
    ]
    with pytest.raises(ConfigError) as err:
        _with_measured_divisor(load_scenario(None), servo, {"a.jsonl", "b.jsonl"}, [])
    msg = str(err.value)
    assert "128 in b.jsonl and 256 in a.jsonl" in msg and "\n" not in msg
    # a held-out log's divisor is not used for the fit: one firmware left, no error
    base, measured, note, found = _with_measured_divisor(
        load_scenario(None), servo, {"a.jsonl"}, []
    )
    assert found == 256 and base.device.servo.position_p_gain_divisor == 256
    assert list(measured) == ["device.servo.position_p_gain_divisor"] and "a.jsonl" in note
