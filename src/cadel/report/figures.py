"""Matplotlib figures (Agg backend: no display needed), returned for the caller to save."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from cadel.io import atomic_write_bytes


def save_figure(fig: Figure, path: str | Path, dpi: int = 100) -> Path:
    """Save a figure as PNG atomically and close it (lay it out first: no tight bbox pass)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)


def plan_figures(ref, model) -> dict[str, Figure]:
    """Figures of a planned motion: elbow angle, motor angle, cable length, tension and torque."""
    t = ref.t_s
    figs: dict[str, Figure] = {}

    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True, layout="constrained")
    ax[0].plot(t, np.degrees(ref.elbow.alpha))
    lo, hi = np.degrees(model.range_of_motion_rad)
    for v in (lo, hi):
        ax[0].axhline(v, color="r", ls="--", lw=0.8)
    ax[0].set_ylabel("elbow angle α [deg]")
    ax[0].set_title("planned elbow motion (dashed: patient's range of motion)")
    ax[1].plot(t, np.degrees(ref.elbow.dalpha))
    vmax = np.degrees(model.max_speed_rad_s)
    for v in (-vmax, vmax):
        ax[1].axhline(v, color="r", ls="--", lw=0.8)
    ax[1].set_ylabel("α' [deg/s]")
    ax[2].plot(t, np.degrees(ref.elbow.ddalpha))
    amax = np.degrees(model.max_accel_rad_s2)
    for v in (-amax, amax):
        ax[2].axhline(v, color="r", ls="--", lw=0.8)
    ax[2].set_ylabel("α'' [deg/s²]")
    ax[2].set_xlabel("time [s]")
    figs["elbow_angle"] = fig

    fig, ax = plt.subplots(2, 1, figsize=(8, 5), sharex=True, layout="constrained")
    ax[0].plot(t, ref.theta)
    ax[0].set_ylabel("motor angle θ [rad]")
    ax[0].set_title("motor-shaft reference (winding positive)")
    ax[1].plot(t, ref.dtheta)
    ax[1].set_ylabel("θ' [rad/s]")
    ax[1].set_xlabel("time [s]")
    figs["motor_angle"] = fig

    fig, ax = plt.subplots(figsize=(8, 3.5), layout="constrained")
    ax.plot(t, 1000 * ref.cable_length)
    ax.set_ylabel("cable length l [mm]")
    ax.set_xlabel("time [s]")
    ax.set_title("cable length from exit point to anchor")
    figs["cable_length"] = fig

    fig, ax = plt.subplots(2, 1, figsize=(8, 5), sharex=True, layout="constrained")
    ax[0].plot(t, ref.tension)
    ax[0].axhline(model.pretension_n, color="r", ls="--", lw=0.8, label="pretension")
    ax[0].set_ylabel("cable tension [N]")
    ax[0].set_title("required tension per cable and motor torque")
    ax[0].legend(loc="upper right")
    torque = model.required_motor_torque(ref.elbow.alpha, ref.elbow.dalpha, ref.elbow.ddalpha)
    ax[1].plot(t, torque)
    ax[1].set_ylabel("motor torque [N·m]")
    ax[1].set_xlabel("time [s]")
    figs["tension"] = fig
    return figs
