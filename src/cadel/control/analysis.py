"""Linear analysis of a designed controller on the (full) linearised plant.

The loop is the plant as given (possibly with the driver lag) and the controller's
continuous matrices without saturation.  Nothing here raises on an unstable design:
it is reported (``stable = False``, margins and step figures as nan).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass
from typing import Any

import control as ct
import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from cadel.control.base import N_W, W_INDEX, LinearController
from cadel.control.factory import DesignedController
from cadel.control.specs import Specs
from cadel.model.linear import LinearPlant

__all__ = [
    "ClosedLoop",
    "StepMetrics",
    "Margins",
    "DesignAnalysis",
    "closed_loop",
    "loop_transfer",
    "step_metrics",
    "step_response",
    "margins",
    "analyse",
    "design_table",
    "bode_figure",
    "step_figure",
]

#: Settling band of the step metrics (5 %, as the thesis's t_s).
SETTLING_BAND = 0.05


@dataclass(frozen=True)
class ClosedLoop:
    """Closed loop ``xi' = A xi + B r``, ``theta = C xi``, ``u = Cu xi + Du r``.

    ``xi = [x_plant, x_controller]``; ``r = (theta_ref, dtheta_ref, ddtheta_ref,
    dddtheta_ref, load_torque)`` (the load torque acts on the plant and is the reference
    load for the controller).

    Attributes
    ----------
    A : ndarray (np+nc, np+nc)
    B : ndarray (np+nc, 5)
    C : ndarray (1, np+nc)
    Cu : ndarray (1, np+nc)
    Du : ndarray (1, 5)
    poles : ndarray of complex
    stable : bool
        All poles with Re < 0 (errata 15).
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    C: NDArray[np.float64]
    Cu: NDArray[np.float64]
    Du: NDArray[np.float64]
    poles: NDArray[np.complex128]
    stable: bool


def _measurement_map(plant: LinearPlant) -> NDArray[np.float64]:
    mx = np.zeros((N_W, plant.n_states))
    mx[W_INDEX["theta_meas"]] = plant.C[0]
    mx[W_INDEX["omega_meas"], plant.state_names.index("omega")] = 1.0
    return mx


def closed_loop(controller: LinearController, plant: LinearPlant) -> ClosedLoop:
    """Linear closed loop of ``controller`` (unsaturated) and ``plant``."""
    n, nc = plant.n_states, controller.n_states
    mx = _measurement_map(plant)
    mr = np.zeros((N_W, 5))
    mr[2:, :] = np.eye(5)
    Ac, Bc, Cc, Dc = controller.A, controller.B, controller.C, controller.D
    A = np.zeros((n + nc, n + nc))
    A[:n, :n] = plant.A + plant.B @ Dc @ mx
    A[:n, n:] = plant.B @ Cc
    A[n:, :n] = Bc @ mx
    A[n:, n:] = Ac
    B = np.zeros((n + nc, 5))
    B[:n] = plant.B @ Dc @ mr
    B[:n, 4:5] += plant.E
    B[n:] = Bc @ mr
    C = np.hstack([plant.C, np.zeros((1, nc))])
    Cu = np.hstack([Dc @ mx, Cc])
    Du = Dc @ mr
    poles = np.linalg.eigvals(A)
    return ClosedLoop(A, B, C, Cu, Du, poles, bool(np.all(poles.real < 0)))


def loop_transfer(controller: LinearController, plant: LinearPlant) -> ct.StateSpace:
    """Open loop broken at the plant input, ``L(s)`` with ``u = -L(s) u_in`` (negative feedback).

    The observer keeps seeing the controller's own (unsaturated) command, as on the device.
    """
    n, nc = plant.n_states, controller.n_states
    mx = _measurement_map(plant)
    A = np.zeros((n + nc, n + nc))
    A[:n, :n] = plant.A
    A[n:, :n] = controller.B @ mx
    A[n:, n:] = controller.A
    B = np.vstack([plant.B, np.zeros((nc, 1))])
    C = -np.hstack([controller.D @ mx, controller.C])
    return ct.ss(A, B, C, np.zeros((1, 1)))


