"""Start-up stays light: the commands that need no library do not import it.

Each check runs in a fresh interpreter and reads its ``sys.modules``, which does not
depend on the machine's load (no timing here; ``benchmarks/bench_startup.py`` times it).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import types
from pathlib import Path

import pytest

#: Libraries that cost seconds to import on a loaded machine (python-control alone
#: pulls SciPy's signal package and matplotlib).
HEAVY = ("control", "scipy", "scipy.signal", "numba", "matplotlib", "pydantic", "numpy")


def _modules_after(code: str) -> set[str]:
    """The modules of HEAVY (and cadel's) loaded once ``code`` has run in a new process."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return set(json.loads(r.stdout.strip().splitlines()[-1]))


def _cli(args: list[str]) -> str:
    return f"from cadel.cli.main import main\nrc = main({args!r})\nassert rc == 0, rc"


@pytest.mark.parametrize(
    "args",
    [
        ["--version"],
        ["--help"],
        ["config", "--help"],
        ["emulate", "--help"],
        ["plan", "--help"],
        ["simulate", "--help"],
    ],
)
def test_parsing_only_commands_import_no_heavy_library(args):
    loaded = _modules_after(_cli(args))
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))


def test_version_imports_no_command_module():
    loaded = _modules_after(_cli(["--version"]))
    assert "click" in loaded  # the probe did run the CLI
    assert not [m for m in loaded if m.startswith("cadel.cli.") and m.endswith("_cmd")]
    assert not [m for m in loaded if m.startswith(("cadel.config", "cadel.model", "cadel.control"))]


def test_config_init_writes_the_default_without_validating_it(tmp_path):
    path = tmp_path / "sc.toml"
    loaded = _modules_after(_cli(["config", "init", str(path)]))
    assert path.read_text().strip()
    assert not loaded & {"control", "scipy.signal", "numba", "matplotlib"}


def test_the_command_group_lists_names_without_importing_the_commands():
    code = (
        "from cadel.cli.main import cli\n"
        "names = sorted(cli.commands)\n"
        "assert names == ['calibrate', 'config', 'design', 'emulate', 'identify', 'log', 'plan',"
        " 'report', 'run', 'sensors', 'servo', 'simulate', 'study', 'view'], names"
    )
    loaded = _modules_after(code)
    assert not [m for m in loaded if m.endswith("_cmd")]


def test_a_command_is_imported_from_its_module_on_first_use():
    from cadel.cli import main as cli_main
    from cadel.cli import plan_cmd

    assert cli_main.cli.commands["plan"] is plan_cmd.plan
    assert cli_main.cli.get_command(None, "no-such-command") is None  # type: ignore[arg-type]
    with pytest.raises(KeyError):
        cli_main.cli.commands["no-such-command"]


@pytest.mark.parametrize("package", ["cadel", "cadel.config", "cadel.control", "cadel.trajectory"])
def test_importing_a_package_loads_none_of_its_heavy_submodules(package):
    loaded = _modules_after(f"import {package}")
    assert not loaded & {"control", "scipy.signal", "numba", "matplotlib"}


@pytest.mark.parametrize(
    "package, defining",
    [
        ("cadel", {"Scenario": "cadel.config.scenario", "load_scenario": "cadel.config.scenario"}),
        ("cadel.config", {"default_scenario_text": "cadel.config.scenario"}),
        (
            "cadel.trajectory",
            {
                "plan_trajectory": "cadel.trajectory.plan",
                "quintic_coeffs": "cadel.trajectory.polynomial",
            },
        ),
        ("cadel.sim", {"simulate": "cadel.sim.engine", "run_scenario": "cadel.sim.study"}),
        (
            "cadel.hardware",
            {
                "Emulator": "cadel.hardware.emulator",
                "LockstepClock": "cadel.hardware.emulator",
                "DynamixelBus": "cadel.hardware.bus",
                "PwmCommand": "cadel.hardware.device",
            },
        ),
        (
            "cadel.control",
            {
                "LinearController": "cadel.control.base",
                "design_lqr": "cadel.control.statefeedback",
                "design_controller": "cadel.control.factory",
                "THESIS_PID": "cadel.control.pid",
            },
        ),
    ],
)
def test_public_names_are_the_objects_of_their_defining_module(package, defining):
    import importlib

    pkg = importlib.import_module(package)
    for name, module in defining.items():
        assert name in pkg.__all__
        assert getattr(pkg, name) is getattr(importlib.import_module(module), name)
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        pkg.no_such_name  # noqa: B018


@pytest.mark.parametrize(
    "package",
    [
        "cadel",
        "cadel.config",
        "cadel.control",
        "cadel.trajectory",
        "cadel.sim",
        "cadel.hardware",
        "cadel.session",
    ],
)
def test_all_names_resolve_and_none_is_a_module(package):
    import importlib

    pkg = importlib.import_module(package)
    assert len(set(pkg.__all__)) == len(pkg.__all__)
    for name in pkg.__all__:
        value = getattr(pkg, name)
        assert not isinstance(value, types.ModuleType), name
        assert name in dir(pkg)
    ns: dict[str, object] = {}
    exec(f"from {package} import *", ns)
    assert set(pkg.__all__) <= set(ns)


