"""cadel: model, plan, design, simulate and run the control of a two-cable elbow device.

The public API is small: load a scenario, build the device model, plan a motion,
design controllers, simulate them, run them on servos.

>>> import cadel
>>> scenario = cadel.load_scenario()          # the built-in default device
"""

from __future__ import annotations

__version__ = "0.1.0"

from cadel.config import Scenario, load_scenario  # noqa: E402

__all__ = ["Scenario", "load_scenario", "__version__"]
