"""The built-in bench scenario: the default device on a hinged mock-up forearm, no patient.

Checked against the two files read independently (tomllib on ``bench.toml`` and on the
default), a hand calculation of the mock-up's mass properties, and the commands a user
types (``cadel config init --template bench``, ``cadel run bench``)."""

from __future__ import annotations

import math
import tomllib
from importlib import resources

import pytest

from cadel.cli.main import main
from cadel.config import (
    BUILTIN_SCENARIOS,
    builtin_scenario_text,
    default_scenario_text,
    load_scenario,
)
from cadel.errors import ConfigError
from cadel.hardware.log import read_log
from cadel.session.experiments import EXPERIMENTS, plan_experiment


def _flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(_flat(v, key))
        else:
            out[key] = v
    return out


def _overlay() -> dict:
    text = resources.files("cadel.config").joinpath("bench.toml").read_text(encoding="utf-8")
    return _flat(tomllib.loads(text))


def test_the_bench_text_is_the_default_with_only_the_overlay_changed():
    default = _flat(tomllib.loads(default_scenario_text()))
    bench = _flat(tomllib.loads(builtin_scenario_text("bench")))
    overlay = _overlay()
    # every key the overlay sets is a key of the default file (no typo adds a new one)
    assert set(overlay) <= set(default)
    assert set(bench) == set(default)
    changed = {k for k in default if default[k] != bench[k]}
    assert changed == set(overlay)
    assert all(bench[k] == v for k, v in overlay.items())


def test_the_bench_text_replaces_the_comments_of_the_values_it_changes():
    default_lines = default_scenario_text().splitlines()
    bench_lines = builtin_scenario_text("bench").splitlines()
    # the patient's comments described a person; they are gone, the mock-up's are there
    assert not any("Winter, Biomechanics" in ln for ln in bench_lines)
    assert not any("A patient wears the device" in ln for ln in bench_lines)
    assert any("mock-up forearm: a 0.30 m aluminium bar" in ln for ln in bench_lines)
    assert bench_lines[0].startswith("# cadel scenario: the bench device")
    # every other comment of the default survives (calibration_file keeps its own)
    kept = [ln for ln in default_lines[1:] if ln.startswith("#")]
    missing = [ln for ln in kept if ln not in bench_lines]
    leaves = {k.rsplit(".", 1)[1] for k in _overlay()}
    for ln in missing:  # only the comment blocks right above the values replaced
        i = default_lines.index(ln)
        while default_lines[i].startswith("#"):
            i += 1
        assert default_lines[i].split("=")[0].strip() in leaves, ln
    assert 5 <= len(missing) <= 21
    assert any("The homing calibration written by `cadel calibrate`" in ln for ln in bench_lines)


def test_the_mock_up_arm_is_its_bar_and_weight():
    # a hand calculation: a uniform 0.30 m bar of 0.30 kg about its end, a 0.70 kg point
    # mass at 0.25 m
    bar_m, bar_l, w_m, w_d = 0.30, 0.30, 0.70, 0.25
    mass = bar_m + w_m
    com = (bar_m * bar_l / 2 + w_m * w_d) / mass
    inertia = bar_m * bar_l**2 / 3 + w_m * w_d**2
    p = load_scenario("bench").patient
    assert p.forearm_mass_kg == pytest.approx(mass)
    assert p.com_distance_m == pytest.approx(com)
    assert p.forearm_length_m == pytest.approx(bar_l)
    assert p.forearm_mass_kg * p.gyration_radius_m**2 == pytest.approx(inertia, rel=1e-3)


def test_load_by_name_and_a_file_of_that_name_wins(tmp_path, monkeypatch):
    sc = load_scenario("bench")
    assert sc.source == "<built-in bench>"
    assert sc.session.patient_attached is False
    assert sc.session.log_dir == "cadel-out/bench/sessions"
    assert load_scenario("default").as_dict() == load_scenario().as_dict()
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bench").write_text(default_scenario_text())
    assert load_scenario("bench").session.patient_attached is True  # the file
    with pytest.raises(ConfigError, match=r"'nope.toml' does not exist.*named default and bench"):
        load_scenario("nope.toml")
    with pytest.raises(ConfigError, match=r"must be one of default, bench, got 'x'"):
        builtin_scenario_text("x")
    assert BUILTIN_SCENARIOS == ("default", "bench")


def test_config_init_writes_the_bench_in_full(tmp_path):
    path = tmp_path / "bench.toml"
    assert main(["config", "init", "--template", "bench", str(path)]) == 0
    assert path.read_text() == builtin_scenario_text("bench")
    assert load_scenario(path).as_dict() == load_scenario("bench").as_dict()


@pytest.mark.parametrize("name", sorted(EXPERIMENTS))
def test_every_experiment_plans_on_the_bench(name):
    plan = plan_experiment(load_scenario("bench"), name)
    assert plan.runs


def test_the_release_runs_from_the_bench_by_name(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    settings = ["lift_deg=12", "release_s=0.5", "hold_s=0.2", "catch_s=0.2"]
    args = ["run", "bench", "--fast", "--experiment", "release"]
    for s in settings:
        args += ["--experiment-set", s]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "bench: no patient attached (session.patient_attached = false)" in out
    assert "1 kg" in out
    logs = list((tmp_path / "cadel-out" / "bench" / "sessions").glob("experiment-release-*.jsonl"))
    assert len(logs) == 1
    lg = read_log(logs[0])
    assert lg.stop_reason == "completed"
    assert lg.header["source"] == "<built-in bench>"
    rows = lg.columns["phase"] == "release"
    assert rows.any() and math.isfinite(float(lg.columns["alpha_rad"][rows][-1]))
