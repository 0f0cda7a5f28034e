"""The simulator: one run or a batch of the sampled-data loop, the scenario study, metrics.

The names below are imported from their module on first use (PEP 562), so importing
the package stays light.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from cadel._lazy import lazy_exports

#: public name -> the module it comes from
_LAZY = {
    "SimOptions": "cadel.sim.engine",
    "SimResult": "cadel.sim.engine",
    "simulate": "cadel.sim.engine",
    "RunOutcome": "cadel.sim.study",
    "run_scenario": "cadel.sim.study",
    "plant_model": "cadel.sim.study",
    "METRICS": "cadel.sim.metrics",
    "metrics_from_signals": "cadel.sim.metrics",
    "run_metrics": "cadel.sim.metrics",
    "RunEvent": "cadel.sim.events",
    "Coverage": "cadel.sim.events",
    "detect_events": "cadel.sim.events",
}

__all__ = [
    "SimOptions",
    "SimResult",
    "simulate",
    "RunOutcome",
    "run_scenario",
    "plant_model",
    "METRICS",
    "metrics_from_signals",
    "run_metrics",
    "RunEvent",
    "Coverage",
    "detect_events",
]

if TYPE_CHECKING:
    from cadel.sim.engine import SimOptions, SimResult, simulate
    from cadel.sim.events import Coverage, RunEvent, detect_events
    from cadel.sim.metrics import METRICS, metrics_from_signals, run_metrics
    from cadel.sim.study import RunOutcome, plant_model, run_scenario


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, __all__)
