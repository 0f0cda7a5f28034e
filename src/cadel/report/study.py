"""The files of a population study (``cadel study``): tables, summary, figures, HTML.

Written into one folder (the caller makes it atomic, :func:`cadel.io.atomic_directory`):

* ``results.csv`` and ``results.parquet`` (pyarrow, when installed): the tidy table,
  one row per (setting, controller, patient) with the patient's values and every metric;
* ``nominal.csv``: the same metrics for the scenario's own patient, kept beside;
* ``summary.json``: per (setting, controller) the median, p95 and worst of each
  summarised metric and the fractions stable, unsaturated and inside the tension limit,
  the worst patients with their re-run lines, the refused patients with reasons, the
  population's settings and summary, the imperfections and the simulation count;
* ``figures/*.png`` and ``report.html`` (self-contained): the distribution of each
  metric per controller, the peak error against each patient value, the sampled
  closed-loop poles per controller (z-plane and continuous equivalents, for a bounded
  sample of patients recomputed here: :func:`_pole_figure`), the margins' histograms
  (when computed), and the tables, among them the robustness of the linear designs:
  each controller's worst spectral radius, damping and margins and the patient each
  belongs to (also ``robustness`` in ``summary.json``).

Long module: one study's files, every one read from the same rows and summary (the
tables, the distributions, the poles and margins, the robustness table and the HTML
that embeds them); the pole and margin figures could move to a ``study_figures``
module if it grows further.
"""

from __future__ import annotations

import csv
import html
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from cadel.io import atomic_write_text
from cadel.report.figures import plt, save_figure
from cadel.report.html import _CSS, _img, fmt
from cadel.sim.imperfections import ideal_scenario, imperfections
from cadel.sim.population_study import (
    SUMMARY_METRICS,
    StudyResult,
    _continuous_poles,
    _damping_and_frequency,
    _sampled_poles,
    percentile_key,
    summarise,
    worst_patients,
)

__all__ = ["FIGURE_METRICS", "write_study"]

#: The metrics drawn as distributions, with their axis labels.
FIGURE_METRICS: tuple[tuple[str, str], ...] = (
    ("peak_error_elbow_deg", "peak elbow error [deg]"),
    ("rms_error_elbow_deg", "RMS elbow error [deg]"),
    ("peak_voltage_v", "peak command [V]"),
    ("min_tension_n", "minimum cable tension [N]"),
    ("rms_jerk_after_1s_elbow_deg_s3", "RMS elbow jerk after 1 s [deg/s³]"),
    ("min_damping", "sampled-loop smallest damping ratio"),
    ("phase_margin_deg", "sampled-loop phase margin [deg]"),
)
#: The metrics drawn on a log scale (when all positive): they span decades.
_LOG_SCALE = frozenset(
    {"peak_error_elbow_deg", "rms_error_elbow_deg", "rms_jerk_after_1s_elbow_deg_s3"}
)
#: The patient values the peak error is drawn against.
PATIENT_AXES: tuple[tuple[str, str], ...] = (
    ("forearm_mass_kg", "forearm mass [kg]"),
    ("com_distance_m", "centre of mass from the elbow [m]"),
    ("gyration_radius_m", "radius of gyration [m]"),
    ("joint_damping_nm_s_per_rad", "joint damping [N·m·s/rad]"),
    ("anchor_distance_m", "cable anchor from the elbow [m]"),
)


def _json(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(float(v)) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def _csv(rows: list[dict[str, Any]]) -> str:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _json(r.get(k)) for k in keys})
    return buf.getvalue()


def _parquet(rows: list[dict[str, Any]], path: Path) -> bool:
    from importlib import import_module

    try:
        pa = import_module("pyarrow")
        pq = import_module("pyarrow.parquet")
    except ImportError:
        return False
    keys = list(dict.fromkeys(k for r in rows for k in r))
    cols = {k: [_json(r.get(k)) for r in rows] for k in keys}
    table = pa.table(cols)
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    tmp.replace(path)
    return True


