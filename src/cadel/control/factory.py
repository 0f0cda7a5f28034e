"""Design a controller from a plain ``[[controllers]]`` table of a scenario.

Every table names its ``method`` and parameters; :func:`validate_controller_spec`
checks it without designing, :func:`design_controller` designs and compiles it into
a :class:`~cadel.control.base.LinearController`.  Defaults (all documented in
:data:`COMMON_KEYS` and :data:`METHOD_KEYS`):

* specification ``settling_time_s = 0.15`` s and ``overshoot = 0.05`` (the thesis's);
* PID derivative filter at ``10 w_gc`` with damping ``1/sqrt 2``; anti-windup on with
  ``K_aw = 1/sqrt(T_i T_d)`` (Åström-Hägglund);
* servo exosystem ``"constant+sine"`` with ``w_0 = 2 pi / 6 s`` (one 6 s flexion-extension
  cycle, errata 13: set it from the trajectory's cycle), Luenberger observer at
  ``5 w_n``, internal-model anti-windup with poles at ``-delta w_n``.

Example
-------
>>> from cadel.model.linear import motor_plant
>>> d = design_controller({"name": "pid", "method": "pid-frequency"}, motor_plant(0.532, 0.0086),
...                       dt_s=0.001, u_max_v=12.0)
>>> d.controller.n_states
3
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cadel.control.base import DISCRETIZATIONS, LinearController
from cadel.control.feedforward import Feedforward
from cadel.control.observer import derivative_estimator, luenberger_observer, observer_poles
from cadel.control.pid import (
    DEFAULT_FILTER_CUTOFF_FACTOR,
    THESIS_PID,
    DerivativeFilter,
    PidGains,
    design_pid_frequency,
    design_pid_polynomial,
    pid_polynomial_poles,
)
from cadel.control.poles import STANDARD_POLYNOMIALS, THESIS_EIGENVALUES, poles_from_specs, standard_polynomial_poles
from cadel.control.realize import pid_controller, servo_controller
from cadel.control.servo import EXOSYSTEM_NAMES, exosystem_from_name
from cadel.control.specs import SecondOrderSpec, Specs
from cadel.control.statefeedback import (
    THESIS_LQR,
    LqrWeights,
    ServoDesign,
    bryson_weights,
    design_servo_lqr,
    design_servo_poles,
)
from cadel.errors import ConfigError
from cadel.model.linear import LinearPlant

__all__ = [
    "METHODS",
    "COMMON_KEYS",
    "METHOD_KEYS",
    "DEFAULT_EXOSYSTEM_FREQUENCY_RAD_S",
    "DesignedController",
    "design_controller",
    "validate_controller_spec",
]

#: 2*pi / 6 s: one flexion-extension cycle of 3 s out and 3 s back (errata 13).
DEFAULT_EXOSYSTEM_FREQUENCY_RAD_S = 2.0 * math.pi / 6.0

_MISSING = object()


# ----------------------------------------------------------------------------- checks
def _num(lo: float | None = None, hi: float | None = None, lo_open: bool = True, hi_open: bool = True,
         optional: bool = False) -> Callable[[str, Any], Any]:
    def check(where: str, v: Any) -> Any:
        if v is None and optional:
            return None
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        if ok and lo is not None:
            ok = v > lo if lo_open else v >= lo
        if ok and hi is not None:
            ok = v < hi if hi_open else v <= hi
        if not ok:
            if lo is not None and hi is not None:
                rng = f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
            elif lo is not None:
                rng = f"a finite number {'>' if lo_open else '>='} {lo:g}"
            else:
                rng = "a finite number"
            raise ConfigError(f"{where} must be {rng}, got {v!r}")
        return float(v)
    return check


def _bool(where: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise ConfigError(f"{where} must be true or false, got {v!r}")
    return v


def _choice(*options: str) -> Callable[[str, Any], str]:
    def check(where: str, v: Any) -> str:
        if v not in options:
            raise ConfigError(f"{where} must be one of {', '.join(repr(o) for o in options)}, got {v!r}")
        return str(v)
    return check


def _int(lo: int, hi: int) -> Callable[[str, Any], int]:
    def check(where: str, v: Any) -> int:
        if not (isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi):
            raise ConfigError(f"{where} must be an integer in [{lo}, {hi}], got {v!r}")
        return int(v)
    return check


def _str(where: str, v: Any) -> str:
    if not (isinstance(v, str) and v.strip()):
        raise ConfigError(f"{where} must be a non-empty string, got {v!r}")
    return v


def _poles(where: str, v: Any) -> Any:
    """Poles as numbers, ``[re, im]`` pairs (TOML has no complex) or strings like ``"-1+2j"``."""
    if v is None:
        return None
    if not isinstance(v, (list, tuple)) or not v:
        raise ConfigError(f"{where} must be a non-empty list of poles, got {v!r}")
    out = []
    for i, p in enumerate(v):
        try:
            if isinstance(p, str):
                c = complex(p.replace(" ", "").replace("i", "j"))
            elif isinstance(p, (list, tuple)) and len(p) == 2:
                c = complex(float(p[0]), float(p[1]))
            elif isinstance(p, (int, float)) and not isinstance(p, bool):
                c = complex(p)
            else:
                raise ValueError
        except (TypeError, ValueError):
            raise ConfigError(f"{where}[{i}] must be a number, a [re, im] pair or a string like '-1+2j', got {p!r}") from None
        if not (math.isfinite(c.real) and math.isfinite(c.imag) and c.real < 0):
            raise ConfigError(f"{where}[{i}] must have a finite negative real part, got {p!r}")
        out.append(c)
    arr = np.array(out)
    for i, c in enumerate(arr):
        if c.imag != 0 and np.min(np.abs(arr - np.conj(c))) > 1e-9 * abs(c):
            raise ConfigError(f"{where}[{i}] = {c} needs its complex conjugate in the list")
    return arr


def _positive_list(where: str, v: Any) -> Any:
    if v is None:
        return None
    if not isinstance(v, (list, tuple)) or not v:
        raise ConfigError(f"{where} must be a non-empty list of numbers > 0, got {v!r}")
    for i, x in enumerate(v):
        if not (isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0):
            raise ConfigError(f"{where}[{i}] must be a finite number > 0, got {x!r}")
    return np.array(v, dtype=float)


def _q_matrix(where: str, v: Any) -> Any:
    if not isinstance(v, (list, tuple)) or not v:
        raise ConfigError(f"{where} must be a list (the diagonal) or a list of rows, got {v!r}")
    try:
        arr = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{where} must hold numbers only, got {v!r}") from None
    if arr.ndim == 1:
        if np.any(arr < 0) or not np.all(np.isfinite(arr)):
            raise ConfigError(f"{where} diagonal must be finite numbers >= 0, got {v!r}")
        return np.diag(arr)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
        raise ConfigError(f"{where} must be square, got shape {arr.shape}")
    return arr


@dataclass(frozen=True)
class _Key:
    check: Callable[[str, Any], Any]
    default: Any
    doc: str


_num_pos = _num(0.0)
_opt_pos = _num(0.0, optional=True)

#: Keys every method accepts: ``name -> (check, default, doc)``.
COMMON_KEYS: dict[str, _Key] = {
    "name": _Key(_str, _MISSING, "label (required)"),
    "method": _Key(_str, _MISSING, "design method (required), one of METHODS"),
    "settling_time_s": _Key(_num_pos, 0.15, "5 % settling time [s] (thesis)"),
    "overshoot": _Key(_num(0.0, 1.0), 0.05, "overshoot fraction (thesis 5 %)"),
    "feedforward": _Key(_bool, False, "add model-inversion feed-forward (ITMO tracking control)"),
    "gravity_compensation": _Key(_bool, False, "add u_g = volts_per_nm * load_torque_ref (ITMO eq. 35)"),
    "feedforward_load_stiffness": _Key(
        lambda w, v: None if v is None else _bool(w, v), None,
        "invert the load stiffness too; default: only when gravity compensation is off"),
    "discretization": _Key(_choice(*DISCRETIZATIONS), "zoh", "'zoh' (exact) or 'tustin'"),
}

_PID_KEYS: dict[str, _Key] = {
    "derivative_filter": _Key(_bool, True, "filter the derivative (eq. 3.9); false uses the measured velocity"),
    "filter_cutoff_rad_s": _Key(_opt_pos, None, "filter cutoff [rad/s]; default filter_cutoff_factor * w_gc"),
    "filter_cutoff_factor": _Key(_num_pos, DEFAULT_FILTER_CUTOFF_FACTOR, "cutoff as a multiple of w_gc (10)"),
    "filter_damping": _Key(_num_pos, 1.0 / math.sqrt(2.0), "filter damping zeta_f (1/sqrt 2, errata 11)"),
    "derivative_on": _Key(_choice("error", "measurement"), "error", "differentiate the error (eq. 3.1) or -theta"),
    "anti_windup": _Key(_bool, True, "back-calculation anti-windup (Fig. 3.1)"),
    "anti_windup_gain": _Key(_num(0.0, lo_open=False, optional=True), None,
                             "K_aw [1/s]; default 1/sqrt(T_i T_d) (PID) or 1/T_i (PI)"),
}

_SERVO_KEYS: dict[str, _Key] = {
    "exosystem": _Key(_choice(*EXOSYSTEM_NAMES), "constant+sine", "reference model (eq. 3.41-3.43)"),
    "exosystem_frequency_rad_s": _Key(_num_pos, DEFAULT_EXOSYSTEM_FREQUENCY_RAD_S, "w_0 of eq. 3.43 (2 pi / 6 s)"),
    "exosystem_order": _Key(_int(1, 6), 3, "q of the polynomial exosystem s^q"),
    "observer": _Key(_choice("luenberger", "derivative", "measured"), "luenberger", "velocity source"),
    "observer_bandwidth_factor": _Key(_num_pos, 5.0, "observer (or derivative) bandwidth / w_n of the spec"),
    "observer_bandwidth_rad_s": _Key(_opt_pos, None, "explicit observer bandwidth [rad/s]"),
    "derivative_order": _Key(_int(1, 2), 2, "order of the filtered derivative"),
    "anti_windup": _Key(_bool, True, "back-calculation into the internal model"),
    "anti_windup_rate_rad_s": _Key(_opt_pos, None, "internal-model reset rate [rad/s]; default delta * w_n"),
}

#: Method-specific keys: ``method -> {key: (check, default, doc)}``.
METHOD_KEYS: dict[str, dict[str, _Key]] = {
    "pid-thesis": dict(_PID_KEYS),
    "pid-frequency": {
        **_PID_KEYS,
        "alpha": _Key(_num_pos, 4.0, "T_i/T_d (errata 10)"),
        "structure": _Key(_choice("pid", "pi", "pd"), "pid", "controller structure"),
        "crossover": _Key(_choice("thesis", "exact"), "thesis", "w_gc = w_n (eq. 3.5) or the exact prototype value"),
        "crossover_rad_s": _Key(_opt_pos, None, "explicit w_gc [rad/s]"),
        "phase_margin_deg": _Key(_num(0.0, 180.0, optional=True), None, "explicit phase margin [deg]; default eq. 3.7"),
        "include_filter_phase": _Key(_bool, True, "design with the filter's phase at w_gc"),
    },
    "pid-polynomial": {
        **_PID_KEYS,
        "structure": _Key(_choice("pid", "pd"), "pid", "PID (3 poles) or PD (2 poles)"),
        "real_pole_factor": _Key(_num_pos, 5.0, "third pole at -factor * delta * w_n"),
        "poles": _Key(_poles, None, "explicit closed-loop poles (3 for PID, 2 for PD)"),
    },
    "pd-gravity": {
        **_PID_KEYS,
        "poles": _Key(_poles, None, "explicit closed-loop poles (2); default the spec damping at w_n >= 1/(2 delta T_m)"),
    },
    "servo-poles-thesis": dict(_SERVO_KEYS),
    "servo-poles-spec": {
        **_SERVO_KEYS,
        "real_pole_factor": _Key(_num_pos, 3.0, "real poles from -factor * delta * w_n"),
        "real_pole_spread": _Key(_num(0.0, lo_open=False), 0.2, "relative spacing of the real poles"),
    },
    "servo-poles-polynomial": {
        **_SERVO_KEYS,
        "polynomial": _Key(_choice(*STANDARD_POLYNOMIALS), "bessel", "standard polynomial (ITMO modal control)"),
        "characteristic_frequency_rad_s": _Key(_opt_pos, None, "scaling w_0 [rad/s]; default w_n of the spec"),
    },
    "servo-poles-explicit": {**_SERVO_KEYS, "poles": _Key(_poles, _MISSING, "closed-loop poles (q + n, required)")},
    "servo-lqr-thesis": dict(_SERVO_KEYS),
    "servo-lqr-bryson": {
        **_SERVO_KEYS,
        "max_deviations": _Key(_positive_list, None,
                               "largest acceptable |z_i|; default e_max * w_n^i, e_max = 1 deg (see docs)"),
        "max_error_rad": _Key(_num_pos, math.radians(1.0), "e_max of the default max_deviations [rad]"),
        "max_input_v": _Key(_opt_pos, None, "input limit [V]; default u_max_v (12 V -> R = 1/144)"),
    },
    "servo-lqr-explicit": {
        **_SERVO_KEYS,
        "q": _Key(_q_matrix, _MISSING, "Q: diagonal list or matrix (q + n square)"),
        "r": _Key(_num_pos, _MISSING, "R [1/V^2] > 0"),
    },
}
METHODS = tuple(METHOD_KEYS)


def validate_controller_spec(spec: Mapping[str, Any], where: str = "controller") -> dict[str, Any]:
    """Check a ``[[controllers]]`` table and return it with every default filled in.

    Raises
    ------
    ConfigError
        ``{where}.{key} must be ..., got ...`` for the first bad or unknown key.
    """
    if not isinstance(spec, Mapping):
        raise ConfigError(f"{where} must be a table, got {type(spec).__name__}")
    if "method" not in spec:
        raise ConfigError(f"{where}.method is required, one of {', '.join(METHODS)}")
    method = spec["method"]
    if method not in METHOD_KEYS:
        raise ConfigError(f"{where}.method must be one of {', '.join(METHODS)}, got {method!r}")
    keys = {**COMMON_KEYS, **METHOD_KEYS[method]}
    unknown = [k for k in spec if k not in keys]
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]} is not a key of method {method!r}; expected one of {', '.join(sorted(keys))}")
    out: dict[str, Any] = {}
    for key, k in keys.items():
        if key in spec:
            out[key] = k.check(f"{where}.{key}", spec[key])
        elif k.default is _MISSING:
            raise ConfigError(f"{where}.{key} is required for method {method!r}")
        else:
            out[key] = k.default
    if method == "pd-gravity" and "gravity_compensation" not in spec:
        out["gravity_compensation"] = True
    if out["feedforward_load_stiffness"] is None:
        out["feedforward_load_stiffness"] = not out["gravity_compensation"]
    return out


# ----------------------------------------------------------------------------- design
@dataclass(frozen=True)
class DesignedController:
    """A designed and compiled controller.

    Attributes
    ----------
    name : str
    method : str
    controller : LinearController
        The runtime controller.
    design : object
        The design result: :class:`~cadel.control.pid.PidGains` (pid-thesis),
        :class:`~cadel.control.pid.PidFrequencyDesign`,
        :class:`~cadel.control.pid.PidPolynomialDesign` or
        :class:`~cadel.control.statefeedback.ServoDesign`.
    spec : Mapping
        The table as given.
    params : dict
        The validated table with defaults filled in.
    specs : Specs
        Time-domain specification.
    prototype : SecondOrderSpec
        Its second-order prototype.
    design_plant : LinearPlant
        The plant the design used (``plant.reduced()``).
    plant : LinearPlant
        The plant given (the analysis uses it).
    feedforward : Feedforward
    """

    name: str
    method: str
    controller: LinearController
    design: Any
    spec: Mapping[str, Any]
    params: dict[str, Any]
    specs: Specs
    prototype: SecondOrderSpec
    design_plant: LinearPlant
    plant: LinearPlant
    feedforward: Feedforward = field(default_factory=Feedforward)

    @property
    def pid_gains(self) -> PidGains | None:
        """The PID gains, if this is a PID design."""
        d = self.design
        if isinstance(d, PidGains):
            return d
        return getattr(d, "gains", None)

    @property
    def servo(self) -> ServoDesign | None:
        """The servo design, if this is one."""
        return self.design if isinstance(self.design, ServoDesign) else None


def _pid_filter(p: Mapping[str, Any], wgc: float) -> DerivativeFilter | None:
    if not p["derivative_filter"]:
        return None
    wc = p["filter_cutoff_rad_s"] if p["filter_cutoff_rad_s"] is not None else p["filter_cutoff_factor"] * wgc
    return DerivativeFilter(cutoff_rad_s=wc, damping=p["filter_damping"])


def _aw(p: Mapping[str, Any]) -> float | None:
    return p["anti_windup_gain"] if p["anti_windup"] else 0.0


def _default_bryson_deviations(p: Mapping[str, Any], proto: SecondOrderSpec, n_z: int) -> NDArray[np.float64]:
    """``e_max * w_n^i`` for ``z_i``: an error derivative of order i at the loop's bandwidth
    is about ``w_n^i`` times the error; xi (eq. 3.48) has the order q (theta) and q + 1 (omega)."""
    wn = proto.natural_frequency_rad_s
    return p["max_error_rad"] * wn ** np.arange(n_z, dtype=float)


def _pd_poles(proto: SecondOrderSpec, plant: LinearPlant) -> NDArray[np.complex128]:
    """Pair with the spec's damping and ``w_n = max(w_n,spec, a_1/(2 delta))``.

    The motor's own pole (``a_1 = 1/T_m``) already gives the loop ``2 delta w_n >= a_1``, so a
    slower pair would need ``K_d < 0``; the pair is then sped up to ``K_d = 0`` (a P
    controller), which is faster than the specification with the same overshoot.
    """
    a1 = -float(np.trace(plant.A))
    d = proto.damping
    wn = max(proto.natural_frequency_rad_s, a1 / (2.0 * d))
    wd = wn * math.sqrt(1.0 - d * d)
    return np.array([complex(-d * wn, wd), complex(-d * wn, -wd)])


def design_controller(
    spec: Mapping[str, Any], plant: LinearPlant, *, dt_s: float, u_max_v: float, where: str = "controller"
) -> DesignedController:
    """Design the controller a ``[[controllers]]`` table describes.

    Parameters
    ----------
    spec : Mapping
        The table (see :data:`METHOD_KEYS` for keys and defaults).
    plant : LinearPlant
        The linearised plant; the design uses ``plant.reduced()`` (two states), the
        feed-forward uses the plant as given (driver lag included).
    dt_s : float
        Controller sample period [s].
    u_max_v : float
        Saturation [V] (the supply, 12 V).
    where : str
        Prefix of error messages, e.g. ``"controllers[2]"``.

    Raises
    ------
    ConfigError
        Bad or unknown keys.
    DesignError
        The design is impossible as specified.
    """
    p = validate_controller_spec(spec, where)
    specs = Specs(p["settling_time_s"], p["overshoot"])
    proto = specs.second_order()
    red = plant.reduced()
    method = p["method"]
    ff = Feedforward(
        model_inversion=p["feedforward"],
        gravity_compensation=p["gravity_compensation"],
        include_load_stiffness=p["feedforward_load_stiffness"],
    )
    common = dict(dt_s=dt_s, u_max_v=u_max_v, feedforward=ff, discretization=p["discretization"])
    design: Any
    if method in ("pid-thesis", "pid-frequency", "pid-polynomial", "pd-gravity"):
        if method == "pid-thesis":
            wgc = proto.crossover_thesis_rad_s
            design = THESIS_PID.with_filter(_pid_filter(p, wgc))
            design = PidGains(design.kp, design.ki, design.kd, design.derivative_filter, _aw(p))
            gains = design
        elif method == "pid-frequency":
            wgc = p["crossover_rad_s"] or proto.crossover(p["crossover"])
            pm = math.radians(p["phase_margin_deg"]) if p["phase_margin_deg"] is not None else proto.phase_margin_rad
            design = design_pid_frequency(
                red, wgc, pm, alpha=p["alpha"], structure=p["structure"], derivative_filter=_pid_filter(p, wgc),
                include_filter_phase=p["include_filter_phase"], anti_windup_gain=_aw(p),
            )
            gains = design.gains
        else:
            wgc = proto.natural_frequency_rad_s
            structure = "pd" if method == "pd-gravity" else p["structure"]
            poles = p["poles"]
            if poles is None and structure == "pd":
                poles = _pd_poles(proto, red)
            elif poles is None:
                poles = pid_polynomial_poles(proto, p["real_pole_factor"])
            want = 2 if structure == "pd" else 3
            if len(poles) != want:
                raise ConfigError(f"{where}.poles must hold {want} poles for a {structure.upper()}, got {len(poles)}")
            design = design_pid_polynomial(red, poles, derivative_filter=_pid_filter(p, wgc), anti_windup_gain=_aw(p))
            gains = design.gains
        ctrl = pid_controller(p["name"], gains, plant, derivative_on=p["derivative_on"], **common)
    else:
        exo = exosystem_from_name(p["exosystem"], frequency_rad_s=p["exosystem_frequency_rad_s"], order=p["exosystem_order"])
        n_z = exo.order + red.n_states
        if method.startswith("servo-poles"):
            if method == "servo-poles-thesis":
                poles = THESIS_EIGENVALUES
            elif method == "servo-poles-spec":
                poles = poles_from_specs(proto, n_z, real_pole_factor=p["real_pole_factor"],
                                         real_pole_spread=p["real_pole_spread"])
            elif method == "servo-poles-polynomial":
                w0 = p["characteristic_frequency_rad_s"] or proto.natural_frequency_rad_s
                poles = standard_polynomial_poles(p["polynomial"], n_z, w0)
            else:
                poles = p["poles"]
            if len(poles) != n_z:
                raise ConfigError(f"{where}.poles must hold q + n = {n_z} poles for exosystem {exo.name!r}, got {len(poles)}")
            design = design_servo_poles(red, exo, poles)
        else:
            if method == "servo-lqr-thesis":
                weights = THESIS_LQR
                if n_z != weights.Q.shape[0]:
                    raise ConfigError(
                        f"{where}.exosystem must give a 5-state servo for the thesis weights, got {n_z} states")
            elif method == "servo-lqr-bryson":
                dev = p["max_deviations"]
                if dev is None:
                    dev = _default_bryson_deviations(p, proto, n_z)
                if len(dev) != n_z:
                    raise ConfigError(f"{where}.max_deviations must hold q + n = {n_z} values, got {len(dev)}")
                weights = bryson_weights(dev, p["max_input_v"] or u_max_v)
            else:
                q = p["q"]
                if q.shape != (n_z, n_z):
                    raise ConfigError(f"{where}.q must be {n_z} x {n_z} (q + n), got {q.shape}")
                try:
                    weights = LqrWeights(q, p["r"])
                except ConfigError as err:
                    raise ConfigError(f"{where}.q is invalid: {err}") from err
            design = design_servo_lqr(red, exo, weights)
        bw = p["observer_bandwidth_rad_s"] or p["observer_bandwidth_factor"] * proto.natural_frequency_rad_s
        obs = luenberger_observer(red, observer_poles(bw)) if p["observer"] == "luenberger" else None
        der = derivative_estimator(bw, order=p["derivative_order"]) if p["observer"] == "derivative" else None
        aw_rate = 0.0
        if p["anti_windup"]:
            aw_rate = p["anti_windup_rate_rad_s"] or proto.decay_rate_rad_s
        ctrl = servo_controller(
            p["name"], design, plant, velocity_source=p["observer"], observer=obs, derivative=der,
            anti_windup_rate_rad_s=aw_rate, **common,
        )
    return DesignedController(
        name=p["name"], method=method, controller=ctrl, design=design, spec=spec, params=p, specs=specs,
        prototype=proto, design_plant=red, plant=plant, feedforward=ff,
    )
