"""Time-domain specifications and the second-order prototype they imply (thesis section 3.1).

The closed loop is approximated by the dominant second-order prototype of thesis
eq. 3.2, ``T(s) = w_n^2 / (s^2 + 2 d w_n s + w_n^2)``.  From the 5 % settling time and
the overshoot this module derives the damping, the natural frequency, the gain
crossover (both the thesis's approximation and the exact prototype value, errata 8),
the phase margin (eq. 3.7) and the dominant pole pair (eq. 3.56).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cadel.errors import ConfigError

__all__ = ["Specs", "SecondOrderSpec", "second_order_spec", "damping_from_overshoot"]

#: Settling-time envelope constant of thesis eq. 3.3 (5 % band: ln(1/0.05) ~= 3).
SETTLING_CONSTANT = 3.0


@dataclass(frozen=True)
class Specs:
    """Closed-loop step-response specification.

    Attributes
    ----------
    settling_time_s : float
        5 % settling time ``t_s`` [s], > 0.  Default 0.15 s (thesis chapter 3).
    overshoot : float
        Peak overshoot ``M_p`` as a fraction of the step (0.05 = 5 %), in (0, 1).
        Default 0.05 (thesis chapter 3).
    """

    settling_time_s: float = 0.15
    overshoot: float = 0.05

    def __post_init__(self) -> None:
        ts, mp = self.settling_time_s, self.overshoot
        if not (isinstance(ts, (int, float)) and math.isfinite(ts) and ts > 0):
            raise ConfigError(f"specs.settling_time_s must be a finite number > 0, got {ts!r}")
        if not (isinstance(mp, (int, float)) and math.isfinite(mp) and 0 < mp < 1):
            raise ConfigError(f"specs.overshoot must be in (0, 1), got {mp!r}")
        object.__setattr__(self, "settling_time_s", float(ts))
        object.__setattr__(self, "overshoot", float(mp))

    def second_order(self) -> SecondOrderSpec:
        """The prototype parameters of this specification (see :func:`second_order_spec`)."""
        return second_order_spec(self)


@dataclass(frozen=True)
class SecondOrderSpec:
    """The second-order prototype derived from :class:`Specs`.

    Attributes
    ----------
    specs : Specs
        The specification it was derived from.
    damping : float
        Damping ratio ``delta`` [-] (errata 7).
    natural_frequency_rad_s : float
        ``w_n = 3/(delta t_s)`` [rad/s] (eq. 3.3).
    crossover_thesis_rad_s : float
        Gain crossover by the thesis approximation ``w_gc ~= w_n`` (eq. 3.5) [rad/s].
    crossover_exact_rad_s : float
        Exact crossover of the prototype open loop ``w_n^2/(s(s + 2 delta w_n))``:
        ``w_n sqrt(sqrt(1 + 4 delta^4) - 2 delta^2)`` [rad/s] (errata 8).
    phase_margin_rad : float
        Phase margin of the prototype, eq. 3.7 [rad].
    dominant_poles : ndarray of complex, shape (2,)
        ``-delta w_n +/- j w_n sqrt(1 - delta^2)`` [rad/s] (eq. 3.56), positive imaginary part first.
    """

    specs: Specs
    damping: float
    natural_frequency_rad_s: float
    crossover_thesis_rad_s: float
    crossover_exact_rad_s: float
    phase_margin_rad: float
    dominant_poles: NDArray[np.complex128]

    @property
    def decay_rate_rad_s(self) -> float:
        """``delta w_n`` [1/s], the real part magnitude of the dominant pair."""
        return self.damping * self.natural_frequency_rad_s

    def crossover(self, kind: str = "thesis") -> float:
        """The gain crossover [rad/s]: ``kind`` is ``"thesis"`` (``w_n``) or ``"exact"``."""
        if kind == "thesis":
            return self.crossover_thesis_rad_s
        if kind == "exact":
            return self.crossover_exact_rad_s
        raise ConfigError(f"crossover must be 'thesis' or 'exact', got {kind!r}")


def damping_from_overshoot(overshoot: float) -> float:
    """Damping ratio of the second-order prototype with peak overshoot ``overshoot``.

    Thesis eq. 3.6, corrected by errata 7: ``delta = -ln Mp / sqrt(pi^2 + ln^2 Mp)``
    (the inverse of eq. 3.4).

    Examples
    --------
    >>> round(damping_from_overshoot(0.05), 3)
    0.69
    """
    if not (math.isfinite(overshoot) and 0 < overshoot < 1):
        raise ConfigError(f"overshoot must be in (0, 1), got {overshoot!r}")
    ln_mp = math.log(overshoot)
    return -ln_mp / math.sqrt(math.pi**2 + ln_mp**2)


def second_order_spec(specs: Specs) -> SecondOrderSpec:
    """Derive the prototype parameters from a settling time and an overshoot.

    Parameters
    ----------
    specs : Specs
        Settling time [s] and overshoot [-].

    Returns
    -------
    SecondOrderSpec
        Damping, natural frequency [rad/s], both crossovers [rad/s], phase margin [rad]
        and the dominant poles [rad/s].

    Examples
    --------
    >>> s = second_order_spec(Specs(0.15, 0.05))
    >>> round(s.damping, 3), round(s.natural_frequency_rad_s, 2)
    (0.69, 28.98)
    """
    d = damping_from_overshoot(specs.overshoot)
    # thesis eq. 3.3: t_s ~= 3/(delta w_n) (an envelope approximation, errata 8)
    wn = SETTLING_CONSTANT / (d * specs.settling_time_s)
    root = math.sqrt(math.sqrt(1.0 + 4.0 * d**4) - 2.0 * d**2)
    # errata 8: exact crossover of the prototype loop w_n^2 / (s (s + 2 d w_n))
    wgc_exact = wn * root
    # thesis eq. 3.7: phase margin of the prototype loop
    pm = math.atan(2.0 * d / root)
    wd = wn * math.sqrt(1.0 - d**2)
    # thesis eq. 3.56: the dominant pair
    poles = np.array([complex(-d * wn, wd), complex(-d * wn, -wd)])
    return SecondOrderSpec(
        specs=specs,
        damping=d,
        natural_frequency_rad_s=wn,
        crossover_thesis_rad_s=wn,
        crossover_exact_rad_s=wgc_exact,
        phase_margin_rad=pm,
        dominant_poles=poles,
    )
