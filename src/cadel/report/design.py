"""Figures of a controller design: the loop's Bode plot and its step response.

Drawn from :mod:`cadel.control.analysis` (the continuous and the sampled loop); the
control layer computes, this module draws (``cadel design`` saves them).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cadel.control.analysis import (
    SETTLING_BAND,
    DesignAnalysis,
    analyse,
    frequency_response,
    loop_transfer,
    sampled_loop_transfer,
    step_response,
)
from cadel.control.factory import DesignedController
from cadel.model.linear import LinearPlant

__all__ = ["bode_figure", "step_figure"]


def bode_figure(
    d: DesignedController, plant: LinearPlant | None = None, *, delay_samples: int = 0
) -> Any:
    """Bode plot of ``L(j w)`` and of the sampled ``L(e^{j w dt})`` up to the Nyquist frequency.

    A matplotlib Figure; the caller saves it.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    plant = d.plant if plant is None else plant
    loop = loop_transfer(d.controller, plant)
    w = np.logspace(-2, 5, 800)
    resp = np.array([complex(loop(1j * wi)) for wi in w])
    dt = d.controller.dt_s
    ws = w[w < 0.9999 * math.pi / dt]
    sresp = frequency_response(
        sampled_loop_transfer(d.controller, plant, delay_samples=delay_samples),
        np.exp(1j * ws * dt),
    )
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    a1.semilogx(w, 20 * np.log10(np.abs(resp)), label="continuous loop")
    a1.semilogx(ws, 20 * np.log10(np.abs(sresp)), "--", label=f"sampled at {1 / dt:g} Hz")
    a1.axvline(math.pi / dt, color="0.5", lw=0.5, ls=":")
    a1.axhline(0, color="k", lw=0.5)
    a1.set_ylabel("|L| [dB]")
    a1.legend(loc="lower left", fontsize=8)
    a2.semilogx(w, np.degrees(np.unwrap(np.angle(resp))))
    a2.semilogx(ws, np.degrees(np.unwrap(np.angle(sresp))), "--")
    a2.axvline(math.pi / dt, color="0.5", lw=0.5, ls=":")
    a2.axhline(-180, color="k", lw=0.5)
    a2.set_ylabel("angle L [deg]")
    a2.set_xlabel("frequency [rad/s]")
    a1.set_title(f"{d.name} ({d.method}): loop at the plant input")
    fig.tight_layout()
    return fig


def step_figure(
    d: DesignedController,
    plant: LinearPlant | None = None,
    *,
    analysis: DesignAnalysis | None = None,
) -> Any:
    """Linear step response of ``theta`` with the 5 % band and the spec (matplotlib Figure).

    ``analysis``: :func:`analyse` of ``d`` on ``plant`` when the caller has it already.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    a = analyse(d, plant) if analysis is None else analysis
    fig, ax = plt.subplots(figsize=(7, 4))
    if a.closed_loop.stable:
        T = max(
            3 * (a.step.settling_time_s if np.isfinite(a.step.settling_time_s) else 1.0),
            3 * d.specs.settling_time_s,
        )
        t, y, _ = step_response(a.closed_loop, T, 4001)
        ax.plot(t, y, label="theta / theta_ref")
        fv = a.step.final_value
        ax.axhspan(fv * (1 - SETTLING_BAND), fv * (1 + SETTLING_BAND), alpha=0.15, label="5 % band")
        ax.axhline(1 + d.specs.overshoot, ls="--", color="r", lw=0.8, label="overshoot spec")
        ax.axvline(d.specs.settling_time_s, ls=":", color="r", lw=0.8, label="t_s spec")
        ax.legend()
    else:
        ax.text(0.5, 0.5, "unstable closed loop", ha="center", transform=ax.transAxes)
    ax.set_xlabel("time [s]")
    ax.set_title(
        f"{d.name} ({d.method}): t_s = {a.step.settling_time_s:.3g} s, Mp = {100 * a.step.overshoot:.1f} %"
    )
    fig.tight_layout()
    return fig
