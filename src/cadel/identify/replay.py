"""Logged inputs replayed through the one plant: the simulation an output-error fit compares.

A session log holds, every period, what the servos applied (Present PWM and Present
Input Voltage) and what they measured (Present Position and Velocity).  Replaying the
applied voltage through :class:`cadel.model.plant.NonlinearPlant` -- the same
``stepper`` the emulator advances its forearm with, at the emulator's 1 ms step -- gives
the motor angle a model predicts; the output-error fit (:mod:`cadel.identify.fit`)
changes the model until the prediction matches the measurement.

The replay is open loop, so it is cut into *segments* (multiple shooting): each starts
from the measured state of its first row and runs ``segment_s`` seconds.  A segment is
long enough for the mechanical dynamics (a time constant of some tens of milliseconds)
and short enough that an open-loop replay of a marginally stable arm does not drift
away on a small model error; all segments are the rows of one batch, so a replay is one
pass of ``segment_s / plant_step`` steps whatever the number of logs.

What is replayed: between the reads ``k`` and ``k+1`` the servo applied the duty it
reports at ``k+1`` (Present PWM is the output of its last control tick) times the
supply it measured, ``u = pwm_duty[k+1] * voltage_v[k+1]`` per motor, in the host's
winding-positive frame (mirrored servos run in reverse mode, so their PWM is in that
frame too) -- from the moment the host's write took effect: the write follows the read
by the packets' wire time and the servo applies a Goal PWM at its next 1 ms control
tick, so the period's first ``command_delay_steps`` plant steps (default 1: one tick)
still hold the previous duty.  The prediction of a coupled device is its one motor angle, compared with the
mean of the motors' measured angles (the cables tie them).

A position-stream log is replayed through the servo's own loop instead: between two
reads the servo runs its position PID every 1 ms tick around its encoder, so Present PWM,
read once a period, is only the last tick's output and not what was applied before it
(an open-loop replay of it would put the servo's loop into the fitted inertia).  Its
segments replay the *goal positions* the host wrote through the firmware's law
(:func:`cadel.model.servo.position_loop`, the function the emulated servos run) around
the candidate plant, tick by tick: the error between the goal in effect (the previous
period's for the first ``goal_delay_steps`` ticks, default GOAL_DELAY_STEPS = 0) and the
predicted Present Position (rounded to whole encoder ticks, as the servo reads it, only
with ``quantize=True``) drives the loop with the
gains the log's header (or its ``servo_p_gain_table`` column) says were written, divided
by the model's ``position_gain_divisors`` (``device.servo``: the e-manual's unless
measured), limited by ``session.pwm_limit``, times the measured supply.  Logs of the two
modes replay together in one batch.

Long module: the segments of both kinds of log, the voltage replay, the replay through
the servo's loop and the integrator's start are one feature -- a batch of segments
replayed together, mixed -- and share the segments' layout.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cadel.errors import ConfigError
from cadel.identify.logdata import IdentLog, position_gains_table
from cadel.model.plant import DeviceModel, NonlinearPlant
from cadel.model.servo import clamp_integral, position_loop
from cadel.units import PWM_FULL_SCALE, RAD_PER_TICK

__all__ = [
    "Segments",
    "ServoLoopInputs",
    "Replay",
    "replay_outputs",
    "make_segments",
    "replay",
    "PLANT_STEP_S",
    "DEFAULT_SEGMENT_S",
    "COMMAND_DELAY_STEPS",
    "GOAL_DELAY_STEPS",
    "initial_state",
]

FloatArray = NDArray[np.float64]

#: The plant step of a replay [s]: the emulator's physics step (its firmware tick).
PLANT_STEP_S = 1e-3
#: Plant steps of a period that still hold the previous period's duty (see the module
#: docstring): one firmware tick.
COMMAND_DELAY_STEPS = 1
#: Servo ticks of a period whose position loop still uses the previous Goal Position:
#: none.  A goal written between two ticks is in effect from the next tick, which is the
#: period's first (measured against cadel's emulator on bam-sin-t2 and bam-up-down logs:
#: 0.026 deg RMS of motor angle with the true device, against 0.070 deg with 1 tick and
#: 0.132 deg with 2).  A real servo's write-to-tick timing is not published.
GOAL_DELAY_STEPS = 0
#: Rows at the start of a position-stream segment whose Present PWM estimates the servo
#: integrator's value (one row's PWM carries the D term of one tick of a quantised
#: position, up to KPD counts: the rows' estimates are averaged).
INTEGRATOR_ROWS = 20
#: Default length of a replayed segment [s].
DEFAULT_SEGMENT_S = 2.0
#: A row belongs to a segment only when its time step is within this fraction of the
#: control period (a late period or a lost read ends the segment).
PERIOD_TOLERANCE = 0.25


@dataclass(frozen=True)
class ServoLoopInputs:
    """What the servo's position loop needs to replay segments of position-stream logs.

    Attributes
    ----------
    active : ndarray of bool, shape (S,)
        The segments replayed through the loop (the others replay their voltage).
    goal_rad : ndarray, shape (L + 1, S, n_motors)
        Goal Position in effect before the first period (index 0) and written in each
        period (index k + 1 for period k), host frame [rad]; 0 where not active.
    gains_table : ndarray, shape (S, 3)
        Position P, I and D gains as written (table values).
    cap_counts : ndarray, shape (S,)
        PWM limit of the loop [PWM counts].
    supply_v : ndarray, shape (L, S, n_motors)
        Present Input Voltage over each period [V].
    pwm_counts : ndarray, shape (N0, S, n_motors)
        Present PWM at the first N0 rows [PWM counts], N0 = min(INTEGRATOR_ROWS, L): the
        integrator's start is estimated from them.
    """

    active: NDArray[np.bool_]
    goal_rad: FloatArray
    gains_table: FloatArray
    cap_counts: FloatArray
    supply_v: FloatArray
    pwm_counts: FloatArray

    def subset(self, keep: NDArray[np.bool_]) -> ServoLoopInputs:
        return ServoLoopInputs(
            self.active[keep],
            self.goal_rad[:, keep],
            self.gains_table[keep],
            self.cap_counts[keep],
            self.supply_v[:, keep],
            self.pwm_counts[:, keep],
        )


@dataclass(frozen=True)
class Segments:
    """Equal-length stretches of logged rows to replay, as one batch.

    Attributes
    ----------
    log_index : ndarray of int, shape (S,)
        The log each segment comes from (index into the logs given).
    start_row : ndarray of int, shape (S,)
        Its first row in that log.
    theta0_rad, omega0_rad_s : ndarray, shape (S,)
        Measured motor angle and speed at the first row (mean over the motors).
    u_prev_v : ndarray, shape (S, n_motors)
        Voltage applied just before the first row (the driver's state) [V].
    u_v : ndarray, shape (L, S, n_motors)
        Voltage applied over each of the L periods [V].
    theta_rad, omega_rad_s : ndarray, shape (L, S)
        Measured motor angle and speed at the end of each period.
    dt_s : float
        Control period [s].
    loop : ServoLoopInputs or None
        The servo loop's inputs when some segments come from position-stream logs.
    """

    log_index: NDArray[np.int64]
    start_row: NDArray[np.int64]
    theta0_rad: FloatArray
    omega0_rad_s: FloatArray
    u_prev_v: FloatArray
    u_v: FloatArray
    theta_rad: FloatArray
    omega_rad_s: FloatArray
    dt_s: float
    loop: ServoLoopInputs | None = None

    @property
    def n_segments(self) -> int:
        return int(self.theta0_rad.shape[0])

    @property
    def length(self) -> int:
        """Periods per segment (L)."""
        return int(self.u_v.shape[0])

    def subset(self, keep: NDArray[np.bool_]) -> Segments:
        """The segments where ``keep`` is True."""
        return Segments(
            self.log_index[keep],
            self.start_row[keep],
            self.theta0_rad[keep],
            self.omega0_rad_s[keep],
            self.u_prev_v[keep],
            self.u_v[:, keep],
            self.theta_rad[:, keep],
            self.omega_rad_s[:, keep],
            self.dt_s,
            None if self.loop is None else self.loop.subset(keep),
        )


def make_segments(
    logs: Sequence[IdentLog],
    segment_s: float = DEFAULT_SEGMENT_S,
    *,
    phases: Sequence[str] | None = None,
) -> Segments:
    """Cut the logs into segments of ``segment_s`` of contiguous usable rows.

    Parameters
    ----------
    logs : sequence of IdentLog
        Logs of one device (:func:`cadel.identify.logdata.load_logs`), all with the same
        control period.
    segment_s : float
        Length of a segment [s], at least 5 control periods.
    phases : sequence of str, optional
        Only rows of these phases (e.g. ``("cycle",)``); default every row.

    Raises
    ------
    ConfigError
        Logs of different control periods, a segment shorter than 5 periods, or no
        segment at all (no stretch of ``segment_s`` of usable rows).
    """
    if not logs:
        raise ConfigError("make_segments needs at least one log")
    dt = logs[0].dt_s
    for lg in logs[1:]:
        if abs(lg.dt_s - dt) > 1e-9 * dt:
            raise ConfigError(
                f"logs {logs[0].name!r} and {lg.name!r} have control periods {dt * 1e3:g} ms "
                f"and {lg.dt_s * 1e3:g} ms: replay logs of one rate together"
            )
    length = int(round(segment_s / dt))
    n0 = min(INTEGRATOR_ROWS, length)
    if not length >= 5:
        raise ConfigError(
            f"segment_s must be at least 5 control periods ({5 * dt:g} s), got {segment_s!r}"
        )
    parts: dict[str, list] = {
        k: []
        for k in (
            "li",
            "k0",
            "th0",
            "w0",
            "up",
            "u",
            "th",
            "w",
            "act",
            "goal",
            "g",
            "cap",
            "v",
            "p0",
        )
    }
    for li, lg in enumerate(logs):
        looped = lg.mode == "position-stream"
        gains = _row_gains(lg) if looped else None
        cap = float(round(float(lg.scenario.session.pwm_limit) * PWM_FULL_SCALE))
        ok = lg.usable.copy()
        if phases is not None:
            ok &= np.isin(lg.phase.astype(str), list(phases))
        if looped:
            # a row without a goal written (a failed write, a stop) holds no command to
            # replay through the servo's loop: it ends the segment
            ok &= np.all(np.isfinite(lg.command), axis=1)
        steady = np.abs(np.diff(lg.t_s) - dt) <= PERIOD_TOLERANCE * dt
        # row r can start a period r -> r+1 when both rows are usable and the step is regular
        link = ok[:-1] & ok[1:] & steady
        u = lg.pwm_duty * lg.voltage_v  # (N, m): applied over the period ending at each row
        theta = lg.theta_rad.mean(axis=1)
        omega = lg.omega_rad_s.mean(axis=1)
        r = 1  # a segment's first row needs the row before it (the voltage it held)
        n = lg.n_rows
        while r + length < n:
            run = link[r : r + length]
            if ok[r - 1] and run.all():
                parts["li"].append(li)
                parts["k0"].append(r)
                parts["th0"].append(theta[r])
                parts["w0"].append(omega[r])
                parts["up"].append(u[r])
                parts["u"].append(u[r + 1 : r + 1 + length])
                parts["th"].append(theta[r + 1 : r + 1 + length])
                parts["w"].append(omega[r + 1 : r + 1 + length])
                parts["act"].append(looped)
                parts["cap"].append(cap)
                parts["v"].append(lg.voltage_v[r + 1 : r + 1 + length])
                if gains is not None:
                    parts["goal"].append(lg.command[r - 1 : r + length])
                    parts["g"].append(gains[r])
                    parts["p0"].append(lg.pwm_duty[r : r + n0] * PWM_FULL_SCALE)
                else:
                    parts["goal"].append(np.zeros((length + 1, lg.n_motors)))
                    parts["g"].append(np.zeros(3))
                    parts["p0"].append(np.zeros((n0, lg.n_motors)))
                r += length
            else:
                bad = np.flatnonzero(~run)
                r += int(bad[-1]) + 1 if bad.size else 1
    if not parts["li"]:
        raise ConfigError(
            f"no stretch of {segment_s:g} s of usable, regularly timed rows in the logs "
            f"({', '.join(lg.name for lg in logs)}): a shorter segment_s, or logs with fewer "
            "failed reads"
        )
    active = np.asarray(parts["act"], dtype=bool)
    loop = None
    if active.any():
        loop = ServoLoopInputs(
            active=active,
            goal_rad=np.stack(parts["goal"], axis=1),
            gains_table=np.asarray(parts["g"], dtype=float),
            cap_counts=np.asarray(parts["cap"], dtype=float),
            supply_v=np.stack(parts["v"], axis=1),
            pwm_counts=np.stack(parts["p0"], axis=1),
        )
    return Segments(
        log_index=np.asarray(parts["li"], dtype=np.int64),
        start_row=np.asarray(parts["k0"], dtype=np.int64),
        theta0_rad=np.asarray(parts["th0"], dtype=float),
        omega0_rad_s=np.asarray(parts["w0"], dtype=float),
        u_prev_v=np.asarray(parts["up"], dtype=float),
        u_v=np.ascontiguousarray(np.stack(parts["u"], axis=1)),
        theta_rad=np.stack(parts["th"], axis=1),
        omega_rad_s=np.stack(parts["w"], axis=1),
        dt_s=dt,
        loop=loop,
    )


def _row_gains(lg: IdentLog) -> FloatArray:
    """Position P, I, D table values in effect at each row of a position-stream log,
    shape (N, 3): the header's ``gains_table``, its P replaced by the row's
    ``servo_p_gain_table`` column where the log has one.

    Raises
    ------
    ConfigError
        A position-stream log whose header holds no position P gain.
    """
    table = position_gains_table(lg)
    if table is None:
        raise ConfigError(
            f"session log {lg.name!r} ran in position-stream mode but its header holds no "
            "servo gains (gains_table.position_p_gain): its servo loop cannot be replayed"
        )
    row = [float(table[k]) for k in ("position_p_gain", "position_i_gain", "position_d_gain")]
    out = np.tile(np.asarray(row, dtype=float), (lg.n_rows, 1))
    col = lg.extra.get("servo_p_gain_table")
    if col is not None:
        col = np.asarray(col, dtype=float)
        out[:, 0] = np.where(np.isfinite(col), col, out[:, 0])
    return out


def initial_state(plant: NonlinearPlant, segs: Segments) -> FloatArray:
    """The plant's state at each segment's first row, shape (S, n_states), C-contiguous.

    The measured motor angle and speed; the driver at its steady output of the voltage
    applied before the row (``k_drv u``), and the armature current, when modelled, at
    its steady value ``(k_drv u - k_e omega) / R_a``.
    """
    model = plant.model
    names = plant.state_names
    x = np.zeros((segs.n_segments, plant.n_states))
    x[:, names.index("theta")] = segs.theta0_rad
    x[:, names.index("omega")] = segs.omega0_rad_s
    m = model.motor
    held = model.driver.gain * segs.u_prev_v  # (S, n_motors)
    for i in range(plant.n_motors):
        if f"u_drv{i + 1}" in names:
            x[:, names.index(f"u_drv{i + 1}")] = held[:, i]
        if f"i_a{i + 1}" in names:
            x[:, names.index(f"i_a{i + 1}")] = (
                held[:, i] - m.back_emf_v_s_per_rad * segs.omega0_rad_s
            ) / m.resistance_ohm
    return np.ascontiguousarray(x)


@dataclass(frozen=True)
class Replay:
    """What :func:`replay_outputs` predicts, per period.

    Attributes
    ----------
    theta_rad, omega_rad_s : ndarray, shape (L, S)
        Motor angle and speed at the end of each period (NaN from where a segment left
        the cable geometry's range).
    pwm_duty : ndarray, shape (L, S, n_motors)
        The servo loop's last tick of each period, as Present PWM reads it, a signed
        duty; NaN for segments that replay their voltage.
    n_loop_segments : int
        Segments replayed through the servo's loop.
    """

    theta_rad: FloatArray
    omega_rad_s: FloatArray
    pwm_duty: FloatArray
    n_loop_segments: int


def replay(
    model: DeviceModel,
    segs: Segments,
    *,
    plant_step_s: float = PLANT_STEP_S,
    command_delay_steps: int = COMMAND_DELAY_STEPS,
) -> tuple[FloatArray, FloatArray]:
    """Replay every segment through ``model``'s nonlinear plant (:func:`replay_outputs`).

    Returns
    -------
    theta_rad, omega_rad_s : ndarray, shape (L, S)
        Predicted motor angle and speed at the end of each period.  A segment whose
        prediction leaves the cable geometry's range (a model far off) reads NaN from
        there on.
    """
    r = replay_outputs(
        model, segs, plant_step_s=plant_step_s, command_delay_steps=command_delay_steps
    )
    return r.theta_rad, r.omega_rad_s


def replay_outputs(
    model: DeviceModel,
    segs: Segments,
    *,
    plant_step_s: float = PLANT_STEP_S,
    command_delay_steps: int = COMMAND_DELAY_STEPS,
    goal_delay_steps: int = GOAL_DELAY_STEPS,
    quantize: bool = False,
) -> Replay:
    """Replay every segment: its applied voltage, or (position-stream logs) its goals
    through the servo's loop (the module docstring), through ``model``'s plant.

    Parameters
    ----------
    model : DeviceModel
        The candidate device (coupled, as many motors as the logs); its
        ``position_gain_divisors`` turn the logged table gains into the loop's.
    segs : Segments
    plant_step_s : float
        Plant step [s], the servo's tick; the control period must be a whole number of
        them.
    command_delay_steps : int
        Plant steps at the start of each period that still hold the previous duty
        (0 .. steps per period).
    goal_delay_steps : int
        Servo ticks at the start of each period whose loop still uses the previous goal
        (0 .. steps per period - 1).
    quantize : bool
        Round the goal and the predicted Present Position to whole encoder ticks before
        the servo's loop reads them, as a servo does.  Off by default: against cadel's
        emulator (whose servos do round) it changes the RMS error of the replayed motor
        angle by 0.0002 deg (0.0260 against 0.0262 on bam-* logs), and it makes the
        replay piecewise constant in the parameters, so the finite-difference Jacobian
        of a fit reads noise.

    Returns
    -------
    Replay
    """
    sub = int(round(segs.dt_s / plant_step_s))
    if sub < 1 or abs(sub * plant_step_s - segs.dt_s) > 1e-9 * segs.dt_s:
        raise ConfigError(
            f"the control period {segs.dt_s:g} s must be a whole number of plant steps "
            f"{plant_step_s:g} s"
        )
    for label, value, top in (
        ("command_delay_steps", command_delay_steps, sub),
        # the last tick of a period uses the period's own goal (the integrator's start)
        ("goal_delay_steps", goal_delay_steps, sub - 1),
    ):
        if not 0 <= int(value) <= top:
            raise ConfigError(
                f"{label} must be within 0..{top} (plant steps per period), got {value!r}"
            )
    delay = int(command_delay_steps)
    gdelay = int(goal_delay_steps)
    n_mot = segs.u_v.shape[2]
    if model.n_motors != n_mot:
        raise ConfigError(
            f"the model has {model.n_motors} motors and the logs {n_mot} (device.n_motors)"
        )
    plant = NonlinearPlant(model)
    names = plant.state_names
    S = segs.n_segments
    x = initial_state(plant, segs)
    step = plant.stepper(segs.dt_s / sub)
    L = segs.length
    th = np.empty((L, S))
    w = np.empty((L, S))
    pwm_out = np.full((L, S, n_mot), np.nan)
    it, iw = names.index("theta"), names.index("omega")
    a_lo, a_hi = model.geometry.monotone_range_rad  # open interval: just inside it
    bounds = model.geometry.motor_angle(np.array([a_lo + 1e-6, a_hi - 1e-6]))
    lo, hi = float(np.min(bounds)), float(np.max(bounds))
    alive = np.ones(S, dtype=bool)
    loop = segs.loop
    idx = np.flatnonzero(loop.active) if loop is not None else np.zeros(0, dtype=np.int64)
    if idx.size:
        assert loop is not None
        dp, di, dd = model.position_gain_divisors
        g = loop.gains_table[idx]
        kpp = (g[:, 0] / dp)[:, None]
        kpi = (g[:, 1] / di)[:, None]
        kpd = (g[:, 2] / dd)[:, None]
        cap = loop.cap_counts[idx][:, None]
        goal = loop.goal_rad[:, idx] / RAD_PER_TICK  # (L + 1, s, m) ticks
        if quantize:
            goal = np.round(goal)  # Goal Position is a whole number of ticks
        supply = loop.supply_v[:, idx]
        th0 = segs.theta0_rad[idx][:, None] / RAD_PER_TICK
        pos0 = np.round(th0) if quantize else th0
        e = goal[0] - pos0
        # the tick before the first row: the error of a shaft moving at the measured speed
        e_prev = e + segs.omega0_rad_s[idx][:, None] * plant_step_s / RAD_PER_TICK
        # the integrator where the first rows' Present PWM says it was (P only: 0)
        integ = np.zeros_like(e)
        if (kpi > 0).any():
            integ = _integrator_start(segs, idx, goal, kpp, kpi, kpd, cap, plant_step_s, gdelay)
    with np.errstate(all="ignore"):
        u_old = np.ascontiguousarray(segs.u_prev_v)
        for k in range(L):
            u = segs.u_v[k]
            if idx.size:
                ucur = u.copy()
                volts = supply[k]
                for j in range(sub):
                    target = goal[k] if j < gdelay else goal[k + 1]
                    pos = x[idx, it][:, None] / RAD_PER_TICK
                    if quantize:
                        pos = np.round(pos)
                    e = target - pos
                    pwm, integ = position_loop(e, e_prev, integ, kpp, kpi, kpd, cap)
                    e_prev = e
                    uj = (u_old if j < delay else u).copy()
                    uj[idx] = pwm / PWM_FULL_SCALE * volts
                    x = step(x, np.ascontiguousarray(uj))
                    ucur[idx] = uj[idx]
                pwm_out[k, idx] = pwm / PWM_FULL_SCALE
                u_old = ucur
            else:
                for j in range(sub):
                    x = step(x, u_old if j < delay else u)
                u_old = u
            # a prediction outside the geometry (cable wound off its range) is lost
            alive &= np.isfinite(x[:, it]) & (x[:, it] >= lo) & (x[:, it] <= hi)
            if not alive.all():
                x[~alive, it] = np.clip(np.nan_to_num(x[~alive, it]), lo, hi)
                x[~alive, iw] = 0.0
            th[k] = np.where(alive, x[:, it], np.nan)
            w[k] = np.where(alive, x[:, iw], np.nan)
    return Replay(th, w, pwm_out, int(idx.size))


def _integrator_start(
    segs: Segments,
    idx: NDArray[np.int64],
    goal: FloatArray,
    kpp: FloatArray,
    kpi: FloatArray,
    kpd: FloatArray,
    cap: FloatArray,
    tick_s: float,
    gdelay: int,
) -> FloatArray:
    """The servo integrator before each looped segment's first tick [tick], shape (s, m).

    Each of the first N0 rows gives one estimate: its Present PWM is the output of the
    tick before the read, ``KPP e + KPI I + KPD de`` with ``e`` the goal in effect minus
    the position that tick read (the measured one less one tick of the measured speed)
    and ``de`` one tick of that speed; the sum of the errors of the ticks in between
    (the positions interpolated between the reads) carries it back to the first row.
    Rows whose PWM is at the limit say nothing about ``I`` and are left out; the mean of
    the others is clamped as the firmware clamps it (0 where there is no I term).
    """
    loop = segs.loop
    assert loop is not None
    sub = int(round(segs.dt_s / tick_s))
    pw = loop.pwm_counts[:, idx]  # (N0, s, m)
    n0 = pw.shape[0]
    th = np.concatenate([segs.theta0_rad[None, idx], segs.theta_rad[: n0 - 1, idx]]) / RAD_PER_TICK
    om = np.concatenate([segs.omega0_rad_s[None, idx], segs.omega_rad_s[: n0 - 1, idx]])
    step_ticks = om * tick_s / RAD_PER_TICK  # (N0, s) one tick of motion [tick]
    e_last = goal[:n0] - (th - step_ticks)[..., None]
    de_last = -step_ticks[..., None]
    safe_ki = np.where(kpi > 0, kpi, 1.0)
    each = (pw - kpp * e_last - kpd * de_last) / safe_ki  # (N0, s, m)
    if n0 > 1:
        # the ticks of period i read positions from th[i] towards th[i + 1]
        mean_pos = th[:-1] + (sub - 1) / (2 * sub) * (th[1:] - th[:-1])
        sums = gdelay * (goal[: n0 - 1] - mean_pos[..., None]) + (sub - gdelay) * (
            goal[1:n0] - mean_pos[..., None]
        )
        each = each - np.concatenate([np.zeros_like(each[:1]), np.cumsum(sums, axis=0)])
    free = np.abs(pw) < cap[None] - 0.5  # unsaturated rows
    n_free = free.sum(axis=0)
    mean = np.where(free, each, 0.0).sum(axis=0) / np.maximum(n_free, 1)
    start = np.where(n_free > 0, mean, each[0])
    return clamp_integral(start, kpi, cap)
