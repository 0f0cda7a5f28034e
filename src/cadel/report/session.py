"""Metrics and the HTML report of a logged session, with the simulated run overlaid.

The metrics are :func:`cadel.sim.metrics.metrics_from_signals`, the function the
simulation uses, applied to the ``cycle`` rows of the log (both motors: motor 2's angle
gives the synchronisation delay by cross-correlation).  The simulated run is
:func:`cadel.sim.study.run_scenario` of the logged scenario with the session's rate and
number of cycles: the same controller design on the nonlinear device model.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from cadel.config.scenario import Scenario, validate
from cadel.errors import ConfigError
from cadel.hardware.log import SessionLog
from cadel.io import atomic_write_text
from cadel.report.figures import plt, save_figure
from cadel.report.html import html_report

FloatArray = np.ndarray


def log_scenario(log: SessionLog) -> Scenario:
    """The scenario the session ran (as logged in its header)."""
    try:
        model = validate(log.header["scenario"])
    except KeyError as err:
        raise ConfigError(f"session log {str(log.path)!r} has no scenario in its header") from err
    return Scenario(
        model, str(log.header.get("source", "<log>")), tuple(log.header.get("overrides", ()))
    )


def simulation_scenario(log: SessionLog) -> Scenario:
    """The logged scenario set up to simulate the session: its rate and its cycles."""
    sc = log_scenario(log)
    ov = [f"simulation.controller_rate_hz={sc.session.rate_hz!r}"]
    if sc.session.cycles > 1:
        ov.append(f"trajectory.repetitions={sc.trajectory.repetitions * sc.session.cycles}")
    return sc.with_overrides(ov)


def cycle_signals(log: SessionLog) -> dict[str, FloatArray]:
    """The successful ``cycle`` rows of a log as named SI arrays (time from the cycle start)."""
    c = log.columns
    if log.n_rows == 0:
        raise ConfigError(f"session log {str(log.path)!r} holds no control periods")
    sel = (c["phase"] == "cycle") & (c["ok"] == 1)
    if not np.any(sel):
        raise ConfigError(
            f"session log {str(log.path)!r} holds no successful period of the cycle phase"
        )
    out = {k: np.asarray(v[sel], dtype=float) for k, v in c.items() if k != "phase"}
    return out


def session_metrics(log: SessionLog, scenario: Scenario | None = None) -> dict[str, Any]:
    """Every metric of :data:`cadel.sim.metrics.METRICS` from a log's cycle rows."""
    from cadel.model import DeviceModel
    from cadel.sim.metrics import metrics_from_signals
    from cadel.trajectory.plan import build_trajectory

    sc = scenario or simulation_scenario(log)
    model = DeviceModel.from_scenario(sc)
    s = cycle_signals(log)
    t = s["t_ref_s"]
    mode = log.header.get("mode", "pwm")
    volts = s["voltage_v_1"]
    if mode == "pwm":
        u = s["command_1"]
    else:
        u = s["pwm_duty_1"] * volts
    omega = s["omega_rad_s_1"]
    accel = np.gradient(omega, t) if len(t) > 2 else None
    theta1, theta2 = s["theta_rad_1"], s.get("theta_rad_2")
    alpha = s["alpha_rad"]
    ok = np.isfinite(alpha)
    try:
        traj = build_trajectory(sc)
    except Exception:  # noqa: BLE001 - the overshoot metrics are optional
        traj = None
    return metrics_from_signals(
        t_s=t[ok],
        theta=theta1[ok],
        theta_ref=s["theta_ref_rad"][ok],
        alpha=alpha[ok],
        alpha_ref=s["alpha_ref_rad"][ok],
        omega=omega[ok],
        u=u[ok],
        u_max_v=model.supply_voltage_v,
        geometry=model.geometry,
        pretension_n=model.pretension_n,
        trajectory=traj,
        accel=accel[ok] if accel is not None else None,
        theta_other=theta2[ok] if theta2 is not None else None,
    )


