"""Population studies: every controller on every valid patient, as one batched run per
anchor group, each row the run ``cadel simulate`` makes of that patient alone.

The independent path is the single run: the study's worst patient's printed re-run line
(``--set simulation.plant_overrides=[...]``) through ``cadel simulate``, whose metrics
must equal the study's row; the percentiles are checked against numpy on the rows."""

from __future__ import annotations

import csv
import json
import shlex

import numpy as np
import pytest

from cadel.cli.main import main
from cadel.config import load_scenario
from cadel.errors import ConfigError, TrajectoryError
from cadel.sim.population import sample_population
from cadel.sim.population_study import run_study, summarise, worst_patients

#: A short motion (4.5 s) so that a study of a few patients takes seconds.
SHORT = (
    "trajectory.segments=[{to_deg = 20.0, duration_s = 2.0, pause_s = 0.5}, "
    "{to_deg = 0.0, duration_s = 2.0, pause_s = 0.0}]",
)
NAMES = ["pid-spec", "lqr-bryson+ff"]


@pytest.fixture(scope="module")
def study():
    sc = load_scenario(overrides=SHORT)
    pop = sample_population(sc, n=6, seed=4)
    return run_study(sc, population=pop, names=NAMES, settings=("real", "ideal"))


def test_one_row_per_setting_controller_and_patient_in_order(study):
    n = len(study.population.patients)
    assert n == 6 and len(study.rows) == 2 * len(NAMES) * n
    keys = [(r["setting"], r["controller"], r["index"]) for r in study.rows]
    expected = [
        (s, c, p.index) for s in ("real", "ideal") for c in NAMES for p in study.population.patients
    ]
    assert keys == expected
    assert study.n_simulations == len(study.rows) + len(study.nominal)
    assert all(r["ok_stable"] and r["sampled_stable"] for r in study.rows)


def test_the_worst_patients_rerun_line_gives_the_studys_numbers(study, tmp_path, capsys):
    worst = [w for w in worst_patients(study, count=1) if w["setting"] == "real"]
    assert len(worst) == len(NAMES)
    for w in worst:
        argv = shlex.split(w["command"])
        assert argv[:2] == ["cadel", "simulate"]
        out = tmp_path / w["controller"]
        # the study's short motion is the scenario's own override: add it as the user would
        args = [*argv[2:], "--set", SHORT[0], "--out", str(out), "--format", "none"]
        assert main(["simulate", *args]) == 0
        m = json.loads((out / "metrics.json").read_text())["controllers"][w["controller"]]
        row = next(
            r
            for r in study.rows
            if r["setting"] == "real"
            and r["controller"] == w["controller"]
            and r["index"] == w["patient"]["index"]
        )
        for key in ("peak_error_elbow_deg", "rms_error_elbow_deg", "min_tension_n"):
            assert m[key] == pytest.approx(row[key], rel=1e-9, abs=1e-12), key
        assert m["spectral_radius"] == pytest.approx(row["spectral_radius"], rel=1e-9)
    capsys.readouterr()


def test_the_summary_is_numpys_percentiles_on_the_worse_side(study):
    for s in summarise(study):
        sel = [
            r
            for r in study.rows
            if r["setting"] == s["setting"] and r["controller"] == s["controller"]
        ]
        err = np.array([r["peak_error_elbow_deg"] for r in sel])
        ten = np.array([r["min_tension_n"] for r in sel])
        assert s["peak_error_elbow_deg_median"] == pytest.approx(np.median(err))
        assert s["peak_error_elbow_deg_p95"] == pytest.approx(np.percentile(err, 95))
        assert s["peak_error_elbow_deg_worst"] == pytest.approx(err.max())
        assert s["min_tension_n_p95"] == pytest.approx(np.percentile(ten, 5))
        assert s["min_tension_n_worst"] == pytest.approx(ten.min())
        assert s["fraction_stable"] == 1.0 and s["patients"] == len(sel)
        assert np.isnan(s["phase_margin_deg_median"])  # margins only with with_margins


def test_the_imperfections_change_the_rows_and_not_the_patients(study):
    real = [r for r in study.rows if r["setting"] == "real"]
    ideal = [r for r in study.rows if r["setting"] == "ideal"]
    assert [r["index"] for r in real] == [r["index"] for r in ideal]
    assert any(
        a["rms_error_motor_rad"] != b["rms_error_motor_rad"]
        for a, b in zip(real, ideal, strict=True)
    )


