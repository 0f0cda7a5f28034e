"""Metrics accumulated inside the compiled loop, sample by sample (no record kept).

A population study needs a handful of numbers per run, not its 50 000 samples: the
record of a 512-row batch of a 50 s cycle at 1 kHz is 2.3 GB, writing it took half of
the loop's time and reading it back through :func:`cadel.sim.metrics.run_metrics`
(10 ms a row in Python) more than the simulation.  With ``stream`` the loop calls
:func:`accumulate_lanes` at every sample instead and :func:`finish` turns the
accumulators into the metrics of :data:`STREAM_METRICS`.

The definitions are those of :func:`cadel.sim.metrics.metrics_from_signals`, and only
those: the same leading covered samples (finite angle, elbow angle and command, inside
the reachable geometry: :func:`cadel.sim.events.coverage`), the same elbow error
``degrees(alpha_ref - alpha)``, the same reversal windows
(:func:`cadel.sim.metrics.segment_ends`), the same jerk ``degrees(diff(ddalpha)) / dt``
after the first second.  ``tests/sim/test_stream.py`` checks every one of them against
``run_metrics`` of the full record of the same rows (stable, diverging and partial
runs); they agree to rounding (the Jacobian comes from the motor angle here and from
the elbow angle there).  A metric outside :data:`STREAM_METRICS` is NaN in a streamed
run: use the recorded run for it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cadel._jit import njit
from cadel.model._kernels import elbow_from_motor

FloatArray = NDArray[np.float64]

#: The accumulator columns, per row.
ACC = (
    "n_ok",  # leading covered samples
    "ended",  # 1 once a sample was not covered
    "peak_e_motor",  # max |theta_ref - theta| [rad]
    "sum_e_motor2",  # sum of its squares [rad^2]
    "peak_e_elbow",  # max |ea| [deg]
    "sum_e_elbow2",  # [deg^2]
    "peak_e_elbow_after_1s",  # [deg]
    "ov_elbow",  # largest reversal overshoot [deg] (>= 0)
    "ov_motor",  # [rad] (>= 0)
    "peak_u",  # max |u| [V]
    "sum_u2",  # [V^2]
    "n_saturated",  # samples with |v| > u_max (1 - 1e-12)
    "peak_dalpha",  # max |omega / J| [rad/s]
    "peak_omega",  # max |omega| [rad/s]
    "sum_jerk_e2",  # sum of the elbow jerk squared after the first second [deg^2/s^6]
    "n_jerk",  # jerk samples after the first second
    "prev_ddalpha",  # the previous sample's elbow acceleration [rad/s^2]
    "min_tension",  # [N]
    "lost_tracking_k",  # first sample with |ea| > 30 deg (-1: none)
    "theta_min",  # [rad]
    "theta_max",  # [rad]
    "sum_energy",  # sum of u_arm i [W]
)
N_ACC = len(ACC)
_I = {name: i for i, name in enumerate(ACC)}

#: Per-sample inputs: the elbow reference [rad], the reversal window id (-1: none) and
#: whether the sample is after the first second.
N_SREF = 3

#: The metrics a streamed run gives (the others of :data:`cadel.sim.metrics.METRICS`
#: are NaN).
STREAM_METRICS: tuple[str, ...] = (
    "stable",
    "partial",
    "covers_s",
    "lost_tracking_at_s",
    "peak_error_motor_rad",
    "rms_error_motor_rad",
    "peak_error_elbow_deg",
    "rms_error_elbow_deg",
    "peak_error_after_1s_elbow_deg",
    "max_reversal_overshoot_motor_rad",
    "max_reversal_overshoot_elbow_deg",
    "peak_voltage_v",
    "rms_voltage_v",
    "saturated_fraction",
    "control_effort_v2s",
    "electrical_energy_j",
    "peak_speed_motor_rad_s",
    "peak_speed_elbow_deg_s",
    "rms_jerk_after_1s_elbow_deg_s3",
    "cable_length_min_mm",
    "cable_length_max_mm",
    "min_tension_n",
    "slack",
)

_DEG = 180.0 / math.pi  # numpy.degrees' factor


def initial_acc(rows: int) -> FloatArray:
    """Accumulators before the first sample, shape (rows, :data:`N_ACC`)."""
    acc = np.zeros((rows, N_ACC))
    acc[:, _I["min_tension"]] = math.inf
    acc[:, _I["lost_tracking_k"]] = -1.0
    acc[:, _I["theta_min"]] = math.inf
    acc[:, _I["theta_max"]] = -math.inf
    acc[:, _I["prev_ddalpha"]] = math.nan
    return acc


def stream_inputs(
    t_s: FloatArray, alpha_ref: FloatArray, trajectory: Any, geometry: Any
) -> tuple[FloatArray, FloatArray] | None:
    """Per-sample inputs (n, :data:`N_SREF`) and the reversal windows (n_win, 3)
    ``[target_alpha, direction, target_theta]``, or None when two windows overlap (a
    segment shorter than a sample: use the recorded run).

    The windows are those of :func:`cadel.sim.metrics.metrics_from_signals`:
    ``t_end <= t <= max(t_next, t_end + dt)`` for every moving segment.
    """
    from cadel.sim.metrics import segment_ends

    t = np.asarray(t_s, dtype=float)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    win_id = np.full(t.size, -1.0)
    wins: list[tuple[float, float, float]] = []
    for t_end, t_next, _start, target, direction in segment_ends(trajectory):
        win = (t >= t_end) & (t <= max(t_next, t_end + dt))
        if not win.any() or direction == 0.0:
            continue
        if np.any(win_id[win] >= 0):
            return None
        win_id[win] = len(wins)
        wins.append((target, direction, float(geometry.motor_angle(target))))
    sref = np.ascontiguousarray(np.stack([alpha_ref, win_id, (t >= t[0] + 1.0) * 1.0], axis=1))
    wtab = np.array(wins, dtype=float).reshape(-1, 3)
    return sref, wtab


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def lanes_acc(acc: np.ndarray, lo: int, L: int) -> np.ndarray:
    """Rows ``lo:lo+L`` of the accumulators ``acc`` (rows, N_ACC), variable-major
    (N_ACC, L) as the loop's other lanes (a chunk's own copy; :func:`store_acc`)."""
    AC = np.empty((acc.shape[1], L))
    for j in range(acc.shape[1]):
        for r in range(L):
            AC[j, r] = acc[lo + r, j]
    return AC


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def store_acc(AC: np.ndarray, lo: int, acc: np.ndarray) -> None:
    """Write a chunk's lanes ``AC`` back into rows ``lo:`` of ``acc``."""
    for j in range(AC.shape[0]):
        for r in range(AC.shape[1]):
            acc[lo + r, j] = AC[j, r]


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def accumulate_lanes(
    X: np.ndarray,
    alive: np.ndarray,
    A: np.ndarray,
    Uo: np.ndarray,
    Vo: np.ndarray,
    theta_ref: float,
    k: int,
    sref: np.ndarray,
    wtab: np.ndarray,
    sp: np.ndarray,
    geo: np.ndarray,
    F: np.ndarray,
    nd: int,
    AL: np.ndarray,
    AC: np.ndarray,
) -> None:
    """Add sample ``k`` of the rows of a chunk to their accumulators ``AC`` (N_ACC, rows).

    ``X`` (n_x, rows) the state at the sample (a row not ``alive`` has diverged: its
    record would be NaN from there on), ``A`` (6, rows) the loop's sample values
    (``A[0]`` motor acceleration, ``A[1]`` lowest tension, ``A[2]`` armature voltage,
    ``A[3]`` current: :func:`cadel.sim._loop._record`), ``Uo``/``Vo`` the saturated and
    unsaturated commands; ``sp`` = ``[dt, u_max, theta_lo, theta_hi, lost_deg]``;
    ``F`` (4 n_dof + 3, rows) the plant's forces of this state
    (:func:`cadel.model._kernels.forces_lanes`: the Jacobian ``J`` and ``dJ/dalpha`` are
    read there, not evaluated again), ``nd`` the plant's degrees of freedom; ``AL``
    (4, rows) scratch (the elbow angle, the covered mask, the elbow error and speed).

    A first loop per row takes the elbow angle (``asin``: a library call, which keeps
    that loop scalar) and whether the sample is covered.  Then each accumulator has a
    short loop of its own whose update is a select on the covered mask: loops over two
    or three arrays, which the compiler vectorises (one loop over all 22 accumulators
    and 8 inputs it did not: too many aliasing checks), 2x less time than the one
    branching loop.  The values are those of the branching form bit for bit: a sum adds
    ``0.0`` (exact), a peak takes the max with ``0.0`` (the peaks start at 0 and never
    fall below), a minimum the min with ``inf``.  The asin is about 9 ns of a row's
    sample; the metrics all need the elbow angle, as ``metrics_from_signals`` defines it.
    """
    dt, umax, th_lo, th_hi, lost = sp[0], sp[1], sp[2], sp[3], sp[4]
    aref = sref[k, 0]
    w = int(sref[k, 1])
    late = sref[k, 2] > 0.0
    sat = umax * (1 - 1e-12)
    deg = 180.0 / math.pi
    kf = float(k)
    L = X.shape[1]
    J0, Ja0 = 4 * nd, 4 * nd + 2
    # 1. per row, scalar (asin is a library call): the elbow angle AL[0] and whether the
    #    sample is covered, AL[1] = 1.0 (else 0.0; a row not covered once has ended)
    for r in range(L):
        th = X[0, r]
        alpha = elbow_from_motor(th, geo)
        AL[0, r] = alpha
        ok = (
            AC[1, r] == 0.0
            and alive[r]
            and math.isfinite(th)
            and math.isfinite(alpha)
            and math.isfinite(Uo[r])
            and th >= th_lo
            and th <= th_hi
        )
        AL[1, r] = 1.0 if ok else 0.0
        if not ok:
            AC[1, r] = 1.0
    # the elbow error [deg] into AL[2] and the elbow speed [rad/s] into AL[3], once
    for r in range(L):
        AL[2, r] = (aref - AL[0, r]) * deg
    for r in range(L):
        AL[3, r] = X[1, r] / F[J0, r]
    # 2. one accumulator per loop, each update a select on the covered mask: short loops
    #    over few arrays, which the compiler vectorises (one loop of all 22 it did not)
    for r in range(L):
        AC[0, r] += AL[1, r]
    for r in range(L):
        AC[2, r] = max(AC[2, r], abs(theta_ref - X[0, r]) if AL[1, r] != 0.0 else 0.0)
    for r in range(L):
        e = theta_ref - X[0, r] if AL[1, r] != 0.0 else 0.0
        AC[3, r] += e * e
    for r in range(L):
        AC[4, r] = max(AC[4, r], abs(AL[2, r]) if AL[1, r] != 0.0 else 0.0)
    for r in range(L):
        ea = AL[2, r] if AL[1, r] != 0.0 else 0.0
        AC[5, r] += ea * ea
    if late:
        for r in range(L):
            AC[6, r] = max(AC[6, r], abs(AL[2, r]) if AL[1, r] != 0.0 else 0.0)
    if w >= 0:
        wa, wd, wt = wtab[w, 0], wtab[w, 1], wtab[w, 2]
        for r in range(L):
            ov = ((AL[0, r] - wa) * wd) * deg
            AC[7, r] = max(AC[7, r], ov if AL[1, r] != 0.0 else 0.0)
        for r in range(L):
            AC[8, r] = max(AC[8, r], (X[0, r] - wt) * wd if AL[1, r] != 0.0 else 0.0)
    for r in range(L):
        AC[9, r] = max(AC[9, r], abs(Uo[r]) if AL[1, r] != 0.0 else 0.0)
    for r in range(L):
        u = Uo[r] if AL[1, r] != 0.0 else 0.0
        AC[10, r] += u * u
    for r in range(L):
        AC[11, r] += 1.0 if AL[1, r] != 0.0 and abs(Vo[r]) > sat else 0.0
    # J and dJ/dalpha of this state, as the plant's forces evaluated them
    for r in range(L):
        AC[12, r] = max(AC[12, r], abs(AL[3, r]) if AL[1, r] != 0.0 else 0.0)
    for r in range(L):
        AC[13, r] = max(AC[13, r], abs(X[1, r]) if AL[1, r] != 0.0 else 0.0)
    for r in range(L):
        lost_now = AL[1, r] != 0.0 and abs(AL[2, r]) > lost
        AC[18, r] = kf if lost_now and AC[18, r] < 0.0 else AC[18, r]
    # the elbow acceleration into AL[0] (the angle is not read below)
    for r in range(L):
        AL[0, r] = (A[0, r] - F[Ja0, r] * AL[3, r] ** 2) / F[J0, r]
    if late:
        for r in range(L):
            jk = AL[1, r] != 0.0 and AC[0, r] > 1.0
            jerk = ((AL[0, r] - AC[16, r]) * deg) / dt if jk else 0.0
            AC[14, r] += jerk * jerk
        for r in range(L):
            AC[15, r] += 1.0 if AL[1, r] != 0.0 and AC[0, r] > 1.0 else 0.0
    for r in range(L):
        AC[16, r] = AL[0, r] if AL[1, r] != 0.0 else AC[16, r]
    for r in range(L):
        AC[17, r] = min(AC[17, r], A[1, r] if AL[1, r] != 0.0 else math.inf)
    for r in range(L):
        AC[19, r] = min(AC[19, r], X[0, r] if AL[1, r] != 0.0 else math.inf)
    for r in range(L):
        AC[20, r] = max(AC[20, r], X[0, r] if AL[1, r] != 0.0 else -math.inf)
    for r in range(L):
        AC[21, r] += A[2, r] * A[3, r] if AL[1, r] != 0.0 else 0.0


