"""``cadel simulate``'s ranking over the population, beside the nominal patient's.

The population rows are checked against numpy's percentiles of the same patients' own
runs (a study of the first N draws, read row by row), the ranking rules against
summaries built by hand, and the switches against the files they write or not.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cadel.cli.main import main
from cadel.config import load_scenario
from cadel.report.ranking import population_rows, ranking
from cadel.sim.population import sample_population
from cadel.sim.population_study import run_study

# a short, calm cycle: the controllers stay unsaturated, so both rankings have a winner
SHORT = (
    "trajectory.segments=[{to_deg=10.0, duration_s=3.0, pause_s=0.5},{to_deg=0.0, duration_s=3.0}]"
)
NAMES = "pid-spec,pid-spec+ff"


def _summary(name, *, p95_err, p95_jerk, stable=1.0, tension=1.0):
    s = {"controller": name, "patients": 20, "fraction_stable": stable}
    s["fraction_tension"] = tension
    for key, v in (
        ("peak_error_elbow_deg", p95_err),
        ("rms_jerk_after_1s_elbow_deg_s3", p95_jerk),
        ("rms_error_elbow_deg", p95_err / 3),
        ("saturated_fraction", 0.0),
        ("peak_speed_elbow_deg_s", 10.0),
        ("min_tension_n", 4.0),
        ("peak_voltage_v", 7.0),
    ):
        s[f"{key}_median"], s[f"{key}_p95"], s[f"{key}_worst"] = v / 2, v, 2 * v
    return s


def test_the_population_ranking_judges_each_controller_by_its_p95_patient():
    rows = population_rows(
        [
            _summary("a", p95_err=1.0, p95_jerk=900.0),
            _summary("b", p95_err=2.0, p95_jerk=100.0),
            _summary("c", p95_err=3.0, p95_jerk=950.0),  # beaten by a on both
            _summary("d", p95_err=0.1, p95_jerk=10.0, stable=0.95),  # unstable for one in 20
            _summary("e", p95_err=0.1, p95_jerk=10.0, tension=0.95),  # a slack cable
        ]
    )
    assert [r["peak_error_elbow_deg"] for r in rows[:3]] == [1.0, 2.0, 3.0]
    # d and e would win on the numbers, but they are not clean for every patient
    ranked = [r["controller"] for r in ranking(rows)]
    assert set(ranked) == {"a", "b", "c"}
    assert ranked[-1] == "c"  # front 2: a beats it on both objectives


def test_simulate_ranks_over_the_first_n_patients_and_writes_them(tmp_path, capsys):
    out = tmp_path / "sim"
    args = ["simulate", "--controllers", NAMES, "--set", SHORT, "--format", "none"]
    assert main([*args, "--population", "6", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "over 6 patients of [population]" in text
    assert "best on the nominal patient" in text and "best over 6 patients" in text
    pop = json.loads((out / "population.json").read_text())
    assert pop["patients"] == 6 and pop["percentile_key"] == "p95"
    assert "Over 6 patients of the population" in (out / "report.html").read_text()
    # the same six patients (the first draws of population.seed), each run on its own:
    # the 95th percentile of their peak errors by numpy
    sc = load_scenario(overrides=[SHORT])
    study = run_study(sc, population=sample_population(sc, n=6), names=NAMES.split(","))
    for row in pop["rows"]:
        own = [r for r in study.rows if r["controller"] == row["controller"]]
        assert len(own) == 6
        errs = np.array([r["peak_error_elbow_deg"] for r in own])
        assert row["peak_error_elbow_deg"] == pytest.approx(float(np.percentile(errs, 95)))
        assert row["peak_error_elbow_deg_worst"] == pytest.approx(float(errs.max()))
    assert set(pop["ranking"]) <= set(NAMES.split(","))


def test_population_0_ranks_on_the_nominal_patient_only(tmp_path, capsys):
    out = tmp_path / "sim"
    args = ["simulate", "--controllers", "pid-spec", "--set", SHORT, "--format", "none"]
    assert main([*args, "--population", "0", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "patients of [population]" not in text
    assert not (out / "population.json").exists()


def test_the_bench_has_no_population_to_rank(tmp_path):
    assert load_scenario("bench").model.population.rank_n == 0
    assert load_scenario().model.population.rank_n > 0


def test_a_negative_population_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "sim"
    code = main(["simulate", "--set", SHORT, "--population", "-1", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code != 0
    assert len(err.splitlines()) == 1 and "--population must be >= 0" in err and "-1" in err
    assert not out.exists()


def test_a_plant_override_skips_the_population_and_says_so(tmp_path, capsys):
    out = tmp_path / "sim"
    over = 'simulation.plant_overrides=["patient.forearm_mass_kg=1.8"]'
    args = ["simulate", "--controllers", "pid-spec", "--set", SHORT, "--set", over]
    assert main([*args, "--format", "none", "--population", "4", "--out", str(out)]) == 0
    assert "population ranking skipped" in capsys.readouterr().out
    assert not (out / "population.json").exists()
    assert math.isfinite(
        json.loads((out / "metrics.json").read_text())["controllers"]["pid-spec"][
            "peak_error_elbow_deg"
        ]
    )
