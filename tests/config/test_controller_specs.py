"""The typed ``[[controllers]]`` specs (cadel.config.controllers) against the old checkers.

The specs replaced the hand-rolled checkers of ``cadel.control.factory`` (``COMMON_KEYS``,
``METHOD_KEYS``).  The references here are independent of the new code: a table of
defaults written down from the old file, sentences written by hand, and -- when the
pre-change checkout ``/tmp/base`` exists -- the old code itself, run in a subprocess.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from cadel.config import load_scenario
from cadel.config.controllers import METHODS, SPEC_MODELS, parse_controller_spec
from cadel.errors import ConfigError

BASE_SRC = Path("/tmp/base/src")
needs_base = pytest.mark.skipif(
    not (BASE_SRC / "cadel" / "control" / "factory.py").exists(),
    reason="the pre-change checkout /tmp/base is not here",
)
ROOT = Path(__file__).resolve().parents[2]

#: The keys a method requires besides name and method, with valid values.
REQUIRED = {
    "servo-poles-explicit": {"poles": [-1, -2, -3, -4, -5]},
    "servo-lqr-explicit": {"q": [1, 1, 1, 1, 1], "r": 0.01},
}

# Written down from the old control/factory.py (COMMON_KEYS, _PID_KEYS, _SERVO_KEYS,
# METHOD_KEYS and validate_controller_spec's two derived defaults), not from the new code.
_COMMON = {
    "settling_time_s": 0.15,
    "overshoot": 0.05,
    "feedforward": False,
    "gravity_compensation": False,
    "feedforward_load_stiffness": True,
    "discretization": "zoh",
}
_PID = {
    "derivative_filter": True,
    "filter_cutoff_rad_s": None,
    "filter_cutoff_factor": 10.0,
    "filter_damping": 1.0 / math.sqrt(2.0),
    "derivative_on": "error",
    "anti_windup": True,
    "anti_windup_gain": None,
}
_SERVO = {
    "exosystem": "constant+sine",
    "exosystem_frequency_rad_s": 2.0 * math.pi / 6.0,
    "exosystem_order": 3,
    "observer": "luenberger",
    "observer_bandwidth_factor": 5.0,
    "observer_bandwidth_rad_s": None,
    "derivative_order": 2,
    "anti_windup": True,
    "anti_windup_rate_rad_s": None,
}
OLD_DEFAULTS: dict[str, dict[str, Any]] = {
    "pid-thesis": {**_COMMON, **_PID},
    "pid-frequency": {
        **_COMMON,
        **_PID,
        "alpha": 4.0,
        "structure": "pid",
        "crossover": "thesis",
        "crossover_rad_s": None,
        "phase_margin_deg": None,
        "include_filter_phase": True,
        "include_driver": False,
    },
    "pid-polynomial": {
        **_COMMON,
        **_PID,
        "structure": "pid",
        "real_pole_factor": 5.0,
        "poles": None,
    },
    # pd-gravity: gravity compensation on unless given, so the load stiffness is not inverted
    "pd-gravity": {
        **_COMMON,
        **_PID,
        "poles": None,
        "gravity_compensation": True,
        "feedforward_load_stiffness": False,
    },
    "servo-poles-thesis": {**_COMMON, **_SERVO},
    "servo-poles-spec": {**_COMMON, **_SERVO, "real_pole_factor": 3.0, "real_pole_spread": 0.2},
    "servo-poles-polynomial": {
        **_COMMON,
        **_SERVO,
        "polynomial": "bessel",
        "characteristic_frequency_rad_s": None,
    },
    "servo-poles-explicit": {
        **_COMMON,
        **_SERVO,
        "poles": (-1 + 0j, -2 + 0j, -3 + 0j, -4 + 0j, -5 + 0j),
    },
    "servo-lqr-thesis": {**_COMMON, **_SERVO},
    "servo-lqr-bryson": {
        **_COMMON,
        **_SERVO,
        "max_deviations": None,
        "max_error_rad": math.radians(1.0),
        "max_input_v": None,
    },
    "servo-lqr-explicit": {
        **_COMMON,
        **_SERVO,
        "r": 0.01,
        "q": tuple(tuple(1.0 if i == j else 0.0 for j in range(5)) for i in range(5)),
    },
}


def _fields(spec: Any) -> dict[str, Any]:
    return {k: getattr(spec, k) for k in type(spec).model_fields}


# --- 1. keys and defaults ---------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
def test_every_method_fills_the_old_defaults(method):
    spec = parse_controller_spec({"name": "c", "method": method, **REQUIRED.get(method, {})})
    assert type(spec) is SPEC_MODELS[method]
    assert _fields(spec) == {"name": "c", "method": method, **OLD_DEFAULTS[method]}


def test_the_methods_are_the_old_ones_in_their_order():
    assert METHODS == (
        "pid-thesis",
        "pid-frequency",
        "pid-polynomial",
        "pd-gravity",
        "servo-poles-thesis",
        "servo-poles-spec",
        "servo-poles-polynomial",
        "servo-poles-explicit",
        "servo-lqr-thesis",
        "servo-lqr-bryson",
        "servo-lqr-explicit",
    )


def test_the_derived_defaults_follow_what_the_table_sets():
    pd = parse_controller_spec({"name": "c", "method": "pd-gravity", "gravity_compensation": False})
    assert pd.gravity_compensation is False and pd.feedforward_load_stiffness is True
    ff = parse_controller_spec(
        {"name": "c", "method": "pid-frequency", "gravity_compensation": True}
    )
    assert ff.feedforward_load_stiffness is False
    both = parse_controller_spec(
        {
            "name": "c",
            "method": "pid-frequency",
            "gravity_compensation": True,
            "feedforward_load_stiffness": True,
        }
    )
    assert both.feedforward_load_stiffness is True


def test_the_choices_and_constants_agree_with_the_control_layer():
    from typing import get_args

    from cadel.config import controllers as cc
    from cadel.control.base import DISCRETIZATIONS
    from cadel.control.error_space import EXOSYSTEM_NAMES
    from cadel.control.pid import DEFAULT_FILTER_CUTOFF_FACTOR
    from cadel.control.poles import STANDARD_POLYNOMIALS

    assert get_args(cc.Discretization) == DISCRETIZATIONS
    assert get_args(cc.ExosystemName) == EXOSYSTEM_NAMES
    assert get_args(cc.PolynomialName) == STANDARD_POLYNOMIALS
    assert cc.DEFAULT_FILTER_CUTOFF_FACTOR == DEFAULT_FILTER_CUTOFF_FACTOR


# --- 2. error sentences -----------------------------------------------------------------


@pytest.mark.parametrize(
    "override, sentence",
    [
        # a bad value
        ("controllers[3].alpha=-1", "controllers[3].alpha must be a finite number > 0, got -1"),
        ("controllers[3].overshoot=1.5", "controllers[3].overshoot must be in (0, 1), got 1.5"),
        ("controllers[3].alpha=true", "controllers[3].alpha must be a finite number > 0, got true"),
        ('controllers[3].alpha="2"', "controllers[3].alpha must be a finite number > 0, got '2'"),
        (
            "controllers[1].exosystem_order=7",
            "controllers[1].exosystem_order must be an integer in [1, 6], got 7",
        ),
        (
            "controllers[1].exosystem_order=3.0",
            "controllers[1].exosystem_order must be an integer in [1, 6], got 3.0",
        ),
        (
            'controllers[1].exosystem="square"',
            (
                "controllers[1].exosystem must be one of 'constant', 'ramp', "
                "'sine', 'constant+sine', 'polynomial', got 'square'"
            ),
        ),
        (
            'controllers[0].feedforward="yes"',
            "controllers[0].feedforward must be true or false, got 'yes'",
        ),
        ('controllers[0].name=" "', "controllers[0].name must be a non-empty string, got ' '"),
        (
            "controllers[5].max_deviations=[1, -2]",
            "controllers[5].max_deviations[1] must be a finite number > 0, got -2",
        ),
        # an unknown key
        (
            "controllers[0].kp=3",
            (
                "controllers[0].kp is not a key of method 'pid-thesis'; expected one of "
                "anti_windup, anti_windup_gain, derivative_filter, derivative_on, "
                "discretization, feedforward, feedforward_load_stiffness, "
                "filter_cutoff_factor, filter_cutoff_rad_s, filter_damping, "
                "gravity_compensation, method, name, overshoot, settling_time_s"
            ),
        ),
        # a missing key
        (
            'controllers[10]={name="z", method="servo-poles-explicit"}',
            "controllers[10].poles is required for method 'servo-poles-explicit'",
        ),
        (
            'controllers[10]={method="pid-thesis"}',
            "controllers[10].name is required for method 'pid-thesis'",
        ),
        (
            'controllers[10]={name="z"}',
            "controllers[10].method is required, one of " + ", ".join(METHODS),
        ),
        # a bad method
        (
            'controllers[0].method="x"',
            "controllers[0].method must be one of " + ", ".join(METHODS) + ", got 'x'",
        ),
        (
            "controllers[0].method=3",
            "controllers[0].method must be one of " + ", ".join(METHODS) + ", got 3",
        ),
        ("controllers[10]=5", "controllers[10] must be a table, got 5"),
        # explicit poles
        (
            'controllers[10]={name="z", method="servo-poles-explicit", poles=[-1, [-2, 1]]}',
            "controllers[10].poles[1] = (-2+1j) needs its complex conjugate in the list",
        ),
        (
            'controllers[10]={name="z", method="servo-poles-explicit", poles=[-1, 2]}',
            "controllers[10].poles[1] must have a finite negative real part, got 2",
        ),
        (
            'controllers[10]={name="z", method="servo-lqr-explicit", q=[1, -1], r=1}',
            "controllers[10].q diagonal must be finite numbers >= 0, got [1, -1]",
        ),
    ],
)
def test_a_scenario_names_the_table_the_key_the_value_and_the_expectation(override, sentence):
    with pytest.raises(ConfigError) as err:
        load_scenario(overrides=[override])
    assert str(err.value) == sentence


def test_an_unknown_key_is_reported_before_a_bad_value():
    # the typo explains the rest (the old checker looked for unknown keys first)
    with pytest.raises(
        ConfigError, match=r"^controllers\[3\]\.colour is not a key of method 'pid-frequency'"
    ):
        load_scenario(overrides=["controllers[3].alpha=-1", "controllers[3].colour=1"])


def test_a_raw_table_gets_the_same_sentence():
    with pytest.raises(ConfigError) as err:
        parse_controller_spec(
            {"name": "c", "method": "pid-frequency", "alpha": -1}, "controllers[1]"
        )
    assert str(err.value) == "controllers[1].alpha must be a finite number > 0, got -1"
    with pytest.raises(ConfigError, match=r"^controller must be a table, got \[1, 2\]$"):
        parse_controller_spec([1, 2])


# --- 3. the scenario ---------------------------------------------------------------------


def test_the_scenario_holds_typed_specs_and_dumps_the_tables_as_written():
    sc = load_scenario(overrides=["controllers[1].exosystem_order=3"])
    assert [type(c).__name__ for c in sc.controllers[:2]] == [
        "PidThesisSpec",
        "ServoPolesThesisSpec",
    ]
    assert sc.as_dict()["controllers"][1] == {
        "name": "poles-thesis",
        "method": "servo-poles-thesis",
        "exosystem_frequency_rad_s": 0.12566,
        "exosystem_order": 3,
    }
    assert sc.with_overrides([]).controllers == sc.controllers


def test_a_table_without_its_own_specification_takes_the_scenarios():
    sc = load_scenario(
        overrides=["specs.settling_time_s=0.2", "controllers[3].settling_time_s=0.1"]
    )
    assert [c.settling_time_s for c in sc.controllers[2:5]] == [0.2, 0.1, 0.2]
    assert {c.overshoot for c in sc.controllers} == {0.05}
    # the dump keeps the tables as written, so a later [specs] override still reaches them
    later = sc.with_overrides(["specs.settling_time_s=0.3"])
    assert [c.settling_time_s for c in later.controllers[2:5]] == [0.3, 0.1, 0.3]
    assert "settling_time_s" not in later.as_dict()["controllers"][2]


def test_config_no_longer_imports_a_layer_above():
    spec = importlib.util.spec_from_file_location(
        "check_layers", ROOT / "tools" / "check_layers.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert not [v for v in mod.violations() if "/cadel/config/" in v and "imports" in v]


# --- 4. against the old code ---------------------------------------------------------------


def _run_old(script: str, stdin: str) -> str:
    env = {**os.environ, "PYTHONPATH": str(BASE_SRC)}
    out = subprocess.run(
        [sys.executable, "-c", script],
        input=stdin,
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        check=True,
    )
    return out.stdout


_OLD_VALIDATE = r"""
import json, sys
import numpy as np
import cadel.control.factory as f
assert f.__file__.startswith("/tmp/base/"), f.__file__