def finish(
    acc: FloatArray,
    t_s: FloatArray,
    *,
    pretension_n: float,
    geometry: Any,
) -> list[dict[str, Any]]:
    """The metrics of every row from its accumulators (the keys of :data:`STREAM_METRICS`
    with values as :func:`~cadel.sim.metrics.metrics_from_signals`; every other key of
    :data:`~cadel.sim.metrics.METRICS` NaN).

    Parameters
    ----------
    acc : ndarray, shape (rows, N_ACC)
    t_s : ndarray, shape (n,)
        The sample times [s] (``k dt``).
    pretension_n : float
        The slack threshold [N].
    geometry : CableGeometry
        For the cable lengths (``l0 - R theta``).
    """
    from cadel.sim.events import LOST_TRACKING_DEG
    from cadel.sim.metrics import METRIC_KEYS

    t = np.asarray(t_s, dtype=float)
    n_all = t.size
    dt = float(np.median(np.diff(t))) if n_all > 1 else 1.0
    l0, R = geometry.length_at_zero_m, geometry.pulley_radius_m
    out = []
    for a in np.asarray(acc):
        n = int(a[_I["n_ok"]])
        m: dict[str, Any] = dict.fromkeys(METRIC_KEYS, math.nan)
        partial = n < n_all
        m["stable"] = not partial
        m["partial"] = partial
        m["covers_s"] = float(t[n - 1] - t[0]) if n > 0 else 0.0
        k_lost = int(a[_I["lost_tracking_k"]])
        m["lost_tracking_at_s"] = float(t[k_lost]) if k_lost >= 0 else math.nan
        m["events"] = None
        if partial and n < 3:
            out.append(m)
            continue
        m["peak_error_motor_rad"] = float(a[_I["peak_e_motor"]])
        m["rms_error_motor_rad"] = math.sqrt(a[_I["sum_e_motor2"]] / n)
        m["peak_error_elbow_deg"] = float(a[_I["peak_e_elbow"]])
        if m["peak_error_elbow_deg"] > LOST_TRACKING_DEG:
            m["stable"] = False
        m["rms_error_elbow_deg"] = math.sqrt(a[_I["sum_e_elbow2"]] / n)
        covered_late = n > 0 and t[n - 1] >= t[0] + 1.0
        m["peak_error_after_1s_elbow_deg"] = (
            float(a[_I["peak_e_elbow_after_1s"]]) if covered_late else math.nan
        )
        m["max_reversal_overshoot_motor_rad"] = float(a[_I["ov_motor"]])
        m["max_reversal_overshoot_elbow_deg"] = float(a[_I["ov_elbow"]])
        m["peak_voltage_v"] = float(a[_I["peak_u"]])
        m["rms_voltage_v"] = math.sqrt(a[_I["sum_u2"]] / n)
        m["saturated_fraction"] = float(a[_I["n_saturated"]] / n)
        m["control_effort_v2s"] = float(a[_I["sum_u2"]] * dt)
        m["electrical_energy_j"] = float(a[_I["sum_energy"]] * dt)
        m["peak_speed_motor_rad_s"] = float(a[_I["peak_omega"]])
        m["peak_speed_elbow_deg_s"] = math.degrees(a[_I["peak_dalpha"]])
        if n > 3 and a[_I["n_jerk"]] > 0:
            m["rms_jerk_after_1s_elbow_deg_s3"] = math.sqrt(a[_I["sum_jerk_e2"]] / a[_I["n_jerk"]])
        m["cable_length_min_mm"] = 1000.0 * (l0 - R * a[_I["theta_max"]])
        m["cable_length_max_mm"] = 1000.0 * (l0 - R * a[_I["theta_min"]])
        m["min_tension_n"] = float(a[_I["min_tension"]])
        m["slack"] = bool(a[_I["min_tension"]] < pretension_n)
        out.append(m)
    return out