def simulated_outcome(log: SessionLog) -> Any:
    """The simulated run of the session's scenario and controller (a ``RunOutcome``)."""
    from cadel.sim.study import run_scenario

    name = log.header.get("controller") or None
    sc = simulation_scenario(log)
    names = [name] if name else [str(sc.controllers[0]["name"])]
    _, outcomes = run_scenario(sc, names)
    return outcomes[0]


def summary_lines(log: SessionLog) -> list[str]:
    """The session summary shown by ``cadel log show``."""
    h = log.header
    dev = h.get("device", {})
    end = log.end or {}
    summ = end.get("summary", {}) or {}
    c = log.columns
    ok = c["ok"] == 1 if log.n_rows else np.array([], dtype=bool)
    lines = [
        f"log          {log.path}",
        f"started      {h.get('started_utc', '?')}",
        f"scenario     {h.get('source', '?')}"
        + (f" with {', '.join(h['overrides'])}" if h.get("overrides") else ""),
        f"device       {dev.get('kind', '?')} on {dev.get('port', '?')} at {dev.get('baud', '?')} baud, "
        f"ids {dev.get('ids')}, firmware {dev.get('firmware')}",
        f"mode         {h.get('mode')} at {1.0 / h['dt_s']:.0f} Hz, controller {h.get('controller') or '-'}, "
        f"{h.get('cycles')} cycle(s) of {h.get('cycle_duration_s', math.nan):.3g} s",
        f"periods      {log.n_rows} logged, {int(np.sum(~ok))} failed transactions",
        f"ended        {log.stop_reason}",
    ]
    for g in h.get("gain_conversion", []):
        lines.append(f"servo gains  {g}")
    for w in h.get("warnings", []):
        lines.append(f"warning      {w}")
    if summ:
        lines.append(
            f"loop         median period {1e3 * summ.get('loop_period_median_s', math.nan):.2f} ms, "
            f"99th percentile {1e3 * summ.get('loop_period_p99_s', math.nan):.2f} ms, "
            f"rate {summ.get('loop_rate_hz', math.nan):.0f} Hz"
        )
        lines.append(
            f"stop         {summ.get('stop_behaviour')}, torque on {summ.get('torque_on')}"
            + ("; " + "; ".join(summ["stop_messages"]) if summ.get("stop_messages") else "")
        )
    elif log.n_rows:
        p = c["loop_period_s"][ok]
        if p.size:
            lines.append(
                f"loop         median period {1e3 * np.median(p):.2f} ms, "
                f"99th percentile {1e3 * np.percentile(p, 99):.2f} ms"
            )
    if log.torn_line:
        lines.append(
            "note         the last line was cut off (the process died while writing) and is skipped"
        )
    return lines


