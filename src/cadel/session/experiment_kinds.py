"""The identification experiments themselves: defaults, checks and phases of each.

Each experiment of :data:`EXPERIMENTS` resolves its parameters (a dataclass of
:mod:`cadel.session.experiment_params`, the fields left None derived from the scenario)
and turns them into one or more runs of :class:`ExperimentStep` s, after checking them
on the nominal model (:mod:`cadel.session.nominal`).  :mod:`cadel.session.experiments`
describes the experiments and turns the runs into session plans.

Long module: the six experiments, each with its derived defaults, its checks on the
nominal model and its phases; they share the context, the helpers and the BAM motions,
and reading one beside the others shows that each is checked the same way.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from cadel.config import Scenario
from cadel.config.schema import MAX_SESSION_S
from cadel.errors import ConfigError, TrajectoryError
from cadel.hardware import xl430
from cadel.kinds import SessionMode
from cadel.model.plant import DeviceModel, NonlinearPlant
from cadel.session.drives import (
    Chirp,
    Drive,
    OpenLoopPwm,
    PositionLoopPwm,
    VoltageSchedule,
    smoothstep,
)
from cadel.session.experiment_params import (
    BamMultisineParams,
    BamSinT2Params,
    BamUpDownParams,
    PwmChirpParams,
    PwmStepsParams,
    ReleaseParams,
    check_param,
    round_to,
    round_up,
)
from cadel.session.nominal import (
    check_motion,
    hermite_trajectory,
    simulate,
)
from cadel.session.phases import MIN_MOVE_S, Replan
from cadel.session.plan import SessionPlan, max_passive_speed_rad_s
from cadel.trajectory.plan import Trajectory
from cadel.trajectory.polynomial import Piece, constant_coeffs, quintic_coeffs
from cadel.units import PWM_FULL_SCALE, RAD_PER_TICK

__all__ = [
    "EXPERIMENTS",
    "Context",
    "ExperimentStep",
    "hold_trajectory",
    "PREDICTION_MARGIN_DEG",
    "LIMIT_FRACTION",
    "doublet_schedule",
    "sin_t2",
    "multisine",
]

FloatArray = NDArray[np.float64]

#: A motion the experiment does not command (predicted on the nominal model) must stay
#: this far inside the patient's range of motion [deg]: room for the model's error
#: before the range monitor (``session.safety.range_margin_deg`` outside it) trips.
PREDICTION_MARGIN_DEG = 5.0
#: Fraction of the patient's speed and acceleration limits the derived defaults use
#: (the rest is margin for the model's error and for the tapers).
LIMIT_FRACTION = 0.6
#: Sample period of the reference of an analytic motion (BAM) [s]: one quintic per
#: interval meets its angle, speed and acceleration at both ends.
ANALYTIC_KNOT_S = 0.02
#: The servos' position loop period in the nominal simulation [s] (the e-manual's
#: assumed 1 ms, :data:`cadel.hardware.xl430.ASSUMED_PID_PERIOD_S`).
SERVO_PERIOD_S = xl430.ASSUMED_PID_PERIOD_S
#: Time of a release spent beyond ``release_s`` before the torque is back on [s]: the
#: verified stop's watch (0.1 s) and the re-enable's transactions, with margin.
RELEASE_OVERHEAD_S = 0.5
#: Pause after an experiment's moves, before its excitation starts [s].
SETTLE_HOLD_S = 0.5


@dataclass(frozen=True)
class ExperimentStep:
    """One phase of an experiment (the session log's ``phase`` label is ``name``).

    Attributes
    ----------
    name : str
        The phase label, e.g. ``"doublet+2.3V"``, ``"chirp"``, ``"sin-t2"``, ``"release"``.
    trajectory : Trajectory
        The planned elbow reference: the commanded motion, or the nominal model's
        prediction of a motion the phase does not command.
    drive : Drive or None
        The phase's own command law (:mod:`cadel.session.drives`); None: the session
        mode's command (the host controller in ``pwm``, the reference as Goal Position
        in ``position-stream``).
    release : bool
        The torque is off during the phase (the ``release`` experiment).
    replan : Replan or None
        A move planned again from the pose measured at its start.
    """

    name: str
    trajectory: Trajectory
    drive: Drive | None = None
    release: bool = False
    replan: Replan | None = None

    def describe(self) -> dict[str, Any]:
        kind = (
            "release (torque off)"
            if self.release
            else "move from the measured pose"
            if self.replan is not None
            else "own law"
            if self.drive is not None
            else "reference"
        )
        return {
            "name": self.name,
            "duration_s": self.trajectory.duration_s,
            "kind": kind,
            "drive": self.drive.describe() if self.drive is not None else None,
        }


# -------------------------------------------------------------------------- the context
@dataclass(frozen=True)
class Context:
    """What every experiment derives its defaults and checks from.

    Attributes
    ----------
    scenario : Scenario
        The scenario in the experiment's mode.
    model : DeviceModel
        Its nominal model.
    base : SessionPlan
        The session plan of that mode (design, servo gains, setup, limits); the
        experiment's runs replace its motion.
    plant : NonlinearPlant
        The nominal plant, made once for every simulation of the plan.
    """

    scenario: Scenario
    model: DeviceModel
    base: SessionPlan
    plant: NonlinearPlant

    @property
    def dt_s(self) -> float:
        return self.base.dt_s

    @property
    def range_rad(self) -> tuple[float, float]:
        return self.model.range_of_motion_rad

    @property
    def inner_rad(self) -> tuple[float, float]:
        """The range less :data:`PREDICTION_MARGIN_DEG` (bounds of a predicted motion)."""
        lo, hi = self.range_rad
        m = math.radians(PREDICTION_MARGIN_DEG)
        return lo + m, hi - m

    @property
    def mid_deg(self) -> float:
        lo, hi = self.range_rad
        return math.degrees(0.5 * (lo + hi))

    @property
    def start_rad(self) -> float:
        return math.radians(self.scenario.trajectory.start_deg)

    @property
    def move_speed_rad_s(self) -> float:
        return math.radians(self.scenario.session.homing_speed_deg_s)

    @property
    def voltage_limit_v(self) -> float:
        return self.scenario.session.pwm_limit * self.model.supply_voltage_v

    def hold_v(self, alpha_rad: float) -> float:
        """The command that holds the arm at rest at ``alpha_rad`` [V]."""
        return float(
            self.model.required_voltage(np.array([alpha_rad]), np.zeros(1), np.zeros(1))[0]
        )

    def jacobian(self, alpha_rad: float) -> float:
        return float(self.model.geometry.motor_angle_derivatives(alpha_rad)[1])

    @property
    def default_speed_rad_s(self) -> float:
        """The elbow speed the derived defaults plan for [rad/s]: :data:`LIMIT_FRACTION`
        of the patient's limit or of 80 % of what the motors reach at no load within the
        PWM limit (the smallest over the range), whichever is lower (a servo asked for
        more lags behind its goal)."""
        lo, hi = self.range_rad
        _, J, _, _ = self.model.geometry.motor_angle_derivatives(np.linspace(lo, hi, 121))
        volts = self.voltage_limit_v * self.model.driver.gain
        reach = self.model.motor.no_load_speed_rad_s(volts) / float(np.max(np.abs(J)))
        return LIMIT_FRACTION * min(self.model.max_speed_rad_s, 0.8 * reach)

    @property
    def km(self) -> float:
        """The motor's speed per volt [rad/(V*s)]."""
        return float(self.model.motor.gain_rad_per_v_s(self.model.driver))

    def inside(self, name: str, deg: float, experiment: str, bounds: tuple[float, float]) -> None:
        lo, hi = bounds
        check_param(
            math.isfinite(deg) and lo - 1e-9 <= math.radians(deg) <= hi + 1e-9,
            name,
            deg,
            f"inside [{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg (the patient's range "
            f"of motion less {PREDICTION_MARGIN_DEG:g} deg)",
            experiment,
        )