def _figures(result: StudyResult, figs: Path) -> list[tuple[str, Path]]:
    out = []
    for setting in result.settings:
        sel = [r for r in result.rows if r["setting"] == setting]
        names = list(result.controllers)
        fig, axes = plt.subplots(len(FIGURE_METRICS), 1, figsize=(10, 2.6 * len(FIGURE_METRICS)))
        for ax, (key, label) in zip(np.atleast_1d(axes), FIGURE_METRICS, strict=True):
            data = []
            for n in names:
                v = np.array([float(r.get(key, math.nan)) for r in sel if r["controller"] == n])
                data.append(v[np.isfinite(v)])
            ax.boxplot(data, whis=(5, 95), showfliers=True, flierprops={"markersize": 2})
            ax.set_xticks(range(1, len(names) + 1), names, rotation=20, fontsize=8)
            ax.set_ylabel(label, fontsize=8)
            logged = key in _LOG_SCALE
            if logged and all(d.size and np.all(d > 0) for d in data):
                ax.set_yscale("log")
            ax.grid(True, alpha=0.3)
        fig.suptitle(
            f"{setting}: distribution over {len(result.population.patients)} patients "
            "(box: quartiles, whiskers: 5th-95th percentile)",
            fontsize=10,
        )
        fig.tight_layout()
        out.append(
            (
                f"{setting}: each metric's distribution per controller",
                save_figure(fig, figs / f"distributions-{setting}.png"),
            )
        )
        fig, axes = plt.subplots(
            1, len(PATIENT_AXES), figsize=(3.2 * len(PATIENT_AXES), 3.4), sharey=True
        )
        for ax, (key, label) in zip(np.atleast_1d(axes), PATIENT_AXES, strict=True):
            for n in names:
                rs = [r for r in sel if r["controller"] == n]
                ax.plot(
                    [r[key] for r in rs],
                    [r["peak_error_elbow_deg"] for r in rs],
                    ".",
                    ms=3,
                    label=n,
                )
            ax.set_xlabel(label, fontsize=8)
            ax.grid(True, alpha=0.3)
        ax0 = np.atleast_1d(axes)[0]
        ax0.set_ylabel("peak elbow error [deg]", fontsize=8)
        ax0.legend(fontsize=6)
        fig.tight_layout()
        out.append(
            (
                f"{setting}: the peak elbow error against each patient value",
                save_figure(fig, figs / f"error-vs-patient-{setting}.png"),
            )
        )
        out.append(_pole_figure(result, setting, figs))
        margin = _margin_figure(result, setting, figs)
        if margin is not None:
            out.append(margin)
    return out


def _controller_colours(names: list[str]) -> dict[str, Any]:
    cmap = plt.get_cmap("tab10" if len(names) <= 10 else "tab20")
    return {n: cmap(k % cmap.N) for k, n in enumerate(names)}


