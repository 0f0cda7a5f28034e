"""What the page shows of a log's rows and events, derived on the view's thread.

:class:`ViewContext` holds what a log's header says about its session (columns, period,
motors, the device model, the safety limits, the sensors): :meth:`ViewContext.from_plan`
for ``cadel run --view``, :meth:`ViewContext.from_header` for ``cadel view LOG``, so a
live session and its replay show the same things.  :class:`RowDeriver` turns a batch of
rows into the page's signals, in the page's units (deg, %, N, ms; SI until here):

* the elbow angle from each motor's encoder, through the cable geometry of
  :mod:`cadel.model` (the log's ``alpha_rad`` is the mean motor angle's);
* each cable's tension read from Present Load
  (:meth:`~cadel.model.plant.DeviceModel.cable_tension_from_load`, the shaft's
  acceleration a filtered derivative of Present Velocity), drawn against the pretension;
* each safety monitor's **use** of its limit (0: far from it, 1: at it; a monitor trips
  above 1), by the tests of :class:`~cadel.hardware.safety.SafetyMonitor` on the row's
  values, the largest over the rows since the last page row so that no short excursion is
  decimated away;
* the EMG envelope in % of MVC (:class:`~cadel.sensors.emg.EmgProcessor`, the session's
  chain, causal) from the log's ``sensor`` events, against ``sensors.emg.threshold_mvc``.

Nothing here runs on the control loop's thread (:mod:`cadel.view.feed`).

Long module: the context (what a header says) and the deriver (what a row shows) are one
idea, the page's signals, and the gauges' definitions must sit beside the rows they are
computed from; split, each half would import the other's private layout of columns.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np

__all__ = ["GAUGES", "ViewContext", "RowDeriver"]

#: The monitors drawn as gauges, in the page's order: the row-level tests of
#: :class:`~cadel.hardware.safety.SafetyMonitor` and the sensors' monitors.
GAUGES = (
    "range-of-motion",
    "speed",
    "tracking-error",
    "disagreement",
    "input-voltage",
    "temperature",
    "overrun",
    "communication",
    "patient-resists",
    "sensor-lost",
)
#: Time constant of the filtered derivative of Present Velocity [s] (the tension's
#: inertia term): 3 periods at 100 Hz, above the velocity register's 0.229 rpm step.
ACCEL_FILTER_S = 0.03
#: The loop periods the jitter is computed over (the most recent ones).
JITTER_WINDOW = 1000


@dataclass
class ViewContext:
    """What the view knows of the session whose log it shows.

    Attributes
    ----------
    columns : tuple of str
    dt_s : float
        The control period [s].
    n_motors : int
    model : DeviceModel or None
        None when the log's scenario cannot be read (then no tension, no gauges).
    limits : SafetyLimits or None
    scenario : Scenario or None
    summary : dict
        Patient, controller, mode, rate, cycles and durations, for the page's header.
    sensor_heads : list of dict
        The log header's ``sensors`` (streams, channels, units).
    notes : list of str
        What could not be derived, and why.
    """

    columns: tuple[str, ...]
    dt_s: float
    n_motors: int
    model: Any = None
    limits: Any = None
    scenario: Any = None
    summary: dict[str, Any] = field(default_factory=dict)
    sensor_heads: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @classmethod
    def from_plan(cls, plan: Any) -> ViewContext:
        """The context of a session about to run (``cadel run --view``)."""
        from cadel.hardware.log import log_columns

        n = plan.setup.n_motors
        cols = log_columns(n, plan.mode, experiment=plan.experiment is not None)
        ctx = cls(tuple(cols), float(plan.dt_s), n, plan.model, plan.limits, plan.scenario)
        ctx.summary = _summary(
            plan.scenario,
            plan.controller_name,
            plan.mode,
            plan.cycles,
            plan.cycle_duration_s,
            plan.trajectory.duration_s,
        )
        return ctx

    @classmethod
    def from_header(cls, header: dict[str, Any], path: str = "") -> ViewContext:
        """The context of a log's header (``cadel view LOG``); what it lacks is noted."""
        from cadel.errors import CadelError
        from cadel.hardware.log import current_column_name
        from cadel.hardware.log_scenario import log_scenario
        from cadel.hardware.safety import SafetyLimits
        from cadel.model.plant import DeviceModel

        mode = header.get("mode", "pwm")
        cols = tuple(current_column_name(str(c), mode) for c in header.get("columns", []))
        dt = header.get("dt_s")
        dt_s = float(dt) if isinstance(dt, int | float) and dt > 0 else 0.01
        n = 0
        while f"theta_rad_{n + 1}" in cols:
            n += 1
        ctx = cls(cols, dt_s, n)
        heads = header.get("sensors")
        ctx.sensor_heads = (
            [h for h in heads if isinstance(h, dict)] if isinstance(heads, list) else []
        )
        try:
            sc = log_scenario(SimpleNamespace(header=header, path=path))  # type: ignore[arg-type]
            ctx.scenario = sc
            ctx.model = DeviceModel.from_scenario(sc)
            ctx.limits = SafetyLimits.from_scenario(sc, ctx.model, dt_s)
        except (CadelError, ValueError) as err:
            ctx.notes.append(f"no tension and no gauges: {err}")
        num = lambda k: header.get(k) if isinstance(header.get(k), int | float) else None  # noqa: E731
        ctx.summary = _summary(
            ctx.scenario,
            str(header.get("controller", "")),
            str(mode),
            num("cycles"),
            num("cycle_duration_s"),
            num("trajectory_duration_s"),
        )
        ctx.summary["started_utc"] = str(header.get("started_utc", ""))
        dev = header.get("device")
        if isinstance(dev, dict):
            ctx.summary["device"] = f"{dev.get('kind', '')} {dev.get('port') or ''}".strip()
        return ctx

    def limits_for_page(self) -> dict[str, Any]:
        """The lines the plots draw: the tracking-error limit [deg], the pretension [N],
        the EMG threshold [% MVC], the range of motion [deg]."""
        out: dict[str, Any] = {}
        if self.limits is not None:
            out["tracking_error_deg"] = math.degrees(self.limits.max_tracking_error_rad)
            out["range_deg"] = [math.degrees(a) for a in self.limits.range_rad]
            out["disabled"] = sorted(self.limits.disabled)
        if self.model is not None:
            out["pretension_n"] = float(self.model.pretension_n)
        if self.scenario is not None:
            out["emg_threshold_pct"] = 100.0 * float(self.scenario.sensors.emg.threshold_mvc)
        return out