@dataclass(frozen=True)
class _RunSpec:
    label: str
    steps: list[ExperimentStep]
    gains_table: dict[str, int] | None = None
    nominal: dict[str, Any] = field(default_factory=dict)


def hold_trajectory(alpha: float, duration_s: float) -> Trajectory:
    """Elbow angle ``alpha`` [rad] held for ``duration_s`` [s]."""
    return Trajectory((Piece(0.0, duration_s, constant_coeffs(alpha), "hold"),))


def _move_step(
    name: str, ctx: Context, a0: float, a1: float, hold_s: float = 0.0, *, replan: bool = False
) -> ExperimentStep:
    rp = Replan(a1, ctx.move_speed_rad_s, hold_s=hold_s)
    return ExperimentStep(name, rp.trajectory(a0), replan=rp if replan else None)


def _approach(ctx: Context, target: float) -> list[ExperimentStep]:
    """From the start pose to ``target`` (nothing if it is the start)."""
    if abs(target - ctx.start_rad) < 1e-9:
        return [ExperimentStep("hold", hold_trajectory(target, SETTLE_HOLD_S))]
    return [_move_step("approach", ctx, ctx.start_rad, target, SETTLE_HOLD_S)]


def _return(ctx: Context, planned_from: float) -> ExperimentStep:
    return _move_step("return", ctx, planned_from, ctx.start_rad, replan=True)


def _peaks(
    name: str, t: FloatArray, a: FloatArray, da: FloatArray, dda: FloatArray
) -> dict[str, Any]:
    return {
        "phase": name,
        "duration_s": float(t[-1]),
        "elbow_min_deg": math.degrees(float(np.min(a))),
        "elbow_max_deg": math.degrees(float(np.max(a))),
        "peak_speed_deg_s": math.degrees(float(np.max(np.abs(da)))),
        "peak_accel_deg_s2": math.degrees(float(np.max(np.abs(dda)))),
    }


def _check_tension(what: str, t: FloatArray, tension: FloatArray, ctx: Context, hint: str) -> None:
    i = int(np.argmin(tension))
    if tension[i] < ctx.model.pretension_n:
        raise TrajectoryError(
            f"{what} needs a cable tension of {tension[i]:.2f} N at t = {t[i]:.2f} s (nominal "
            f"model), below device.cable.pretension_n = {ctx.model.pretension_n:g} N: a cable "
            f"would go slack; {hint}"
        )


# ------------------------------------------------------------------------- pwm-steps
def doublet_schedule(
    amplitude_v: float, step_s: float, rise_s: float, coast_s: float
) -> VoltageSchedule:
    """The excitation of one doublet: ramp to ``amplitude_v`` (its sign first), hold
    ``step_s``, ramp over ``2 rise_s`` to ``-amplitude_v``, hold ``step_s``, ramp to 0,
    then 0 for ``coast_s`` [V] (added to the holding voltage).

    >>> s = doublet_schedule(2.0, 1.0, 0.1, 0.2)
    >>> s.times_s
    (0.0, 0.1, 1.1, 1.3, 2.3, 2.4, 2.6)
    >>> [round(float(s(t)), 9) for t in (0.5, 1.2, 2.0, 2.5)]
    [2.0, 0.0, -2.0, 0.0]
    """
    a, T, r = float(amplitude_v), float(step_s), float(rise_s)
    times = [0.0, r, r + T, 3 * r + T, 3 * r + 2 * T, 4 * r + 2 * T]
    values = [0.0, a, a, -a, -a, 0.0]
    if coast_s > 0:
        times.append(times[-1] + float(coast_s))
        values.append(0.0)
    # a zero rise gives coincident breakpoints: keep them strictly increasing (1 us)
    for i in range(1, len(times)):
        times[i] = max(times[i], times[i - 1] + 1e-6)
    return VoltageSchedule(tuple(round(t, 9) for t in times), tuple(values))