def _pole_figure(result: StudyResult, setting: str, figs: Path) -> tuple[str, Path]:
    """The closed-loop poles of a sample of patients (:func:`_sampled_poles`), per controller.

    Two panels.  Left, the z-plane with the unit circle: every pole, the stability
    margin (distance to the circle) and the poles with no continuous equivalent (the
    delay line at 0, real negative ones).  Right, the same poles as their continuous
    equivalents ``s = ln(z) / dt``: at 1 kHz the loop's own poles sit within a few
    hundredths of ``z = 1``, where neither damping nor frequency can be read off the
    z-plane, whereas in the s-plane a constant damping ratio is a ray and a natural
    frequency a circle (drawn), the figures a controller is specified by; it is zoomed
    on the dominant and least-damped poles (faster ones only in the left panel).
    """
    ps = _sampled_poles(result, setting)
    names = list(result.controllers)
    colour = _controller_colours(names)
    fig, (axz, axs) = plt.subplots(1, 2, figsize=(13, 5.8))
    a = np.linspace(0.0, 2.0 * math.pi, 721)
    axz.plot(np.cos(a), np.sin(a), "k-", lw=0.8)
    reach = []  # |s| of each patient's dominant and least-damped pole: the zoom
    nyquist = math.inf
    for name in names:
        dt = ps.dt_s[name]
        nyquist = min(nyquist, math.pi / dt)
        for z in [*ps.poles[name], ps.nominal[name]]:
            s = _continuous_poles(z, dt)
            if np.isfinite(s).any():
                damping, _ = _damping_and_frequency(s)
                ok = np.isfinite(damping)
                reach.append(abs(s[np.argmax(np.where(ok, np.abs(z), -1.0))]))
                reach.append(abs(s[ok][np.argmin(damping[ok])]))
    r_s = min(1.25 * max(reach, default=1.0), nyquist)
    for name in names:
        c, dt = colour[name], ps.dt_s[name]
        z = np.concatenate(ps.poles[name]) if ps.poles[name] else np.zeros(0, complex)
        s = _continuous_poles(z, dt)
        zn, sn = ps.nominal[name], _continuous_poles(ps.nominal[name], ps.dt_s[name])
        axz.plot(z.real, z.imag, ".", ms=2.5, color=c, alpha=0.5, label=name)
        axs.plot(s.real, s.imag, ".", ms=2.5, color=c, alpha=0.5, label=name)
        for ax, p in ((axz, zn), (axs, sn)):
            ax.plot(p.real, p.imag, "X", ms=8, mfc=c, mec="k", mew=0.9, ls="none")
    axz.plot([], [], "X", ms=8, mfc="w", mec="k", ls="none", label="nominal patient")
    axz.set_xlim(-1.1, 1.1)
    axz.set_ylim(-1.1, 1.1)
    axz.set_aspect("equal")
    axz.set_xlabel("Re z", fontsize=8)
    axz.set_ylabel("Im z", fontsize=8)
    axz.set_title("z-plane (unit circle: the stability limit)", fontsize=9)
    axz.legend(fontsize=6, loc="lower left", markerscale=2)
    # constant damping (rays) and natural frequency (circles) in the left half plane
    for zeta in (0.1, 0.2, 0.3, 0.5, 0.7, 0.9):
        x, y = -r_s * zeta, r_s * math.sqrt(1.0 - zeta**2)
        axs.plot([0.0, x], [0.0, y], "k:", lw=0.6)
        axs.plot([0.0, x], [0.0, -y], "k:", lw=0.6)
        axs.annotate(f"ζ={zeta:g}", (x, y), fontsize=6, ha="right", va="bottom")
    half = np.linspace(math.pi / 2, 3 * math.pi / 2, 181)
    for frac in (1 / 3, 2 / 3):
        w = r_s * frac
        axs.plot(w * np.cos(half), w * np.sin(half), "k:", lw=0.6)
        axs.annotate(f"{w / (2 * math.pi):.3g} Hz", (-w * 0.71, w * 0.71), fontsize=6, color="0.3")
    axs.axvline(0.0, color="k", lw=0.8)
    axs.set_xlim(-1.05 * r_s, 0.25 * r_s)
    axs.set_ylim(-1.05 * r_s, 1.05 * r_s)
    axs.set_aspect("equal")
    axs.set_xlabel("Re s [1/s]", fontsize=8)
    axs.set_ylabel("Im s [rad/s]", fontsize=8)
    axs.set_title("continuous equivalents s = ln(z)/dt (zoomed)", fontsize=9)
    for ax in (axz, axs):
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=7)
    n, shown = len(result.population.patients), len(ps.rows)
    fig.suptitle(
        f"{setting}: sampled closed-loop poles of {shown} of {n} patients"
        + ("" if shown == n else " (a random 200 and each controller's worst)"),
        fontsize=10,
    )
    fig.tight_layout()
    caption = (
        f"{setting}: closed-loop poles of the sampled loop linearised about each patient "
        "(crosses: the nominal patient); right, their continuous equivalents with "
        "constant damping rays and natural-frequency circles (real negative and z = 0 "
        "poles have none)"
    )
    return caption, save_figure(fig, figs / f"poles-{setting}.png")