def _figure(log: SessionLog, sim: Any) -> Any:
    from cadel.report.simulation import series

    s = cycle_signals(log)
    t = s["t_ref_s"]
    sim_c = series(sim.result) if sim is not None else None
    fig, ax = plt.subplots(3, 2, figsize=(13, 10))
    a = ax[0, 0]
    a.plot(t, s["theta_ref_rad"], "k--", lw=1, label="reference")
    a.plot(t, s["theta_rad_1"], lw=1, label="motor 1")
    if "theta_rad_2" in s:
        a.plot(t, s["theta_rad_2"], lw=1, label="motor 2")
    if sim_c is not None:
        a.plot(sim_c["t_s"], sim_c["theta_rad"], lw=0.8, alpha=0.7, label="simulated")
    a.set_ylabel("motor angle θ [rad]")
    a.set_title("motor angles")
    a.legend(loc="upper right")
    a = ax[0, 1]
    a.plot(t, np.degrees(s["alpha_ref_rad"] - s["alpha_rad"]), lw=1, label="session")
    if sim_c is not None:
        a.plot(
            sim_c["t_s"], np.degrees(sim_c["error_elbow_rad"]), lw=0.8, alpha=0.8, label="simulated"
        )
    a.set_ylabel("error α_ref − α [deg]")
    a.set_title("elbow tracking error")
    a.legend(loc="upper right")
    a = ax[1, 0]
    a.plot(t, 1e3 * (s["theta_ref_rad"] - s["theta_rad_1"]), lw=1, label="motor 1")
    if "theta_rad_2" in s:
        a.plot(t, 1e3 * (s["theta_ref_rad"] - s["theta_rad_2"]), lw=1, label="motor 2")
    if sim_c is not None:
        a.plot(sim_c["t_s"], 1e3 * sim_c["error_motor_rad"], lw=0.8, alpha=0.8, label="simulated")
    a.set_ylabel("error θ_ref − θ [mrad]")
    a.set_title("motor-shaft tracking error")
    a.legend(loc="upper right")
    a = ax[1, 1]
    a.plot(t, s["pwm_duty_1"] * s["voltage_v_1"], lw=1, label="motor 1 (present PWM)")
    if "pwm_duty_2" in s:
        a.plot(t, s["pwm_duty_2"] * s["voltage_v_2"], lw=1, label="motor 2 (present PWM)")
    if sim_c is not None:
        a.plot(sim_c["t_s"], sim_c["u_v"], lw=0.8, alpha=0.8, label="simulated")
    a.set_ylabel("voltage [V]")
    a.set_title("motor voltage")
    a.legend(loc="upper right")
    a = ax[2, 0]
    a.plot(t, s["omega_rad_s_1"], lw=1, label="motor 1")
    if sim_c is not None:
        a.plot(sim_c["t_s"], sim_c["omega_rad_s"], lw=0.8, alpha=0.8, label="simulated")
    a.set_ylabel("motor speed [rad/s]")
    a.set_xlabel("time [s]")
    a.legend(loc="upper right")
    a = ax[2, 1]
    a.plot(t, 1e3 * s["loop_period_s"], lw=0.8)
    a.axhline(1e3 * log.header["dt_s"], color="k", ls="--", lw=0.8, label="nominal")
    a.set_ylabel("loop period [ms]")
    a.set_xlabel("time [s]")
    a.set_title("control-loop period")
    a.legend(loc="upper right")
    for row in ax:
        for aa in row:
            aa.grid(alpha=0.3)
    fig.suptitle(
        f"session {log.path.name}: {log.header.get('mode')} mode, {log.header.get('controller')}"
    )
    fig.tight_layout()
    return fig


def write_session_report(out: Path, log: SessionLog, simulate: bool = True) -> None:
    """Write report.html, metrics.json and figures/ for a session log into ``out``."""
    from cadel.sim.metrics import METRICS

    out.mkdir(parents=True, exist_ok=True)
    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    sc = simulation_scenario(log)
    measured = session_metrics(log, sc)
    sim = simulated_outcome(log) if simulate else None
    rows = [
        {
            "controller": f"session: {log.header.get('controller') or '-'}",
            "method": f"measured, {log.header.get('mode')} mode",
            **measured,
        }
    ]
    if sim is not None:
        rows.append(
            {
                "controller": f"simulated: {sim.designed.name}",
                "method": sim.designed.method,
                **sim.metrics,
            }
        )
    fig_path = save_figure(_figure(log, sim), figs / "session.png")
    payload = {
        "log": str(log.path),
        "stop_reason": log.stop_reason,
        "units": {m.key: {"label": m.label, "unit": m.unit, "frame": m.frame} for m in METRICS},
        "session": {k: _json(v) for k, v in measured.items()},
        "simulated": {k: _json(v) for k, v in sim.metrics.items()} if sim is not None else None,
    }
    atomic_write_text(out / "metrics.json", json.dumps(payload, indent=2, allow_nan=False) + "\n")
    notes = [f"Session log {log.path.name}: {log.stop_reason}."] + [
        ln for ln in summary_lines(log) if ln.startswith(("mode", "loop", "servo gains", "warning"))
    ]
    atomic_write_text(
        out / "report.html",
        html_report(
            title="cadel session report",
            scenario=log_scenario(log),
            rows=rows,
            figures=[("session vs simulation", fig_path)],
            notes=notes,
        ),
    )


def _json(v: Any) -> Any:
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (float, np.floating)):
        return None if not math.isfinite(float(v)) else float(v)
    return v
