"""The servo's own position loop, measured: its P gain divisor from Goal Position, Present
Position and Present PWM.

Position-stream mode writes the servo's Position P Gain in the control table's units and
relies on the e-manual's conversion ``KPP = KPP(TBL) / 128`` (XL430 e-manual, Position
PID Gain; :data:`cadel.units.GAIN_DIVISORS`).  Rhoban's BAM (ICRA 2025) measured
``KPP(TBL) / 256`` on an XL330, so the divisor is a property of the firmware to measure,
not to take from the manual.  With the integral and derivative gains at 0 and no
feed-forward, the firmware's position law (e-manual's block diagram of the position
controller) is, at every 1 ms control tick::

    PWM = KPP(TBL) / divisor * (Goal Position - Present Position)      [PWM counts, tick]

until the output reaches Goal PWM (or PWM Limit).  Present PWM and Present Position are
read in one status packet, so a logged row gives one exact sample of that law: the
divisor is ``KPP(TBL) e / PWM`` for every unsaturated sample, and is found here by least
squares over all of them (:func:`cadel.identify.estimators.least_squares`, with its
standard error).  Every divisor of the e-manual is a power of two (128, 65536, 16: the
firmware shifts), as is BAM's 256, so the estimate is then named as the power of two
it is within ``EXACT_RELATIVE`` of: 128 and 256 are a factor 2 apart, a fit good to a
few tenths of a percent tells them apart without doubt.

The goal in effect at a read is the one written in the previous period (a period reads,
then writes); :func:`servo_position_gain` tries the goal of the same row and of the
previous row and keeps the one the law fits (the other leaves a residual of the size of
the goal's change per period), and says which.

Which position the firmware's law used is not published either: the position sampled at
the start of the control tick whose PWM is read (then Present Position, updated after
the tick, is a tick ahead of it, as in cadel's emulated firmware) or the one read.  With
the speed given, the fit is ``PWM = g (e + lag w)`` with ``w`` the speed in ticks per
1 ms tick, two parameters linear in ``(g, g lag)``: the gain is then the same whichever
order the firmware has, and ``position_lag_ticks`` says which it is (about 1 or 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cadel.errors import ConfigError
from cadel.identify.estimators import LinearFit, _vector, least_squares
from cadel.identify.logdata import IdentLog, position_gains_table
from cadel.units import GAIN_DIVISORS, PWM_FULL_SCALE, RAD_PER_TICK

#: The firmware's control tick [s] (e-manual: the position loop runs every 1 ms, the
#: assumption of :data:`cadel.hardware.emulated_servo.CONTROL_PERIOD_S`).
CONTROL_TICK_S = 1e-3

__all__ = [
    "ServoGainFit",
    "servo_position_gain",
    "servo_gain_fits",
    "MIN_ERROR_TICKS",
    "MIN_USABLE_SAMPLES",
]

FloatArray = NDArray[np.float64]

#: Samples whose position error is below this [tick] are not used: there the rounding of
#: Present PWM to a whole count (half a count) is a large part of the sample.
MIN_ERROR_TICKS = 3
#: Fewest usable samples (unsaturated, error >= MIN_ERROR_TICKS) for an estimate.
MIN_USABLE_SAMPLES = 20
#: Counts below Goal PWM (or PWM Limit) at which a sample counts as saturated.
SATURATION_MARGIN_COUNTS = 2
#: The estimate is named as a power of two when within this relative distance of it.
EXACT_RELATIVE = 0.02


@dataclass(frozen=True)
class ServoGainFit:
    """Result of :func:`servo_position_gain`.

    Attributes
    ----------
    divisor : float
        Estimated divisor of the P gain (internal gain = table value / divisor).
    divisor_stderr : float
        Its standard error (delta method from the gain's).
    divisor_exact : int or None
        The power of two the estimate is within EXACT_RELATIVE of (the firmware's
        divisors are powers of two); None when it is near none (then a warning says
        so).
    emanual_divisor : int
        The e-manual's divisor (128) for comparison.
    gain_counts_per_tick : float
        Estimated internal gain [PWM count / tick], ``p_gain_table / divisor``.
    gain_stderr : float
    goal_lag_periods : int
        0: the row's own goal was in effect at its read; 1: the previous row's.
    position_lag_ticks : float or None
        With the speed given: how many 1 ms ticks before the read the position of the
        law was taken (about 1: the tick's start; about 0: the position read); None
        without the speed.
    n_samples, n_used, n_saturated : int
        Rows given, rows used, rows left out at the output limit.
    residual_rms_counts : float
        RMS of the law's residual over the rows used [PWM count] (about 0.3 for the
        rounding of Present PWM alone).
    fit : LinearFit
        The least-squares fit of ``PWM = g e`` (or ``g e + g lag w`` with the speed).
    warnings : tuple of str
    """

    divisor: float
    divisor_stderr: float
    divisor_exact: int | None
    emanual_divisor: int
    gain_counts_per_tick: float
    gain_stderr: float
    goal_lag_periods: int
    position_lag_ticks: float | None
    n_samples: int
    n_used: int
    n_saturated: int
    residual_rms_counts: float
    fit: LinearFit
    warnings: tuple[str, ...]


def servo_position_gain(
    goal_rad: ArrayLike,
    present_rad: ArrayLike,
    present_pwm_duty: ArrayLike,
    p_gain_table: int,
    *,
    present_speed_rad_s: ArrayLike | None = None,
    pwm_cap_duty: float = 1.0,
    i_gain_table: int = 0,
    d_gain_table: int = 0,
) -> ServoGainFit:
    """Estimate the servo's Position P Gain divisor from a position-stream log.

    Parameters
    ----------
    goal_rad : array_like, shape (N,)
        Goal Position written each period [rad of the output shaft, the host's frame],
        the log's ``command_rad_k`` column.
    present_rad : array_like, shape (N,)
        Present Position read each period [rad, same frame], the log's ``theta_rad_k``.
    present_pwm_duty : array_like, shape (N,)
        Present PWM of the same reads as a fraction of full scale (885 counts), the
        log's ``pwm_duty_k``, in the same frame as the angles.
    p_gain_table : int
        Position P Gain written into the servo (control-table value, > 0).
    present_speed_rad_s : array_like, shape (N,), optional
        Present Velocity of the same reads [rad/s], the log's ``omega_rad_s_k``: with
        it the fit does not depend on which position the firmware's law used (see the
        module docstring); without it the law is fitted on the position read alone.
    pwm_cap_duty : float
        Goal PWM (or PWM Limit, the smaller) as a fraction of full scale: samples within
        SATURATION_MARGIN_COUNTS of it are left out.
    i_gain_table, d_gain_table : int
        Position I and D gains written; both must be 0 (their terms act between the
        reads, on sums and differences over 1 ms ticks a 100 Hz log does not hold).

    Returns
    -------
    ServoGainFit

    Raises
    ------
    ConfigError
        Arrays of different lengths or with non-finite values, a gain <= 0, I or D
        gains other than 0, fewer than MIN_USABLE_SAMPLES usable rows, or a law of the
        wrong sign (the PWM and the angles in different frames).
    """
    g = _vector("goal_rad", goal_rad)
    p = _vector("present_rad", present_rad, g.shape[0])
    pwm = _vector("present_pwm_duty", present_pwm_duty, g.shape[0]) * PWM_FULL_SCALE
    if isinstance(p_gain_table, bool) or not float(p_gain_table) > 0:
        raise ConfigError(f"p_gain_table must be a control-table gain > 0, got {p_gain_table!r}")
    for name, v in (("i_gain_table", i_gain_table), ("d_gain_table", d_gain_table)):
        if v != 0:
            raise ConfigError(
                f"{name} must be 0 to measure the P gain from a log, got {v!r}: the integral "
                "and derivative terms act on sums and differences over the servo's 1 ms ticks, "
                "which a log of its reads does not hold (run the bam-* experiments, P only)"
            )
    if not (math.isfinite(pwm_cap_duty) and 0 < pwm_cap_duty <= 1):
        raise ConfigError(f"pwm_cap_duty must be in (0, 1], got {pwm_cap_duty!r}")
    cap = pwm_cap_duty * PWM_FULL_SCALE - SATURATION_MARGIN_COUNTS
    # whole ticks: both angles are whole ticks from the calibrated zero (the host rounds
    # the goal to a tick when it writes it)
    goal_t = np.rint(g / RAD_PER_TICK)
    pres_t = np.rint(p / RAD_PER_TICK)
    w = (
        None
        if present_speed_rad_s is None
        else _vector("present_speed_rad_s", present_speed_rad_s, g.shape[0])
        * (CONTROL_TICK_S / RAD_PER_TICK)
    )
    names = ("gain_counts_per_tick",) if w is None else ("gain_counts_per_tick", "gain_x_lag")
    fits: list[tuple[int, LinearFit | None, int, int]] = []
    for lag in (0, 1):
        e = goal_t[: g.shape[0] - lag] - pres_t[lag:]
        y = pwm[lag:]
        unsat = np.abs(y) < cap
        use = unsat & (np.abs(e) >= MIN_ERROR_TICKS)
        n_used = int(np.count_nonzero(use))
        if n_used < MIN_USABLE_SAMPLES:
            fits.append((lag, None, n_used, int(np.count_nonzero(~unsat))))
            continue
        phi = e[use][:, None] if w is None else np.column_stack([e[use], w[lag:][use]])
        fits.append(
            (lag, least_squares(phi, y[use], names=names), n_used, int(np.count_nonzero(~unsat)))
        )
    usable = [(f[0], f[1], f[2], f[3]) for f in fits if f[1] is not None]
    if not usable:
        best = max(f[2] for f in fits)
        raise ConfigError(
            f"the servo's P gain cannot be measured: {best} rows have a position error of "
            f"at least {MIN_ERROR_TICKS} ticks below the output limit, {MIN_USABLE_SAMPLES} "
            "needed (a motion that keeps the servo following, as the bam-* experiments do)"
        )
    lag, best_fit, n_used, n_sat = min(usable, key=lambda f: f[1].sigma if f[1] else math.inf)
    assert best_fit is not None
    fit = best_fit
    gain, gain_se = float(fit.theta[0]), float(fit.stderr[0])
    if not gain > 0:
        raise ConfigError(
            f"the servo's P gain fits as {gain:.4g} counts/tick (not > 0): the PWM and the "
            "angles are not in the same frame (a reversed servo read in its own frame?)"
        )
    pos_lag = None if w is None else float(fit.theta[1]) / gain
    divisor = p_gain_table / gain
    divisor_se = divisor * gain_se / gain
    nearest = 2 ** max(0, round(math.log2(divisor))) if divisor > 0 else 1
    exact = int(nearest) if abs(divisor - nearest) <= EXACT_RELATIVE * nearest else None
    warnings = list(fit.warnings)
    if w is None:
        warnings.append(
            "fitted without the speed: the law is taken on the position read, so a servo "
            "whose PWM came from the position of the tick before reads a gain too large "
            "by its motion over that tick (pass present_speed_rad_s)"
        )
    other = [f for f in usable if f[0] != lag]
    if other and other[0][1] is not None and other[0][1].sigma < 2.0 * fit.sigma:
        warnings.append(
            "the goal of the same row and of the previous row fit about equally well "
            f"(residual {fit.sigma:.3g} and {other[0][1].sigma:.3g} counts): the goal hardly "
            "changes between periods, so the lag of the loop is not seen"
        )
    if exact is None:
        warnings.append(
            f"the divisor {divisor:.4g} +/- {divisor_se:.2g} is not a power of two: the "
            "servo is not a P-only position loop on this data (I or D gains, feed-forward, "
            "a profile, or a load the log does not show)"
        )
    return ServoGainFit(
        divisor=divisor,
        divisor_stderr=divisor_se,
        divisor_exact=exact,
        emanual_divisor=int(GAIN_DIVISORS["position_p_gain"]),
        gain_counts_per_tick=gain,
        gain_stderr=gain_se,
        goal_lag_periods=lag,
        position_lag_ticks=pos_lag,
        n_samples=int(g.shape[0]),
        n_used=n_used,
        n_saturated=n_sat,
        residual_rms_counts=float(fit.sigma),
        fit=fit,
        warnings=tuple(warnings),
    )


def servo_gain_fits(log: IdentLog) -> tuple[ServoGainFit, ...] | None:
    """:func:`servo_position_gain` of each motor of a position-stream log, or None.

    None for a log of another mode, or whose servos ran with a Position I or D gain
    (the log header's ``gains_table``; the ``bam-*`` experiments run P only).  The P gain
    is the row's ``servo_p_gain_table`` (an experiment's column) or the header's; the
    rows used are the usable ones (:attr:`IdentLog.usable`); the output cap is
    ``session.pwm_limit``.

    Raises
    ------
    ConfigError
        As :func:`servo_position_gain` (e.g. too little motion to measure).
    """
    if log.mode != "position-stream":
        return None
    gains: dict[str, int] = position_gains_table(log) or {}
    if gains.get("position_i_gain", 0) or gains.get("position_d_gain", 0):
        return None
    col = log.extra.get("servo_p_gain_table")
    kps = {float(v) for v in col[np.isfinite(col)]} if col is not None else set()
    if not kps and "position_p_gain" in gains:
        kps = {float(gains["position_p_gain"])}
    if len(kps) != 1:
        return None  # no gain, or several in one log: not a single law to fit
    kp = int(kps.pop())
    rows = log.usable & np.all(np.isfinite(log.command), axis=1)
    return tuple(
        servo_position_gain(
            log.command[rows, m],
            log.theta_rad[rows, m],
            log.pwm_duty[rows, m],
            kp,
            present_speed_rad_s=log.omega_rad_s[rows, m],
            pwm_cap_duty=float(log.scenario.session.pwm_limit),
        )
        for m in range(log.n_motors)
    )