def _margin_figure(result: StudyResult, setting: str, figs: Path) -> tuple[str, Path] | None:
    """Histograms of the gain and phase margins per controller (None without margins),
    each controller's smallest margin and its patient in the legend, the nominal
    patient's margin a dashed line."""
    sel = [r for r in result.rows if r["setting"] == setting]
    if not any(math.isfinite(float(r.get("phase_margin_deg", math.nan))) for r in sel):
        return None
    names = list(result.controllers)
    colour = _controller_colours(names)
    nominal = {r["controller"]: r for r in result.nominal if r["setting"] == setting}
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.2))
    for ax, (key, label, unit) in zip(
        axes,
        (
            ("gain_margin_abs_db", "gain margin, either way: |GM| [dB]", "dB"),
            ("phase_margin_deg", "phase margin [deg]", "°"),
        ),
        strict=True,
    ):
        every = np.array([float(r.get(key, math.nan)) for r in sel])
        every = every[np.isfinite(every)]
        if every.size == 0:
            ax.set_title(f"{label}: none finite", fontsize=9)
            continue
        bins = np.histogram_bin_edges(every, bins=30)
        for name in names:
            rs = [r for r in sel if r["controller"] == name]
            v = np.array([float(r.get(key, math.nan)) for r in rs])
            ok = np.isfinite(v)
            if not ok.any():
                continue
            j = int(np.flatnonzero(ok)[np.argmin(v[ok])])
            ax.hist(
                v[ok],
                bins=bins,
                histtype="step",
                color=colour[name],
                label=f"{name}: min {v[j]:.3g} {unit} (patient {rs[j]['index']})",
            )
            nv = float(nominal.get(name, {}).get(key, math.nan))
            if math.isfinite(nv):
                ax.axvline(nv, color=colour[name], ls="--", lw=0.8)
        ax.set_xlabel(label, fontsize=8)
        ax.set_ylabel("patients", fontsize=8)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=6)
    fig.suptitle(
        f"{setting}: margins of the sampled loop over the population (dashed: nominal patient)",
        fontsize=10,
    )
    fig.tight_layout()
    return (
        f"{setting}: gain and phase margins per controller, with the smallest and its patient",
        save_figure(fig, figs / f"margins-{setting}.png"),
    )


#: The robustness table's figures: (key, smaller is worse).
_ROBUSTNESS_KEYS: tuple[tuple[str, bool], ...] = (
    ("spectral_radius", False),
    ("min_damping", True),
    ("gain_margin_abs_db", True),
    ("phase_margin_deg", True),
)


def _robustness(result: StudyResult) -> list[dict[str, Any]]:
    """Per (setting, controller): the worst of each linear figure over the population and
    the patient it belongs to (its index and ``cadel simulate`` re-run line), the median
    dominant-pole damping and frequency, and the nominal patient's values."""
    by_index = {p.index: p for p in result.population.patients}
    nominal = {(r["setting"], r["controller"]): r for r in result.nominal}
    out = []
    for setting in result.settings:
        for name in result.controllers:
            sel = [r for r in result.rows if r["setting"] == setting and r["controller"] == name]
            e: dict[str, Any] = {"setting": setting, "controller": name}
            for key in ("dominant_damping", "dominant_frequency_hz"):
                v = np.array([float(r.get(key, math.nan)) for r in sel])
                e[f"{key}_median"] = (
                    float(np.median(v[np.isfinite(v)])) if np.isfinite(v).any() else math.nan
                )
            for key, low in _ROBUSTNESS_KEYS:
                v = np.array([float(r.get(key, math.nan)) for r in sel])
                ok = np.isfinite(v)
                e[f"{key}_nominal"] = float(nominal.get((setting, name), {}).get(key, math.nan))
                if not ok.any():
                    e |= {f"{key}_worst": math.nan, f"{key}_patient": None, f"{key}_command": None}
                    continue
                idx = np.flatnonzero(ok)
                j = int(idx[np.argmin(v[ok]) if low else np.argmax(v[ok])])
                patient = by_index[int(sel[j]["index"])]
                cmd = result.population.simulate_command(patient, as_plant=True)
                cmd += (" --ideal" if setting == "ideal" else "") + f" --controllers {name}"
                e |= {f"{key}_worst": float(v[j]), f"{key}_patient": patient.index}
                e[f"{key}_command"] = cmd
            out.append(e)
    return out


