"""Linear analysis of a designed controller on the (full) linearised plant.

Two loops are analysed, both unsaturated:

* the *continuous* loop: the plant as given (possibly with the driver lag) and the
  controller's continuous matrices ``A, B, C, D`` (:func:`closed_loop`,
  :func:`loop_transfer`), the loop the design methods reason about;
* the *sampled* loop: the loop the simulator and the hardware run
  (:func:`sampled_closed_loop`, :func:`sampled_loop_transfer`).  The plant is
  discretised exactly with a zero-order hold at the controller's period; the
  controller runs as :meth:`LinearController.step` does, ``v[k] = C x[k] + D w[k]``,
  ``x[k+1] = Ad x[k] + Bd w[k]`` with its own ``Ad, Bd`` (ZOH or Tustin).  The command
  computed from the sample at ``t_k`` is held from ``t_k`` (the engine has no
  computation delay: :func:`cadel.sim._loop._sampled_steps`); a measurement delay of
  ``d`` samples (``simulation.measurement_delay_s``) is a delay line of ``d`` samples
  on the measured angle and speed, as in the engine.

A design can be stable as a continuous loop and unstable as a sampled one (a fast
state feedback on the measured speed at 1 kHz): the sampled loop decides.  Nothing
here raises on an unstable design: it is reported (``stable = False``, margins and
step figures as nan).

Long module: the two views of one designed loop, continuous (python-control) and
sampled (the loop the simulator and the motors run), their margins and step metrics,
the design table and its figures, kept together so that both views are built from the
same matrices and reported side by side.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import control as ct
import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from cadel.control.base import N_W, W_INDEX, LinearController
from cadel.control.factory import DesignedController
from cadel.control.specs import Specs
from cadel.errors import ConfigError
from cadel.model.linear import LinearPlant

__all__ = [
    "ClosedLoop",
    "SampledLoop",
    "StepMetrics",
    "Margins",
    "DesignAnalysis",
    "closed_loop",
    "loop_transfer",
    "sampled_closed_loop",
    "sampled_loop_transfer",
    "measurement_delay_samples",
    "step_metrics",
    "step_response",
    "margins",
    "analyse",
    "design_table",
]

#: Settling band of the step metrics (5 %, as the thesis's t_s).
SETTLING_BAND = 0.05


@dataclass(frozen=True)
class ClosedLoop:
    """Closed loop ``xi' = A xi + B r``, ``theta = C xi``, ``u = Cu xi + Du r``.

    ``xi = [x_plant, x_controller]``; ``r = (theta_ref, dtheta_ref, ddtheta_ref,
    dddtheta_ref, load_torque, dload_torque)`` (:data:`REFERENCE_COLUMNS`: the load
    torque acts on the plant and is the reference load for the controller; its rate
    only enters the controller).

    Attributes
    ----------
    A : ndarray (np+nc, np+nc)
    B : ndarray (np+nc, 6)
    C : ndarray (1, np+nc)
    Cu : ndarray (1, np+nc)
    Du : ndarray (1, 6)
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


#: The reference inputs ``r`` of the closed loops: the columns of ``w`` after the
#: measurements, by name (the load torque is ``r[LOAD_COLUMN]``).
REFERENCE_COLUMNS = (
    "theta_ref",
    "dtheta_ref",
    "ddtheta_ref",
    "dddtheta_ref",
    "load_torque_ref",
    "dload_torque_ref",
)
LOAD_COLUMN = REFERENCE_COLUMNS.index("load_torque_ref")


def _reference_map() -> NDArray[np.float64]:
    """``w = Mx x + mr r``: the map (N_W, len(REFERENCE_COLUMNS)) from ``r`` to ``w``."""
    mr = np.zeros((N_W, len(REFERENCE_COLUMNS)))
    for i, name in enumerate(REFERENCE_COLUMNS):
        mr[W_INDEX[name], i] = 1.0
    return mr


def _measurement_map(plant: LinearPlant) -> NDArray[np.float64]:
    mx = np.zeros((N_W, plant.n_states))
    mx[W_INDEX["theta_meas"]] = plant.C[0]
    mx[W_INDEX["omega_meas"], plant.state_names.index("omega")] = 1.0
    return mx


