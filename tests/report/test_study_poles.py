"""The closed-loop poles of a population study: the dominant pole's damping and frequency,
the smallest damping, the pole and margin figures and the robustness table.

The independent references: closed forms (a second-order continuous loop, discretised
exactly by SciPy, has its poles at ``exp(s dt)`` with ``s = -zeta w_n +- i w_n
sqrt(1 - zeta^2)``), and, for a study's row, the patient's own scenario (its overrides
through the loader) closed by hand with ``sampled_closed_loop`` and converted with
numpy's complex logarithm in the test."""

from __future__ import annotations

import base64
import json
import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.signal

from cadel.config import load_scenario
from cadel.control.analysis import measurement_delay_samples, sampled_closed_loop
from cadel.control.factory import design_all
from cadel.model.plant import DeviceModel
from cadel.report.study import write_study
from cadel.sim.population import sample_population
from cadel.sim.population_study import (
    _continuous_poles,
    _pole_figures,
    _pole_sample_rows,
    run_study,
)

#: A short motion (4.5 s) so that a study of a few patients takes seconds.
SHORT = (
    "trajectory.segments=[{to_deg = 20.0, duration_s = 2.0, pause_s = 0.5}, "
    "{to_deg = 0.0, duration_s = 2.0, pause_s = 0.0}]",
)


def _second_order_poles(zeta: float, wn: float, dt: float) -> np.ndarray:
    """The z-plane poles of ``x'' + 2 zeta wn x' + wn^2 x = 0`` sampled exactly (SciPy ZOH)."""
    a = np.array([[0.0, 1.0], [-(wn**2), -2.0 * zeta * wn]])
    ad, *_ = scipy.signal.cont2discrete((a, np.zeros((2, 1)), np.eye(2), np.zeros((2, 1))), dt)
    return np.linalg.eigvals(ad)


@pytest.mark.parametrize(
    "zeta,f_hz,dt",
    [
        (0.05, 2.0, 1e-3),
        (0.4, 3.2, 1e-3),
        (0.707, 40.0, 1e-3),
        (0.9, 1.0, 2e-3),
        (0.3, 150.0, 1e-3),
    ],
)
def test_the_continuous_equivalent_recovers_zeta_and_wn_of_a_sampled_second_order_loop(
    zeta, f_hz, dt
):
    wn = 2.0 * math.pi * f_hz
    slow = _second_order_poles(zeta, wn, dt)
    # a faster, better damped pair, a fast real pole and the delay line's two zeros
    fast = _second_order_poles(0.95, 8.0 * wn, dt)
    poles = np.concatenate([fast, [math.exp(-20.0 * wn * dt)], [0.0, 0.0], slow])
    got = _pole_figures(poles, dt)
    assert got["dominant_damping"] == pytest.approx(zeta, rel=1e-9)
    assert got["dominant_frequency_hz"] == pytest.approx(f_hz, rel=1e-9)
    assert got["min_damping"] == pytest.approx(zeta, rel=1e-9)
    # the conversion itself: s = ln(z)/dt gives back -zeta wn +- i wn sqrt(1 - zeta^2)
    s = _continuous_poles(slow, dt)
    expected = -zeta * wn + 1j * wn * math.sqrt(1.0 - zeta**2)
    assert sorted(s.imag) == pytest.approx([-expected.imag, expected.imag], rel=1e-9)
    assert s.real == pytest.approx([expected.real] * 2, rel=1e-9)


def test_real_negative_and_zero_poles_have_no_continuous_equivalent():
    dt = 1e-3
    s = _continuous_poles([-0.5, 0.0, 1e-9, 0.5, 0.2 + 0.3j], dt)
    assert np.isnan(s[:3]).all()
    assert s[3] == pytest.approx(math.log(0.5) / dt)  # a real positive pole: zeta = 1
    assert s[4] == pytest.approx(complex(math.log(abs(0.2 + 0.3j)), math.atan2(0.3, 0.2)) / dt)
    # a dominant real negative pole: no dominant figures; the rest still give min_damping
    got = _pole_figures([-0.95, 0.5, 0.0], dt)
    assert math.isnan(got["dominant_damping"]) and math.isnan(got["dominant_frequency_hz"])
    assert got["min_damping"] == pytest.approx(1.0)
    # only the delay line: nothing to report
    assert all(math.isnan(v) for v in _pole_figures([0.0, 0.0], dt).values())