def _table(rows: list[dict[str, Any]], cols: list[tuple[str, str]]) -> str:
    head = "".join(f"<th class=l>{html.escape(h)}</th>" for _, h in cols)
    body = []
    for r in rows:
        cells = "".join(
            f"<td class=l>{(fmt(r.get(k)))}</td>" if i < 2 else f"<td>{(fmt(r.get(k)))}</td>"
            for i, (k, _) in enumerate(cols)
        )
        body.append(f"<tr>{cells}</tr>")
    return f"<div class=wide><table><tr>{head}</tr>{''.join(body)}</table></div>"


def write_study(out: Path, result: StudyResult) -> dict[str, Any]:
    """Write the study's files into the folder ``out``; returns the summary payload."""
    out.mkdir(parents=True, exist_ok=True)
    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    atomic_write_text(out / "results.csv", _csv(result.rows))
    parquet = _parquet(result.rows, out / "results.parquet")
    atomic_write_text(out / "nominal.csv", _csv(result.nominal))
    summary = summarise(result)
    worst = worst_patients(result, "peak_error_elbow_deg", count=3)
    # the least robust patient of each controller by the linear figures: the largest
    # spectral radius, and (with margins) the smallest gain and phase margins
    robust = ["spectral_radius"]
    if any(math.isfinite(float(r.get("phase_margin_deg", math.nan))) for r in result.rows):
        robust += ["gain_margin_abs_db", "phase_margin_deg"]
    least_robust = [w for key in robust for w in worst_patients(result, key, count=1)]
    pop = result.population
    refused = [
        {"index": r.patient.index, "check": r.check, "reason": r.reason, **r.patient.as_dict()}
        for r in pop.refused
    ]
    imp = {
        s: imperfections(
            result.scenario if s == "real" else ideal_scenario(result.scenario)
        ).as_dict()
        for s in result.settings
    }
    payload = {
        "format": "cadel-study",
        "scenario": result.scenario.source,
        "overrides": list(result.scenario.overrides),
        "population": {
            "mode": pop.mode,
            "seed": pop.seed,
            "drawn": pop.drawn,
            "valid": len(pop.patients),
            "refused": len(pop.refused),
            "summary": {k: vars(v) for k, v in pop.summary().items()},
        },
        "settings": list(result.settings),
        "imperfections": imp,
        "controllers": list(result.controllers),
        "n_simulations": result.n_simulations,
        "wall_time_s": result.wall_time_s,
        "percentile": result.percentile,
        "executor": result.executor,
        "chunks": result.chunks,
        "summary": summary,
        "nominal": result.nominal,
        "worst": worst,
        "least_robust": least_robust,
        "robustness": _robustness(result),
        "refused": refused,
        "files": {"results_parquet": parquet},
    }
    atomic_write_text(
        out / "summary.json", json.dumps(_json(payload), indent=2, allow_nan=False) + "\n"
    )
    figures = _figures(result, figs)
    atomic_write_text(out / "report.html", _html(result, payload, figures))
    return payload


