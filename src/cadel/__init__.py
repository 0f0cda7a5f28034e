"""cadel: model, plan, design, simulate and run the control of a two-cable elbow device.

The public API is small: load a scenario, build the device model, plan a motion,
design controllers, simulate them, run them on servos.

>>> import cadel
>>> scenario = cadel.load_scenario()          # the built-in default device

``import cadel`` itself is light (``cadel --version`` loads nothing of the library):
the names below are imported from their subpackage on first use (PEP 562).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from cadel._lazy import lazy_exports
from cadel._version import __version__

#: public name -> the module it comes from
_LAZY = {
    "Scenario": "cadel.config",
    "load_scenario": "cadel.config",
}

__all__ = ["Scenario", "load_scenario", "__version__"]

if TYPE_CHECKING:
    from cadel.config import Scenario, load_scenario


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, __all__)
