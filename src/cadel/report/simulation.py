"""The simulation report: time series (CSV, MATLAB), metrics (CSV, JSON), figures, HTML.

:func:`write_report` fills a folder; callers wrap it in
:func:`cadel.io.atomic_directory` so an interrupted run leaves no half-written report.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import scipy.io

from cadel.io import atomic_write_text
from cadel.report.figures import plt, save_figure
from cadel.report.html import html_report
from cadel.sim.events import Coverage, RunEvent, coverage, detect_events
from cadel.sim.metrics import METRICS

#: Columns of the per-controller time-series files (SI units in the names).
SERIES_COLUMNS = (
    "t_s",
    "theta_ref_rad",
    "theta_rad",
    "error_motor_rad",
    "omega_rad_s",
    "u_v",
    "v_unsat_v",
    "u_arm_v",
    "current_a",
    "alpha_ref_rad",
    "alpha_rad",
    "error_elbow_rad",
    "cable_length_m",
    "tension_min_n",
    "load_torque_nm",
)


def series(result, row: int = 0) -> dict[str, np.ndarray]:
    """The time series of one run as named SI columns."""
    s, ref = result.signals, result.reference
    alpha = s["alpha"][row]
    return {
        "t_s": result.t_s,
        "theta_ref_rad": ref.theta,
        "theta_rad": s["theta"][row],
        "error_motor_rad": ref.theta - s["theta"][row],
        "omega_rad_s": s["omega"][row],
        "u_v": s["u"][row],
        "v_unsat_v": s["v"][row],
        "u_arm_v": s["u_arm"][row],
        "current_a": s["current"][row],
        "alpha_ref_rad": ref.elbow.alpha,
        "alpha_rad": alpha,
        "error_elbow_rad": ref.elbow.alpha - alpha,
        "cable_length_m": result.model.geometry.cable_length(alpha),
        "tension_min_n": s["tension_min"][row],
        "load_torque_nm": s["load_torque"][row],
    }


def _csv_text(cols: dict[str, np.ndarray]) -> str:
    buf = io.StringIO()
    names = list(cols)
    data = np.column_stack([np.asarray(cols[n], dtype=float) for n in names])
    np.savetxt(buf, data, fmt="%.10g", delimiter=",", header=",".join(names), comments="")
    return buf.getvalue()


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def _decimate(n: int, limit: int = 6000) -> slice:
    return slice(None, None, max(1, n // limit))


def run_events(result, row: int = 0) -> tuple[Coverage, list[RunEvent]]:
    """The coverage and the events of one row of a run (:mod:`cadel.sim.events`)."""
    s = result.signals
    cov = coverage(result.t_s, s["theta"][row], s["alpha"][row], result.model.geometry, s["u"][row])
    events = detect_events(
        result.t_s,
        s["theta"][row],
        s["alpha"][row],
        result.reference.elbow.alpha,
        geometry=result.model.geometry,
        range_of_motion_rad=result.model.range_of_motion_rad,
        u=s["u"][row],
    )
    return cov, events


def _covered_series(result, row: int = 0) -> dict[str, np.ndarray]:
    """:func:`series` with the samples after the run ended (:func:`run_events`) as NaN.

    The record of a run that passed the end of the cable geometry holds a few finite
    samples beyond it (the elbow pinned at the edge): they are no state of the device,
    and a figure must not draw them.  The files (CSV, MAT) keep the record as it is.
    """
    c = series(result, row)
    cov, _ = run_events(result, row)
    if cov.partial:
        c = {
            k: v if k == "t_s" else np.where(np.arange(v.size) < cov.n_samples, v, np.nan)
            for k, v in c.items()
        }
    return c


def _ended_label(cov: Coverage, events: Sequence[RunEvent]) -> str:
    """``" (ended at t = 39.10 s)"`` for a run that ended early, else ``""``."""
    ends = [e for e in events if e.kind.ends_run]
    if not cov.partial:
        return ""
    t_end = ends[0].t_s if ends else cov.covers_s
    return f" (ended at t = {t_end:.2f} s)"


def run_figure(result, row: int = 0):
    """The thesis's ch. 4.2 figures for one controller, as panels of one figure.

    Every event of the run (:func:`run_events`) is a red vertical line in every panel.
    A run that ended early is shown up to its end only, and its title says so: the
    figure never presents a part of the cycle as the whole.
    """
    c = _covered_series(result, row)
    cov, events = run_events(result, row)
    sl = _decimate(len(c["t_s"]))
    t = c["t_s"][sl]
    fig, ax = plt.subplots(4, 2, figsize=(13, 12))
    a = ax[0, 0]
    a.plot(t, c["theta_ref_rad"][sl], "k--", lw=1, label="reference")
    a.plot(t, c["theta_rad"][sl], lw=1, label="motor")
    a.set_ylabel("motor angle θ [rad]")
    a.set_title("motor shaft position (thesis Fig. 4.5)")
    a.legend(loc="upper right")
    # zoom on the first reversal (Fig. 4.6)
    a = ax[0, 1]
    ends = [p.t_end_s for p in result.trajectory.pieces]
    tz = ends[0] if ends else t[len(t) // 2]
    win = (c["t_s"] > tz - 1.0) & (c["t_s"] < tz + 2.0)
    a.plot(c["t_s"][win], c["theta_ref_rad"][win], "k--", lw=1, label="reference")
    a.plot(c["t_s"][win], c["theta_rad"][win], lw=1, label="motor")
    a.set_title(f"zoom at the first reversal, t = {tz:.1f} s (Fig. 4.6)")
    a.set_ylabel("θ [rad]")
    a = ax[1, 0]
    a.plot(t, 1e3 * c["error_motor_rad"][sl], lw=1)
    a.set_ylabel("error θ_ref − θ [mrad]")
    a.set_title("shaft position error, motor frame (Fig. 4.7)")
    a = ax[1, 1]
    a.plot(t, np.degrees(c["error_elbow_rad"][sl]), lw=1, color="C2")
    a.set_ylabel("error α_ref − α [deg]")
    a.set_title("elbow angle error, elbow frame (Fig. 4.18)")
    a = ax[2, 0]
    a.plot(t, c["omega_rad_s"][sl], lw=1)
    a.set_ylabel("motor speed ω [rad/s]")
    a.set_title("shaft speed (Fig. 4.8)")
    a = ax[2, 1]
    a.plot(t, c["u_v"][sl], lw=1, label="command")
    a.axhline(result.u_max_v, color="r", ls="--", lw=0.8)
    a.axhline(-result.u_max_v, color="r", ls="--", lw=0.8, label="supply")
    a.set_ylabel("voltage [V]")
    a.set_title("motor voltage input (Fig. 4.9)")
    a.legend(loc="upper right")
    a = ax[3, 0]
    a.plot(t, 1e3 * c["cable_length_m"][sl], lw=1, color="C4")
    a.set_ylabel("cable length l [mm]")
    a.set_title("cable length (Fig. 4.21)")
    a.set_xlabel("time [s]")
    a = ax[3, 1]
    a.plot(t, c["load_torque_nm"][sl], lw=1, color="C3", label="load torque on each motor")
    a.set_ylabel("load torque R·T [N·m]")
    a.set_title("resistant torque through the cable (Fig. 4.3, errata 5)")
    a.set_xlabel("time [s]")
    a2 = a.twinx()
    a2.plot(t, c["tension_min_n"][sl], lw=0.8, color="C7", alpha=0.7)
    a2.axhline(result.model.pretension_n, color="C7", ls=":", lw=0.8)
    a2.set_ylabel("min cable tension [N]", color="C7")
    for row_ax in ax:
        for aa in row_ax:
            aa.grid(alpha=0.3)
            lim = aa.get_xlim()
            for e in events:
                aa.axvline(e.t_s, color="r", lw=1.0, ls="-", alpha=0.8)
            aa.set_xlim(lim)  # a line outside a panel's window does not widen it
    t0 = float(c["t_s"][0]) if len(c["t_s"]) else 0.0
    if cov.partial:
        t_last = t0 + cov.covers_s  # the last sample of the run
        ends = [e.t_s for e in events if e.kind.ends_run]
        t_end = ends[0] if ends else t_last
        for j, row_ax in enumerate(ax):
            for k, aa in enumerate(row_ax):
                if (j, k) != (0, 1):  # the zoom keeps its window
                    # up to the end, a little past it so the end's red line shows
                    aa.set_xlim(t0, max(t_end, t_last) + 0.01 * max(t_end - t0, 1e-3))
        if tz > t_last:
            ax[0, 1].text(
                0.5,
                0.5,
                f"the run ended at t = {t_end:.2f} s,\nbefore this reversal",
                ha="center",
                va="center",
                transform=ax[0, 1].transAxes,
                color="r",
            )
        title = (
            f"{result.name}: run ended at t = {t_end:.2f} s, shown up to there only "
            f"(NOT the whole {cov.duration_s:g} s cycle)"
        )
    else:
        title = f"{result.name}: simulated therapy cycle"
    if events:
        title += "\n" + "; ".join(e.short() for e in events) + " (red lines)"
    fig.suptitle(title, color="r" if events else "k")
    fig.tight_layout()
    return fig


def comparison_figures(results: Sequence[Any]) -> dict[str, Any]:
    """Overlays of all controllers: error in both frames, voltage, speed.

    A run that ended early is labelled with its end (its line stops there).
    """
    figs = {}
    specs = (
        ("error_motor", "error_motor_rad", 1e3, "motor-shaft error θ_ref − θ [mrad]"),
        ("error_elbow", "error_elbow_rad", 180 / math.pi, "elbow error α_ref − α [deg]"),
        ("voltage", "u_v", 1.0, "command voltage [V]"),
        ("speed", "omega_rad_s", 1.0, "motor speed [rad/s]"),
    )
    labels = [r.name + _ended_label(*run_events(r)) for r in results]
    for key, col, scale, label in specs:
        fig, ax = plt.subplots(figsize=(11, 4.5), layout="constrained")
        for r, name in zip(results, labels, strict=True):
            c = _covered_series(r)
            sl = _decimate(len(c["t_s"]))
            ax.plot(c["t_s"][sl], scale * c[col][sl], lw=0.9, label=name)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if key.startswith("error"):
            finite = [np.nanmax(np.abs(scale * _covered_series(r)[col])) for r in results]
            lim = np.nanpercentile(finite, 75) * 1.5 if finite else None
            if lim and np.isfinite(lim) and lim > 0:
                ax.set_ylim(-lim, lim)
                ax.set_title(f"all controllers ({label}); y limited to ±{lim:.3g}")
        else:
            ax.set_title(f"all controllers ({label})")
        ax.legend(loc="upper right", fontsize=8, ncol=3)
        figs[f"compare_{key}"] = fig
    return figs


def metrics_rows(outcomes: Sequence[Any]) -> list[dict[str, Any]]:
    rows = []
    for o in outcomes:
        row = {"controller": o.designed.name, "method": o.designed.method}
        row.update(o.metrics)
        rows.append(row)
    return rows


def write_report(out: Path, scenario, trajectory, outcomes: Sequence[Any]) -> None:
    """Write every file of the report into the folder ``out``."""
    runs = out / "runs"
    figs = out / "figures"
    runs.mkdir(parents=True, exist_ok=True)
    figs.mkdir(parents=True, exist_ok=True)
    figure_files: list[tuple[str, Path]] = []
    for o in outcomes:
        r = o.result
        cols = series(r)
        name = _safe(r.name)
        atomic_write_text(runs / f"{name}.csv", _csv_text(cols))
        buf = io.BytesIO()
        scipy.io.savemat(buf, {k: np.asarray(v) for k, v in cols.items()}, do_compression=True)
        (runs / f"{name}.mat").write_bytes(buf.getvalue())
        p = save_figure(run_figure(r), figs / f"{name}.png")
        cov, events = run_events(r)
        caption = r.name
        if cov.partial:
            caption += f"{_ended_label(cov, events)}: shown up to there only, not the whole cycle"
        if events:
            caption += " -- " + "; ".join(e.text() for e in events)
        figure_files.append((caption, p))
    for key, fig in comparison_figures([o.result for o in outcomes]).items():
        figure_files.append((key.replace("_", " "), save_figure(fig, figs / f"{key}.png")))
    rows = metrics_rows(outcomes)
    keys = ["controller", "method"] + [m.key for m in METRICS]
    csv_buf = io.StringIO()
    w = csv.DictWriter(csv_buf, fieldnames=keys, lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: row.get(k) for k in keys})
    atomic_write_text(out / "metrics.csv", csv_buf.getvalue())
    units = {m.key: {"label": m.label, "unit": m.unit, "frame": m.frame} for m in METRICS}
    payload = {
        "units": units,
        "controllers": {row["controller"]: {k: _json(v) for k, v in row.items()} for row in rows},
    }
    atomic_write_text(out / "metrics.json", json.dumps(payload, indent=2, allow_nan=False) + "\n")
    atomic_write_text(out / "scenario.json", json.dumps(scenario.as_dict(), indent=2) + "\n")
    atomic_write_text(
        out / "report.html",
        html_report(
            title="cadel simulation report",
            scenario=scenario,
            rows=rows,
            figures=figure_files,
            designs=[o.designed for o in outcomes],
            trajectory=trajectory,
            analyses=[getattr(o, "analysis", None) for o in outcomes],
        ),
    )


def _json(v: Any) -> Any:
    if isinstance(v, list):
        return [_json(x) for x in v]
    if isinstance(v, dict):
        return {k: _json(x) for k, x in v.items()}
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (float, np.floating)):
        return None if not math.isfinite(float(v)) else float(v)
    return v
