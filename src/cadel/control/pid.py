"""PID design: frequency response at the crossover, polynomial matching, filter, anti-windup.

Convention: ``u = C(s) (theta_ref - theta)`` with
``C(s) = K_p + K_i/s + K_d s F(s)`` where ``F(s) = w_c^2 / (s^2 + 2 zeta_f w_c s + w_c^2)``
is the second-order derivative filter of thesis eq. 3.9 (with its own damping
``zeta_f``, errata 11) or ``F = 1`` without a filter.  Gains are in V/rad, V/(rad*s)
and V*s/rad on the motor shaft.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import control as ct
import numpy as np
from numpy.typing import ArrayLike, NDArray

from cadel.control._linalg import as_poles, frequency_response, second_order_coefficients
from cadel.control.specs import SecondOrderSpec
from cadel.errors import ConfigError, DesignError
from cadel.model.linear import LinearPlant

__all__ = [
    "DerivativeFilter",
    "PidGains",
    "PidFrequencyDesign",
    "PidPolynomialDesign",
    "THESIS_PID",
    "DEFAULT_FILTER_CUTOFF_FACTOR",
    "design_pid_frequency",
    "design_pid_polynomial",
    "pid_polynomial_poles",
    "default_anti_windup_gain",
]

#: Default derivative-filter cutoff as a multiple of the design crossover: a decade
#: above ``w_gc`` the filter costs about 8 degrees of phase at ``w_gc`` (for zeta_f = 1/sqrt 2),
#: and it still cuts the quantisation noise of the 4096-step encoder above ~300 rad/s.
DEFAULT_FILTER_CUTOFF_FACTOR = 10.0

_STRUCTURES = ("pid", "pi", "pd")


@dataclass(frozen=True)
class DerivativeFilter:
    """Second-order derivative filter ``s F(s) = w_c^2 s / (s^2 + 2 zeta_f w_c s + w_c^2)`` (eq. 3.9).

    Attributes
    ----------
    cutoff_rad_s : float
        ``w_c`` [rad/s], > 0; the -3 dB point only when ``damping = 1/sqrt(2)`` (errata 11).
    damping : float
        Filter damping ``zeta_f`` [-], > 0, default ``1/sqrt(2)`` (Butterworth: flattest
        pass band, -3 dB at ``w_c``).  Independent of the loop damping (errata 11).
    """

    cutoff_rad_s: float
    damping: float = 1.0 / math.sqrt(2.0)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cutoff_rad_s) and self.cutoff_rad_s > 0):
            raise ConfigError(
                f"derivative filter cutoff_rad_s must be > 0, got {self.cutoff_rad_s!r}"
            )
        if not (math.isfinite(self.damping) and self.damping > 0):
            raise ConfigError(f"derivative filter damping must be > 0, got {self.damping!r}")

    def response(self, omega_rad_s: float) -> complex:
        """``F(j w)`` (the low-pass factor, without the differentiating ``s``)."""
        wc, z = self.cutoff_rad_s, self.damping
        s = 1j * omega_rad_s
        return wc**2 / (s * s + 2 * z * wc * s + wc**2)


@dataclass(frozen=True)
class PidGains:
    """PID gains with the optional derivative filter and back-calculation anti-windup.

    Attributes
    ----------
    kp : float
        Proportional gain [V/rad].
    ki : float
        Integral gain [V/(rad*s)]; 0 for a PD.
    kd : float
        Derivative gain [V*s/rad]; 0 for a PI.
    derivative_filter : DerivativeFilter or None
        Filter of the derivative (eq. 3.9); ``None`` differentiates by using the
        measured velocity (``K_d (dtheta_ref - omega_meas)``).
    anti_windup_gain : float or None
        Back-calculation gain ``K_aw = 1/T_t`` [1/s] of thesis Fig. 3.1 / ITMO eq. 15:
        the integral action ``x_I`` [V] obeys ``x_I' = K_i e + K_aw (u - v)`` where ``v``
        is the unsaturated and ``u`` the saturated command.  ``None`` uses
        :func:`default_anti_windup_gain`; 0 disables anti-windup.
    """

    kp: float
    ki: float = 0.0
    kd: float = 0.0
    derivative_filter: DerivativeFilter | None = None
    anti_windup_gain: float | None = None

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val >= 0):
                raise ConfigError(f"pid.{name} must be a finite number >= 0, got {val!r}")
        aw = self.anti_windup_gain
        if aw is not None and not (math.isfinite(aw) and aw >= 0):
            raise ConfigError(f"pid.anti_windup_gain must be a finite number >= 0, got {aw!r}")

    @property
    def integral_time_s(self) -> float:
        """``T_i = K_p/K_i`` [s] (inf for a PD)."""
        return self.kp / self.ki if self.ki > 0 else math.inf

    @property
    def derivative_time_s(self) -> float:
        """``T_d = K_d/K_p`` [s]."""
        return self.kd / self.kp if self.kp > 0 else math.inf

    @property
    def structure(self) -> str:
        """``"pid"``, ``"pi"``, ``"pd"`` or ``"p"``."""
        return "p" + ("i" if self.ki > 0 else "") + ("d" if self.kd > 0 else "")

    def effective_anti_windup_gain(self) -> float:
        """The anti-windup gain in use [1/s] (the default when ``anti_windup_gain`` is None)."""
        if self.anti_windup_gain is not None:
            return float(self.anti_windup_gain)
        return default_anti_windup_gain(self)

    def response(self, omega_rad_s: float) -> complex:
        """``C(j w)`` [V/rad]."""
        s = 1j * omega_rad_s
        f = 1.0 if self.derivative_filter is None else self.derivative_filter.response(omega_rad_s)
        return self.kp + self.ki / s + self.kd * s * f

    def transfer_function(self) -> ct.TransferFunction:
        """``C(s)`` as a python-control transfer function (improper when unfiltered with K_d > 0)."""
        s = ct.tf("s")
        c = ct.tf([self.kp], [1.0])
        if self.ki > 0:
            c = c + self.ki / s
        if self.kd > 0:
            if self.derivative_filter is None:
                c = c + ct.tf([self.kd, 0.0], [1.0])
            else:
                wc, z = self.derivative_filter.cutoff_rad_s, self.derivative_filter.damping
                c = c + ct.tf([self.kd * wc**2, 0.0], [1.0, 2 * z * wc, wc**2])
        return c

    def with_filter(self, derivative_filter: DerivativeFilter | None) -> PidGains:
        """The same gains with another derivative filter."""
        return replace(self, derivative_filter=derivative_filter)


#: The thesis's PID (chapter 4): ``T_i/T_d = 4.000``.  No filter or anti-windup gain
#: is attached; the factory adds the default filter and anti-windup.
THESIS_PID = PidGains(kp=11.778, ki=199.72, kd=0.17364)


def default_anti_windup_gain(gains: PidGains) -> float:
    """Default back-calculation gain ``K_aw = 1/T_t`` [1/s].

    Åström & Hägglund (*Advanced PID Control*, 2006, sec. 3.5) advise a tracking time
    ``T_t`` between ``T_d`` and ``T_i`` and suggest ``T_t = sqrt(T_i T_d)`` for a PID; a
    PI (no ``T_d``) uses ``T_t = T_i``.  Faster resetting (smaller ``T_t``) lets noise
    reset the integrator, slower lets it wind up.  A PD has no integrator: 0.
    """
    if gains.ki <= 0:
        return 0.0
    ti = gains.integral_time_s
    if gains.kd > 0:
        return 1.0 / math.sqrt(ti * gains.derivative_time_s)
    return 1.0 / ti


@dataclass(frozen=True)
class PidFrequencyDesign:
    """Result of :func:`design_pid_frequency`.

    Attributes
    ----------
    gains : PidGains
        The designed gains (with the filter passed in).
    crossover_rad_s : float
        Design gain crossover ``w_gc`` [rad/s].
    phase_margin_rad : float
        Design phase margin ``phi_m`` [rad].
    delta_gain : float
        ``Delta K = 1/|P(j w_gc)|`` [V/rad].
    delta_phase_rad : float
        ``Delta phi = -pi + phi_m - angle P(j w_gc)`` [rad], the phase C must add.
    alpha : float
        ``T_i/T_d`` used (nan for PI/PD).
    """

    gains: PidGains
    crossover_rad_s: float
    phase_margin_rad: float
    delta_gain: float
    delta_phase_rad: float
    alpha: float


def _wrap(phase: float) -> float:
    """Phase wrapped to (-pi, pi]."""
    return float(math.atan2(math.sin(phase), math.cos(phase)))


def design_pid_frequency(
    plant: LinearPlant,
    crossover_rad_s: float,
    phase_margin_rad: float,
    *,
    alpha: float = 4.0,
    structure: str = "pid",
    derivative_filter: DerivativeFilter | None = None,
    include_filter_phase: bool = True,
    anti_windup_gain: float | None = None,
) -> PidFrequencyDesign:
    """PID from a gain crossover and a phase margin (thesis eq. 3.11-3.13, corrected).

    The loop must satisfy ``L(j w_gc) = C(j w_gc) P(j w_gc) = e^{j(-pi + phi_m)}`` (eq. 3.11),
    i.e. ``C(j w_gc) = Delta K e^{j Delta phi}`` (eq. 3.12 with the j of errata 9).

    Parameters
    ----------
    plant : LinearPlant
        Any plant; ``P(j w)`` is evaluated from its A, B, C.
    crossover_rad_s : float
        ``w_gc`` [rad/s], > 0.
    phase_margin_rad : float
        ``phi_m`` [rad], in (0, pi).
    alpha : float
        ``T_i/T_d`` closing the PID's third degree of freedom (errata 10), > 0; default 4
        (the ratio of the thesis gains and the Ziegler-Nichols rule).
    structure : {"pid", "pi", "pd"}
        A PI can add only phase lag (``Delta phi < 0``), a PD only lead (``Delta phi > 0``).
    derivative_filter : DerivativeFilter or None
        Filter attached to the result.
    include_filter_phase : bool
        When True (default) the filter's gain and phase at ``w_gc`` are part of the
        design, so the filtered loop meets ``w_gc`` and ``phi_m`` exactly.
    anti_windup_gain : float or None
        Stored in the gains (None: the default of :func:`default_anti_windup_gain`).

    Returns
    -------
    PidFrequencyDesign

    Raises
    ------
    DesignError
        When the structure cannot supply ``Delta phi`` with positive gains
        (``cos Delta phi <= 0``, or the wrong sign for a PI/PD).
    """
    if structure not in _STRUCTURES:
        raise ConfigError(f"structure must be one of {_STRUCTURES}, got {structure!r}")
    if not (math.isfinite(crossover_rad_s) and crossover_rad_s > 0):
        raise ConfigError(f"crossover_rad_s must be a finite number > 0, got {crossover_rad_s!r}")
    if not (math.isfinite(phase_margin_rad) and 0 < phase_margin_rad < math.pi):
        raise ConfigError(f"phase_margin_rad must be in (0, pi), got {phase_margin_rad!r}")
    if not (math.isfinite(alpha) and alpha > 0):
        raise ConfigError(f"alpha must be a finite number > 0, got {alpha!r}")
    w = crossover_rad_s
    p = frequency_response(plant, w)
    if abs(p) == 0:
        raise DesignError(
            f"plant gain is zero at the crossover {w:.6g} rad/s; no controller can cross there"
        )
    dk = 1.0 / abs(p)
    # thesis eq. 3.12 with Delta phi = -pi + phi_m - angle P (errata 9)
    dphi = _wrap(-math.pi + phase_margin_rad - float(np.angle(p)))
    dphi_deg = math.degrees(dphi)
    if math.cos(dphi) <= 1e-9:
        raise DesignError(
            f"the controller must add {dphi_deg:.1f} deg of phase at {w:.4g} rad/s, outside (-90, 90) deg "
            f"that a {structure.upper()} with positive gains can give; lower the crossover or the phase margin"
        )
    if structure == "pi" and dphi >= 0:
        raise DesignError(
            f"a PI only adds phase lag but {dphi_deg:.1f} deg of lead is needed at {w:.4g} rad/s; use structure 'pid' or 'pd'"
        )
    if structure == "pd" and dphi <= 0:
        raise DesignError(
            f"a PD only adds phase lead but {dphi_deg:.1f} deg of lag is needed at {w:.4g} rad/s; use structure 'pid' or 'pi'"
        )
    f = 1.0 + 0j
    if derivative_filter is not None and include_filter_phase:
        f = derivative_filter.response(w)
    # derivative term per unit T_d: K_p T_d (j w F) = K_p T_d (a + j b)
    jwf = 1j * w * f
    a, b = jwf.real, jwf.imag
    t = math.tan(dphi)
    if structure == "pi":
        # thesis eq. 3.13 corrected (errata 10) with K_d = 0: K_i = -w Delta K sin(Delta phi)
        kp = dk * math.cos(dphi)
        ki = -w * dk * math.sin(dphi)
        kd = 0.0
        alpha_used = math.nan
    elif structure == "pd":
        # 1 + T_d (a + j b) has phase Delta phi: T_d (b - a tan) = tan
        den = b - a * t
        if den <= 0:
            raise DesignError(
                f"the filtered PD cannot add {dphi_deg:.1f} deg at {w:.4g} rad/s; raise the filter cutoff"
            )
        td = t / den
        c = 1.0 + td * jwf
        kp = dk / abs(c)
        ki, kd = 0.0, kp * td
        alpha_used = math.nan
    else:
        # errata 10: K_p = Delta K cos(Delta phi), K_d w - K_i/w = Delta K sin(Delta phi),
        # closed by T_i = alpha T_d.  With the filter the phase condition on
        # 1 - j/(w alpha T_d) + T_d (a + j b) is the quadratic
        # (b - a tan) T_d^2 - tan T_d - 1/(w alpha) = 0, which for F = 1 (a = 0, b = w) gives
        # T_d = (tan + sqrt(tan^2 + 4/alpha)) / (2 w) as in errata 10.
        qa = b - a * t
        if qa <= 0:
            raise DesignError(
                f"the filtered PID cannot add {dphi_deg:.1f} deg at {w:.4g} rad/s; raise the filter cutoff"
            )
        td = (t + math.sqrt(t * t + 4.0 * qa / (w * alpha))) / (2.0 * qa)
        ti = alpha * td
        c = 1.0 - 1j / (w * ti) + td * jwf
        kp = dk / abs(c)  # = Delta K cos(Delta phi) when F = 1
        ki, kd = kp / ti, kp * td
        alpha_used = alpha
    c_check = 1.0 + (ki / kp) / (1j * w) + (kd / kp) * jwf
    if abs(_wrap(float(np.angle(c_check)) - dphi)) > 1e-6 or kp <= 0:
        raise DesignError(
            f"the {structure.upper()} has no positive solution adding {dphi_deg:.1f} deg at {w:.4g} rad/s"
        )
    gains = PidGains(
        kp=kp, ki=ki, kd=kd, derivative_filter=derivative_filter, anti_windup_gain=anti_windup_gain
    )
    return PidFrequencyDesign(
        gains=gains,
        crossover_rad_s=w,
        phase_margin_rad=phase_margin_rad,
        delta_gain=dk,
        delta_phase_rad=dphi,
        alpha=alpha_used,
    )


@dataclass(frozen=True)
class PidPolynomialDesign:
    """Result of :func:`design_pid_polynomial`.

    Attributes
    ----------
    gains : PidGains
        The designed gains.
    poles : ndarray of complex, shape (3,) or (2,)
        Requested closed-loop poles (unfiltered derivative) [rad/s].
    characteristic_polynomial : ndarray, shape (4,) or (3,)
        Monic coefficients, highest power first.
    """

    gains: PidGains
    poles: NDArray[np.complex128]
    characteristic_polynomial: NDArray[np.float64]


def pid_polynomial_poles(
    spec: SecondOrderSpec, real_pole_factor: float = 5.0
) -> NDArray[np.complex128]:
    """Dominant pair of eq. 3.56 plus a real pole at ``-real_pole_factor * delta * w_n``.

    Parameters
    ----------
    spec : SecondOrderSpec
    real_pole_factor : float
        > 1; default 5, far enough to leave the pair dominant.

    Returns
    -------
    ndarray of complex, shape (3,) [rad/s]
    """
    if not (math.isfinite(real_pole_factor) and real_pole_factor > 0):
        raise ConfigError(f"real_pole_factor must be a finite number > 0, got {real_pole_factor!r}")
    return np.concatenate([spec.dominant_poles, [-real_pole_factor * spec.decay_rate_rad_s + 0j]])


def design_pid_polynomial(
    plant: LinearPlant,
    poles: ArrayLike,
    *,
    derivative_filter: DerivativeFilter | None = None,
    anti_windup_gain: float | None = None,
) -> PidPolynomialDesign:
    """PID (3 poles) or PD (2 poles) by characteristic-polynomial matching.

    For ``P(s) = b/(s^2 + a_1 s + a_0)`` (the two-state motor plant: ``b = k_m/T_m``,
    ``a_1 = 1/T_m``, ``a_0 = K_l/I``) and ``C(s) = K_p + K_i/s + K_d s`` the closed
    loop has ``s^3 + (a_1 + b K_d) s^2 + (a_0 + b K_p) s + b K_i`` (ITMO "Control design
    for industrial robots", eq. 5); a PD gives ``s^2 + (a_1 + b K_d) s + a_0 + b K_p``
    (eq. 2).  The derivative filter is not part of the match (it is placed a decade
    above, see :data:`DEFAULT_FILTER_CUTOFF_FACTOR`); the analysis reports the actual poles.

    Parameters
    ----------
    plant : LinearPlant
        Two-state plant without finite zeros (use ``plant.reduced()``).
    poles : array_like, shape (3,) or (2,)
        Desired closed-loop poles [rad/s].

    Raises
    ------
    DesignError
        When a gain would be negative (a pole set too slow for the plant's own damping).
    """
    p = as_poles(poles)
    if p.size not in (2, 3):
        raise ConfigError(f"poles must hold 3 values (PID) or 2 (PD), got {p.size}")
    b, a1, a0 = second_order_coefficients(plant)
    coeffs = np.real(np.poly(p))
    if p.size == 3:
        kd = (coeffs[1] - a1) / b
        kp = (coeffs[2] - a0) / b
        ki = coeffs[3] / b
    else:
        kd = (coeffs[1] - a1) / b
        kp = (coeffs[2] - a0) / b
        ki = 0.0
    for name, val in (("kp", kp), ("ki", ki), ("kd", kd)):
        if val < 0:
            raise DesignError(
                f"polynomial matching gives {name} = {val:.4g} < 0 for poles {np.round(p, 4).tolist()}; "
                f"the pole sum must exceed the plant's 1/T_m = {a1:.4g} rad/s (move the real pole further left)"
            )
    gains = PidGains(
        kp=kp, ki=ki, kd=kd, derivative_filter=derivative_filter, anti_windup_gain=anti_windup_gain
    )
    return PidPolynomialDesign(gains=gains, poles=p, characteristic_polynomial=coeffs)