@dataclass(frozen=True)
class Margins:
    """Stability margins of ``L(s)``: gain margin [dB] (inf when none), phase margin [deg], crossovers [rad/s]."""

    gain_margin_db: float
    phase_margin_deg: float
    phase_crossover_rad_s: float
    gain_crossover_rad_s: float


def margins(loop: ct.StateSpace) -> Margins:
    """Gain and phase margins by python-control's ``stability_margins``."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gm, pm, _sm, wpc, wgc, _wms = ct.stability_margins(loop)
        gm_db = 20 * math.log10(gm) if (gm is not None and np.isfinite(gm) and gm > 0) else math.inf
        return Margins(float(gm_db), float(pm), float(wpc), float(wgc))
    except Exception:  # noqa: BLE001 - analysis must never crash on a design
        return Margins(math.nan, math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class StepMetrics:
    """Step-response figures.

    Attributes
    ----------
    settling_time_s : float
        Last time outside the 5 % band of the final value [s] (nan if unstable).
    overshoot : float
        ``max(y)/y_final - 1`` clipped at 0 (fraction).
    final_value : float
        DC gain of the loop.
    peak_input_v : float
        ``max |u|`` for the step (unsaturated) [V].
    """

    settling_time_s: float
    overshoot: float
    final_value: float
    peak_input_v: float


def step_response(
    cl: ClosedLoop, duration_s: float, n_points: int = 20001, amplitude: float = 1.0
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Exact (ZOH-discretised, stiff-safe) response to a step of ``theta_ref``: ``(t, theta, u)``."""
    t = np.linspace(0.0, duration_s, n_points)
    dt = t[1] - t[0]
    m = cl.A.shape[0]
    b = cl.B[:, :1] * amplitude
    aug = np.zeros((m + 1, m + 1))
    aug[:m, :m] = cl.A * dt
    aug[:m, m:] = b * dt
    e = scipy.linalg.expm(aug)
    ad, bd = e[:m, :m], e[:m, m]
    x = np.zeros(m)
    y = np.empty(n_points)
    u = np.empty(n_points)
    for k in range(n_points):
        y[k] = cl.C[0] @ x
        u[k] = cl.Cu[0] @ x + cl.Du[0, 0] * amplitude
        x = ad @ x + bd
    return t, y, u


def step_metrics(t: NDArray[np.float64], y: NDArray[np.float64], final_value: float,
                 u: NDArray[np.float64] | None = None) -> StepMetrics:
    """Settling time (5 %) and overshoot of a response ``y(t)`` to a unit step."""
    if not np.isfinite(final_value) or final_value == 0:
        return StepMetrics(math.nan, math.nan, final_value, math.nan)
    err = np.abs(y - final_value) > SETTLING_BAND * abs(final_value)
    idx = np.nonzero(err)[0]
    ts = 0.0 if idx.size == 0 else (t[idx[-1] + 1] if idx[-1] + 1 < t.size else math.inf)
    mp = max(0.0, float(np.max(y / final_value)) - 1.0)
    pk = float(np.max(np.abs(u))) if u is not None else math.nan
    return StepMetrics(float(ts), mp, float(final_value), pk)


@dataclass(frozen=True)
class DesignAnalysis:
    """Everything the ``design`` table shows for one controller.

    Attributes
    ----------
    name, method : str
    gains : str
        Gains in a compact text form.
    design_poles : ndarray of complex
        Poles the design asked for (servo: eq. 3.51 closed loop; PID: ``poles`` or empty).
    closed_loop : ClosedLoop
        On the full plant.
    margins : Margins
    step : StepMetrics
    specs : Specs
    meets_spec : bool
        Stable, ``t_s <= spec`` and ``M_p <= spec`` (+1e-9).
    """

    name: str
    method: str
    gains: str
    design_poles: NDArray[np.complex128]
    closed_loop: ClosedLoop
    margins: Margins
    step: StepMetrics
    specs: Specs
    meets_spec: bool

    def row(self) -> dict[str, Any]:
        """One table row of plain values (str/float/bool) for a CLI."""
        poles = np.sort_complex(self.closed_loop.poles)
        return {
            "name": self.name,
            "method": self.method,
            "gains": self.gains,
            "poles": ", ".join(_fmt_c(p) for p in poles),
            "stable": self.closed_loop.stable,
            "gain_margin_db": self.margins.gain_margin_db,
            "phase_margin_deg": self.margins.phase_margin_deg,
            "crossover_rad_s": self.margins.gain_crossover_rad_s,
            "settling_time_s": self.step.settling_time_s,
            "overshoot_pct": 100 * self.step.overshoot,
            "spec_settling_time_s": self.specs.settling_time_s,
            "spec_overshoot_pct": 100 * self.specs.overshoot,
            "meets_spec": self.meets_spec,
        }