def _summary(sc: Any, controller: str, mode: str, cycles: Any, cyc_s: Any, traj_s: Any) -> dict:
    out: dict[str, Any] = {
        "controller": controller,
        "mode": mode,
        "cycles": cycles,
        "cycle_duration_s": cyc_s,
        "motion_duration_s": traj_s,
    }
    if sc is not None:
        p = sc.patient
        lo, hi = p.range_of_motion_deg
        out["patient"] = (
            f"forearm {p.forearm_mass_kg:g} kg, {100 * p.forearm_length_m:g} cm; range "
            f"{lo:g}..{hi:g} deg, at most {p.max_speed_deg_s:g} deg/s"
        )
        out["rate_hz"] = float(sc.session.rate_hz)
        out["scenario"] = str(sc.source or "built-in default")
        out["sensors"] = sc.sensors.any
    return out


class RowDeriver:
    """The page's signals of a log's rows and events (one instance per view; stateful).

    Parameters
    ----------
    ctx : ViewContext
    """

    def __init__(self, ctx: ViewContext) -> None:
        self.ctx = ctx
        c, n = ctx.columns, ctx.n_motors
        self.n = n
        idx = {name: i for i, name in enumerate(c)}
        self._i = idx
        wanted = ["host_time_s", "loop_period_s", "alpha_ref_rad", "alpha_rad", "ok"]
        wanted += ["cycle", "period"]
        for base in ("theta_rad", "omega_rad_s", "pwm_duty", "load_fraction", "voltage_v"):
            wanted += [f"{base}_{k}" for k in range(1, n + 1)]
        wanted += [f"temperature_c_{k}" for k in range(1, n + 1)]
        self._take = [idx[name] for name in wanted if name in idx]
        self._take_pos = {name: j for j, name in enumerate(x for x in wanted if x in idx)}
        self.fields = ["t_s", "cycle", "period", "alpha_ref_deg", "alpha_deg", "error_deg"]
        self.fields += [f"alpha_deg_{k}" for k in range(1, n + 1)]
        self.fields += [f"pwm_pct_{k}" for k in range(1, n + 1)]
        self.fields += [f"tension_n_{k}" for k in range(1, n + 1)]
        self.fields += ["loop_ms"]
        self.emg_labels: list[str] = []
        self._emg: Any = None
        self._emg_cols: Any = None
        self._emg_scale: Any = None
        self._emg_level: list[float] = []
        self._emg_peak: list[float] = []
        self._last_sensor_t: dict[str, float] = {}
        self._setup_emg()
        self.fields += [f"emg_pct_{k}" for k in range(1, len(self.emg_labels) + 1)]
        sensors = ctx.scenario is not None and ctx.scenario.sensors.any and bool(ctx.sensor_heads)
        self.gauge_names: tuple[str, ...] = (
            ()
            if ctx.limits is None
            else tuple(g for g in GAUGES if sensors or g not in ("patient-resists", "sensor-lost"))
        )
        # each page row holds every gauge's largest use since the page row before it
        self.fields += [f"use_{g}" for g in self.gauge_names]
        self._group: dict[str, float] = {}
        self._acc = np.zeros(n)
        self._w_prev: np.ndarray | None = None
        self._t_prev = math.nan
        self._failed_in_a_row = 0
        self.periods: deque[float] = deque(maxlen=JITTER_WINDOW)
        self.gauges: dict[str, dict[str, Any]] = {}
        self._peak: dict[str, float] = {}
        self._t0_c = math.nan
        self._v_nominal = float(ctx.model.supply_voltage_v) if ctx.model is not None else math.nan

    # -- sensors
    def _setup_emg(self) -> None:
        ctx = self.ctx
        head = next((h for h in ctx.sensor_heads if h.get("role") == "emg"), None)
        if head is None or ctx.scenario is None:
            return
        from cadel.errors import CadelError
        from cadel.sensors.base import Channel, StreamInfo
        from cadel.sensors.channels import channel_map
        from cadel.sensors.emg import EmgProcessor

        cfg = ctx.scenario.sensors.emg
        try:
            chans = tuple(Channel(str(ch["label"]), str(ch["unit"])) for ch in head["channels"])
            info = StreamInfo(
                str(head["name"]), str(head["type"]), chans, float(head["nominal_rate_hz"] or 0)
            )
            cols, scale, _ = channel_map("emg", info)
            self._emg = EmgProcessor(
                info.nominal_rate_hz or cfg.rate_hz,
                len(cols),
                mains_hz=float(cfg.mains_hz),
                envelope=cfg.envelope,
                window_s=cfg.window_s,
            )
        except (CadelError, KeyError, TypeError, ValueError) as err:
            ctx.notes.append(f"no EMG envelope: {err}")
            return
        self._emg_cols, self._emg_scale = cols, scale
        self._mvc = np.asarray(cfg.mvc_mv[: len(cols)], dtype=float)
        self.emg_labels = [info.labels[k] for k in cols]
        self._emg_level = [0.0] * len(cols)
        self._emg_peak = [0.0] * len(cols)

    def sensor_event(self, ev: dict[str, Any]) -> None:
        """A log ``sensor`` event: the EMG envelope advances; the stream was heard."""
        role = ev.get("role")
        try:
            t = np.asarray(ev["t_s"], dtype=float)
            x = np.asarray(ev["x"], dtype=float)
        except (KeyError, TypeError, ValueError):
            return
        if t.ndim != 1 or x.ndim != 2 or x.shape[0] != t.size or not t.size:
            return
        good = np.isfinite(x).all(axis=1)
        if good.any():
            self._last_sensor_t[str(role)] = float(t[good][-1])
        if role != "emg" or self._emg is None or x.shape[1] <= int(np.max(self._emg_cols)):
            return
        ex = x[:, self._emg_cols] * self._emg_scale
        env = self._emg.process(np.where(np.isfinite(ex), ex, 0.0)) / self._mvc
        peak = env.max(axis=0)
        for k in range(env.shape[1]):
            self._emg_peak[k] = max(self._emg_peak[k], float(peak[k]))
            self._emg_level[k] = float(env[-1, k])

    @property
    def emg_peaks(self) -> list[float]:
        """The largest EMG envelope of each channel so far [fraction of MVC]."""
        return list(self._emg_peak)

    # -- rows
    def rows(self, rows: list[list[Any]], every: int, n_before: int) -> list[list[Any]]:
        """The page rows of a batch of log rows (one per ``every`` log rows, counting the
        ``n_before`` rows already seen); updates the gauges and the jitter window."""
        if not rows:
            return []
        n = self.n
        # the numeric columns read, as one float array (null -> NaN) in one conversion
        try:
            arr = np.array([[r[k] for k in self._take] for r in rows], dtype=float)
        except (TypeError, ValueError):  # a damaged row: value by value
            arr = np.array([[_f(r[k]) for k in self._take] for r in rows], dtype=float)
        nan = np.full(len(rows), np.nan)
        pos = self._take_pos

        def col(name: str) -> np.ndarray:
            j = pos.get(name)
            return nan if j is None else arr[:, j]

        t = col("host_time_s")
        per = col("loop_period_s")
        a_ref, a = col("alpha_ref_rad"), col("alpha_rad")
        th = np.column_stack([col(f"theta_rad_{k}") for k in range(1, n + 1)]) if n else None
        w = np.column_stack([col(f"omega_rad_s_{k}") for k in range(1, n + 1)]) if n else None
        pwm = np.column_stack([col(f"pwm_duty_{k}") for k in range(1, n + 1)]) if n else None
        load = np.column_stack([col(f"load_fraction_{k}") for k in range(1, n + 1)]) if n else None
        volt = np.column_stack([col(f"voltage_v_{k}") for k in range(1, n + 1)]) if n else None
        temp = np.column_stack([col(f"temperature_c_{k}") for k in range(1, n + 1)]) if n else None
        ok = col("ok")
        self.periods.extend(per[np.isfinite(per)].tolist())
        # the page's rows of this batch (every ``every``-th log row)
        kept = np.flatnonzero((n_before + np.arange(len(rows))) % every == 0)
        m = self.ctx.model
        alpha_k = np.full((len(rows), n), np.nan)
        tension = np.full((len(rows), n), np.nan)
        if m is not None and th is not None and w is not None:
            geo = m.geometry
            acc = self._accel(t, w)  # every row: the filter's state
            if kept.size and load is not None and volt is not None:
                for k in range(n):
                    alpha_k[kept, k] = _elbow(geo, th[kept, k])
                tension[kept] = m.cable_tension_from_load(
                    load[kept], volt[kept], w[kept], a[kept, None], acc[kept]
                )
        use = self._uses(t, per, a_ref, a, th, w, volt, temp, ok)
        groups = self._group_maxima(use, kept)
        out: list[list[Any]] = []
        cyc, period = col("cycle"), col("period")
        for i, r in enumerate(kept):
            err = a_ref[r] - a[r]
            vals = [t[r], cyc[r], period[r], _deg(a_ref[r]), _deg(a[r]), _deg(err)]
            vals += [_deg(alpha_k[r, k]) for k in range(n)]
            vals += [None if pwm is None else _num(100.0 * pwm[r, k]) for k in range(n)]
            vals += [_num(tension[r, k]) for k in range(n)]
            vals += [_num(1e3 * per[r])]
            vals += [_num(100.0 * lv) for lv in self._emg_level]
            vals += [groups[g][i] if g in groups else None for g in self.gauge_names]
            out.append(vals)
        last = len(rows) - 1
        disabled = set(self.ctx.limits.disabled) if self.ctx.limits is not None else set()
        self.gauges = {
            g: {
                "use": _num(float(u[last])),
                "peak": _num(self._peak.get(g, math.nan)),
                "off": g in disabled,
            }
            for g, u in use.items()
            if g in self.gauge_names
        }
        return out

    def jitter(self) -> dict[str, float | None]:
        """Median period, p99 and p99 - median over the recent periods [ms]."""
        if len(self.periods) < 5:
            return {"median_ms": None, "p99_ms": None, "jitter_p99_ms": None}
        p = np.asarray(self.periods)
        med, p99 = float(np.median(p)), float(np.percentile(p, 99))
        return {"median_ms": 1e3 * med, "p99_ms": 1e3 * p99, "jitter_p99_ms": 1e3 * (p99 - med)}

    def _group_maxima(
        self, use: dict[str, np.ndarray], kept: np.ndarray
    ) -> dict[str, list[float | None]]:
        """Each gauge's largest use over the log rows each page row stands for (since the
        page row before it, across batches), and the session's peak; vectorised."""
        out: dict[str, list[float | None]] = {}
        starts = np.concatenate([[0], kept[:-1] + 1]) if kept.size else np.zeros(0, int)
        for g, u in use.items():
            v = np.where(np.isfinite(u), u, -np.inf)
            if v.size and np.isfinite(v).any():
                self._peak[g] = max(self._peak.get(g, 0.0), float(np.max(v)))
            carry = self._group.get(g, -math.inf)
            vals: list[float | None] = []
            if kept.size:
                # segments [start_i, kept_i]: up to the last page row, the rest carried
                seg = np.maximum.reduceat(v[: kept[-1] + 1], starts)
                seg[0] = max(float(seg[0]), carry)
                vals = [float(x) if math.isfinite(x) else None for x in seg]
                rest = v[kept[-1] + 1 :]
                carry = float(np.max(rest)) if rest.size else -math.inf
            elif v.size:
                carry = max(carry, float(np.max(v)))
            self._group[g] = carry
            out[g] = vals
        return out

    def _accel(self, t: np.ndarray, w: np.ndarray) -> np.ndarray:
        """The shafts' acceleration, a first-order filtered derivative of their speed
        (time constant :data:`ACCEL_FILTER_S`; a row without a finite speed holds it)."""
        from scipy.signal import lfilter

        good = np.all(np.isfinite(w), axis=1) & np.isfinite(t)
        out = np.repeat(self._acc[None, :], len(t), axis=0)
        if not good.any():
            return out
        tg, wg = t[good], w[good]
        if self._w_prev is not None:
            tg = np.concatenate([[self._t_prev], tg])
            wg = np.vstack([self._w_prev, wg])
        if len(tg) >= 2:
            dt = np.diff(tg)
            d = np.diff(wg, axis=0) / np.where(dt > 0, dt, np.inf)[:, None]
            step = float(np.median(dt[dt > 0])) if np.any(dt > 0) else 0.0
            g = step / (ACCEL_FILTER_S + step) if step > 0 else 0.0
            # a[k] = a[k-1] + g (d[k] - a[k-1]): one recursive filter per motor
            acc, _ = lfilter([g], [1.0, g - 1.0], d, axis=0, zi=((1 - g) * self._acc)[None, :])
            idx = np.flatnonzero(good)
            out[idx[-len(acc) :]] = acc
            self._acc = acc[-1].copy()
        self._w_prev, self._t_prev = wg[-1].copy(), float(tg[-1])
        # rows without a speed of their own hold the value before them
        for r in range(1, len(t)):
            if not good[r]:
                out[r] = out[r - 1]
        return out

    def _uses(self, t, per, a_ref, a, th, w, volt, temp, ok) -> dict[str, np.ndarray]:
        """Each monitor's use of its limit for every row (NaN: not known here).

        0 is the monitor's quiet state and 1 its threshold (it trips above):
        range of motion, ``|alpha - centre| / half-range`` of the allowed range; speed,
        tracking error, disagreement and overrun, the value over its limit; input voltage,
        from the supply's nominal voltage to either end of the allowed window;
        temperature, from the session's first reading to the limit (the heating);
        communication, the failed transactions in a row over their limit;
        patient-resists, the EMG envelope over its threshold (the IMU's difference is the
        session's, not recomputed here); sensor-lost, the time since a sensor's last
        finite sample over ``sensors.stale_s``.
        """
        lim = self.ctx.limits
        nrow = len(t)
        nan = np.full(nrow, np.nan)
        if lim is None:
            return {}
        out: dict[str, np.ndarray] = {}
        lo, hi = lim.range_rad
        out["range-of-motion"] = np.abs(a - 0.5 * (lo + hi)) / (0.5 * (hi - lo))
        if self.ctx.model is not None and w is not None:
            _, J, _, _ = self.ctx.model.geometry.motor_angle_derivatives(
                np.where(np.isfinite(a), a, 0.0)
            )
            out["speed"] = np.abs(np.mean(w, axis=1) / J) / lim.max_elbow_speed_rad_s
        else:
            out["speed"] = nan
        out["tracking-error"] = np.abs(a_ref - a) / lim.max_tracking_error_rad
        if th is not None and th.shape[1] > 1:
            out["disagreement"] = (
                np.max(th, axis=1) - np.min(th, axis=1)
            ) / lim.max_disagreement_rad
        else:
            out["disagreement"] = nan
        vlo, vhi = lim.input_voltage_v
        if volt is not None:
            # from the supply's nominal voltage (0) to either end of the window (1)
            v0 = float(np.clip(self._v_nominal, vlo + 1e-6, vhi - 1e-6))
            up, down = (volt - v0) / (vhi - v0), (v0 - volt) / (v0 - vlo)
            out["input-voltage"] = np.max(np.maximum(up, down), axis=1)
        else:
            out["input-voltage"] = nan
        if temp is not None:
            # from the first temperature the session read (0) to the limit (1): the heating
            if math.isnan(self._t0_c):
                first = temp[np.isfinite(temp).all(axis=1)]
                if len(first):
                    self._t0_c = float(np.max(first[0]))
            span = max(lim.max_temperature_c - self._t0_c, 1.0)
            out["temperature"] = np.clip((np.max(temp, axis=1) - self._t0_c) / span, 0.0, None)
        else:
            out["temperature"] = nan
        out["overrun"] = per / lim.max_period_s
        comm = np.empty(nrow)
        for r in range(nrow):
            self._failed_in_a_row = self._failed_in_a_row + 1 if ok[r] == 0 else 0
            comm[r] = self._failed_in_a_row / lim.max_failed_transactions
        out["communication"] = comm
        sc = self.ctx.scenario
        if sc is not None and sc.sensors.any and self.ctx.sensor_heads:
            thr = float(sc.sensors.emg.threshold_mvc)
            lv = max(self._emg_level) if self._emg_level else math.nan
            out["patient-resists"] = np.full(nrow, lv / thr)
            last = max(self._last_sensor_t.values()) if self._last_sensor_t else math.nan
            out["sensor-lost"] = np.clip((t - last) / float(sc.sensors.stale_s), 0.0, None)
        return out


def _elbow(geo: Any, theta: np.ndarray) -> np.ndarray:
    """Elbow angle of each motor angle [rad] (NaN outside the geometry)."""
    from cadel.errors import GeometryError

    finite = np.isfinite(theta)
    if finite.all():
        try:
            return np.asarray(geo.elbow_angle(theta), dtype=float)
        except GeometryError:
            pass
    out = np.full(theta.shape, np.nan)
    for r, th in enumerate(theta):
        if math.isfinite(th):
            try:
                out[r] = float(geo.elbow_angle(float(th)))
            except GeometryError:
                pass
    return out


def _f(v: Any) -> float:
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, int | float):
        return float(v)
    return math.nan


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _deg(v: float) -> float | None:
    return math.degrees(v) if math.isfinite(v) else None