def test_an_unstable_pair_has_negative_damping():
    dt = 1e-3
    zeta, wn = -0.1, 2.0 * math.pi * 5.0  # growing oscillation: |z| > 1
    poles = np.concatenate([_second_order_poles(zeta, wn, dt), _second_order_poles(0.5, wn, dt)])
    got = _pole_figures(poles, dt)
    assert np.max(np.abs(poles)) > 1.0
    assert got["dominant_damping"] == pytest.approx(zeta, rel=1e-9)
    assert got["min_damping"] == pytest.approx(zeta, rel=1e-9)


@pytest.fixture(scope="module")
def study():
    sc = load_scenario(overrides=SHORT)
    return run_study(sc, population=sample_population(sc, n=4), names=["pid-spec"])


def test_a_studys_dominant_pole_is_the_patients_own_sampled_loop(study):
    sc = study.scenario
    (design,) = design_all(sc, DeviceModel.from_scenario(sc), ["pid-spec"])
    dt = 1.0 / sc.simulation.controller_rate_hz
    delay = measurement_delay_samples(sc.simulation.measurement_delay_s, dt)
    rows = [r for r in study.rows if r["controller"] == "pid-spec"]
    assert len(rows) == len(study.population.patients) == 4
    for patient, row in zip(study.population.patients, rows, strict=True):
        assert row["index"] == patient.index
        # the patient's own scenario, built from its overrides by the loader
        own = load_scenario(overrides=(*SHORT, *patient.overrides))
        z = sampled_closed_loop(
            design.controller, DeviceModel.from_scenario(own).linearise(), delay_samples=delay
        ).poles
        zd = z[np.argmax(np.abs(z))]
        s = np.log(zd) / dt
        zeta = -s.real / abs(s)
        if zd.imag == 0.0 and zd.real < 0.0:  # no continuous equivalent: NaN, as documented
            assert math.isnan(row["dominant_damping"])
            continue
        assert 0.0 < row["dominant_damping"] <= 1.0
        assert row["dominant_damping"] == pytest.approx(zeta, rel=1e-9)
        assert row["dominant_frequency_hz"] == pytest.approx(abs(s) / (2 * math.pi), rel=1e-9)
        assert row["spectral_radius"] == pytest.approx(abs(zd), rel=1e-12)
        live = z[(np.abs(z) > 1e-6) & ~((z.imag == 0) & (z.real < 0))]
        sl = np.log(live) / dt
        assert row["min_damping"] == pytest.approx(np.min(-sl.real / np.abs(sl)), rel=1e-9)
    nominal = study.nominal[0]
    assert 0.0 < nominal["dominant_damping"] <= 1.0 and nominal["min_damping"] > 0.0


def test_write_study_draws_the_poles_and_tabulates_the_least_robust_patient(study, tmp_path):
    out = tmp_path / "study"
    write_study(out, study)
    poles = out / "figures" / "poles-real.png"
    assert poles.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (out / "figures" / "margins-real.png").exists()  # no margins computed
    html = (out / "report.html").read_text()
    # the report embeds the very file written (base64 of its bytes) under its caption
    assert base64.b64encode(poles.read_bytes()).decode("ascii") in html
    assert "closed-loop poles of the sampled loop" in html
    assert "Robustness of the linear designs" in html
    summary = json.loads((out / "summary.json").read_text())
    (rob,) = summary["robustness"]
    rows = study.rows
    worst = max(rows, key=lambda r: r["spectral_radius"])
    least = min(rows, key=lambda r: r["min_damping"])
    assert rob["spectral_radius_worst"] == pytest.approx(worst["spectral_radius"], rel=1e-12)
    assert rob["spectral_radius_patient"] == worst["index"]
    assert rob["min_damping_worst"] == pytest.approx(least["min_damping"], rel=1e-12)
    assert rob["min_damping_patient"] == least["index"]
    assert rob["min_damping_command"].startswith("cadel simulate --set ")
    assert rob["phase_margin_deg_worst"] is None  # NaN in JSON: margins not computed
    assert rob["dominant_frequency_hz_median"] == pytest.approx(
        float(np.median([r["dominant_frequency_hz"] for r in rows])), rel=1e-12
    )


