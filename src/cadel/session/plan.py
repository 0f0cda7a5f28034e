"""A session's plan: the scenario validated and planned before any motor moves.

:func:`prepare_session` checks the scenario, plans the motion of all cycles
(:func:`cadel.trajectory.plan_trajectory` refuses an unsafe one), designs the session's
controller at the session's rate and derives the device set-up and the safety limits.
Nothing here opens a port.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from cadel.config import Scenario
from cadel.errors import ConfigError, DesignError
from cadel.hardware.device import DeviceSetup
from cadel.hardware.safety import SafetyLimits
from cadel.hardware.xl430 import PositionGainConversion, position_gains_from_pid
from cadel.model.plant import DeviceModel
from cadel.trajectory.plan import Trajectory, plan_trajectory

if TYPE_CHECKING:
    from cadel.session.experiments import ExperimentRun

__all__ = ["SessionPlan", "prepare_session", "session_scenario", "max_passive_speed_rad_s"]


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
    experiment : ExperimentRun or None
        An identification experiment (``cadel run --experiment``,
        :mod:`cadel.session.experiments`): its phases replace the therapy cycles and
        ``trajectory`` is its planned motion.  None for a therapy session.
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
    experiment: ExperimentRun | None = None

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


def prepare_session(scenario: Scenario, *, motion: Trajectory | None = None) -> SessionPlan:
    """Validate and plan a session; raises before anything is opened or moved.

    ``motion``: a motion planned and checked elsewhere (an identification experiment's,
    :func:`cadel.session.experiments.plan_experiment`) instead of the scenario's
    ``[trajectory]``, which is then not planned.

    Raises
    ------
    ConfigError, TrajectoryError, DesignError
        For an invalid scenario, an unsafe motion, a controller that cannot be designed
        or a mode the controller does not support.
    """
    from cadel.control.factory import design_all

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
    # the whole session as one trajectory: its repetitions carry the cycles (and cycles=1,
    # or the session bounds would count them twice)
    sc_all = (
        scenario.with_overrides([f"trajectory.repetitions={reps}", "session.cycles=1"])
        if ses.cycles > 1
        else scenario
    )
    traj = plan_trajectory(sc_all, model) if motion is None else motion
    dt = 1.0 / ses.rate_hz
    name = ses.controller or (scenario.controllers[0].name if scenario.controllers else "")
    designed, gains = None, None
    if name:
        sc_rate = scenario.with_overrides([f"simulation.controller_rate_hz={ses.rate_hz!r}"])
        designed = design_all(sc_rate, model, [name])[0]
        if ses.mode == "pwm":
            _check_sampled_stability(designed, model, ses.rate_hz)
        _warm_up(designed.controller, len(ses.ids))
    if ses.mode == "position-stream":
        pid = designed.pid_gains if designed is not None else None
        if pid is None:
            raise ConfigError(
                f"session.mode 'position-stream' needs a PID design for the servos' PID; "
                f"controller {name!r} is method {designed.method if designed else None!r}"
            )
        gains = position_gains_from_pid(
            pid.kp,
            pid.ki,
            pid.kd,
            model.supply_voltage_v,
            divisors=dict(
                zip(
                    ("position_p_gain", "position_i_gain", "position_d_gain"),
                    model.position_gain_divisors,
                    strict=True,
                )
            ),
        )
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


def _check_sampled_stability(designed: Any, model: DeviceModel, rate_hz: float) -> None:
    """Refuse a pwm-mode controller whose sampled loop at the session's rate is unstable.

    The loop is the one the host runs: the controller as compiled at ``1/rate_hz`` on
    the zero-order-hold plant with the driver lag (:func:`cadel.control.analysis.
    sampled_closed_loop`), unsaturated, with no measurement delay (a real bus adds a
    fraction of a period, which only makes it worse).  A destabilising gain is refused
    before any motor moves, with the numbers to fix it.
    """
    from cadel.control.analysis import sampled_closed_loop

    loop = sampled_closed_loop(designed.controller, model.linearise(), delay_samples=0)
    if not loop.stable:
        raise DesignError(
            f"controller {designed.name!r} is unstable as the session runs it: its sampled loop at "
            f"session.rate_hz = {rate_hz:g} Hz has spectral radius {loop.spectral_radius:.3f} "
            f"(>= 1); raise session.rate_hz or choose another controller "
            f"('cadel design --set simulation.controller_rate_hz={rate_hz:g}' shows the loop)"
        )


def _warm_up(ctrl, n: int) -> None:
    """Compile (or load) the controller kernel now: a first-use compile inside the loop
    would stall a period by far more than the bus watchdog allows."""
    from cadel.control.base import Measurement, Reference

    ctrl.reset(n)
    ctrl.step(Measurement(np.zeros(n), np.zeros(n)), Reference.constant(np.zeros(n)))
    ctrl.reset(n)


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