class _PwmSteps:
    name = "pwm-steps"
    summary = "open-loop PWM voltage doublets (+a/-a, both signs) of several amplitudes at a mid-range pose"
    mode = SessionMode.PWM
    releases_arm = False
    params: ClassVar[type] = PwmStepsParams

    def resolve(self, ctx: Context, g: dict[str, Any]) -> PwmStepsParams:
        n = self.name
        centre = float(g.get("centre_deg", ctx.mid_deg))
        ctx.inside("centre_deg", centre, n, ctx.inner_rad)
        c = math.radians(centre)
        u0 = ctx.hold_v(c)
        room = ctx.voltage_limit_v - abs(u0)
        amps = tuple(
            float(a)
            for a in g.get("amplitudes_v", tuple(round_to(f * room, 0.1) for f in (0.1, 0.2, 0.4)))
        )
        check_param(
            len(amps) > 0 and all(a > 0 for a in amps),
            "amplitudes_v",
            amps,
            "a list of voltages > 0",
            n,
        )
        worst = max(amps)
        if abs(u0) + worst > ctx.voltage_limit_v + 1e-9:
            raise ConfigError(
                f"{n} amplitudes_v = {worst:g} V needs {abs(u0) + worst:.2f} V with the "
                f"{u0:.2f} V that hold the arm at {centre:g} deg, above session.pwm_limit x "
                f"device.supply_voltage_v = {ctx.voltage_limit_v:g} V; lower amplitudes_v"
            )
        speed = ctx.km * worst / ctx.jacobian(c)  # elbow speed of the largest plateau [rad/s]
        room_rad = min(c - ctx.inner_rad[0], ctx.inner_rad[1] - c)
        step = float(g.get("step_s", min(1.0, round_to(0.5 * room_rad / speed, 0.05) or 0.05)))
        check_param(step > 0, "step_s", step, "> 0 s", n)
        coast = float(g.get("coast_s", 0.3))
        check_param(coast >= 0, "coast_s", coast, ">= 0 s", n)
        rise = float(g.get("rise_s", 0.0))
        check_param(rise >= 0, "rise_s", rise, ">= 0 s", n)
        rest = float(g.get("rest_s", 0.5))
        check_param(rest >= 0, "rest_s", rest, ">= 0 s", n)
        # the session bound before any simulation (each doublet and its move back)
        least = 2 * len(amps) * (2 * step + coast + MIN_MOVE_S + rest)
        if least > MAX_SESSION_S:
            raise ConfigError(
                f"{n} with {len(amps)} amplitudes_v and step_s = {step:g} s lasts at least "
                f"{least:.0f} s, above the session bound of {MAX_SESSION_S:g} s (3 h); use fewer "
                "amplitudes_v or a shorter step_s"
            )
        if "rise_s" not in g:
            rise = self.default_rise(ctx, c, u0, worst, step, coast, speed)
        return PwmStepsParams(centre, amps, step, rise, coast, rest)

    @staticmethod
    def default_rise(
        ctx: Context, c: float, u0: float, a: float, step: float, coast: float, speed: float
    ) -> float:
        """The shortest ramp (10 ms steps) whose largest doublets' predicted elbow
        acceleration is within :data:`LIMIT_FRACTION` of the limit: first from the
        plateau's elbow speed over the motor's lag, then corrected by the simulation
        (the reflected inertia and the Jacobian change along the excursion)."""
        want = LIMIT_FRACTION * ctx.model.max_accel_rad_s2
        rise = round_up(speed / want, 0.01)
        lo, hi = ctx.inner_rad
        for _ in range(3):
            scheds = [doublet_schedule(s * a, step, rise, coast) for s in (1.0, -1.0)]
            drives = [OpenLoopPwm(u0, sc) for sc in scheds]

            def law(
                t: float, th: FloatArray, om: FloatArray, drives: list[OpenLoopPwm] = drives
            ) -> FloatArray:
                return np.array(
                    [d.voltage(t, th[i : i + 1], om[i : i + 1])[0] for i, d in enumerate(drives)]
                )

            sim = simulate(
                ctx.model,
                law,
                c,
                scheds[0].duration_s,
                ctx.dt_s,
                batch=2,
                voltage_limit_v=ctx.voltage_limit_v,
                plant=ctx.plant,
            )
            peak = float(np.max(sim.ddalpha_peak))
            if peak <= want or np.any((sim.alpha_rad < lo) | (sim.alpha_rad > hi)):
                break  # (a doublet that leaves the range is refused by its own check)
            rise = min(round_up(rise * peak / want, 0.01), step)
        return rise

    def runs(self, ctx: Context, p: PwmStepsParams) -> list[_RunSpec]:
        assert p.centre_deg is not None and p.amplitudes_v is not None
        assert p.step_s is not None and p.rise_s is not None
        assert p.coast_s is not None and p.rest_s is not None
        c = math.radians(p.centre_deg)
        u0 = ctx.hold_v(c)
        signed = [s * a for a in p.amplitudes_v for s in (1.0, -1.0)]
        scheds = [doublet_schedule(a, p.step_s, p.rise_s, p.coast_s) for a in signed]
        drives = [OpenLoopPwm(u0, s) for s in scheds]
        duration = scheds[0].duration_s

        def law(t: float, th: FloatArray, om: FloatArray) -> FloatArray:
            return np.array(
                [d.voltage(t, th[i : i + 1], om[i : i + 1])[0] for i, d in enumerate(drives)]
            )

        sim = simulate(
            ctx.model,
            law,
            c,
            duration,
            ctx.dt_s,
            batch=len(drives),
            voltage_limit_v=ctx.voltage_limit_v,
            plant=ctx.plant,
        )
        steps = _approach(ctx, c)
        nominal = []
        for i, (a, drive) in enumerate(zip(signed, drives, strict=True)):
            what = (
                f"pwm-steps doublet {a:+g} V (amplitudes_v = {abs(a):g} V, step_s = {p.step_s:g} s, "
                f"rise_s = {p.rise_s:g} s)"
            )
            check_motion(
                what,
                sim.t_s,
                sim.alpha_rad[i],
                sim.dalpha_rad_s[i],
                sim.ddalpha_peak[i],
                bounds_rad=ctx.inner_rad,
                bounds_why=f"the patient's range of motion less {PREDICTION_MARGIN_DEG:g} deg, nominal model",
                max_speed_rad_s=ctx.model.max_speed_rad_s,
                max_accel_rad_s2=ctx.model.max_accel_rad_s2,
                hint_range="lower amplitudes_v or step_s",
                hint_speed="lower amplitudes_v",
                hint_accel="raise rise_s or lower amplitudes_v",
            )
            _check_tension(
                what, sim.t_s, sim.tension_n[i], ctx, "raise rise_s or lower amplitudes_v"
            )
            name = f"doublet{a:+g}V"
            traj = hermite_trajectory(
                sim.t_s,
                sim.alpha_rad[i],
                sim.dalpha_rad_s[i],
                sim.ddalpha_after[i],
                sim.ddalpha_before[i],
                f"experiment pwm-steps {name}",
            )
            steps.append(ExperimentStep(name, traj, drive=drive))
            end = float(sim.alpha_rad[i, -1])
            steps.append(_move_step("recentre", ctx, end, c, p.rest_s, replan=True))
            nominal.append(
                {
                    **_peaks(
                        name, sim.t_s, sim.alpha_rad[i], sim.dalpha_rad_s[i], sim.ddalpha_peak[i]
                    ),
                    "holding_voltage_v": u0,
                    "peak_command_v": float(sim.peak_voltage_v[i]),
                }
            )
        steps.append(_return(ctx, c))
        return [_RunSpec("", steps, nominal={"phases": nominal})]


