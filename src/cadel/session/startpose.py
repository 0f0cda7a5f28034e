"""Checks of the start pose: before the torque goes on, and after it has been held."""

from __future__ import annotations

import math

import numpy as np

from cadel.hardware.device import DeviceState
from cadel.hardware.safety import SafetyMonitor, Violation
from cadel.kinds import Monitor
from cadel.session.loop import ControlLoop
from cadel.session.plan import SessionPlan

__all__ = ["SETTLE_HOLD_TOLERANCE_RAD", "check_settle", "start_violation", "precheck"]

#: The arm may move at most this much while the start pose is held [rad of elbow angle].
SETTLE_HOLD_TOLERANCE_RAD = math.radians(2.0)


def check_settle(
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
            Monitor.START_POSE,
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
                Monitor.START_POSE,
                f"implausible holding effort: servo {plan.setup.ids[k]} needs {float(v):.2f} V to hold "
                f"the arm at {math.degrees(alpha0):.1f} deg where the model expects {expect:.2f} V "
                f"(tolerance {tol:g} V); check that the forearm is in the cuffs, the cables are on "
                "their pulleys, the motor wiring and the calibration",
            )
    return None


def start_violation(plan: SessionPlan, loop: ControlLoop, state: DeviceState) -> Violation | None:
    """The start pose against the motion's start (``session.max_homing_deg``) and every
    monitor that needs no motion (motor agreement, range, errors, voltage ...)."""
    ses = plan.scenario.session
    alpha0 = loop.monitor.elbow_angle(state)
    a_start = plan.trajectory.start_angle_rad
    if not math.isfinite(alpha0) or abs(alpha0 - a_start) > math.radians(ses.max_homing_deg):
        shown = "unreachable" if not math.isfinite(alpha0) else f"{math.degrees(alpha0):.1f} deg"
        return Violation(
            Monitor.RANGE_OF_MOTION,
            f"start pose check failed: the elbow is at {shown}, the motion starts at "
            f"{math.degrees(a_start):.1f} deg (session.max_homing_deg = {ses.max_homing_deg:g})",
        )
    return loop.monitor.check(state, float(np.mean(state.position_rad)), alpha0, plan.dt_s)


def precheck(plan: SessionPlan, loop: ControlLoop) -> tuple[Violation | None, DeviceState | None]:
    """Read the servos with the torque still off and check the start pose (logged)."""
    state, problem, lost = loop.read()
    if state is None:
        v = loop.monitor.transaction_failed(problem, port_lost=lost)
        return v or Violation(
            Monitor.COMMUNICATION, f"communication failure at the start: {problem}"
        ), None
    loop.monitor.failed_in_a_row = 0
    v = start_violation(plan, loop, state)
    if v is not None:
        nan = math.nan
        loop.row("precheck", 0, 0.0, plan.dt_s, state, None, nan, nan, nan, nan)
    return v, state