def test_the_margin_figure_is_written_with_margins(tmp_path):
    sc = load_scenario(overrides=SHORT)
    res = run_study(
        sc, population=sample_population(sc, n=2), names=["pid-spec"], with_margins=True
    )
    out = tmp_path / "study"
    summary = write_study(out, res)
    assert (out / "figures" / "margins-real.png").read_bytes()[:4] == b"\x89PNG"
    (rob,) = summary["robustness"]
    low = min(res.rows, key=lambda r: r["phase_margin_deg"])
    assert rob["phase_margin_deg_worst"] == pytest.approx(low["phase_margin_deg"], rel=1e-12)
    assert rob["phase_margin_deg_patient"] == low["index"]


def test_the_pole_sample_of_a_large_study_is_bounded_and_keeps_the_worst(study):
    """A population above 200 patients: a seeded random 200 plus each controller's worst."""
    n = 260
    pop = replace(
        study.population,
        patients=tuple(replace(study.population.patients[0], index=i) for i in range(n)),
    )
    rng = np.random.default_rng(5)
    rho = rng.uniform(0.9, 0.99, n)
    damp = rng.uniform(0.2, 0.9, n)
    rows = [
        {
            "setting": "real",
            "controller": "pid-spec",
            "index": i,
            "spectral_radius": rho[i],
            "min_damping": damp[i],
        }
        for i in range(n)
    ]
    big = replace(study, population=pop, rows=rows)
    picked = _pole_sample_rows(big, "real")
    assert picked == _pole_sample_rows(big, "real")  # the same figure every time
    assert 200 <= len(picked) <= 240 and list(picked) == sorted(set(picked))
    worst = set(np.argsort(-rho)[:20].tolist()) | set(np.argsort(damp)[:20].tolist())
    assert worst <= set(picked)
    small = replace(study, population=replace(pop, patients=pop.patients[:150]), rows=rows[:150])
    assert _pole_sample_rows(small, "real") == tuple(range(150))


def test_a_negative_gain_margin_is_ranked_by_its_size(study):
    """python-control's gain margin is negative when the nearest phase crossover is a
    gain reduction (a conditionally stable loop): -7 dB is 7 dB from instability, so the
    least robust patient is the one nearest 0 dB either way (here +2.5 dB), not the most
    negative one."""
    from cadel.report.study import _robustness
    from cadel.sim.population_study import summarise

    gms = [-7.09, 2.5, -3.0, 12.0]
    rows = [
        r | {"gain_margin_db": g, "gain_margin_abs_db": abs(g), "phase_margin_deg": 40.0 + i}
        for i, (r, g) in enumerate(zip(study.rows, gms, strict=True))
    ]
    big = replace(study, rows=rows)
    (rob,) = _robustness(big)
    assert rob["gain_margin_abs_db_worst"] == 2.5
    assert rob["gain_margin_abs_db_patient"] == rows[1]["index"]
    (summ,) = [s for s in summarise(big) if s["controller"] == "pid-spec"]
    # the lower percentile of the sizes (the worse side of a margin): 5th of |GM| by numpy
    expected = float(np.percentile(np.abs(gms), 5.0))
    assert summ["gain_margin_abs_db_p95"] == pytest.approx(expected, rel=1e-12)


def test_the_gain_margin_size_is_python_controls_either_way():
    """lqr-bryson+ff on the nominal patient is conditionally stable: python-control's
    ``stability_margins`` of the same sampled loop gives a negative gain margin (-7.19 dB;
    cadel's frequency grid -7.08 dB), and the row's size is its absolute value, within
    the grid's 0.2 dB."""
    import control as ct

    from cadel.control.analysis import sampled_loop_transfer

    sc = load_scenario(overrides=SHORT)
    res = run_study(
        sc, population=sample_population(sc, n=2), names=["lqr-bryson+ff"], with_margins=True
    )
    (nom,) = res.nominal
    model = DeviceModel.from_scenario(sc)
    (design,) = design_all(sc, model, ["lqr-bryson+ff"])
    delay = measurement_delay_samples(
        sc.simulation.measurement_delay_s, 1.0 / sc.simulation.controller_rate_hz
    )
    loop = sampled_loop_transfer(design.controller, model.linearise(), delay_samples=delay)
    gm, *_ = ct.stability_margins(loop, method="frd")  # "best" picks it, with a warning
    gm_db = 20.0 * math.log10(gm)
    assert gm_db < 0.0 and nom["gain_margin_db"] < 0.0
    assert nom["gain_margin_abs_db"] == pytest.approx(abs(gm_db), abs=0.2)
    for r in res.rows:
        assert r["gain_margin_abs_db"] == abs(r["gain_margin_db"]) > 0.0