# ------------------------------------------------------------------------- pwm-chirp
class _PwmChirp:
    name = "pwm-chirp"
    summary = "a PWM chirp added to a low-gain P(D) position loop on the host at a mid-range pose"
    mode = SessionMode.PWM
    releases_arm = False
    params: ClassVar[type] = PwmChirpParams

    def resolve(self, ctx: Context, g: dict[str, Any]) -> PwmChirpParams:
        n = self.name
        centre = float(g.get("centre_deg", ctx.mid_deg))
        ctx.inside("centre_deg", centre, n, ctx.inner_rad)
        c = math.radians(centre)
        km = ctx.km
        kp = float(g.get("kp_v_per_rad", round_to(2 * math.pi * 0.5 / km, 0.1)))
        check_param(kp > 0, "kp_v_per_rad", kp, "> 0 V/rad", n)
        kd = float(g.get("kd_v_s_per_rad", 0.0))
        check_param(kd >= 0, "kd_v_s_per_rad", kd, ">= 0 V*s/rad", n)
        f0 = float(g.get("f0_hz", 0.2))
        check_param(f0 > 0, "f0_hz", f0, "> 0 Hz", n)
        f1 = float(g.get("f1_hz", min(4.0, 0.1 * ctx.scenario.session.rate_hz)))
        check_param(
            f0 < f1 <= 0.25 * ctx.scenario.session.rate_hz,
            "f1_hz",
            f1,
            f"above f0_hz = {f0:g} Hz and at most a quarter of session.rate_hz "
            f"({0.25 * ctx.scenario.session.rate_hz:g} Hz)",
            n,
        )
        dur = float(g.get("duration_s", 20.0))
        check_param(
            0 < dur <= MAX_SESSION_S / 2, "duration_s", dur, f"in (0, {MAX_SESSION_S / 2:g}] s", n
        )
        taper = float(g.get("taper_s", min(1.0, 0.25 * dur)))
        check_param(0 <= 2 * taper <= dur, "taper_s", taper, "in [0, duration_s / 2] s", n)
        # elbow acceleration of the motor's response a k_m / (w sqrt(1 + (w T_m)^2)) at f1
        w1 = 2 * math.pi * f1
        tm = ctx.model.motor.time_constant_s()
        per_v = w1 * w1 * km / (w1 * math.sqrt(1 + (w1 * tm) ** 2)) / ctx.jacobian(c)
        room = ctx.voltage_limit_v - abs(ctx.hold_v(c))
        amp_default = min(
            round_to(LIMIT_FRACTION * ctx.model.max_accel_rad_s2 / per_v, 0.05),
            round_to(0.5 * room, 0.05),
        )
        amp = float(g.get("amplitude_v", max(amp_default, 0.05)))
        check_param(amp > 0, "amplitude_v", amp, "> 0 V", n)
        return PwmChirpParams(centre, kp, kd, amp, f0, f1, dur, taper)

    def runs(self, ctx: Context, p: PwmChirpParams) -> list[_RunSpec]:
        assert p.centre_deg is not None and p.kp_v_per_rad is not None
        assert p.kd_v_s_per_rad is not None and p.amplitude_v is not None
        assert p.f0_hz is not None and p.f1_hz is not None
        assert p.duration_s is not None and p.taper_s is not None
        c = math.radians(p.centre_deg)
        th_c = float(ctx.model.geometry.motor_angle(c))
        u0 = ctx.hold_v(c)
        chirp = Chirp(p.amplitude_v, p.f0_hz, p.f1_hz, p.duration_s, p.taper_s)
        drive = PositionLoopPwm(th_c, p.kp_v_per_rad, p.kd_v_s_per_rad, u0, chirp)
        sim = simulate(
            ctx.model,
            drive.voltage,
            c,
            p.duration_s,
            ctx.dt_s,
            voltage_limit_v=ctx.voltage_limit_v,
            plant=ctx.plant,
        )
        what = (
            f"pwm-chirp (amplitude_v = {p.amplitude_v:g} V, {p.f0_hz:g}-{p.f1_hz:g} Hz, "
            f"kp_v_per_rad = {p.kp_v_per_rad:g})"
        )
        if float(np.max(sim.peak_voltage_v)) > ctx.voltage_limit_v - 1e-9:
            raise ConfigError(
                f"{what} needs {float(np.max(np.abs(sim.voltage_v))):.2f} V (nominal model), at "
                f"session.pwm_limit x device.supply_voltage_v = {ctx.voltage_limit_v:g} V: the "
                "loop would saturate; lower amplitude_v"
            )
        check_motion(
            what,
            sim.t_s,
            sim.alpha_rad[0],
            sim.dalpha_rad_s[0],
            sim.ddalpha_peak[0],
            bounds_rad=ctx.inner_rad,
            bounds_why=f"the patient's range of motion less {PREDICTION_MARGIN_DEG:g} deg, nominal model",
            max_speed_rad_s=ctx.model.max_speed_rad_s,
            max_accel_rad_s2=ctx.model.max_accel_rad_s2,
            hint_range="lower amplitude_v or raise kp_v_per_rad",
            hint_speed="lower amplitude_v",
            hint_accel="lower amplitude_v or f1_hz",
        )
        _check_tension(what, sim.t_s, sim.tension_n[0], ctx, "lower amplitude_v or f1_hz")
        traj = hermite_trajectory(
            sim.t_s,
            sim.alpha_rad[0],
            sim.dalpha_rad_s[0],
            sim.ddalpha_after[0],
            sim.ddalpha_before[0],
            "experiment pwm-chirp",
        )
        steps = _approach(ctx, c)
        steps.append(ExperimentStep("chirp", traj, drive=drive))
        steps.append(_return(ctx, float(sim.alpha_rad[0, -1])))
        nominal = {
            "phases": [
                {
                    **_peaks(
                        "chirp", sim.t_s, sim.alpha_rad[0], sim.dalpha_rad_s[0], sim.ddalpha_peak[0]
                    ),
                    "holding_voltage_v": u0,
                    "peak_command_v": float(sim.peak_voltage_v[0]),
                }
            ]
        }
        return [_RunSpec("", steps, nominal=nominal)]