def plain(v):
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, list):
        return [plain(x) for x in v]
    if isinstance(v, complex):
        return [v.real, v.imag]
    return v

out = []
for case in json.load(sys.stdin):
    try:
        p = f.validate_controller_spec(case, "controllers[4]")
        out.append({"ok": {k: plain(v) for k, v in p.items()}})
    except Exception as err:  # the old checker raised ConfigError only; anything else shows
        out.append({"error": f"{type(err).__name__}: {err}"})
print(json.dumps(out))
"""

_GENERIC = [
    -1,
    0,
    0.0,
    0.5,
    1,
    1.5,
    2,
    3,
    6,
    7,
    179.5,
    180,
    1e9,
    True,
    False,
    "x",
    "",
    " ",
    None,
    math.nan,
    math.inf,
    -math.inf,
    [],
    [1, 2],
    {"a": 1},
    "zoh",
    "tustin",
    "error",
    "measurement",
    "pid",
    "pi",
    "pd",
    "thesis",
    "exact",
    "constant",
    "ramp",
    "sine",
    "constant+sine",
    "polynomial",
    "luenberger",
    "derivative",
    "measured",
    "binomial",
    "butterworth",
    "bessel",
    "pid-thesis",
    "servo-lqr-bryson",
]
_LISTS = [
    [-20, [-30, 5], [-30, -5], "-50", -60],
    [-1, [-2, 1]],
    [1, 2],
    [-1, "abc"],
    ["-1+2i", "-1-2i"],
    [-1.0, -2.0],
    [-1, -2, -3, -4, -5],
    ["nan"],
    [100, 1, 1, 1, 1],
    [1, -1],
    [[1, 0], [0, 1]],
    [[1, 2, 3], [4, 5, 6]],
    [0.1, 0.2, 0.3, 0.4, 0.5],
    [1, -2],
    [1, math.inf],
]
#: Deliberate differences from the old checkers: (key, value, what the old code did, the new sentence).
_STRICTER = [
    # a pole pair of a number and a boolean: old float(True) took it as 1.0
    (
        "poles",
        [-1, [-2, True], [-2, -1], -3, -4],
        "ok",
        "controllers[4].poles[1] must be a number, a [re, im] pair or a string like '-1+2j', got [-2, True]",
    ),
    # a weight given as a string: old np.array(dtype=float) parsed '1'
    (
        "q",
        [["1", 2], [3, 4]],
        "ok",
        "controllers[4].q must hold numbers only, got [['1', 2], [3, 4]]",
    ),
    # ragged rows: refused before too, now with the reason
    (
        "q",
        [[1, 2], [3]],
        "ConfigError: controllers[4].q must hold numbers only, got [[1, 2], [3]]",
        "controllers[4].q must be a list of rows of equal length, got [[1, 2], [3]]",
    ),
]
_OLD_KEYS = {  # include_driver was added after the old checkout (see tests/control/test_pid.py)
    m: [k for k in OLD_DEFAULTS[m] if k != "include_driver"]
    + ["name", "method", *REQUIRED.get(m, {})]
    for m in METHODS
}


def _cases() -> list[Any]:
    cases: list[Any] = [5, [1], "x", {}, {"name": "c"}]
    for m in METHODS:
        base = {"name": "c", "method": m, **REQUIRED.get(m, {})}
        cases.append(base)
        for k in REQUIRED.get(m, {}):
            cases.append({x: v for x, v in base.items() if x != k})
        cases.append({x: v for x, v in base.items() if x != "name"})
        for k in [*_OLD_KEYS[m], "colour"]:
            for v in _GENERIC + _LISTS:
                cases.append({**base, k: v})
    return cases


def _new_outcome(case: Any) -> dict[str, Any]:
    def plain(v: Any) -> Any:
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        if isinstance(v, complex):
            return [v.real, v.imag]
        return v

    try:
        p = parse_controller_spec(case, "controllers[4]")
    except ConfigError as err:
        msg = str(err)
        if isinstance(case, dict) and case.get("method") == "pid-frequency":
            msg = msg.replace("include_driver, ", "")  # the key the old checkout lacks
        return {"error": f"ConfigError: {msg}"}
    except Exception as err:  # noqa: BLE001 - a traceback from inside would be a bug; show it
        return {"error": f"{type(err).__name__}: {err}"}
    return {"ok": {k: plain(v) for k, v in _fields(p).items() if k != "include_driver"}}


def _toml_style(old: dict[str, Any]) -> dict[str, Any]:
    """The one deliberate wording change: a boolean is shown as TOML writes it, like the schema's."""
    if "error" in old:
        msg = old["error"]
        for py, toml in (("True", "true"), ("False", "false")):
            if msg.endswith(f", got {py}"):
                msg = msg[: -len(py)] + toml
        return {"error": msg}
    return old