def test_control_exports_the_names_it_exported_before():
    """The 77 functions, classes and constants of the eager ``__init__`` (not its modules),
    less the two design figures, which moved to :mod:`cadel.report.design` (issue 10:
    "design figures move to report/")."""
    import cadel.control as c

    before = {
        "ClosedLoop",
        "DesignAnalysis",
        "Margins",
        "StepMetrics",
        "analyse",
        "closed_loop",
        "design_table",
        "loop_transfer",
        "margins",
        "step_metrics",
        "step_response",
        "W_LAYOUT",
        "Controller",
        "LinearController",
        "Measurement",
        "Reference",
        "discretize",
        "METHODS",
        "DesignedController",
        "design_controller",
        "validate_controller_spec",
        "Feedforward",
        "feedforward_row",
        "gravity_compensation_row",
        "model_inversion_row",
        "DerivativeEstimator",
        "LuenbergerObserver",
        "derivative_estimator",
        "luenberger_observer",
        "observer_poles",
        "THESIS_PID",
        "DerivativeFilter",
        "PidFrequencyDesign",
        "PidGains",
        "PidPolynomialDesign",
        "default_anti_windup_gain",
        "design_pid_frequency",
        "design_pid_polynomial",
        "pid_polynomial_poles",
        "THESIS_EIGENVALUES",
        "explicit_poles",
        "poles_from_specs",
        "standard_polynomial_poles",
        "pid_controller",
        "servo_anti_windup_gain",
        "servo_controller",
        "ErrorSpaceSystem",
        "Exosystem",
        "InternalModel",
        "check_error_space_reachability",
        "constant_exosystem",
        "constant_plus_sine_exosystem",
        "error_space_system",
        "exosystem_from_name",
        "internal_model",
        "invariant_zeros",
        "polynomial_exosystem",
        "ramp_exosystem",
        "sine_exosystem",
        "SecondOrderSpec",
        "Specs",
        "damping_from_overshoot",
        "second_order_spec",
        "THESIS_LQR",
        "DesignWarning",
        "LqrDesign",
        "LqrWeights",
        "PolePlacement",
        "ServoDesign",
        "acker",
        "bryson_weights",
        "design_lqr",
        "design_servo_lqr",
        "design_servo_poles",
        "place_poles",
    }
    assert len(before) == 75
    assert set(c.__all__) == before
    from cadel.report.design import bode_figure, step_figure

    assert callable(bode_figure) and callable(step_figure)


_CACHE_PROBE = """
import json
import numpy as np
from cadel.control import _kernel as K
x, w = np.zeros((1, 2)), np.ones((1, 7))
a, b, c, d, l = np.eye(2), np.ones((2, 7)), np.ones((1, 2)), np.ones((1, 7)), np.zeros((2, 1))
xn, u, v = K.controller_step_rows(x, w, a, b, c, d, l, 10.0)
st = K.controller_step_rows.stats
print(json.dumps([sum(st.cache_hits.values()), sum(st.cache_misses.values()), float(u[0])]))
"""


def test_an_edit_of_the_plant_kernels_invalidates_the_cached_kernels_that_embed_them(tmp_path):
    """Numba stamps a cached function with its own file only; the controller step embeds
    ``FUSED_MAX_ROWS`` of ``model/_kernels.py`` (and the simulator's loop embeds the plant
    kernels): an edit there must recompile them, not load the old code."""
    import shutil

    import cadel

    src = tmp_path / "src"
    shutil.copytree(
        Path(cadel.__file__).parent, src / "cadel", ignore=shutil.ignore_patterns("__pycache__")
    )
    env = {**os.environ, "PYTHONPATH": str(src)}
    env.pop("NUMBA_CACHE_DIR", None)

    def probe() -> list[float]:
        r = subprocess.run(
            [sys.executable, "-c", _CACHE_PROBE],
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
        )
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout.strip().splitlines()[-1])

    hits, misses, u = probe()
    assert (hits, misses) == (0, 1)  # compiled (a fresh copy has no cache)
    assert u == 7.0  # v = C x + D w = 7 ones, inside the +-10 V limit
    assert probe()[:2] == [1, 0]  # loaded from the cache
    kernels = src / "cadel" / "model" / "_kernels.py"
    kernels.write_text(kernels.read_text() + "\n# an edit of the plant kernels\n")
    assert probe()[:2] == [0, 1]  # recompiled: the stamp covers the file it embeds


def test_config_show_and_log_show_import_neither_numba_nor_control_nor_matplotlib(tmp_path):
    # a short session on the simulated device gives a real log to show (its metrics
    # need the model's geometry, not its compiled kernels)
    from cadel.config import load_scenario
    from cadel.hardware.device import SimulatedDevice
    from cadel.session import prepare_session, run_session

    plan = prepare_session(
        load_scenario(
            overrides=[
                "trajectory.segments=[{to_deg=10.0, duration_s=1.0}]",
                "session.rate_hz=100",
                "session.controller=pid-thesis",
            ]
        )
    )
    log = tmp_path / "s.jsonl"
    assert run_session(plan, device=SimulatedDevice(plan.model, plan.dt_s), log_path=log).completed
    light = {"numba", "control", "matplotlib", "scipy.signal"}
    for args in (["config", "show"], ["log", "show", str(log)]):
        loaded = _modules_after(_cli(args))
        assert "cadel.config.scenario" in loaded  # the probe did the work
        assert not loaded & light, (args, sorted(loaded & light))


def test_every_module_with_compiled_kernels_stamps_the_cache():
    """A kernel inlined from a module outside ``KERNEL_SOURCES`` would stay cached after
    an edit or an upgrade of that module (the streamed metrics of ``sim/_stream.py``,
    inlined into the simulator's loop, once did): every module that compiles a function
    with ``njit`` is in the stamp (``_jit.py`` only defines the decorator)."""
    import re

    import cadel
    from cadel.control._kernel import KERNEL_SOURCES

    root = Path(cadel.__file__).parent
    compiled = {
        p.relative_to(root).as_posix()
        for p in root.rglob("*.py")
        if re.search(r"^@njit\(", p.read_text(), flags=re.M)
    }
    assert compiled, "no module with @njit found: the search is wrong"
    assert compiled <= set(KERNEL_SOURCES), sorted(compiled - set(KERNEL_SOURCES))
