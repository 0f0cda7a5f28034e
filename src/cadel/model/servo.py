"""The servo firmware's position loop: one law for the emulator and every prediction.

In its position modes a Dynamixel XL430 closes its own loop once per control tick
(1 ms, not published: :data:`cadel.hardware.xl430.ASSUMED_PID_PERIOD_S`) around its
encoder, in its own units (EM-INC ``x/position_pid_gain``; xl430-protocol2.md, section 3,
"Position controller, as the e-manual describes it in text"):

    e = goal - Present Position                                  [tick]
    I = clip(I + e, -C / KPI, C / KPI)      (0 when KPI = 0)     [tick]
    PWM = clip(KPP e + KPI I + KPD (e - e_prev) + FF, -C, C)     [PWM counts]

with ``KPP = KPP(TBL) / 128``, ``KPI = KPI(TBL) / 65536``, ``KPD = KPD(TBL) / 16`` in
the e-manual (the divisors a real servo uses may differ: Rhoban's BAM measured /256 for
an XL330's P gain, so they are parameters here), ``FF = KFF1 v + KFF2 a`` the profile's
feed-forward and ``C`` the PWM limit in effect.  The integrator is clamped so that its
term alone stays within the limit (anti-windup).

:class:`cadel.hardware.emulated_servo.EmulatedServo` runs this function every tick of
its firmware (scalars) and :func:`cadel.identify.replay.replay` runs it around the plant
for a batch of segments (arrays): there is one implementation of the servo's loop, as
:mod:`cadel.model._kernels` is the one of the plant.  Ticks and PWM counts are the
servo's own units, this module's edge; the callers convert (:mod:`cadel.units`).
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

__all__ = ["integral_limit", "clamp_integral", "position_loop"]

FloatArray = NDArray[np.float64]
T = TypeVar("T", float, FloatArray)


def integral_limit(ki: T, cap: T) -> T:
    """Bound of the integrator [tick or velocity units]: ``cap / ki``, 0 when ``ki <= 0``.

    Parameters
    ----------
    ki : float or ndarray
        Internal integral gain (table value / divisor), >= 0.
    cap : float or ndarray
        PWM limit in effect [PWM counts], >= 0.
    """
    if isinstance(ki, np.ndarray) or isinstance(cap, np.ndarray):
        k = np.asarray(ki, dtype=float)
        c = np.asarray(cap, dtype=float)
        out = np.zeros(np.broadcast(k, c).shape)
        np.divide(c, k, out=out, where=np.broadcast_to(k > 0, out.shape))
        return out
    return cap / ki if ki > 0 else 0.0


def clamp_integral(integ: T, ki: T | float, cap: T | float) -> T:
    """The integrator clamped to ``+-cap / ki`` (0 when ``ki <= 0``): the anti-windup of
    both of the firmware's loops (position and velocity)."""
    lim = integral_limit(ki, cap)  # type: ignore[type-var]
    if isinstance(integ, np.ndarray) or isinstance(lim, np.ndarray):
        return np.clip(integ, -lim, lim)
    return max(-lim, min(lim, integ)) if lim > 0 else 0.0


def position_loop(
    e: T,
    e_prev: T,
    integ: T,
    kpp: T | float,
    kpi: T | float,
    kpd: T | float,
    cap: T | float,
    feedforward: T | float = 0.0,
) -> tuple[T, T]:
    """One tick of the firmware's position PID (the module docstring's law).

    Parameters
    ----------
    e, e_prev : float or ndarray
        Position error of this tick and of the previous one [tick].
    integ : float or ndarray
        Integrator before this tick [tick].
    kpp, kpi, kpd : float or ndarray
        Internal gains (table value / divisor) [PWM counts per tick].
    cap : float or ndarray
        PWM limit in effect [PWM counts], >= 0 (the callers' Goal PWM and PWM Limit are;
        a negative one is not a limit).
    feedforward : float or ndarray
        The profile's feed-forward ``KFF1 v + KFF2 a`` [PWM counts].

    Returns
    -------
    pwm : float or ndarray
        Output of the loop, limited to ``+-cap`` [PWM counts].
    integ : float or ndarray
        Integrator after this tick [tick].

    Examples
    --------
    KPP(TBL) = 640 (/128: 5 counts per tick), 10 ticks of error, no I or D:

    >>> position_loop(10.0, 10.0, 0.0, 640 / 128, 0.0, 0.0, 885.0)
    (50.0, 0.0)
    """
    integ = clamp_integral(integ + e, kpi, cap)
    raw = kpp * e + kpi * integ + kpd * (e - e_prev) + feedforward
    if isinstance(raw, np.ndarray):
        pwm = np.clip(raw, -np.asarray(cap), np.asarray(cap))
    else:
        # as np.clip: a NaN stays NaN (min/max would saturate it)
        pwm = raw if raw != raw else max(-cap, min(cap, raw))
    return pwm, integ
