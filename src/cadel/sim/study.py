"""Run a scenario's controllers: design on the nominal model, simulate on the device.

This is the library behind ``cadel simulate``: the same scenario file and the same
controller objects as ``cadel design`` and ``cadel run``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from cadel.config import Scenario
from cadel.control.factory import DesignedController, design_controller
from cadel.errors import ConfigError
from cadel.model.plant import DeviceModel, NonlinearPlant
from cadel.sim.engine import SimOptions, SimResult, simulate
from cadel.sim.metrics import run_metrics
from cadel.trajectory.plan import Trajectory, plan_trajectory


@dataclass(frozen=True)
class RunOutcome:
    """One controller's design, simulated run and metrics."""

    designed: DesignedController
    result: SimResult
    metrics: dict[str, Any]


def design_all(
    scenario: Scenario, model: DeviceModel | None = None, names: Sequence[str] | None = None
) -> list[DesignedController]:
    """Design the scenario's controllers (optionally only ``names``) on its linearised plant."""
    model = DeviceModel.from_scenario(scenario) if model is None else model
    specs = list(scenario.controllers)
    if not specs:
        raise ConfigError("the scenario lists no [[controllers]] to design")
    if names:
        known = [s.get("name") for s in specs]
        missing = [n for n in names if n not in known]
        if missing:
            raise ConfigError(f"--controllers names {missing} that the scenario does not define; it has {known}")
        specs = [s for s in specs if s.get("name") in names]
    dt = 1.0 / scenario.simulation.controller_rate_hz
    plant = model.linearise()
    out = []
    for i, spec in enumerate(specs):
        full = dict(spec)
        full.setdefault("settling_time_s", scenario.specs.settling_time_s)
        full.setdefault("overshoot", scenario.specs.overshoot)
        out.append(
            design_controller(
                full, plant, dt_s=dt, u_max_v=model.supply_voltage_v,
                where=f"controllers[{scenario.controllers.index(spec)}]",
            )
        )
    return out


def plant_model(scenario: Scenario) -> DeviceModel:
    """The model the simulated plant runs: the scenario with ``simulation.plant_overrides``.

    The controllers are designed on the nominal scenario; overrides here create a model
    mismatch (e.g. ``["patient.forearm_mass_kg=2.0"]``).
    """
    ov = list(scenario.simulation.plant_overrides)
    return DeviceModel.from_scenario(scenario.with_overrides(ov) if ov else scenario)


def run_scenario(
    scenario: Scenario,
    names: Sequence[str] | None = None,
    *,
    progress: Callable[[str], None] | None = None,
) -> tuple[Trajectory, list[RunOutcome]]:
    """Plan, design and simulate every (or the named) controller of a scenario."""
    nominal = DeviceModel.from_scenario(scenario)
    traj = plan_trajectory(scenario, nominal)
    designs = design_all(scenario, nominal, names)
    plant = NonlinearPlant(plant_model(scenario))
    opts = SimOptions.from_scenario(scenario)
    outcomes = []
    for d in designs:
        if progress:
            progress(d.name)
        res = simulate(d.controller, plant, traj, reference_model=nominal, options=opts)
        outcomes.append(RunOutcome(d, res, run_metrics(res)))
    return traj, outcomes