def _html(result: StudyResult, payload: dict[str, Any], figures: list[tuple[str, Path]]) -> str:
    pop = payload["population"]
    parts = [
        "<!DOCTYPE html><html lang=en><head><meta charset=utf-8>",
        f"<title>cadel population study</title><style>{_CSS}</style></head><body>",
        "<h1>cadel population study</h1>",
        f"<p>scenario <code>{html.escape(result.scenario.source)}</code>; "
        f"{pop['valid']} patients simulated of {pop['drawn']} {pop['mode']}d (seed {pop['seed']}), "
        f"{pop['refused']} refused; {payload['n_simulations']} cycle simulations in "
        f"{payload['wall_time_s']:.1f} s ({payload['chunks']} chunks on "
        f"{html.escape(str(payload['executor']))}).  The controllers are designed on the "
        "scenario's own patient; each patient is the simulated plant.</p>",
    ]
    for s, imp in payload["imperfections"].items():
        parts.append(f"<p class=note>{html.escape(s)}: {html.escape(imp['line'])}</p>")
    pk = percentile_key(result.percentile)
    q = float(result.percentile)
    cols = [("setting", "setting"), ("controller", "controller")]
    for key in ("peak_error_elbow_deg", "rms_error_elbow_deg", "min_tension_n", "phase_margin_deg"):
        cols += [
            (f"{key}_median", f"{key} median"),
            (f"{key}_{pk}", f"{key} {pk}"),
            (f"{key}_worst", f"{key} worst"),
        ]
    cols += [
        ("fraction_stable", "stable"),
        ("fraction_unsaturated", "unsaturated"),
        ("fraction_tension", "tension ok"),
    ]
    parts += [
        "<h2>Per controller over the population</h2>",
        f"<p>{pk} and worst are on the worse side: the {100 - q:g}th percentile and the "
        "minimum for the tension and the margins.</p>",
        _table(payload["summary"], cols),
    ]
    ncols = [("setting", "setting"), ("controller", "controller")] + [
        (k, k)
        for k in (
            "peak_error_elbow_deg",
            "rms_error_elbow_deg",
            "min_tension_n",
            "phase_margin_deg",
        )
    ]
    parts += ["<h2>The nominal patient</h2>", _table(payload["nominal"], ncols)]
    rcols = [("setting", "setting"), ("controller", "controller")]
    for key, _ in _ROBUSTNESS_KEYS:
        rcols += [(f"{key}_worst", f"{key} worst"), (f"{key}_patient", "patient")]
        rcols += [(f"{key}_nominal", "nominal")]
    rcols += [
        ("dominant_damping_median", "dominant damping median"),
        ("dominant_frequency_hz_median", "dominant frequency median [Hz]"),
    ]
    parts += [
        "<h2>Robustness of the linear designs</h2>",
        "<p>The sampled loop linearised about each patient: its largest spectral radius "
        "(the dominant pole's |z|), the smallest damping ratio of its poles (continuous "
        "equivalents s = ln(z)/dt; the delay line's and real negative poles have none), "
        "the smallest gain and phase margins (when computed), each with the patient "
        "it belongs to (its re-run line under <code>robustness</code> in "
        "<code>summary.json</code>), and the nominal patient's value.</p>",
        _table(payload["robustness"], rcols),
    ]
    parts.append(
        "<h2>Worst patients (peak elbow error)</h2><div class=wide><table>"
        "<tr><th class=l>setting</th><th class=l>controller</th><th>rank</th>"
        "<th>peak error [deg]</th><th class=l>re-run</th></tr>"
    )
    for w in payload["worst"]:
        parts.append(
            f"<tr><td class=l>{html.escape(w['setting'])}</td><td class=l>{html.escape(w['controller'])}</td>"
            f"<td>{w['rank']}</td><td>{(fmt(w['value']))}</td>"
            f"<td class=l><code>{html.escape(w['command'])}</code></td></tr>"
        )
    parts.append("</table></div>")
    if payload["refused"]:
        parts.append(f"<h2>Refused patients ({len(payload['refused'])})</h2><ul>")
        for r in payload["refused"][:50]:
            parts.append(
                f"<li>patient {r['index']} ({html.escape(r['check'])}): {html.escape(r['reason'])}</li>"
            )
        parts.append("</ul>")
    parts.append("<h2>Figures</h2>")
    for caption, path in figures:
        parts.append(
            f'<figure><img src="{_img(path)}" alt="{html.escape(caption)}"><figcaption>{html.escape(caption)}</figcaption></figure>'
        )
    parts.append(
        "<h2>Metrics</h2><p>" + ", ".join(html.escape(k) for k in SUMMARY_METRICS) + "</p>"
    )
    parts.append("</body></html>")
    return "\n".join(parts)
