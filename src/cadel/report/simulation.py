"""The simulation report: time series (MATLAB, CSV, Parquet), metrics (CSV, JSON), figures, HTML.

:func:`write_report` fills a folder; callers wrap it in
:func:`cadel.io.atomic_directory` so an interrupted run leaves no half-written report.
The time-series files (:func:`series`, :func:`write_runs`) are
:mod:`cadel.report.export`'s (unit suffixes in the column names, MATLAB column vectors,
structs for the controller and the scenario).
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

from cadel.io import atomic_write_text
from cadel.report.export import DEFAULT_FORMATS as DEFAULT_FORMATS
from cadel.report.export import SERIES_COLUMNS as SERIES_COLUMNS
from cadel.report.export import csv_text, parse_formats, series, write_runs
from cadel.report.figures import plt, save_figure
from cadel.report.html import html_report
from cadel.report.pool import process_pool
from cadel.sim.events import Coverage, RunEvent, coverage, detect_events
from cadel.sim.imperfections import imperfections
from cadel.sim.metrics import METRICS


def _csv_text(cols: dict[str, np.ndarray]) -> str:
    """CSV of the columns (:func:`cadel.report.export.csv_text`)."""
    return csv_text(cols)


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


#: A start transient this many times the error after the first second is drawn off scale.
START_SPIKE_RATIO = 3.0


def _clip_start(ax, t: np.ndarray, y: np.ndarray, unit: str) -> None:
    """Limit an error panel to the error after the first second when the start dwarfs it.

    The first periods of a simulated run correct its start (at rest, no torque yet
    against the forearm's weight); when that transient is more than
    :data:`START_SPIKE_RATIO` times the error of the rest of the run, the panel's y range
    is the rest's and a note in the panel gives the transient's peak.
    """
    if len(t) < 2:
        return
    late = (t >= t[0] + 1.0) & np.isfinite(y)
    early = (t < t[0] + 1.0) & np.isfinite(y)
    if not late.any() or not early.any():
        return
    rest = float(np.max(np.abs(y[late])))
    i = int(np.flatnonzero(early)[np.argmax(np.abs(y[early]))])
    start = abs(float(y[i]))
    if rest <= 0.0 or start <= START_SPIKE_RATIO * rest:
        return
    ax.set_ylim(-1.3 * rest, 1.3 * rest)
    ax.text(
        0.99,
        0.97,
        f"start transient off scale: {y[i]:.3g} {unit} at t = {t[i]:.3f} s",
        transform=ax.transAxes,
        ha="right",
        va="top",
        fontsize=8,
        color="C3",
        bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"},
    )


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
    _clip_start(a, c["t_s"], 1e3 * c["error_motor_rad"], "mrad")
    a = ax[1, 1]
    a.plot(t, np.degrees(c["error_elbow_rad"][sl]), lw=1, color="C2")
    a.set_ylabel("error α_ref − α [deg]")
    a.set_title("elbow angle error, elbow frame (Fig. 4.18)")
    _clip_start(a, c["t_s"], np.degrees(c["error_elbow_rad"]), "deg")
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
    # fixed margins, measured for these panels and labels: tight_layout measured every
    # tick label of the 9 axes again (half a second a figure, half the report's time)
    top = 0.915 if events else 0.93
    fig.subplots_adjust(left=0.08, right=0.93, bottom=0.045, top=top, hspace=0.45, wspace=0.26)
    return fig


#: Windows of the comparison figures' error envelopes over a run's duration.
ENVELOPE_WINDOWS = 500

#: Decades below the smallest run's peak error that the log-scale comparison shows.
ERROR_DECADES_BELOW_BEST = 3.0


def _envelope(t: np.ndarray, y: np.ndarray, n_windows: int = ENVELOPE_WINDOWS):
    """The largest ``|y|`` in each of ``n_windows`` windows of ``t``, at the windows' centres.

    NaN samples (after a run's end) are left out; a window of NaN only is NaN.
    """
    a = np.abs(np.asarray(y, dtype=float))
    k = max(1, len(a) // n_windows)
    m = len(a) // k
    blocks = np.where(np.isnan(a[: m * k]), -np.inf, a[: m * k]).reshape(m, k)
    peak = blocks.max(axis=1)
    peak[np.isneginf(peak)] = np.nan
    centre = np.asarray(t[: m * k], dtype=float).reshape(m, k).mean(axis=1)
    return centre, peak


def _small_multiples(n: int, title: str):
    """A grid of ``n`` panels with shared axes (2 columns), the extra cells removed."""
    ncols = 1 if n == 1 else 2
    nrows = -(-n // ncols)
    fig, axs = plt.subplots(
        nrows,
        ncols,
        figsize=(12, 1.9 * nrows + 1.2),
        sharex=True,
        sharey=True,
        squeeze=False,
        layout="constrained",
    )
    for extra in axs.flat[n:]:
        extra.remove()
    fig.suptitle(title)
    return fig, list(axs.flat[:n]), axs


#: Captions of the comparison figures in the HTML report.
COMPARISON_CAPTIONS = {
    "compare_error_motor": "Tracking error at the motor shaft, all controllers (log scale)",
    "compare_error_elbow": "Tracking error at the elbow, all controllers (log scale)",
    "compare_voltage": "Command voltage, one panel per controller (shared axes)",
    "compare_speed": "Motor speed against the reference, one panel per controller",
}


def comparison_figures(results: Sequence[Any]) -> dict[str, Any]:
    """Comparisons of all controllers: error in both frames, voltage, speed.

    The errors: the largest ``|error|`` of each window of ``duration /``
    :data:`ENVELOPE_WINDOWS` on a log scale, one line per controller, so that runs whose
    errors differ by decades stay readable; errors below a floor (
    :data:`ERROR_DECADES_BELOW_BEST` decades under the smallest run's peak) are drawn at
    the floor.  Voltage and speed: one panel per controller with shared axes.  A run
    that ended early is labelled with its end, its line stops there and an ``x`` marks
    its last sample.
    """
    figs = {}
    labels = [r.name + _ended_label(*run_events(r)) for r in results]
    covered = [_covered_series(r) for r in results]
    ended = [run_events(r)[0].partial for r in results]
    errors = (
        ("error_motor", "error_motor_rad", 1e3, "motor-shaft error |θ_ref − θ|", "mrad"),
        ("error_elbow", "error_elbow_rad", 180 / math.pi, "elbow error |α_ref − α|", "deg"),
    )
    for key, col, scale, what, unit in errors:
        peaks = [
            float(np.nanmax(np.abs(scale * c[col]))) if np.any(np.isfinite(c[col])) else 0.0
            for c in covered
        ]
        positive = [p for p in peaks if p > 0 and math.isfinite(p)]
        floor = min(positive) / 10**ERROR_DECADES_BELOW_BEST if positive else 1e-12
        fig, ax = plt.subplots(figsize=(12, 5), layout="constrained")
        order = sorted(range(len(results)), key=lambda i: -peaks[i])  # the legend, worst first
        for n, i in enumerate(order):
            c = covered[i]
            tc, env = _envelope(c["t_s"], scale * c[col])
            ax.plot(
                tc,
                np.maximum(env, floor),
                lw=1.2,
                color=f"C{i % 10}",
                ls=("-", "--", "-.", ":")[(i // 10) % 4],
                label=f"{labels[i]}: peak {peaks[i]:.3g} {unit}",
                zorder=2 + n,
            )
            if ended[i]:
                last = np.flatnonzero(np.isfinite(env))
                if last.size:
                    j = last[-1]
                    ax.plot(tc[j], max(env[j], floor), "x", color=f"C{i % 10}", ms=9, mew=2)
        ax.set_yscale("log")
        ax.set_ylim(bottom=floor * 0.8)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"{what} [{unit}], log scale")
        ax.grid(alpha=0.3, which="both")
        ax.set_title(
            f"{what}: the largest value in each {_window_text(results)} window; "
            f"values below {floor:.2g} {unit} drawn at it"
        )
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8, frameon=False)
        figs[f"compare_{key}"] = fig
    signals = (
        ("voltage", "u_v", "command voltage u", "u [V]"),
        ("speed", "omega_rad_s", "motor speed ω", "ω [rad/s]"),
    )
    for key, col, label, ylabel in signals:
        fig, panels, _ = _small_multiples(
            len(results), f"{label}, one panel per controller (shared axes)"
        )
        for i, (a, c) in enumerate(zip(panels, covered, strict=True)):
            sl = _decimate(len(c["t_s"]))
            if key == "speed":
                ref = (
                    np.gradient(c["theta_ref_rad"], c["t_s"])
                    if len(c["t_s"]) > 1
                    else c["theta_ref_rad"]
                )
                a.plot(c["t_s"][sl], ref[sl], "k--", lw=0.8, label="reference", zorder=3)
            else:
                u_max = results[i].u_max_v
                a.axhline(u_max, color="r", ls=":", lw=0.8)
                a.axhline(-u_max, color="r", ls=":", lw=0.8, label="supply")
            a.plot(c["t_s"][sl], c[col][sl], lw=1.0, color=f"C{i % 10}")
            if ended[i]:
                last = np.flatnonzero(np.isfinite(c[col]))
                if last.size:
                    a.plot(c["t_s"][last[-1]], c[col][last[-1]], "x", color="r", ms=8, mew=2)
            a.set_title(labels[i], fontsize=9, color="r" if ended[i] else "k")
            a.grid(alpha=0.3)
            if i == 0:
                a.legend(loc="upper right", fontsize=7)
        for a in panels[-2:]:
            a.set_xlabel("time [s]")
        for a in panels[::2]:
            a.set_ylabel(ylabel)
        figs[f"compare_{key}"] = fig
    return figs


def _window_text(results: Sequence[Any]) -> str:
    durations = [float(r.t_s[-1] - r.t_s[0]) for r in results if len(r.t_s) > 1]
    n = max((len(r.t_s) for r in results), default=0)
    if not durations or n < 2:
        return "sample"
    k = max(1, n // ENVELOPE_WINDOWS)
    return f"{k * max(durations) / (n - 1):.3g} s"


def metrics_rows(outcomes: Sequence[Any]) -> list[dict[str, Any]]:
    rows = []
    for o in outcomes:
        row = {"controller": o.designed.name, "method": o.designed.method}
        row.update(o.metrics)
        rows.append(row)
    return rows


#: Processes that render the per-controller figures of a report (at most; one per core).
FIGURE_PROCESSES = 2


def _run_files(outcome: Any, runs: Path, figs: Path, formats: tuple[str, ...], scenario) -> Path:
    """One controller's files (in a worker process): its run files in ``formats``
    (:func:`write_runs`) and its figure; returns the figure's path."""
    name = _safe(outcome.result.name)
    if formats:
        write_runs(runs, name, formats, outcome, scenario)
    return save_figure(run_figure(outcome.result), figs / f"{name}.png")


def write_report(
    out: Path,
    scenario,
    trajectory,
    outcomes: Sequence[Any],
    formats: Sequence[str] = DEFAULT_FORMATS,
    population: dict[str, Any] | None = None,
) -> None:
    """Write every file of the report into the folder ``out``.

    ``runs/NAME.mat`` / ``.csv`` / ``.parquet`` for each of ``formats`` (none: no
    ``runs`` folder, see :func:`write_runs`); always ``metrics.csv``, ``metrics.json``,
    ``scenario.json``, ``figures/*.png`` and ``report.html``; with ``population`` (the
    ranking over a population's patients, see ``cadel simulate``) ``population.json``
    and its section of the report.
    """
    formats = parse_formats(",".join(formats)) if formats else ()
    runs = out / "runs"
    figs = out / "figures"
    if formats:
        runs.mkdir(parents=True, exist_ok=True)
    figs.mkdir(parents=True, exist_ok=True)
    figure_files: list[tuple[str, Path]] = []
    # each controller's run files and figure are written by other processes meanwhile
    # (half the time of a report on two cores); the comparisons come first in the report
    with process_pool(min(FIGURE_PROCESSES, len(outcomes)), "cadel.report.simulation") as pool:
        pending = [
            pool.submit(_run_files, o, runs, figs, tuple(formats), scenario) for o in outcomes
        ]
        for key, fig in comparison_figures([o.result for o in outcomes]).items():
            caption = COMPARISON_CAPTIONS.get(key, key.replace("_", " "))
            figure_files.append((caption, save_figure(fig, figs / f"{key}.png")))
        run_pngs = [f.result() for f in pending]
    for o, p in zip(outcomes, run_pngs, strict=True):
        r = o.result
        cov, events = run_events(r)
        caption = r.name
        if cov.partial:
            caption += f"{_ended_label(cov, events)}: shown up to there only, not the whole cycle"
        if events:
            caption += " -- " + "; ".join(e.text() for e in events)
        figure_files.append((caption, p))
    rows = metrics_rows(outcomes)
    keys = ["controller", "method"] + [m.key for m in METRICS]
    csv_buf = io.StringIO()
    w = csv.DictWriter(csv_buf, fieldnames=keys, lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: row.get(k) for k in keys})
    atomic_write_text(out / "metrics.csv", csv_buf.getvalue())
    units = {m.key: {"label": m.label, "unit": m.unit, "frame": m.frame} for m in METRICS}
    imperfect = imperfections(scenario)
    payload = {
        "imperfections": imperfect.as_dict(),
        "units": units,
        "controllers": {row["controller"]: {k: _json(v) for k, v in row.items()} for row in rows},
    }
    atomic_write_text(out / "metrics.json", json.dumps(payload, indent=2, allow_nan=False) + "\n")
    atomic_write_text(out / "scenario.json", json.dumps(scenario.as_dict(), indent=2) + "\n")
    if population is not None:
        atomic_write_text(
            out / "population.json",
            json.dumps(_json(population), indent=2, allow_nan=False) + "\n",
        )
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
            notes=(imperfect.line(),),
            population=population,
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
