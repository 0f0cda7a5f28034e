"""Run a scenario's controllers: design on the nominal model, simulate on the device.

This is the library behind ``cadel simulate``: the same scenario file and the same
controller objects as ``cadel design`` and ``cadel run``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from cadel.config import Scenario
from cadel.control.analysis import DesignAnalysis, analyse, measurement_delay_samples
from cadel.control.factory import DesignedController, design_all
from cadel.model.plant import DeviceModel, NonlinearPlant
from cadel.sim.engine import SimOptions, SimResult, simulate
from cadel.sim.metrics import run_metrics
from cadel.trajectory.plan import Trajectory, plan_trajectory


@dataclass(frozen=True)
class RunOutcome:
    """One controller's design, simulated run and metrics.

    Attributes
    ----------
    designed : DesignedController
    result : SimResult
    metrics : dict
        :func:`cadel.sim.metrics.run_metrics` of the run, with ``sampled_stable`` and
        ``spectral_radius`` of ``analysis``.
    analysis : DesignAnalysis or None
        The linear analysis (continuous and sampled loop) on the simulated plant's
        linearisation, at the simulation's rate and measurement delay.
    """

    designed: DesignedController
    result: SimResult
    metrics: dict[str, Any]
    analysis: DesignAnalysis | None = None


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
    simulated = plant_model(scenario)
    plant = NonlinearPlant(simulated)
    # the sampled loop of each design on the plant it is simulated on (the nominal one
    # unless simulation.plant_overrides), at the loop's rate and measurement delay
    linear = simulated.linearise()
    sim = scenario.simulation
    delay = measurement_delay_samples(sim.measurement_delay_s, 1.0 / sim.controller_rate_hz)
    opts = SimOptions.from_scenario(scenario)
    outcomes = []
    for d in designs:
        if progress:
            progress(d.name)
        res = simulate(d.controller, plant, traj, reference_model=nominal, options=opts)
        a = analyse(d, linear, delay_samples=delay)
        m = run_metrics(res)
        m["sampled_stable"] = bool(a.sampled.stable) if a.sampled is not None else math.nan
        m["spectral_radius"] = a.sampled.spectral_radius if a.sampled is not None else math.nan
        outcomes.append(RunOutcome(d, res, m, a))
    return traj, outcomes
