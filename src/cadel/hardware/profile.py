"""The XL430 profile generator: Goal Position -> position and velocity trajectories.

Units inside this module are the servo's own: position in ticks, time in ms, velocity in
ticks/ms, acceleration in ticks/ms^2.  The register units map onto them with the
e-manual's constant 64 (fact sheet section 3): ``t1 = 64 V/A`` and ``t2 = 64 dPos/V``
[ms] mean one Profile Velocity unit is 1/64 tick/ms and one velocity-based Profile
Acceleration unit is 1/4096 tick/ms^2 (the exact unit factors differ by < 0.1 %).

Profile types (velocity-based, XM2018 p.25): Profile Velocity 0 is a step; Profile
Acceleration 0 a rectangular (constant-speed) profile; otherwise triangular if the
peak speed ``sqrt(A dPos)`` of an accelerate-then-brake move does not exceed Profile
Velocity, trapezoidal if it does.  Time-based (Drive Mode bit 2): Profile Velocity is
the total time t3 [ms] and Profile Acceleration the acceleration time t1 [ms], clamped
to t3/2; t1 = t3/2 gives a triangle.

A new goal written during a move re-plans from the present trajectory position and
velocity, so the velocity stays continuous (EM-INC ``control_table_profile_velocity``):
the generator first brakes if it would overshoot or is moving away from the goal.  The
servo's jerk limiting is not modelled, so a move takes exactly t3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cadel.hardware.xl430 import MovingStatusBit

#: Profile Velocity unit [tick/ms] (e-manual constant 64).
TICKS_PER_MS_PER_VELOCITY_UNIT = 1.0 / 64.0
#: Velocity-based Profile Acceleration unit [tick/ms^2].
TICKS_PER_MS2_PER_ACCEL_UNIT = 1.0 / 4096.0


@dataclass(frozen=True)
class Segment:
    """Constant acceleration for ``duration_ms`` starting from ``(p0, v0)``."""

    t0_ms: float
    duration_ms: float
    p0: float
    v0: float
    accel: float

    def at(self, t_ms: float) -> tuple[float, float, float]:
        tau = min(max(t_ms - self.t0_ms, 0.0), self.duration_ms)
        return (
            self.p0 + self.v0 * tau + 0.5 * self.accel * tau * tau,
            self.v0 + self.accel * tau,
            self.accel,
        )

    @property
    def end_ms(self) -> float:
        return self.t0_ms + self.duration_ms


@dataclass(frozen=True)
class Profile:
    """A planned move: piecewise-constant-acceleration segments to ``goal``.

    Attributes
    ----------
    segments : tuple of Segment
        In time order; empty for a step.
    goal : float
        Final position [tick].
    kind : MovingStatusBit
        ``PROFILE_TRAPEZOIDAL``, ``PROFILE_TRIANGULAR``, ``PROFILE_RECTANGULAR`` or 0 (step).
    """

    segments: tuple[Segment, ...]
    goal: float
    kind: int

    @property
    def end_ms(self) -> float:
        """Time the trajectory reaches the goal [ms]."""
        return self.segments[-1].end_ms if self.segments else -math.inf

    def at(self, t_ms: float) -> tuple[float, float, float]:
        """Trajectory ``(position [tick], velocity [tick/ms], acceleration [tick/ms^2])``."""
        for seg in self.segments:
            if t_ms < seg.end_ms:
                return seg.at(t_ms)
        return self.goal, 0.0, 0.0

    def ongoing(self, t_ms: float) -> bool:
        """True while the trajectory has not reached the goal."""
        return t_ms < self.end_ms


def limits_from_registers(
    profile_velocity: int, profile_acceleration: int, distance: float, time_based: bool
) -> tuple[float, float]:
    """``(v_max [tick/ms], a_max [tick/ms^2])`` for a move of ``distance`` ticks.

    ``inf`` stands for "no limit" (register value 0).  In time-based mode the limits are
    those of a move from rest that takes exactly t3 = Profile Velocity ms with
    t1 = min(Profile Acceleration, t3/2) ms.
    """
    if not time_based:
        v = profile_velocity * TICKS_PER_MS_PER_VELOCITY_UNIT if profile_velocity else math.inf
        a = (
            profile_acceleration * TICKS_PER_MS2_PER_ACCEL_UNIT
            if profile_acceleration
            else math.inf
        )
        return v, a
    t3 = float(profile_velocity)
    if t3 <= 0 or distance <= 0:
        return math.inf, math.inf
    t1 = min(float(profile_acceleration), t3 / 2.0)
    v = distance / (t3 - t1)
    return v, (v / t1 if t1 > 0 else math.inf)


def plan(t0_ms: float, p0: float, v0: float, goal: float, v_max: float, a_max: float) -> Profile:
    """Plan a move from ``(p0, v0)`` at ``t0_ms`` to rest at ``goal``.

    Parameters
    ----------
    t0_ms : float
        Start time [ms].
    p0, v0 : float
        Present trajectory position [tick] and velocity [tick/ms].
    goal : float
        Target position [tick].
    v_max, a_max : float
        Speed and acceleration limits; ``inf`` for none.
    """
    if math.isinf(v_max):
        return Profile((), goal, 0)
    segs: list[Segment] = []
    t, p, v = t0_ms, p0, v0
    if math.isinf(a_max):
        dist = goal - p
        if dist == 0:
            return Profile((), goal, 0)
        d = math.copysign(v_max, dist)
        segs.append(Segment(t, abs(dist) / v_max, p, d, 0.0))
        return Profile(tuple(segs), goal, MovingStatusBit.PROFILE_RECTANGULAR)
    a = a_max
    dist = goal - p
    direction = 1.0 if dist > 0 else -1.0 if dist < 0 else (-1.0 if v > 0 else 1.0)
    # Brake first if moving away from the goal or unable to stop before it.
    stop_dist = v * v / (2 * a)
    if v * direction < 0 or (v != 0 and stop_dist > abs(dist)):
        dur = abs(v) / a
        acc = -math.copysign(a, v)
        segs.append(Segment(t, dur, p, v, acc))
        p, t = p + v * dur + 0.5 * acc * dur * dur, t + dur
        v = 0.0
        dist = goal - p
        direction = 1.0 if dist >= 0 else -1.0
    s = abs(dist)
    u = abs(v)  # speed along the direction of travel
    if s == 0 and u == 0:
        return Profile(tuple(segs), goal, (segs and MovingStatusBit.PROFILE_TRIANGULAR) or 0)
    # peak speed of an accelerate-then-brake move from speed u over s
    v_tri = math.sqrt(max(a * s + 0.5 * u * u, 0.0))
    if v_tri <= v_max:
        kind = MovingStatusBit.PROFILE_TRIANGULAR
        vp = v_tri
        cruise = 0.0
    else:
        kind = MovingStatusBit.PROFILE_TRAPEZOIDAL
        vp = v_max
        d_acc = abs(vp * vp - u * u) / (2 * a)
        d_dec = vp * vp / (2 * a)
        cruise = max(s - d_acc - d_dec, 0.0) / vp
    t_acc = abs(vp - u) / a
    acc1 = direction * (a if vp >= u else -a)
    for dur, acc in ((t_acc, acc1), (cruise, 0.0), (vp / a, -direction * a)):
        if dur > 0:
            segs.append(Segment(t, dur, p, direction * u, acc))
            p += direction * u * dur + 0.5 * acc * dur * dur
            u = abs(direction * u + acc * dur)
            t += dur
    return Profile(tuple(segs), goal, kind)


def plan_velocity(t0_ms: float, v0: float, goal_velocity: float, a_max: float) -> Profile:
    """Velocity-mode ramp from ``v0`` to ``goal_velocity`` [tick/ms] at ``a_max``.

    The returned profile's ``at`` gives the velocity; its position part is unused.
    """
    if math.isinf(a_max) or v0 == goal_velocity:
        return Profile((), 0.0, 0)
    dur = abs(goal_velocity - v0) / a_max
    acc = math.copysign(a_max, goal_velocity - v0)
    return Profile((Segment(t0_ms, dur, 0.0, v0, acc),), 0.0, MovingStatusBit.PROFILE_TRAPEZOIDAL)


def velocity_accel_limit(
    profile_acceleration: int, goal_velocity_ticks_ms: float, v0: float, time_based: bool
) -> float:
    """Acceleration [tick/ms^2] of the velocity-mode ramp (``inf`` = step).

    Velocity-based: Profile Acceleration units.  Time-based: the ramp lasts Profile
    Acceleration ms.
    """
    if profile_acceleration == 0:
        return math.inf
    if not time_based:
        return profile_acceleration * TICKS_PER_MS2_PER_ACCEL_UNIT
    dv = abs(goal_velocity_ticks_ms - v0)
    return dv / profile_acceleration if dv > 0 else math.inf