@needs_base
def test_every_key_accepts_and_refuses_what_the_old_checkers_did_with_the_same_sentence():
    cases = _cases()
    old = json.loads(_run_old(_OLD_VALIDATE, json.dumps(cases)))
    assert len(old) == len(cases) > 10000
    diffs = [
        (c, o, n)
        for c, o in zip(cases, old, strict=True)
        if (n := _new_outcome(c)) != _toml_style(o)
    ]
    unexplained = [d for d in diffs if not _deliberate(*d)]
    assert not unexplained, f"{len(unexplained)} differences, the first: {unexplained[0]}"
    assert 0 < len(diffs) < 250  # the deliberate ones below, no more


def _deliberate(case: dict[str, Any], old: dict[str, Any], new: dict[str, Any]) -> bool:
    """The differences on purpose: the old checker's holes closed, a value named."""
    err = new.get("error", "")
    if not isinstance(case, dict):
        # not a table: the sentence names the value (the old one its type), like the schema's
        return (
            old
            == {"error": f"ConfigError: controllers[4] must be a table, got {type(case).__name__}"}
            and err == f"ConfigError: controllers[4] must be a table, got {case!r}"
        )
    if old.get("error", "").startswith("TypeError: unhashable type"):
        # a list or table as the method: the old lookup raised from inside the dict
        return err.startswith("ConfigError: controllers[4].method must be one of ") and isinstance(
            case["method"], (list, dict)
        )
    if case.get("method") == "servo-poles-explicit" and case.get("poles", 0) is None:
        # poles = None passed (the design then failed on len(None)); TOML cannot write it
        return (
            "ok" in old
            and err
            == "ConfigError: controllers[4].poles must be a non-empty list of poles, got None"
        )
    if case.get("method") == "servo-lqr-explicit" and any(
        isinstance(x, str) for x in case.get("q", [])
    ):
        # a weight written as a string ('nan'): old np.array(dtype=float) parsed it
        return err.startswith("ConfigError: controllers[4].q must hold numbers only")
    return False