def _fmt_c(p: complex) -> str:
    if abs(p.imag) < 1e-9 * max(1.0, abs(p)):
        return f"{p.real:.4g}"
    return f"{p.real:.4g}{p.imag:+.4g}j"


def _gains_text(d: DesignedController) -> str:
    g = d.pid_gains
    if g is not None:
        return f"Kp={g.kp:.5g} Ki={g.ki:.5g} Kd={g.kd:.5g}"
    s = d.servo
    if s is not None:
        return "Kz=[" + ", ".join(f"{k:.5g}" for k in s.K_z[0]) + "]"
    return ""


def analyse(d: DesignedController, plant: LinearPlant | None = None, *, duration_s: float | None = None) -> DesignAnalysis:
    """Analyse a design on ``plant`` (default: the plant it was designed for, as given)."""
    plant = d.plant if plant is None else plant
    cl = closed_loop(d.controller, plant)
    mg = margins(loop_transfer(d.controller, plant))
    if cl.stable:
        slow = float(np.min(np.abs(cl.poles.real)))
        T = duration_s or min(max(10 * d.specs.settling_time_s, 10.0 / max(slow, 1e-6)), 120.0)
        try:
            fv = float((-cl.C @ np.linalg.solve(cl.A, cl.B[:, :1]))[0, 0])
        except np.linalg.LinAlgError:
            fv = math.nan
        t, y, u = step_response(cl, T)
        st = step_metrics(t, y, fv, u)
    else:
        st = StepMetrics(math.nan, math.nan, math.nan, math.nan)
    s = d.servo
    dp = s.poles if s is not None else np.asarray(getattr(d.design, "poles", np.array([])), dtype=complex)
    ok = bool(cl.stable and st.settling_time_s <= d.specs.settling_time_s + 1e-9 and st.overshoot <= d.specs.overshoot + 1e-9)
    return DesignAnalysis(d.name, d.method, _gains_text(d), dp, cl, mg, st, d.specs, ok)


def design_table(designs: list[DesignedController], plant: LinearPlant | None = None) -> list[dict[str, Any]]:
    """Rows (dicts) of :meth:`DesignAnalysis.row` for each design."""
    return [analyse(d, plant).row() for d in designs]


def bode_figure(d: DesignedController, plant: LinearPlant | None = None) -> Any:
    """Bode plot of ``L(j w)`` (matplotlib Figure; the caller saves it)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    plant = d.plant if plant is None else plant
    loop = loop_transfer(d.controller, plant)
    w = np.logspace(-2, 5, 800)
    resp = np.array([complex(loop(1j * wi)) for wi in w])
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    a1.semilogx(w, 20 * np.log10(np.abs(resp)))
    a1.axhline(0, color="k", lw=0.5)
    a1.set_ylabel("|L| [dB]")
    a2.semilogx(w, np.degrees(np.unwrap(np.angle(resp))))
    a2.axhline(-180, color="k", lw=0.5)
    a2.set_ylabel("angle L [deg]")
    a2.set_xlabel("frequency [rad/s]")
    a1.set_title(f"{d.name} ({d.method}): loop at the plant input")
    fig.tight_layout()
    return fig


def step_figure(d: DesignedController, plant: LinearPlant | None = None) -> Any:
    """Linear step response of ``theta`` with the 5 % band and the spec (matplotlib Figure)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    a = analyse(d, plant)
    fig, ax = plt.subplots(figsize=(7, 4))
    if a.closed_loop.stable:
        T = max(3 * (a.step.settling_time_s if np.isfinite(a.step.settling_time_s) else 1.0), 3 * d.specs.settling_time_s)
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
    ax.set_title(f"{d.name} ({d.method}): t_s = {a.step.settling_time_s:.3g} s, Mp = {100 * a.step.overshoot:.1f} %")
    fig.tight_layout()
    return fig
