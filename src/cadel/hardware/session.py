"""A therapy session on the motors: ``cadel run``.

:func:`prepare_session` validates everything before any motor moves: the scenario, the
planned motion (:func:`cadel.trajectory.plan_trajectory` refuses an unsafe one), the
controller design at the session's rate, the mode's requirements.  :func:`run_session`
then drives a :class:`~cadel.hardware.device.Device` through the phases

``settle`` (the pose established by the calibration, checked, held for
``session.settle_s`` and checked again: held, plausible holding effort) -> ``home`` (a
slow quintic move to the motion's start if needed) -> ``cycle`` (the planned motion,
``session.cycles`` times) -> ``return`` (back to the start pose if the motion ends
elsewhere) -> a verified stop (zero command, torque off or hold, read back),

with one read and at most one write per control period, every period logged
(:mod:`cadel.hardware.log`) and checked by :class:`~cadel.hardware.safety.SafetyMonitor`.
A violation, Ctrl-C, SIGTERM/SIGHUP (with ``handle_signals``) or a stop request ends the
motion with a controlled stop (the reference frozen at the measured pose for
``session.stop_duration_s``; skipped when the bus or the servo cannot obey) followed by
the verified stop; a servo that does not confirm it is named in the result, the log
(``stop-not-confirmed``, then ``after-stop`` rows) and by the CLI.

Before the first byte that enables torque: the scenario, the motion and the design are
validated (:func:`prepare_session`), the log file is checked and opened, and the pose
is established from the calibration (:mod:`cadel.hardware.calibration`; a missing or
stale one refuses the session with the command that makes it).

The modes (``session.mode``):

* ``pwm`` -- the designed :class:`~cadel.control.base.LinearController` (the object
  ``cadel simulate`` runs, one batch row per motor) computes the voltage from the
  measured angle and speed every period; it is written as Goal PWM (Operating Mode 16).
* ``position-stream`` -- the planned motor angle is written as Goal Position
  (Extended Position mode) every period; the servo's own PID closes the loop with the
  gains of the session's PID design converted by
  :func:`cadel.hardware.xl430.position_gains_from_pid`.
* ``profile`` -- the thesis experiment (ch. 4.3): at the start of every moving piece of
  the motion one Goal Position (its end) is sent with a time-based profile: Profile
  Velocity = the piece's duration ``T`` and Profile Acceleration ``t1 = 7/15 T``, which
  gives the trapezoid the quintic's peak speed (15/8 of the mean speed, so
  ``T - t1 = 8/15 T``).

With no port (``session.port = ""`` and no ``--port``) the session starts
:class:`~cadel.hardware.emulator.Emulator` in this process (coupled through the
scenario's forearm, wire timing) and talks to it through the same bus code; that
emulated arm starts at the zero pose, so it is calibrated at its start.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import math
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cadel.config import Scenario
from cadel.errors import BusError, ConfigError, PortLostError
from cadel.hardware.calibration import (
    Calibration,
    CalibrationError,
    calibrate_bus,
    check_calibration,
    geometry_fingerprint,
    recalibrate_hint,
)
from cadel.hardware.device import Command, Device, DeviceInfo, DeviceSetup, DeviceState, StopReport
from cadel.hardware.log import LogWriter, check_log_path, log_columns
from cadel.hardware.loopstats import PeriodStats
from cadel.hardware.safety import SafetyLimits, SafetyMonitor, Violation
from cadel.hardware.xl430 import PositionGainConversion, position_gains_from_pid
from cadel.model.plant import DeviceModel
from cadel.trajectory.plan import MotorReference, Trajectory, plan_trajectory
from cadel.trajectory.polynomial import Piece, quintic_coeffs

FloatArray = NDArray[np.float64]

#: Fraction of a profile piece spent accelerating: the trapezoid then peaks at the
#: quintic's 15/8 x mean speed (T - t1 = 8/15 T).
PROFILE_ACCEL_FRACTION = 7.0 / 15.0
#: A start-pose error below this is "checked" and not homed [rad of elbow angle].
HOME_TOLERANCE_RAD = math.radians(0.5)
#: Shortest homing / return move [s].
MIN_MOVE_S = 1.0
#: Monitors after which no controlled stop is tried (the bus or the servo cannot obey).
NO_CONTROLLED_STOP = ("communication", "hardware-error", "watchdog")


@dataclass(frozen=True)
class SessionPlan:
    """Everything a session needs, validated before any motor moves.

    Attributes
    ----------
    scenario : Scenario
        The scenario as given.
    model : DeviceModel
        Its device model (the controllers' nominal model).
    trajectory : Trajectory
        The motion of all cycles (``trajectory.repetitions * session.cycles``).
    cycle_duration_s : float
        Duration of one cycle [s].
    dt_s : float
        Control period ``1 / session.rate_hz`` [s].
    controller_name : str
        The session's controller (``session.controller`` or the first one).
    designed : DesignedController or None
        Its design at the session's rate (None in profile mode).
    gains : PositionGainConversion or None
        The servo PID gains (position-stream mode).
    setup : DeviceSetup
        How the device is configured.
    limits : SafetyLimits
    """

    scenario: Scenario
    model: DeviceModel
    trajectory: Trajectory
    cycle_duration_s: float
    dt_s: float
    controller_name: str
    designed: Any
    gains: PositionGainConversion | None
    setup: DeviceSetup
    limits: SafetyLimits

    @property
    def mode(self) -> str:
        return self.scenario.session.mode

    @property
    def cycles(self) -> int:
        return self.scenario.session.cycles


def session_scenario(
    scenario: Scenario, cycles: int | None = None, port: str | None = None, baud: int | None = None
) -> Scenario:
    """The scenario with command-line session settings applied (and validated)."""
    ov = []
    if cycles is not None:
        ov.append(f"session.cycles={int(cycles)}")
    if port is not None:
        ov.append(f"session.port={_toml_str(port)}")
    if baud is not None:
        ov.append(f"session.baud={int(baud)}")
    return scenario.with_overrides(ov) if ov else scenario


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def prepare_session(scenario: Scenario) -> SessionPlan:
    """Validate and plan a session; raises before anything is opened or moved.

    Raises
    ------
    ConfigError, TrajectoryError, DesignError
        For an invalid scenario, an unsafe motion, a controller that cannot be designed
        or a mode the controller does not support.
    """
    from cadel.sim.study import design_all

    ses = scenario.session
    model = DeviceModel.from_scenario(scenario)
    if ses.zero_ticks:
        raise ConfigError(
            f"session.zero_ticks = {list(ses.zero_ticks)} cannot establish the elbow angle: the "
            "servos forget their turn count at power-off and re-base it at every torque change; "
            "remove it and run 'cadel calibrate' with the forearm at a known pose"
        )
    if not scenario.controllers and ses.mode != "profile":
        raise ConfigError(
            f"session.mode {ses.mode!r} needs a controller; the scenario lists no [[controllers]]"
        )
    reps = scenario.trajectory.repetitions * ses.cycles
    sc_all = (
        scenario.with_overrides([f"trajectory.repetitions={reps}"]) if ses.cycles > 1 else scenario
    )
    traj = plan_trajectory(sc_all, model)
    dt = 1.0 / ses.rate_hz
    name = ses.controller or (
        str(scenario.controllers[0].get("name")) if scenario.controllers else ""
    )
    designed, gains = None, None
    if name:
        sc_rate = scenario.with_overrides([f"simulation.controller_rate_hz={ses.rate_hz!r}"])
        designed = design_all(sc_rate, model, [name])[0]
        _warm_up(designed.controller, len(ses.ids))
    if ses.mode == "position-stream":
        pid = designed.pid_gains if designed is not None else None
        if pid is None:
            raise ConfigError(
                f"session.mode 'position-stream' needs a PID design for the servos' PID; "
                f"controller {name!r} is method {designed.method if designed else None!r}"
            )
        gains = position_gains_from_pid(pid.kp, pid.ki, pid.kd, model.supply_voltage_v)
    lo, hi = model.range_of_motion_rad
    margin = math.radians(ses.safety.range_margin_deg + 5.0)
    th = model.geometry.motor_angle(np.array([lo - margin, hi + margin]))
    setup = DeviceSetup(
        mode=ses.mode,
        ids=tuple(ses.ids),
        mount_signs=tuple(model.mount_signs),
        supply_voltage_v=model.supply_voltage_v,
        pwm_limit=ses.pwm_limit,
        watchdog_s=ses.watchdog_s,
        position_limits_rad=(float(np.min(th)), float(np.max(th))),
        position_gains=dict(gains.table) if gains else None,
    )
    limits = SafetyLimits.from_scenario(scenario, model, dt)
    return SessionPlan(
        scenario,
        model,
        traj,
        traj.duration_s / ses.cycles,
        dt,
        name,
        designed,
        gains,
        setup,
        limits,
    )


def _warm_up(ctrl, n: int) -> None:  # noqa: ANN001 - LinearController
    """Compile (or load) the controller kernel now: a first-use compile inside the loop
    would stall a period by far more than the bus watchdog allows."""
    from cadel.control.base import Measurement, Reference

    ctrl.reset(n)
    ctrl.step(Measurement(np.zeros(n), np.zeros(n)), Reference.constant(np.zeros(n)))
    ctrl.reset(n)


# ------------------------------------------------------------------- progress/results
@dataclass(frozen=True)
class SessionProgress:
    """A live snapshot for the terminal (sent about 4 times a second)."""

    phase: str
    cycle: int
    cycles: int
    t_s: float
    duration_s: float
    tracking_error_deg: float
    voltage_v: float
    loop_rate_hz: float


@dataclass(frozen=True)
class SessionResult:
    """How a session ended.

    Attributes
    ----------
    log_path : Path
    reason : str
        ``"completed"`` or the stop reason.
    violation : Violation or None
        The safety monitor that stopped it.
    interrupted : bool
        Stopped by Ctrl-C or a stop request.
    periods : int
        Control periods run.
    stop : StopReport
    info : DeviceInfo
    summary : dict
        Loop statistics and the largest errors (also the log's ``end`` event).
    signal : str or None
        The signal (SIGTERM, SIGHUP, SIGINT) that stopped it, if any.
    calibration : Calibration or None
        The calibration in the servos' frame at the end (a bus): a calibration given to
        :func:`run_session` is stale afterwards (the torque changes re-based the frame).
    """

    log_path: Path
    reason: str
    violation: Violation | None
    interrupted: bool
    periods: int
    stop: StopReport
    info: DeviceInfo
    summary: dict[str, Any] = field(default_factory=dict)
    signal: str | None = None
    calibration: Calibration | None = None

    @property
    def completed(self) -> bool:
        return self.reason == "completed"


# ------------------------------------------------------------------------- phases
#: Grid of the precomputed reference [s]; the loop takes the sample nearest to its
#: measured time, so the motion keeps wall-clock time even when periods stretch.
REFERENCE_GRID_S = 0.001


@dataclass
class _Phase:
    name: str
    trajectory: Trajectory
    ref: MotorReference
    duration_s: float
    profile_starts: list[tuple[float, float, float, float]]  # (t_start, theta_end, t1, T)

    def index(self, t_s: float) -> int:
        return min(max(int(round(t_s / REFERENCE_GRID_S)), 0), len(self.ref.t_s) - 1)


def _phase(name: str, traj: Trajectory, model: DeviceModel) -> _Phase:
    n = int(math.ceil(traj.duration_s / REFERENCE_GRID_S)) + 1
    ref = traj.motor_reference(model, np.arange(n) * REFERENCE_GRID_S)
    starts: list[tuple[float, float, float, float]] = []
    for p in traj.pieces:
        c = p.coeffs
        if all(abs(v) < 1e-15 for v in c[1:]):
            continue  # a pause: nothing to send
        a_end = float(np.polynomial.polynomial.polyval(p.duration_s, c))
        starts.append(
            (
                p.t_start_s,
                float(model.geometry.motor_angle(a_end)),
                PROFILE_ACCEL_FRACTION * p.duration_s,
                p.duration_s,
            )
        )
    return _Phase(name, traj, ref, traj.duration_s, starts)


def _move(alpha0: float, alpha1: float, speed_rad_s: float) -> Trajectory:
    """A rest-to-rest quintic of the elbow at a peak speed (15/8 of the mean)."""
    dur = max(MIN_MOVE_S, 1.875 * abs(alpha1 - alpha0) / speed_rad_s)
    return Trajectory((Piece(0.0, dur, quintic_coeffs(alpha0, alpha1, dur), "move"),))


# ---------------------------------------------------------------------- emulator
@contextlib.contextmanager
def emulated_port(plan: SessionPlan) -> Iterator[tuple[str, Any]]:
    """Start an in-process emulator of the scenario's device; yield ``(port, emulator)``.

    The emulator's thread shares the GIL with the SDK's busy-waiting receive loop, so
    for its lifetime the interpreter switches threads every 0.5 ms and the SDK's packet
    timeout allows for a late thread switch (``LATENCY_TIMER`` 16 -> 50 ms); both are
    restored afterwards.  (A real bus needs neither.)
    """
    from dynamixel_sdk import port_handler

    from cadel.hardware.emulator import Emulator

    ses = plan.scenario.session
    emu = Emulator(
        ids=list(ses.ids), model=plan.model, baud=ses.baud, wire_timing=True, coupled=True
    )
    old_switch, old_latency = sys.getswitchinterval(), port_handler.LATENCY_TIMER
    sys.setswitchinterval(0.0005)
    port_handler.LATENCY_TIMER = max(old_latency, 50)
    emu.start()
    try:
        yield emu.port, emu
    finally:
        emu.stop()
        sys.setswitchinterval(old_switch)
        port_handler.LATENCY_TIMER = old_latency


# ------------------------------------------------------------------------- the loop
class _Loop:
    """The control loop of one session (one instance per run)."""

    def __init__(
        self,
        plan: SessionPlan,
        device: Device,
        log: LogWriter,
        progress: Callable[[SessionProgress], None] | None,
        stop_request: threading.Event | None,
    ) -> None:
        self.plan = plan
        self.dev = device
        self.log = log
        self.progress = progress
        self.stop_request = stop_request
        self.n = plan.setup.n_motors
        self.monitor = SafetyMonitor(plan.limits, plan.model.geometry, plan.setup.ids)
        self.ctrl = (
            plan.designed.controller if (plan.designed is not None and plan.mode == "pwm") else None
        )
        if self.ctrl is not None:
            self.ctrl.reset(self.n)
        self.k = 0
        self.t0 = time.monotonic()
        self.next_t = self.t0
        self.prev_read: float | None = None
        self.prev_ok = True
        self.stats = PeriodStats()
        self.max_err = 0.0
        self.last_state: DeviceState | None = None
        self.last_progress = 0.0
        self.elapsed_ref = 0.0

    # -- timing
    def _wait(self) -> float:
        dt = self.plan.dt_s
        now = time.monotonic()
        if self.next_t > now:
            time.sleep(self.next_t - now)
        elif now - self.next_t > dt:
            self.next_t = now  # late by more than a period: re-base, do not burst
        t = time.monotonic()
        period = dt if self.prev_read is None else t - self.prev_read
        self.prev_read = t
        self.next_t += dt
        return period

    def _read(self) -> tuple[DeviceState | None, str, bool]:
        """``(state, problem, port_lost)``: a failed transaction gives ``(None, why, lost)``."""
        try:
            return self.dev.read(), "", False
        except BusError as err:
            return None, str(err), isinstance(err, PortLostError)

    def _send(self, cmd: Command | None) -> tuple[str, bool]:
        """Write a command (recording its duty for the torque monitor).

        Returns ``(problem, port_lost)``; ``("", False)`` when it went out.
        """
        if cmd is None:
            if self.plan.mode == "pwm":
                self.monitor.commanded_duty(None)
            return "", False
        try:
            self.dev.write(cmd)
        except BusError as err:
            self.monitor.commanded_duty(None)
            return str(err), isinstance(err, PortLostError)
        if cmd.kind == "pwm":  # the duty the device wrote, after its own PWM Limit clamp
            self.monitor.commanded_duty(getattr(self.dev, "last_duty", None))
        return "", False

    def _command(self, phase: _Phase, j: int, t_s: float, state: DeviceState) -> Command | None:
        r = phase.ref
        mode = self.plan.mode
        if mode == "pwm":
            from cadel.control.base import Measurement, Reference

            full = lambda v: np.full(self.n, float(v))  # noqa: E731
            ref = Reference(
                full(r.theta[j]),
                full(r.dtheta[j]),
                full(r.ddtheta[j]),
                full(r.dddtheta[j]),
                full(r.load_torque[j]),
            )
            u = self.ctrl.step(Measurement(state.position_rad, state.velocity_rad_s), ref)  # type: ignore[union-attr]
            return Command("pwm", np.asarray(u, dtype=float))
        if mode == "position-stream":
            return Command("position", np.full(self.n, float(r.theta[j])))
        if not phase.profile_starts or t_s + 1e-9 < phase.profile_starts[0][0]:
            return None
        _, th_end, t1, total = phase.profile_starts.pop(0)
        return Command("profile", np.full(self.n, th_end), accel_time_s=t1, total_time_s=total)

    def _hold_command(
        self, theta_hold: FloatArray, state: DeviceState, first: bool
    ) -> Command | None:
        if self.plan.mode == "pwm":
            from cadel.control.base import Measurement, Reference

            alpha = float(self.plan.model.geometry.elbow_angle(float(np.mean(theta_hold))))
            load = float(self.plan.model.motor_load_torque(alpha))
            u = self.ctrl.step(
                Measurement(state.position_rad, state.velocity_rad_s),  # type: ignore[union-attr]
                Reference.constant(theta_hold, load),
            )
            return Command("pwm", np.asarray(u, dtype=float))
        if not first:
            return None
        if self.plan.mode == "profile":
            return Command("profile", theta_hold.copy(), 0.0, 0.0)  # Profile Velocity 0: no profile
        return Command("position", theta_hold.copy())

    # -- logging
    def _row(
        self,
        phase: str,
        cycle: int,
        t_ref: float,
        period: float,
        state: DeviceState | None,
        cmd: Command | None,
        theta_ref: float,
        dtheta_ref: float,
        alpha_ref: float,
        load_ref: float,
    ) -> None:
        nan = math.nan
        vals: list[Any] = [
            self.k,
            t_ref,
            time.monotonic() - self.t0,
            period,
            phase,
            cycle,
            int(state is not None),
        ]
        alpha = self.monitor.elbow_angle(state) if state is not None else nan
        for m in range(self.n):
            if state is None:
                vals += [None, nan, nan, nan, nan, nan, nan, None]
            else:
                vals += [
                    int(state.realtime_tick_ms[m]),
                    state.position_rad[m],
                    state.velocity_rad_s[m],
                    state.pwm_duty[m],
                    state.load[m],
                    state.input_voltage_v[m],
                    state.temperature_c[m],
                    int(state.hardware_error[m]),
                ]
            vals.append(float(cmd.value[m]) if cmd is not None else nan)
        vals += [theta_ref, dtheta_ref, alpha_ref, alpha, load_ref]
        self.log.row(vals)
        self.k += 1

    def _report(
        self, phase: str, cycle: int, t_s: float, err_deg: float, state: DeviceState | None
    ) -> None:
        if self.progress is None:
            return
        now = time.monotonic()
        if now - self.last_progress < 0.25:
            return
        self.last_progress = now
        volts = float(np.mean(state.input_voltage_v)) if state is not None else math.nan
        try:
            self.progress(
                SessionProgress(
                    phase,
                    cycle,
                    self.plan.cycles,
                    t_s,
                    self.plan.trajectory.duration_s,
                    err_deg,
                    volts,
                    self.stats.recent_rate_hz,
                )
            )
        except Exception as err:  # noqa: BLE001 - a display (a closed pipe) never stops control
            self.progress = None
            self.log.event("progress-display-failed", error=f"{type(err).__name__}: {err}")

    # -- phases
    def run_phase(
        self,
        phase: _Phase,
        observe: Callable[[float, DeviceState], None] | None = None,
    ) -> tuple[Violation | None, bool, DeviceState | None]:
        """Run one phase (its reference in wall-clock time); return (violation, interrupted, state).

        ``observe(t_ref, state)`` sees every good reading (the settle phase's checks).
        """
        cyc_dur = self.plan.cycle_duration_s
        r = phase.ref
        t_phase0: float | None = None
        self.monitor.driving = True
        while True:
            if self.stop_request is not None and self.stop_request.is_set():
                return None, True, self.last_state
            period = self._wait()
            now = time.monotonic()
            t_phase0 = now if t_phase0 is None else t_phase0
            t_ref = now - t_phase0
            if t_ref > phase.duration_s + 0.5 * self.plan.dt_s:
                break
            j = phase.index(t_ref)
            state, problem, lost = self._read()
            cycle = min(int(t_ref // cyc_dur) + 1, self.plan.cycles) if phase.name == "cycle" else 0
            refs = (
                float(r.theta[j]),
                float(r.dtheta[j]),
                float(r.elbow.alpha[j]),
                float(r.load_torque[j]),
            )
            if state is None:
                v = self.monitor.transaction_failed(problem, port_lost=lost)
                self._row(phase.name, cycle, t_ref, period, None, None, *refs)
                if v is not None:
                    return v, False, self.last_state
                continue
            self.stats.add(period)
            v = self.monitor.check(state, refs[0], refs[2], period)
            self.last_state = state
            alpha = self.monitor.elbow_angle(state)
            err_deg = math.degrees(abs(refs[2] - alpha))
            if math.isfinite(err_deg):
                self.max_err = max(self.max_err, err_deg)  # the tripping sample included
            if v is not None:
                self._row(phase.name, cycle, t_ref, period, state, None, *refs)
                return v, False, state
            if observe is not None:
                observe(t_ref, state)
            cmd = self._command(phase, j, t_ref, state)
            problem, lost = self._send(cmd)
            if problem:
                v = self.monitor.transaction_failed(problem, port_lost=lost)
                self._row(phase.name, cycle, t_ref, period, state, None, *refs)
                if v is not None:
                    return v, False, state
                continue
            self._row(phase.name, cycle, t_ref, period, state, cmd, *refs)
            t_progress = self.elapsed_ref + (t_ref if phase.name != "settle" else 0.0)
            self._report(phase.name, cycle, t_progress, err_deg, state)
        if phase.name != "settle":  # progress time counts the motion, not the start checks
            self.elapsed_ref += phase.duration_s
        return None, False, self.last_state

    def controlled_stop(self, state: DeviceState | None) -> None:
        """Hold the measured pose for ``session.stop_duration_s`` (logged as phase ``stop``)."""
        self.monitor.commanded_duty(None)
        if state is None:
            return
        theta_hold = state.position_rad.copy()
        alpha = self.monitor.elbow_angle(state)
        n = int(round(self.plan.scenario.session.stop_duration_s / self.plan.dt_s))
        first = True
        fails = 0
        for j in range(n):
            period = self._wait()
            st, _, lost = self._read()
            cmd = None
            if st is None:
                fails += 1
                if lost or fails >= self.plan.limits.max_failed_transactions:
                    return
            else:
                fails = 0
                cmd = self._hold_command(theta_hold, st, first)
                if cmd is not None:
                    try:
                        self.dev.write(cmd)
                        first = False
                    except BusError:
                        cmd = None
            self._row("stop", 0, j * self.plan.dt_s, period, st, cmd,
                      float(np.mean(theta_hold)), 0.0, alpha, math.nan)

    def watch_after_stop(self, duration_s: float) -> None:
        """Log the servos for ``duration_s`` after a stop that was not confirmed (phase ``after-stop``)."""
        n = max(1, int(round(duration_s / self.plan.dt_s)))
        for j in range(n):
            period = self._wait()
            st, _, lost = self._read()
            self._row("after-stop", 0, j * self.plan.dt_s, period, st, None,
                      math.nan, math.nan, math.nan, math.nan)
            if lost:
                return


def default_log_path(plan: SessionPlan) -> Path:
    """``<session.log_dir>/session-<UTC time>-<mode>.jsonl``."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
    return Path(plan.scenario.session.log_dir) / f"session-{stamp}-{plan.mode}.jsonl"


#: Signals that end a session with the controlled stop (with ``handle_signals``; SIGINT
#: too, so that a Ctrl-C cannot interrupt the stop itself).
STOP_SIGNALS: tuple[str, ...] = ("SIGTERM", "SIGHUP", "SIGINT")
#: How long the session logs the servos after a stop that was not confirmed [s].
AFTER_STOP_WATCH_S = 0.3


@contextlib.contextmanager
def stop_on_signals(event: threading.Event, received: list[str]) -> Iterator[None]:
    """Turn SIGTERM, SIGHUP and SIGINT into a stop request while the block runs.

    Only in the main thread (elsewhere Python cannot install handlers: a no-op).  The
    previous handlers are restored afterwards.  ``received`` collects the signal names.
    """
    import signal

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old: dict[int, Any] = {}

    def handler(signum: int, frame: Any) -> None:  # noqa: ARG001
        received.append(signal.Signals(signum).name)
        event.set()

    for name in STOP_SIGNALS:
        sig = getattr(signal, name, None)
        if sig is not None:
            old[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def max_passive_speed_rad_s(model: DeviceModel) -> float:
    """Fastest motor speed the arm reaches by itself with the torque off [rad/s].

    Gravity's largest load on a motor over the range of motion against the motor's
    viscous friction alone (open-circuit armature: no back-emf braking), with a factor
    1.25 and 0.1 rad/s of margin (about 1.3 rad/s for the default device; the emulated
    servo, braked at 0 V, sags at about 0.3 rad/s).  A stopped servo moving faster is
    still being driven.
    """
    lo, hi = model.range_of_motion_rad
    a = np.linspace(lo, hi, 121)
    tau = float(np.max(np.abs(model.motor_load_torque(a))))
    fm = max(model.motor.friction_nm_s_per_rad, 1e-6)
    return 1.25 * tau / fm + 0.1


def run_session(
    scenario: Scenario | SessionPlan,
    *,
    device: Device | None = None,
    log_path: str | Path | None = None,
    progress: Callable[[SessionProgress], None] | None = None,
    stop_request: threading.Event | None = None,
    on_start: Callable[[SessionPlan, DeviceInfo], None] | None = None,
    calibration: Calibration | None = None,
    handle_signals: bool = False,
) -> SessionResult:
    """Run a session (see the module docstring).

    Parameters
    ----------
    scenario : Scenario or SessionPlan
        The scenario (validated and planned here first) or an already prepared plan.
    device : Device, optional
        The motors; default: the bus on ``session.port``, or an in-process emulator when
        the port is ``""``.
    log_path : path, optional
        The log file; default :func:`default_log_path`.  Checked before anything opens.
    progress : callable, optional
        Receives a :class:`SessionProgress` about 4 times a second.
    stop_request : threading.Event, optional
        Set it to stop the session in a controlled way (as Ctrl-C does).
    on_start : callable, optional
        Called with the plan and the device info once the device is open.
    calibration : Calibration, optional
        For a bus: the calibration to use instead of ``session.calibration_file``
        (it is then not written back).
    handle_signals : bool
        Turn SIGTERM and SIGHUP into a controlled stop while the session runs (the CLI
        sets it; main thread only).

    Returns
    -------
    SessionResult

    Raises
    ------
    ConfigError, CalibrationError, BusError
        Before the torque goes on: a log file that cannot be written, no valid
        calibration, servos that cannot be opened.
    """
    plan = scenario if isinstance(scenario, SessionPlan) else prepare_session(scenario)
    ses = plan.scenario.session
    path = check_log_path(Path(log_path) if log_path is not None else default_log_path(plan))
    event = stop_request if stop_request is not None else threading.Event()
    signals: list[str] = []
    guard = stop_on_signals(event, signals) if handle_signals else contextlib.nullcontext()
    with guard:
        if device is not None:
            return _run(plan, device, path, progress, event, on_start, None, calibration, signals)
        from cadel.hardware.bus import DynamixelBus

        if ses.port:
            return _run(plan, DynamixelBus(ses.port, ses.baud), path, progress, event, on_start,
                        None, calibration, signals)
        with emulated_port(plan) as (port, emu):
            return _run(plan, DynamixelBus(port, ses.baud), path, progress, event, on_start, emu,
                        calibration, signals)


def _establish_pose(
    plan: SessionPlan, dev: Device, emulator: Any, calibration: Calibration | None
) -> tuple[str, Calibration | None, Path | None]:
    """Establish the motor zero of a bus before the torque goes on.

    Returns ``(how, calibration, file to write re-basings to)``.  A device other than a
    bus (the simulated plant) knows its pose by construction.
    """
    if not hasattr(dev, "apply_calibration"):
        return "the simulated plant's own state", None, None
    ses = plan.scenario.session
    fp = geometry_fingerprint(plan.scenario)
    if emulator is not None and calibration is None:
        # cadel's own emulator starts with the forearm at the zero pose by construction
        cal = calibrate_bus(dev, plan.scenario, plan.model, plan.model.geometry.zero_elbow_angle_rad,
                            note="in-process emulator, calibrated at its start pose")
        dev.apply_calibration(cal.zero_ticks)
        return "in-process emulator (the emulated arm starts at the zero pose)", cal, None
    cal_path: Path | None = None
    if calibration is None:
        cal_path = Path(ses.calibration_file)
        hint = recalibrate_hint(plan.scenario.source)
        try:
            calibration = Calibration.load(cal_path)
        except CalibrationError as err:
            raise CalibrationError(
                f"{err}: a session cannot start from a pose it cannot establish (the servos "
                f"know their shaft only within one turn); {hint}"
            ) from None
    else:
        hint = recalibrate_hint(plan.scenario.source)
    check_calibration(
        calibration,
        ids=tuple(plan.setup.ids),
        mount_signs=tuple(plan.setup.mount_signs),
        fingerprint=fp,
        tokens_read=dev.read_tokens(),
        homing_offsets_read=dev.homing_offsets(),
        path=cal_path or "given",
        hint=hint,
    )
    zero = dev.apply_calibration(calibration.zero_ticks)
    if zero != calibration.zero_ticks:
        calibration = calibration.with_zero_ticks(zero)
        if cal_path is not None:
            calibration.save(cal_path)  # the frame re-based by open(), for the next session
    when = calibration.created_utc
    return f"calibration {cal_path or '(given)'} of {when}", calibration, cal_path


def _run(
    plan: SessionPlan,
    dev: Device,
    path: Path,
    progress: Callable[[SessionProgress], None] | None,
    stop_request: threading.Event,
    on_start: Callable[[SessionPlan, DeviceInfo], None] | None,
    emulator: Any,
    calibration: Calibration | None,
    signals: list[str],
) -> SessionResult:
    ses = plan.scenario.session
    info = dev.open(plan.setup)
    if emulator is not None:
        info = DeviceInfo(
            "emulator",
            info.port,
            info.baud,
            info.model_numbers,
            info.firmware,
            info.warnings,
            ("in-process emulator, coupled, wire timing",),
        )
    log: LogWriter | None = None
    enabled = False
    loop: _Loop | None = None
    cal_state: list[Calibration | None] = [None]
    try:
        pose_how, cal, cal_path = _establish_pose(plan, dev, emulator, calibration)
        cal_state[0] = cal
        if cal is not None:

            def before() -> None:  # the frame is uncertain until on_rebase
                if cal_path is not None and cal_state[0] is not None:
                    cal_state[0].marked_rebasing().save(cal_path)

            def rebased(zero: tuple[int, ...]) -> None:
                if cal_state[0] is not None:
                    cal_state[0] = cal_state[0].with_zero_ticks(zero)
                    if cal_path is not None:
                        cal_state[0].save(cal_path)

            dev.before_rebase = before  # type: ignore[attr-defined]
            dev.on_rebase = rebased  # type: ignore[attr-defined]
        if on_start is not None:
            on_start(plan, info)
        static = _static_phases(plan)  # before the torque is on: no stall after it
        header = {
            "columns": list(log_columns(plan.setup.n_motors)),
            "started_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(),
            "source": plan.scenario.source,
            "overrides": list(plan.scenario.overrides),
            "scenario": plan.scenario.as_dict(),
            "mode": plan.mode,
            "controller": plan.controller_name,
            "dt_s": plan.dt_s,
            "cycles": plan.cycles,
            "cycle_duration_s": plan.cycle_duration_s,
            "trajectory_duration_s": plan.trajectory.duration_s,
            "device": {
                "kind": info.kind,
                "port": info.port,
                "baud": info.baud,
                "model_numbers": list(info.model_numbers),
                "firmware": list(info.firmware),
                "ids": list(plan.setup.ids),
                "mount_signs": list(plan.setup.mount_signs),
                "zero_ticks": list(getattr(dev, "zero_ticks", ()) or ()),
                "pose_established_by": pose_how,
            },
            "disabled_monitors": sorted(plan.limits.disabled),
            "warnings": list(info.warnings),
            "gain_conversion": plan.gains.lines() if plan.gains else [],
            "gains_table": dict(plan.gains.table) if plan.gains else {},
        }
        log = LogWriter(path, header)  # opened before the first byte that enables torque
        if plan.limits.disabled:
            log.event("monitors-disabled", monitors=sorted(plan.limits.disabled))
        loop = _Loop(plan, dev, log, progress, stop_request)
        violation, interrupted, state = None, False, None
        reason = "completed"
        # the start pose is checked with the torque still off: a refusal moves nothing
        violation, state = _precheck(plan, loop)
        if violation is None and stop_request.is_set():
            interrupted = True
        if violation is None and not interrupted:
            enabled = True  # from the first torque write on, any failure stops the servos
            dev.enable()
            loop.t0 = loop.next_t = time.monotonic()
            try:
                violation, interrupted, state = _run_phases(plan, loop, static)
            except KeyboardInterrupt:
                interrupted = True
                state = loop.last_state
        if violation is not None:
            reason = violation.reason
            log.event(
                "safety-stop", monitor=violation.monitor, reason=violation.reason, period=loop.k - 1
            )
        elif interrupted:
            why = f"signal {signals[0]}" if signals else "Ctrl-C or a stop request"
            reason = f"stopped by the operator ({why})"
            log.event("interrupt", reason=reason, period=loop.k - 1,
                      signal=signals[0] if signals else None)
        if enabled and (violation is not None or interrupted):
            if violation is None or violation.monitor not in NO_CONTROLLED_STOP:
                try:
                    loop.controlled_stop(state)
                except KeyboardInterrupt:
                    pass
        if enabled:
            report = dev.stop(hold=ses.stop == "hold",
                              max_passive_speed_rad_s=max_passive_speed_rad_s(plan.model))
        else:  # the torque never went on
            report = StopReport("torque-off", (False,) * loop.n, ("the torque never went on",),
                                confirmed=(True,) * loop.n, ids=tuple(plan.setup.ids))
        if not report.ok:
            log.event("stop-not-confirmed", servos=list(report.failed_ids),
                      messages=list(report.messages),
                      velocity_rad_s=list(report.velocity_rad_s))
            with contextlib.suppress(KeyboardInterrupt):
                loop.watch_after_stop(AFTER_STOP_WATCH_S)
        problems = list(getattr(dev, "hook_problems", ()))
        if problems:
            log.event("calibration-not-updated", problems=problems)
        summary = {
            **loop.stats.summary(),
            "periods": loop.k,
            "max_tracking_error_elbow_deg": loop.max_err,
            "stop_behaviour": report.summary_line(),
            "stop_confirmed": report.ok,
            "torque_on": list(report.torque_on),
            "stop_messages": list(report.messages),
            "calibration_problems": problems,
        }
        log.event(
            "end",
            reason=reason,
            monitor=violation.monitor if violation else None,
            interrupted=interrupted,
            summary=summary,
        )
        return SessionResult(path, reason, violation, interrupted, loop.k, report, info, summary,
                             signal=signals[0] if signals else None, calibration=cal_state[0])
    except BaseException as err:
        report = None
        if enabled:
            with contextlib.suppress(BaseException):
                report = dev.stop(hold=False,
                                  max_passive_speed_rad_s=max_passive_speed_rad_s(plan.model))
        if log is not None:
            with contextlib.suppress(Exception):
                log.event("end", reason=f"internal error: {type(err).__name__}: {err}",
                          monitor=None, interrupted=isinstance(err, KeyboardInterrupt),
                          summary={"periods": loop.k if loop else 0,
                                   "stop_behaviour": report.summary_line() if report else
                                   ("unknown" if enabled else "the torque never went on"),
                                   "stop_confirmed": bool(report and report.ok) or not enabled})
        raise
    finally:
        if log is not None:
            log.close()
        dev.close()


def _static_phases(plan: SessionPlan) -> list[_Phase]:
    """The cycle phase and, if the motion ends away from its start, the return move."""
    ses = plan.scenario.session
    traj = plan.trajectory
    phases = [_phase("cycle", traj, plan.model)]
    a_start = traj.start_angle_rad
    a_end = float(traj.elbow(np.array([traj.duration_s])).alpha[0])
    if abs(a_end - a_start) > 1e-9:
        phases.append(
            _phase(
                "return", _move(a_end, a_start, math.radians(ses.homing_speed_deg_s)), plan.model
            )
        )
    return phases


#: The arm may move at most this much while the start pose is held [rad of elbow angle].
SETTLE_HOLD_TOLERANCE_RAD = math.radians(2.0)


def _settle_phase(alpha0: float, duration_s: float, model: DeviceModel) -> _Phase:
    traj = Trajectory((Piece(0.0, duration_s, np.array([alpha0, 0, 0, 0, 0, 0.0]), "settle"),))
    return _phase("settle", traj, model)


def _check_settle(
    plan: SessionPlan, monitor: SafetyMonitor, alpha0: float, seen: list[tuple[float, DeviceState]]
) -> Violation | None:
    """Start-pose plausibility after the settle phase (independent of the assumed zero's turn).

    * the pose was held: the elbow moved less than :data:`SETTLE_HOLD_TOLERANCE_RAD`
      (reversed motor leads, a loose cable, a servo fighting the other);
    * the holding effort is plausible: each motor's mean Present PWM voltage over the
      second half matches the gravity-holding voltage the model predicts at the
      established pose within ``session.safety.max_holding_voltage_error_v`` (reversed
      leads, a forearm far heavier than the scenario's; with the default 1 V an empty
      cuff, 0.6 V below the model at the default device, is not caught).
    """
    if not seen:
        return None
    alphas = np.array([monitor.elbow_angle(s) for _, s in seen])
    drift = float(np.max(np.abs(alphas - alpha0)))
    if drift > SETTLE_HOLD_TOLERANCE_RAD:
        return Violation(
            "start-pose",
            f"start pose not held: the elbow moved {math.degrees(drift):.1f} deg while it was held "
            f"for {plan.scenario.session.settle_s:g} s (limit {math.degrees(SETTLE_HOLD_TOLERANCE_RAD):g} "
            "deg); check the motor wiring (reversed leads), the cables and the calibration",
        )
    t_end = seen[-1][0]
    half = [s for t, s in seen if t >= 0.5 * t_end] or [seen[-1][1]]
    volts = np.mean([s.pwm_duty * s.input_voltage_v for s in half], axis=0)
    expect = float(plan.model.required_voltage(np.array([alpha0]), np.zeros(1), np.zeros(1))[0])
    tol = plan.scenario.session.safety.max_holding_voltage_error_v
    for k, v in enumerate(volts):
        if abs(float(v) - expect) > tol:
            return Violation(
                "start-pose",
                f"implausible holding effort: servo {plan.setup.ids[k]} needs {float(v):.2f} V to hold "
                f"the arm at {math.degrees(alpha0):.1f} deg where the model expects {expect:.2f} V "
                f"(tolerance {tol:g} V); check that the forearm is in the cuffs, the cables are on "
                "their pulleys, the motor wiring and the calibration",
            )
    return None


def _start_violation(plan: SessionPlan, loop: _Loop, state: DeviceState) -> Violation | None:
    """The start pose against the motion's start (``session.max_homing_deg``) and every
    monitor that needs no motion (motor agreement, range, errors, voltage ...)."""
    ses = plan.scenario.session
    alpha0 = loop.monitor.elbow_angle(state)
    a_start = plan.trajectory.start_angle_rad
    if not math.isfinite(alpha0) or abs(alpha0 - a_start) > math.radians(ses.max_homing_deg):
        shown = "unreachable" if not math.isfinite(alpha0) else f"{math.degrees(alpha0):.1f} deg"
        return Violation(
            "range-of-motion",
            f"start pose check failed: the elbow is at {shown}, the motion starts at "
            f"{math.degrees(a_start):.1f} deg (session.max_homing_deg = {ses.max_homing_deg:g})",
        )
    return loop.monitor.check(state, float(np.mean(state.position_rad)), alpha0, plan.dt_s)


def _precheck(plan: SessionPlan, loop: _Loop) -> tuple[Violation | None, DeviceState | None]:
    """Read the servos with the torque still off and check the start pose (logged)."""
    state, problem, lost = loop._read()
    if state is None:
        v = loop.monitor.transaction_failed(problem, port_lost=lost)
        return v or Violation("communication", f"communication failure at the start: {problem}"), None
    loop.monitor.failed_in_a_row = 0
    v = _start_violation(plan, loop, state)
    if v is not None:
        nan = math.nan
        loop._row("precheck", 0, 0.0, plan.dt_s, state, None, nan, nan, nan, nan)
    return v, state


def _run_phases(
    plan: SessionPlan, loop: _Loop, static: list[_Phase]
) -> tuple[Violation | None, bool, DeviceState | None]:
    """Check the start pose, settle (hold it, check it), home if needed, the cycles, return."""
    model = plan.model
    ses = plan.scenario.session
    state, problem, lost = loop._read()
    if state is None:
        v = loop.monitor.transaction_failed(problem, port_lost=lost)
        return (
            v or Violation("communication", f"communication failure at the start: {problem}"),
            False,
            None,
        )
    loop.last_state = state
    alpha0 = loop.monitor.elbow_angle(state)
    a_start = plan.trajectory.start_angle_rad
    v = _start_violation(plan, loop, state)  # again with the torque on
    if v is not None:
        return v, False, state
    seen: list[tuple[float, DeviceState]] = []
    settle = _settle_phase(alpha0, ses.settle_s, model)
    loop.log.event("phase", phase="settle", period=loop.k, duration_s=settle.duration_s)
    v, interrupted, st = loop.run_phase(settle, observe=lambda t, s: seen.append((t, s)))
    if v is not None or interrupted:
        return v, interrupted, st
    v = _check_settle(plan, loop.monitor, alpha0, seen)
    if v is not None:
        return v, False, loop.last_state
    loop.log.event("start-pose-checked", elbow_angle_deg=math.degrees(alpha0), period=loop.k)
    speed = math.radians(ses.homing_speed_deg_s)
    phases: list[_Phase] = []
    if abs(alpha0 - a_start) > HOME_TOLERANCE_RAD:
        phases.append(_phase("home", _move(alpha0, a_start, speed), model))
    phases += static
    for ph in phases:
        loop.log.event("phase", phase=ph.name, period=loop.k, duration_s=ph.duration_s)
        v, interrupted, st = loop.run_phase(ph)
        if v is not None or interrupted:
            return v, interrupted, st
    return None, False, loop.last_state