@needs_base
def test_the_deliberate_differences_are_refusals_with_a_sentence():
    cases = [
        {
            "name": "c",
            "method": "servo-poles-explicit" if key == "poles" else "servo-lqr-explicit",
            **REQUIRED["servo-poles-explicit" if key == "poles" else "servo-lqr-explicit"],
            key: value,
        }
        for key, value, _, _ in _STRICTER
    ]
    old = json.loads(_run_old(_OLD_VALIDATE, json.dumps(cases)))
    for case, o, (_, _, was, sentence) in zip(cases, old, _STRICTER, strict=True):
        assert ("ok" in o) if was == "ok" else (o == {"error": was})
        assert _new_outcome(case) == {"error": f"ConfigError: {sentence}"}


_GAINS = r"""
import json, sys
import cadel.control.factory
print(cadel.control.factory.__file__, file=sys.stderr)
from cadel.config import load_scenario
from cadel.model import DeviceModel
try:  # design_all lives in cadel.control (it was in cadel.sim.study before issue 10)
    from cadel.control.factory import design_all
except ImportError:
    from cadel.sim.study import design_all

for overrides in json.loads(sys.argv[1]):
    sc = load_scenario(overrides=overrides)
    print("scenario", overrides)
    for d in design_all(sc, DeviceModel.from_scenario(sc)):
        g = d.pid_gains
        if g is not None:
            f = g.derivative_filter
            print(d.name, d.method, repr((g.kp, g.ki, g.kd, g.anti_windup_gain,
                                          None if f is None else (f.cutoff_rad_s, f.damping))))
        else:
            s = d.servo
            print(d.name, d.method, repr(s.K_z.tolist()), repr(s.k.tolist()), repr(s.K_xi.tolist()),
                  repr(s.poles.tolist()))
"""