# ------------------------------------------------------------------------- BAM motions
def sin_t2(
    t_s: FloatArray, amplitude_rad: float, omega_end_rad_s: float, duration_s: float, taper_s: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """BAM's ``sin_time_square`` scaled: ``A w(t) sin(phi)``, ``phi = omega_end t^2 / (2 T)``,
    with ``w = 1 - smoothstep((t - T + L) / L)``; its value, speed and acceleration."""
    t = np.asarray(t_s, dtype=float)
    A, T, L = amplitude_rad, duration_s, taper_s
    k = omega_end_rad_s / T
    phi, d1, d2 = 0.5 * k * t * t, k * t, np.full_like(t, k)
    w, w1, w2 = _taper_out(t, T, L)
    s, c = np.sin(phi), np.cos(phi)
    q = A * w * s
    dq = A * (w1 * s + w * d1 * c)
    ddq = A * (w2 * s + 2 * w1 * d1 * c + w * (d2 * c - d1 * d1 * s))
    return q, dq, ddq


def _smooth_derivs(x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """smoothstep and its first two derivatives in ``x`` (0 and 1 outside [0, 1])."""
    inside = (x > 0) & (x < 1)
    xc = np.clip(x, 0.0, 1.0)
    s = smoothstep(xc)
    s1 = np.where(inside, 30 * xc**2 - 60 * xc**3 + 30 * xc**4, 0.0)
    s2 = np.where(inside, 60 * xc - 180 * xc**2 + 120 * xc**3, 0.0)
    return s, s1, s2


def _taper_out(t: FloatArray, T: float, L: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    if L <= 0:
        return np.ones_like(t), np.zeros_like(t), np.zeros_like(t)
    s, s1, s2 = _smooth_derivs((t - (T - L)) / L)
    return 1 - s, -s1 / L, -s2 / (L * L)


def _taper_both(t: FloatArray, T: float, L: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    if L <= 0:
        return np.ones_like(t), np.zeros_like(t), np.zeros_like(t)
    a, a1, a2 = _smooth_derivs(t / L)
    a1, a2 = a1 / L, a2 / (L * L)
    b, b1, b2 = _taper_out(t, T, L)
    return a * b, a1 * b + a * b1, a2 * b + 2 * a1 * b1 + a * b2


#: ``max |f|`` of BAM's ``sin_sin``, its normalisation.
MULTISINE_PEAK = math.pi / 2 + 0.5


def multisine(
    t_s: FloatArray, amplitude_rad: float, omega_rad_s: float, duration_s: float, taper_s: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """BAM's ``sin_sin`` scaled: ``A w(t) f(omega t) / (pi/2 + 0.5)``,
    ``f(x) = (pi/2) sin x + 0.5 sin 5x sin 2x``, tapered at both ends; its value, speed
    and acceleration."""
    t = np.asarray(t_s, dtype=float)
    A, w0 = amplitude_rad / MULTISINE_PEAK, omega_rad_s
    x = w0 * t
    s1, c1 = np.sin(x), np.cos(x)
    s5, c5, s2, c2 = np.sin(5 * x), np.cos(5 * x), np.sin(2 * x), np.cos(2 * x)
    f = 0.5 * math.pi * s1 + 0.5 * s5 * s2
    f1 = 0.5 * math.pi * c1 + 0.5 * (5 * c5 * s2 + 2 * s5 * c2)
    f2 = -0.5 * math.pi * s1 + 0.5 * (-29 * s5 * s2 + 20 * c5 * c2)
    w, dw, ddw = _taper_both(t, duration_s, taper_s)
    q = A * w * f
    dq = A * (dw * f + w * w0 * f1)
    ddq = A * (ddw * f + 2 * dw * w0 * f1 + w * w0 * w0 * f2)
    return q, dq, ddq


class _Bam:
    """The BAM motions streamed as Goal Position at several servo P gains."""

    name = ""
    summary = ""
    mode = SessionMode.POSITION_STREAM
    releases_arm = False
    params: ClassVar[type] = BamSinT2Params
    label = ""

    def kp_table(self, ctx: Context, g: dict[str, Any]) -> tuple[int, ...]:
        if "kp_table" in g:
            kps = tuple(int(k) for k in g["kp_table"])
        else:
            gains = ctx.base.gains
            base = gains.table["position_p_gain"] if gains is not None else 640
            kps = tuple(min(16383, max(1, base * f)) for f in (1, 2, 4))
        check_param(
            len(kps) > 0 and all(1 <= k <= 16383 for k in kps) and len(set(kps)) == len(kps),
            "kp_table",
            kps,
            "a list of different Position P Gains in 1..16383",
            self.name,
        )
        return kps

    def centre_amp(
        self, ctx: Context, g: dict[str, Any], amp_default: float
    ) -> tuple[float, float]:
        n = self.name
        centre = float(g.get("centre_deg", ctx.mid_deg))
        ctx.inside("centre_deg", centre, n, ctx.range_rad)
        amp = float(g.get("amplitude_deg", amp_default))
        check_param(amp > 0, "amplitude_deg", amp, "> 0 deg", n)
        return centre, amp

    def motion(self, ctx: Context, p: Any) -> tuple[Trajectory, float]:
        """The main motion as a trajectory and its start pose [rad]."""
        raise NotImplementedError

    def hints(self) -> tuple[str, str, str]:
        return ("lower amplitude_deg", "lower amplitude_deg", "lower amplitude_deg")

    def runs(self, ctx: Context, p: Any) -> list[_RunSpec]:
        traj, a0 = self.motion(ctx, p)
        lo, hi = ctx.range_rad
        what = f"{self.name} ({self.describe(p)})"
        h_range, h_speed, h_accel = self.hints()
        t = (
            np.arange(int(round(traj.duration_s / ANALYTIC_KNOT_S)) + 1, dtype=float)
            * ANALYTIC_KNOT_S
        )
        e = traj.elbow(t)
        # the commanded motion: the patient's range and limits, as a therapy motion
        check_motion(
            what,
            t,
            e.alpha,
            e.dalpha,
            e.ddalpha,
            bounds_rad=(lo, hi),
            bounds_why="the patient's range of motion",
            max_speed_rad_s=ctx.model.max_speed_rad_s,
            max_accel_rad_s2=ctx.model.max_accel_rad_s2,
            hint_range=h_range,
            hint_speed=h_speed,
            hint_accel=h_accel,
        )
        kps = p.kp_table
        geo = ctx.model.geometry
        goal_alpha = traj.elbow(
            np.arange(int(round(traj.duration_s / ctx.dt_s)) + 1) * ctx.dt_s
        ).alpha
        goal_theta = np.asarray(geo.motor_angle(goal_alpha), dtype=float)
        c = RAD_PER_TICK * PWM_FULL_SCALE / ctx.model.supply_voltage_v
        div = ctx.model.position_gain_divisors[0]  # device.servo: what cadel assumes
        kp_si = np.array([xl430.gain_from_table("position_p_gain", k, div) / c for k in kps])
        dt = ctx.dt_s

        def servo(tt: float, th: FloatArray, om: FloatArray) -> FloatArray:
            k = min(int((tt + 1e-9) / dt), len(goal_theta) - 1)  # the goal held per period
            return np.asarray(kp_si * (goal_theta[k] - th), dtype=float)

        every = max(1, int(round(dt / SERVO_PERIOD_S)))
        sim = simulate(
            ctx.model,
            servo,
            a0,
            traj.duration_s,
            SERVO_PERIOD_S,
            record_every=every,
            batch=len(kps),
            voltage_limit_v=ctx.voltage_limit_v,
            plant=ctx.plant,
        )
        ref = goal_alpha[: sim.t_s.size]
        track = math.radians(ctx.scenario.session.safety.max_tracking_error_deg)
        runs = []
        for i, kp in enumerate(kps):
            w = f"{what} at position_p_gain {kp}"
            check_motion(
                w + " (the servo's loop on the nominal model)",
                sim.t_s,
                sim.alpha_rad[i],
                sim.dalpha_rad_s[i],
                sim.ddalpha_peak[i],
                bounds_rad=(lo, hi),
                bounds_why="the patient's range of motion",
                max_speed_rad_s=ctx.model.max_speed_rad_s
                * ctx.scenario.session.safety.speed_limit_factor,
                max_accel_rad_s2=math.inf,
                hint_range=f"{h_range} or raise kp_table",
                hint_speed=h_speed,
                hint_accel=h_accel,
            )
            err = np.abs(sim.alpha_rad[i] - ref)
            j = int(np.argmax(err))
            if err[j] > 0.8 * track:
                raise TrajectoryError(
                    f"{w} lags its goal by {math.degrees(err[j]):.1f} deg at t = {sim.t_s[j]:.2f} s "
                    f"(the servo's loop on the nominal model), above 80 % of "
                    f"session.safety.max_tracking_error_deg = {math.degrees(track):g}; "
                    f"{h_speed} or raise kp_table"
                )
            steps = _approach(ctx, a0)
            steps.append(ExperimentStep(self.label, traj))
            end = float(traj.elbow(np.array([traj.duration_s])).alpha[0])
            steps.append(_return(ctx, end))
            nominal = {
                "phases": [
                    {
                        **_peaks(
                            self.label,
                            sim.t_s,
                            sim.alpha_rad[i],
                            sim.dalpha_rad_s[i],
                            sim.ddalpha_peak[i],
                        ),
                        "max_lag_deg": math.degrees(float(err[j])),
                        "kp_v_per_rad": float(kp_si[i]),
                    }
                ],
                "goal": _peaks(self.label, t, e.alpha, e.dalpha, e.ddalpha),
            }
            gains = {"position_p_gain": int(kp), "position_i_gain": 0, "position_d_gain": 0}
            runs.append(_RunSpec(f"kp{kp}", steps, gains, nominal))
        return runs

    def describe(self, p: Any) -> str:
        return f"amplitude_deg = {p.amplitude_deg:g}"


def _analytic_trajectory(
    fn: Callable[[FloatArray], tuple[FloatArray, FloatArray, FloatArray]],
    duration_s: float,
    centre_rad: float,
    label: str,
) -> Trajectory:
    t = (
        np.arange(int(math.ceil(duration_s / ANALYTIC_KNOT_S - 1e-9)) + 1, dtype=float)
        * ANALYTIC_KNOT_S
    )
    t[-1] = duration_s
    q, dq, ddq = fn(t)
    return hermite_trajectory(t, centre_rad + q, dq, ddq, ddq, label)


class _BamSinT2(_Bam):
    name = "bam-sin-t2"
    summary = "BAM sin(t^2): a sine of rising frequency streamed as Goal Position at several servo P gains"
    params: ClassVar[type] = BamSinT2Params
    label = "sin-t2"

    def resolve(self, ctx: Context, g: dict[str, Any]) -> BamSinT2Params:
        n = self.name
        kps = self.kp_table(ctx, g)
        centre, amp = self.centre_amp(ctx, g, 5.0)
        A = math.radians(amp)
        dur = float(g.get("duration_s", 10.0))
        check_param(0 < dur <= 600, "duration_s", dur, "in (0, 600] s", n)
        taper = float(g.get("taper_s", min(0.5 * dur, max(0.15 * dur, 1.0))))
        check_param(0 <= taper <= dur, "taper_s", taper, "in [0, duration_s] s", n)
        w_end = float(g.get("omega_end_rad_s", self.default_omega(ctx, A, taper)))
        check_param(w_end > 0, "omega_end_rad_s", w_end, "> 0 rad/s", n)
        return BamSinT2Params(kps, centre, amp, dur, w_end, taper)

    def default_omega(self, ctx: Context, A: float, taper: float) -> float:
        """The largest final frequency (0.05 rad/s steps) within the default speed and
        :data:`LIMIT_FRACTION` of the acceleration limit at amplitude ``A`` [rad]: the
        peak acceleration is about ``A (w^2 + 3.75 w / L + 5.77 / L^2)`` with the taper
        ``L`` (the sine's, twice the taper's rate times the sine's, the taper's own;
        1.875 and 5.77 are the quintic ramp's peak rate and acceleration)."""
        v, a = ctx.default_speed_rad_s, LIMIT_FRACTION * ctx.model.max_accel_rad_s2
        b = 3.75 / taper if taper > 0 else 0.0
        c = (5.77 / taper**2 if taper > 0 else 0.0) - a / A
        disc = b * b - 4 * c
        w = 0.5 * (-b + math.sqrt(disc)) if disc > 0 else 0.0
        w = math.floor(min(w, v / A) / 0.05) * 0.05
        if w <= 0:
            raise ConfigError(
                f"{self.name} amplitude_deg = {math.degrees(A):g} with taper_s = {taper:g} s "
                "leaves no frequency within the patient's acceleration limit; lower "
                "amplitude_deg or lengthen duration_s or taper_s"
            )
        return round(w, 9)

    def motion(self, ctx: Context, p: Any) -> tuple[Trajectory, float]:
        c = math.radians(p.centre_deg)
        A = math.radians(p.amplitude_deg)
        traj = _analytic_trajectory(
            lambda t: sin_t2(t, A, p.omega_end_rad_s, p.duration_s, p.taper_s),
            p.duration_s,
            c,
            "experiment bam-sin-t2",
        )
        return traj, c

    def hints(self) -> tuple[str, str, str]:
        return (
            "lower amplitude_deg",
            "lower amplitude_deg or omega_end_rad_s",
            "lower amplitude_deg or omega_end_rad_s, or lengthen taper_s",
        )

    def describe(self, p: Any) -> str:
        return f"amplitude_deg = {p.amplitude_deg:g}, omega_end_rad_s = {p.omega_end_rad_s:g}"


class _BamUpDown(_Bam):
    name = "bam-up-down"
    summary = "BAM up-and-down: slow moves low -> low+A -> low+0.8A as Goal Position at several servo P gains"
    params: ClassVar[type] = BamUpDownParams
    label = "up-down"

    def resolve(self, ctx: Context, g: dict[str, Any]) -> BamUpDownParams:
        n = self.name
        kps = self.kp_table(ctx, g)
        lo, hi = ctx.range_rad
        centre, amp = self.centre_amp(ctx, g, round_to(min(90.0, 0.4 * math.degrees(hi - lo)), 1.0))
        v = ctx.default_speed_rad_s
        move = float(g.get("move_s", max(3.0, round_up(1.875 * math.radians(amp) / v, 0.1))))
        check_param(0 < move <= 600, "move_s", move, "in (0, 600] s", n)
        return BamUpDownParams(kps, centre, amp, move)

    def motion(self, ctx: Context, p: Any) -> tuple[Trajectory, float]:
        c, A, T = math.radians(p.centre_deg), math.radians(p.amplitude_deg), p.move_s
        low, high = c - 0.5 * A, c + 0.5 * A
        end = low + 0.8 * A
        lab = "experiment bam-up-down"
        traj = Trajectory(
            (
                Piece(0.0, T, quintic_coeffs(low, high, T), lab + " up"),
                Piece(T, T, quintic_coeffs(high, end, T), lab + " down"),
            )
        )
        return traj, low

    def hints(self) -> tuple[str, str, str]:
        return ("lower amplitude_deg or move centre_deg", "lengthen move_s", "lengthen move_s")


class _BamMultisine(_Bam):
    name = "bam-multisine"
    summary = "BAM sin-sin: a multisine streamed as Goal Position at several servo P gains"
    params: ClassVar[type] = BamMultisineParams
    label = "multisine"

    def resolve(self, ctx: Context, g: dict[str, Any]) -> BamMultisineParams:
        n = self.name
        kps = self.kp_table(ctx, g)
        centre, amp = self.centre_amp(ctx, g, 10.0)
        A = math.radians(amp) / MULTISINE_PEAK
        v, a = ctx.default_speed_rad_s, ctx.model.max_accel_rad_s2
        # max |f'| <= pi/2 + 3.5 and max |f''| <= pi/2 + 24.5 (the terms' amplitudes)
        w_default = round_to(
            min(
                math.sqrt(LIMIT_FRACTION * a / (A * (math.pi / 2 + 24.5))),
                v / (A * (math.pi / 2 + 3.5)),
            ),
            0.01,
        )
        w = float(g.get("omega_rad_s", w_default))
        check_param(w > 0, "omega_rad_s", w, "> 0 rad/s", n)
        taper = float(g.get("taper_s", 1.0))
        check_param(taper >= 0, "taper_s", taper, ">= 0 s", n)
        dur = float(g.get("duration_s", round_to(2 * math.pi / w + 2 * taper, 0.1)))
        check_param(
            0 < dur <= 600 and 2 * taper <= dur,
            "duration_s",
            dur,
            "in (0, 600] s and at least 2 taper_s",
            n,
        )
        return BamMultisineParams(kps, centre, amp, w, dur, taper)

    def motion(self, ctx: Context, p: Any) -> tuple[Trajectory, float]:
        c = math.radians(p.centre_deg)
        A = math.radians(p.amplitude_deg)
        traj = _analytic_trajectory(
            lambda t: multisine(t, A, p.omega_rad_s, p.duration_s, p.taper_s),
            p.duration_s,
            c,
            "experiment bam-multisine",
        )
        return traj, c

    def hints(self) -> tuple[str, str, str]:
        return (
            "lower amplitude_deg",
            "lower amplitude_deg or omega_rad_s",
            "lower amplitude_deg or omega_rad_s, or lengthen taper_s",
        )

    def describe(self, p: Any) -> str:
        return f"amplitude_deg = {p.amplitude_deg:g}, omega_rad_s = {p.omega_rad_s:g}"


# ------------------------------------------------------------------------- release
class _Release:
    name = "release"
    summary = "BAM lift-and-drop: lift in position mode, torque off while the arm falls, torque on (bench only)"
    mode = SessionMode.POSITION_STREAM
    releases_arm = True
    params: ClassVar[type] = ReleaseParams

    def fall_speed_rad_s(self, ctx: Context, lift: float) -> float:
        """The worst-case elbow speed of the released arm below ``lift`` [rad/s]."""
        lo = ctx.range_rad[0]
        _, J, _, _ = ctx.model.geometry.motor_angle_derivatives(np.linspace(lo, lift, 61))
        return max_passive_speed_rad_s(ctx.model) / float(np.min(np.abs(J)))

    def resolve(self, ctx: Context, g: dict[str, Any]) -> ReleaseParams:
        n = self.name
        lo, hi = ctx.inner_rad
        start = ctx.start_rad
        lift = float(g.get("lift_deg", round_to(math.degrees(start + 0.5 * (hi - start)), 1.0)))
        ctx.inside("lift_deg", lift, n, ctx.inner_rad)
        L = math.radians(lift)
        v = ctx.default_speed_rad_s
        lift_s = float(g.get("lift_s", max(1.0, round_up(1.875 * abs(L - start) / v, 0.1))))
        check_param(lift_s > 0, "lift_s", lift_s, "> 0 s", n)
        hold = float(g.get("hold_s", 1.0))
        check_param(hold >= 0, "hold_s", hold, ">= 0 s", n)
        fall = self.fall_speed_rad_s(ctx, L)
        longest = (L - lo) / fall - RELEASE_OVERHEAD_S
        rel = float(g.get("release_s", min(3.0, round_to(longest, 0.1))))
        check_param(rel > 0, "release_s", rel, "> 0 s", n)
        if rel > longest + 1e-9:
            raise ConfigError(
                f"{n} release_s = {rel:g} s from lift_deg = {lift:g} deg: the released arm may fall "
                f"at up to {math.degrees(fall):.1f} deg/s (its own largest speed, the motors "
                f"unpowered), {math.degrees(fall * (rel + RELEASE_OVERHEAD_S)):.1f} deg, below "
                f"{math.degrees(lo):.1f} deg (the patient's range of motion less "
                f"{PREDICTION_MARGIN_DEG:g} deg); release_s must be at most {max(longest, 0):.2f} s "
                "here, or raise lift_deg"
            )
        catch = float(g.get("catch_s", 1.0))
        check_param(catch >= 0, "catch_s", catch, ">= 0 s", n)
        return ReleaseParams(lift, lift_s, hold, rel, catch)

    def runs(self, ctx: Context, p: ReleaseParams) -> list[_RunSpec]:
        assert p.lift_deg is not None and p.lift_s is not None and p.hold_s is not None
        assert p.release_s is not None and p.catch_s is not None
        L = math.radians(p.lift_deg)
        start = ctx.start_rad
        lift = Trajectory(
            (Piece(0.0, p.lift_s, quintic_coeffs(start, L, p.lift_s), "experiment release lift"),)
        )
        what = f"release lift (lift_deg = {p.lift_deg:g}, lift_s = {p.lift_s:g} s)"
        t = np.linspace(0.0, p.lift_s, 201)
        e = lift.elbow(t)
        check_motion(
            what,
            t,
            e.alpha,
            e.dalpha,
            e.ddalpha,
            bounds_rad=ctx.inner_rad,
            bounds_why=f"the patient's range of motion less {PREDICTION_MARGIN_DEG:g} deg",
            max_speed_rad_s=ctx.model.max_speed_rad_s,
            max_accel_rad_s2=ctx.model.max_accel_rad_s2,
            hint_range="lower lift_deg",
            hint_speed="lengthen lift_s",
            hint_accel="lengthen lift_s",
        )
        # the fall the emulator's servos make (braked by the back-emf at 0 V): the header's
        # prediction; the plan's check is the worst case above
        sim = simulate(
            ctx.model,
            lambda tt, th, om: np.zeros_like(th),
            L,
            p.release_s,
            ctx.dt_s,
            plant=ctx.plant,
        )
        steps = [ExperimentStep("lift", lift)]
        steps.append(ExperimentStep("hold", hold_trajectory(L, max(p.hold_s, 1e-3))))
        steps.append(ExperimentStep("release", hold_trajectory(L, p.release_s), release=True))
        end = float(sim.alpha_rad[0, -1])
        catch = Replan(None, ctx.move_speed_rad_s, hold_s=max(p.catch_s, 1e-3))
        steps.append(ExperimentStep("catch", catch.trajectory(end), replan=catch))
        steps.append(_return(ctx, end))
        fall = self.fall_speed_rad_s(ctx, L)
        nominal = {
            "phases": [
                {
                    **_peaks(
                        "release",
                        sim.t_s,
                        sim.alpha_rad[0],
                        sim.dalpha_rad_s[0],
                        sim.ddalpha_peak[0],
                    ),
                    "note": "the fall at 0 V (the servo braked by its back-emf, as cadel's emulator)",
                }
            ],
            "worst_case_fall_speed_deg_s": math.degrees(fall),
            "worst_case_lowest_deg": math.degrees(L - fall * (p.release_s + RELEASE_OVERHEAD_S)),
        }
        return [_RunSpec("", steps, nominal=nominal)]


#: The experiments by name (``cadel run --experiment NAME``).
EXPERIMENTS: dict[str, Any] = {
    e.name: e
    for e in (_PwmSteps(), _PwmChirp(), _BamSinT2(), _BamUpDown(), _BamMultisine(), _Release())
}