def closed_loop(controller: LinearController, plant: LinearPlant) -> ClosedLoop:
    """Linear closed loop of ``controller`` (unsaturated) and ``plant``."""
    n, nc = plant.n_states, controller.n_states
    mx = _measurement_map(plant)
    mr = _reference_map()
    Ac, Bc, Cc, Dc = controller.A, controller.B, controller.C, controller.D
    A = np.zeros((n + nc, n + nc))
    A[:n, :n] = plant.A + plant.B @ Dc @ mx
    A[:n, n:] = plant.B @ Cc
    A[n:, :n] = Bc @ mx
    A[n:, n:] = Ac
    B = np.zeros((n + nc, mr.shape[1]))
    B[:n] = plant.B @ Dc @ mr
    B[:n, LOAD_COLUMN : LOAD_COLUMN + 1] += plant.E
    B[n:] = Bc @ mr
    C = np.hstack([plant.C, np.zeros((1, nc))])
    Cu = np.hstack([Dc @ mx, Cc])
    Du = Dc @ mr
    poles = np.linalg.eigvals(A).astype(np.complex128)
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
class SampledLoop:
    """Sampled closed loop ``xi[k+1] = A xi[k] + B r[k]``, ``theta[k] = C xi[k]``.

    ``xi = [x_plant(t_k), x_controller[k], m_1[k], ..., m_d[k]]`` where
    ``m_j = (theta_meas, omega_meas)`` measured ``j`` samples earlier (the delay line,
    ``d = delay_samples``); ``r`` as in :class:`ClosedLoop`, held over a period.

    Attributes
    ----------
    A : ndarray (np+nc+2d, np+nc+2d)
    B : ndarray (np+nc+2d, 6)
    C : ndarray (1, np+nc+2d)
    dt_s : float
        The controller's period [s].
    delay_samples : int
        Measurement delay [samples].
    poles : ndarray of complex
        Eigenvalues of ``A`` (z-plane).
    spectral_radius : float
        ``max |z|`` over the poles.
    stable : bool
        ``spectral_radius < 1`` (every pole inside the unit circle).
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    C: NDArray[np.float64]
    dt_s: float
    delay_samples: int
    poles: NDArray[np.complex128]
    spectral_radius: float
    stable: bool


def measurement_delay_samples(measurement_delay_s: float, dt_s: float) -> int:
    """The measurement delay [s] in whole samples of ``dt_s`` [s], rounded as the engine rounds it."""
    if not (
        isinstance(measurement_delay_s, (int, float))
        and math.isfinite(measurement_delay_s)
        and measurement_delay_s >= 0
    ):
        raise ConfigError(
            f"simulation.measurement_delay_s must be a finite number >= 0, got {measurement_delay_s!r}"
        )
    return int(round(measurement_delay_s / dt_s))


def _zoh_plant(plant: LinearPlant, dt_s: float) -> tuple[NDArray[np.float64], ...]:
    """``(Phi, Gamma_u, Gamma_d)``: the plant over one period with ``u`` and the load torque held."""
    n = plant.n_states
    m = np.zeros((n + 2, n + 2))
    m[:n, :n] = plant.A * dt_s
    m[:n, n : n + 1] = plant.B * dt_s
    m[:n, n + 1 :] = plant.E * dt_s
    e = scipy.linalg.expm(m)
    return e[:n, :n], e[:n, n : n + 1], e[:n, n + 1 :]


def _sampled_blocks(
    controller: LinearController, plant: LinearPlant, delay: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], int]:
    """The pieces shared by the sampled closed loop and the sampled loop transfer.

    Returns ``(A_open, Gu, Gd, Mw, n_aug)``: ``A_open`` the loop's state matrix with the
    plant input open, ``Gu``/``Gd`` the plant input/load columns (n_aug, 1), ``Mw``
    (N_W, n_aug) the map from ``xi`` to the measurement part of ``w``.
    """
    if not (isinstance(delay, (int, np.integer)) and delay >= 0):
        raise ConfigError(f"delay_samples must be an integer >= 0, got {delay!r}")
    n, nc = plant.n_states, controller.n_states
    mx = _measurement_map(plant)
    na = n + nc + 2 * delay
    phi, gu, gd = _zoh_plant(plant, controller.dt_s)
    A = np.zeros((na, na))
    A[:n, :n] = phi
    Mw = np.zeros((N_W, na))
    if delay == 0:
        Mw[:, :n] = mx
    else:
        # the controller reads the oldest entry of the delay line (engine: buf[old])
        d0 = n + nc + 2 * (delay - 1)
        Mw[W_INDEX["theta_meas"], d0] = 1.0
        Mw[W_INDEX["omega_meas"], d0 + 1] = 1.0
        # m_1[k+1] = (theta_meas, omega_meas)(x[k]);  m_j[k+1] = m_{j-1}[k]
        A[n + nc : n + nc + 2, :n] = mx[[W_INDEX["theta_meas"], W_INDEX["omega_meas"]]]
        for j in range(1, delay):
            r0 = n + nc + 2 * j
            A[r0 : r0 + 2, r0 - 2 : r0] = np.eye(2)
    A[n : n + nc] += controller.Bd @ Mw
    A[n : n + nc, n : n + nc] += controller.Ad
    Gu = np.zeros((na, 1))
    Gu[:n] = gu
    Gd = np.zeros((na, 1))
    Gd[:n] = gd
    return A, Gu, Gd, Mw, na


def sampled_closed_loop(
    controller: LinearController, plant: LinearPlant, *, delay_samples: int = 0
) -> SampledLoop:
    """The sampled-data loop of ``controller`` (unsaturated, at its ``dt_s``) and ``plant``.

    Parameters
    ----------
    controller : LinearController
        Runs with its own discretisation ``Ad, Bd`` and output ``C, D``.
    plant : LinearPlant
        Discretised by a zero-order hold at ``controller.dt_s`` (driver lag included
        when the plant has it).
    delay_samples : int
        Measurement delay [samples], >= 0.

    Returns
    -------
    SampledLoop
    """
    A_open, Gu, Gd, Mw, na = _sampled_blocks(controller, plant, delay_samples)
    n, nc = plant.n_states, controller.n_states
    mr = _reference_map()
    # v[k] = C x_c[k] + D w[k],  w[k] = Mw xi[k] + mr r[k]
    V = controller.D @ Mw
    V[:, n : n + nc] += controller.C
    A = A_open + Gu @ V
    B = Gu @ (controller.D @ mr)
    B[:, LOAD_COLUMN : LOAD_COLUMN + 1] += Gd
    B[n : n + nc] += controller.Bd @ mr
    C = np.zeros((1, na))
    C[:, :n] = plant.C
    poles = (np.linalg.eigvals(A) if na else np.zeros(0)).astype(np.complex128)
    rho = float(np.max(np.abs(poles))) if poles.size else 0.0
    return SampledLoop(
        A, B, C, float(controller.dt_s), int(delay_samples), poles, rho, bool(rho < 1.0)
    )


def sampled_loop_transfer(
    controller: LinearController, plant: LinearPlant, *, delay_samples: int = 0
) -> ct.StateSpace:
    """Discrete open loop broken at the plant input, ``L(z)`` with ``u = -L(z) u_in`` (period ``dt_s``).

    The sampled counterpart of :func:`loop_transfer`: closing it with unity negative
    feedback gives the poles of :func:`sampled_closed_loop`.
    """
    A, Gu, _, Mw, _ = _sampled_blocks(controller, plant, delay_samples)
    n, nc = plant.n_states, controller.n_states
    V = controller.D @ Mw
    V[:, n : n + nc] += controller.C
    return ct.ss(A, Gu, -V, np.zeros((1, 1)), controller.dt_s)


@dataclass(frozen=True)
class Margins:
    """Stability margins of ``L(s)`` or ``L(z)``: gain margin [dB] (inf when none), phase margin [deg], crossovers [rad/s].

    For a sampled loop the crossovers are ``angle(z) / dt`` (below the Nyquist
    frequency ``pi / dt``).
    """

    gain_margin_db: float
    phase_margin_deg: float
    phase_crossover_rad_s: float
    gain_crossover_rad_s: float


#: Points of the frequency grid of the sampled margins, log-spaced from
#: :data:`SAMPLED_MARGIN_LOWEST_RAD_S` to just below the Nyquist frequency.
SAMPLED_MARGIN_POINTS = 3000
SAMPLED_MARGIN_LOWEST_RAD_S = 1e-4


def margins(loop: ct.StateSpace) -> Margins:
    """Gain and phase margins by python-control's ``stability_margins`` (continuous or discrete ``loop``).

    A continuous loop goes through python-control's polynomial method.  A discrete
    one does not: its transfer-function polynomials, with poles clustered at
    ``z = 1`` (integrators, the internal model's slow sinusoid), give spurious
    crossings (a 0.2 dB "margin" for a loop that stays stable at 5 times its gain).
    Its frequency response is evaluated from the state space on a dense grid up to
    the Nyquist frequency instead, and ``stability_margins`` finds the crossings on
    that data (python-control's ``frd`` method); the same selection rule picks the
    margin (gain margin nearest 0 dB, smallest |phase margin|).
    """
    if loop.isdtime(strict=True):
        return _sampled_margins(loop)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gm, pm, _sm, wpc, wgc, _wms = ct.stability_margins(loop)
        gm_db = 20 * math.log10(gm) if (gm is not None and np.isfinite(gm) and gm > 0) else math.inf
        return Margins(float(gm_db), float(pm), float(wpc), float(wgc))
    except Exception:  # noqa: BLE001 - analysis must never crash on a design
        return Margins(math.nan, math.nan, math.nan, math.nan)


def frequency_response(loop: ct.StateSpace, z: NDArray[np.complex128]) -> NDArray[np.complex128]:
    """``C (z I - A)^-1 B + D`` of a SISO state space at every point of ``z``, shape (len(z),)."""
    A, B, C, D = (np.asarray(m, dtype=float) for m in (loop.A, loop.B, loop.C, loop.D))
    n = A.shape[0]
    if n == 0:
        return np.full(z.shape, complex(D[0, 0]))
    lhs = z[:, None, None] * np.eye(n)[None] - A[None]
    x = np.linalg.solve(lhs, np.broadcast_to(B.astype(complex), (z.size, n, 1)))
    return (C @ x)[:, 0, 0] + D[0, 0]


def _sampled_margins(loop: ct.StateSpace) -> Margins:
    """:func:`margins` of a discrete loop, from its exact frequency response on a dense grid."""
    dt = float(loop.dt)
    try:
        w = np.logspace(
            math.log10(SAMPLED_MARGIN_LOWEST_RAD_S),
            math.log10(0.99999 * math.pi / dt),
            SAMPLED_MARGIN_POINTS,
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            resp = frequency_response(loop, np.exp(1j * w * dt))
            keep = np.isfinite(resp)
            w, resp = w[keep], resp[keep]
            gm, pm, _sm, wpc, wgc, _wms = ct.stability_margins(
                (np.abs(resp), np.degrees(np.angle(resp)), w)
            )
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


def step_metrics(
    t: NDArray[np.float64],
    y: NDArray[np.float64],
    final_value: float,
    u: NDArray[np.float64] | None = None,
) -> StepMetrics:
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
        Continuous loop on the full plant.
    margins : Margins
        Of the continuous loop.
    step : StepMetrics
        Continuous step response.
    specs : Specs
    meets_spec : bool
        Stable (continuous and sampled), ``t_s <= spec`` and ``M_p <= spec`` (+1e-9).
    sampled : SampledLoop or None
        The loop as sampled at the controller's period (None only for an analysis
        built by hand without it).
    sampled_margins : Margins or None
        Of the sampled loop.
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
    sampled: SampledLoop | None = None
    sampled_margins: Margins | None = None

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
            **self.sampled_row(),
        }

    def sampled_row(self) -> dict[str, Any]:
        """The sampled loop's entries of :meth:`row` (nan/None when not analysed)."""
        s, m = self.sampled, self.sampled_margins
        return {
            "sampled_stable": None if s is None else s.stable,
            "spectral_radius": math.nan if s is None else s.spectral_radius,
            "sample_rate_hz": math.nan if s is None else 1.0 / s.dt_s,
            "delay_samples": None if s is None else s.delay_samples,
            "sampled_gain_margin_db": math.nan if m is None else m.gain_margin_db,
            "sampled_phase_margin_deg": math.nan if m is None else m.phase_margin_deg,
            "sampled_crossover_rad_s": math.nan if m is None else m.gain_crossover_rad_s,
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


def analyse(
    d: DesignedController,
    plant: LinearPlant | None = None,
    *,
    duration_s: float | None = None,
    delay_samples: int = 0,
) -> DesignAnalysis:
    """Analyse a design on ``plant`` (default: the plant it was designed for, as given).

    Parameters
    ----------
    d : DesignedController
    plant : LinearPlant, optional
    duration_s : float, optional
        Length of the continuous step response [s] (default from the slowest pole).
    delay_samples : int
        Measurement delay of the sampled loop [samples] (the scenario's
        ``simulation.measurement_delay_s``, see :func:`measurement_delay_samples`).
    """
    plant = d.plant if plant is None else plant
    cl = closed_loop(d.controller, plant)
    mg = margins(loop_transfer(d.controller, plant))
    sl = sampled_closed_loop(d.controller, plant, delay_samples=delay_samples)
    smg = margins(sampled_loop_transfer(d.controller, plant, delay_samples=delay_samples))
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
    dp = (
        s.poles
        if s is not None
        else np.asarray(getattr(d.design, "poles", np.array([])), dtype=complex)
    )
    ok = bool(
        cl.stable
        and sl.stable
        and st.settling_time_s <= d.specs.settling_time_s + 1e-9
        and st.overshoot <= d.specs.overshoot + 1e-9
    )
    return DesignAnalysis(d.name, d.method, _gains_text(d), dp, cl, mg, st, d.specs, ok, sl, smg)


def design_table(
    designs: list[DesignedController], plant: LinearPlant | None = None, *, delay_samples: int = 0
) -> list[dict[str, Any]]:
    """Rows (dicts) of :meth:`DesignAnalysis.row` for each design."""
    return [analyse(d, plant, delay_samples=delay_samples).row() for d in designs]