#: Scenarios designed by the old and the new code.
_DESIGN_SCENARIOS = [
    [],
    # the [specs] every table without its own takes, and one table with its own
    ["specs.settling_time_s=0.2", "specs.overshoot=0.1", "controllers[3].settling_time_s=0.12"],
    # keys with values other than the defaults, one per kind of value
    [
        'controllers[3].structure="pi"',
        "controllers[3].alpha=3",
        "controllers[4].real_pole_spread=0.4",
        "controllers[5].max_deviations=[0.01, 0.1, 1.0, 10.0, 100.0]",
        'controllers[1].observer="derivative"',
        'controllers[10]={name="x", method="servo-poles-explicit", poles=[-20, [-30, 5], [-30, -5], "-50", -60]}',
        'controllers[11]={name="y", method="servo-lqr-explicit", q=[100, 1, 1, 1, 1], r=0.01}',
        'controllers[12]={name="z", method="pid-polynomial", structure="pd", filter_cutoff_rad_s=300}',
    ],
]


@needs_base
def test_the_designs_are_bit_identical_to_the_old_code():
    # every controller of the default scenario (and of two variants): the gains printed
    # with repr (every bit) by the old checkout and by this one, each in its own process
    def gains(env: dict[str, str], src: Path) -> list[str]:
        run = subprocess.run(
            [sys.executable, "-c", _GAINS, json.dumps(_DESIGN_SCENARIOS)],
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
            check=True,
        )
        assert run.stderr.startswith(str(src)), run.stderr  # the code meant ran
        return run.stdout.splitlines()

    import cadel.control.factory as this

    here = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    # the new side is the cadel this test imports (src/ in a checkout, site-packages in CI)
    installed = Path(this.__file__).parents[2]
    old, new = gains({**here, "PYTHONPATH": str(BASE_SRC)}, BASE_SRC), gains(here, installed)
    n = sum(len(load_scenario(overrides=ov).controllers) for ov in _DESIGN_SCENARIOS)
    assert len(new) == n + len(_DESIGN_SCENARIOS) == 10 + 10 + 13 + 3
    assert new == old
