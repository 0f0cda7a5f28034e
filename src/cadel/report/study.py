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
  metric per controller, the peak error against each patient value, and the tables.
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
        robust += ["gain_margin_db", "phase_margin_deg"]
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