def test_refused_patients_are_never_simulated():
    # a pretension the lightest patients cannot hold: some are refused by the planner
    sc = load_scenario(overrides=[*SHORT, "device.cable.pretension_n=7.0"])
    pop = sample_population(sc, n=12, seed=1)
    assert pop.refused and pop.patients
    res = run_study(sc, population=pop, names=["pid-spec"])
    simulated = {r["index"] for r in res.rows}
    assert simulated == {p.index for p in pop.patients}
    assert not simulated & {r.patient.index for r in pop.refused}


def test_bad_study_input_is_one_clear_error():
    sc = load_scenario(overrides=SHORT)
    # a motion the scenario itself refuses is its own error, not "every patient refused"
    fast = load_scenario(overrides=[*SHORT, "trajectory.segments[1].duration_s=0.5"])
    with pytest.raises(TrajectoryError, match=r"trajectory.segments\[1\] peak speed"):
        run_study(fast, population=sample_population(fast, n=2))
    with pytest.raises(ConfigError, match=r"study setting must be one of real, ideal, got 'nope'"):
        run_study(sc, population=sample_population(sc, n=1), settings=("nope",))
    bad = load_scenario(
        overrides=[*SHORT, 'simulation.plant_overrides=["patient.forearm_mass_kg=2.0"]']
    )
    with pytest.raises(ConfigError, match=r"plant_overrides must be empty for a population study"):
        run_study(bad, population=sample_population(bad, n=1))
    with pytest.raises(ConfigError, match=r"chunk_rows must be >= 1, got 0"):
        run_study(sc, population=sample_population(sc, n=1), chunk_rows=0)


def test_the_command_writes_the_tables_summary_and_report(tmp_path, capsys):
    out = tmp_path / "study"
    args = ["study", "-n", "4", "--seed", "2", "--controllers", "pid-spec", "--out", str(out)]
    assert main([*args, "--set", SHORT[0]]) == 0
    text = capsys.readouterr().out
    assert "population: 4 patients (sample, seed 2), 4 valid, 0 refused" in text
    assert "device imperfections on:" in text and "re-run: cadel simulate" in text
    with (out / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and {r["controller"] for r in rows} == {"pid-spec"}
    pq = pytest.importorskip("pyarrow.parquet")
    table = pq.read_table(out / "results.parquet").to_pylist()
    assert [r["index"] for r in table] == [int(r["index"]) for r in rows]
    assert [r["peak_error_elbow_deg"] for r in table] == pytest.approx(
        [float(r["peak_error_elbow_deg"]) for r in rows], rel=1e-12
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["population"]["valid"] == 4 and summary["n_simulations"] == 5
    assert summary["worst"][0]["command"].startswith("cadel simulate --set ")
    # without --margins the least robust patient is by the spectral radius only
    assert [w["metric"] for w in summary["least_robust"]] == ["spectral_radius"]
    worst_rho = max(float(r["spectral_radius"]) for r in rows)
    assert summary["least_robust"][0]["value"] == pytest.approx(worst_rho, rel=1e-12)
    html = (out / "report.html").read_text()
    assert "cadel population study" in html and html.count("data:image/png;base64,") == 3


@pytest.mark.parametrize(
    "args,expected",
    [
        (["--imperfections", "nope"], "error: --imperfections must list real and/or ideal"),
        (["--grid", "-n", "3"], "error: --grid sweeps [population.grid]: -n and --seed are for"),
    ],
)
def test_a_bad_command_is_one_line_and_writes_nothing(args, expected, tmp_path, capsys):
    out = tmp_path / "study"
    assert main(["study", "--out", str(out), *args]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith(expected), err
    assert not out.exists()


def test_ctrl_c_mid_study_stops_it_and_writes_nothing(tmp_path):
    """SIGINT during a study: the command says "aborted" with status 130 and leaves no
    output directory.  The signal is sent once the population line is printed (the
    designs, then the chunks, follow it; the interrupt of the chunks themselves is
    tests/sim/test_executors.py's); 2000 patients of the default 50 s cycle take far
    longer than the interval, and a study that finished first would exit 0 and fail the
    test, not pass it.  The 120 s limit is a safety net against a hang."""
    import os
    import signal
    import subprocess
    import sys

    out = tmp_path / "study"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "cadel.cli.main", "study", "-n", "2000"]
    cmd += ["--controllers", "pid-spec", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("population:"):
                break
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "aborted" in err
    assert "Traceback" not in err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []
