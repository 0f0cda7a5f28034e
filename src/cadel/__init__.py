"""cadel: model, plan, design, simulate and run the control of a two-cable elbow device.

The public API is small: load a scenario, build the device model, plan a motion,
design controllers, simulate them, run them on servos.

>>> import cadel
>>> scenario = cadel.load_scenario()          # the built-in default device

``import cadel`` itself is light (``cadel --version`` loads nothing of the library):
the names below are imported from their subpackage on first use (PEP 562).

One BLAS thread.  Every matrix cadel factors or exponentiates is small (a few states:
a design, a discretisation, a margin, a fit's Jacobian), and its parallel work is its
own (the engine's threads over rows, Dask's processes).  OpenBLAS's default of a thread
per core makes such small calls wait on threads that another process holds: on this
project's 2-core machine beside one busy loop, ``scipy.linalg.expm`` of a 4 x 4 matrix
took 12 ms instead of 0.04 ms, which turned a study's per-patient analysis into most of
its time.  ``import cadel`` therefore sets ``OPENBLAS_NUM_THREADS``, ``MKL_NUM_THREADS``
and ``BLIS_NUM_THREADS`` to 1 unless they are set already (they take effect if numpy
is imported after cadel, as by the ``cadel`` command); code that imported numpy first
can call :func:`cadel.one_blas_thread`.
"""

from __future__ import annotations

import os as _os
from typing import TYPE_CHECKING

from cadel._lazy import lazy_exports
from cadel._version import __version__

# before anything imports numpy (cadel._lazy and cadel._version do not)
#: The BLAS libraries' thread variables that ``import cadel`` sets to 1 unless set.
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")
for _name in BLAS_THREAD_VARIABLES:
    _os.environ.setdefault(_name, "1")

#: public name -> the module it comes from
_LAZY = {
    "Scenario": "cadel.config",
    "load_scenario": "cadel.config",
}

__all__ = ["Scenario", "load_scenario", "one_blas_thread", "__version__"]


def one_blas_thread() -> bool:
    """Limit the BLAS libraries numpy already loaded to one thread (threadpoolctl).

    ``import cadel`` sets the thread variables before numpy loads; this is for a
    process that imported numpy first.  Returns False when threadpoolctl is not
    installed (nothing changed).
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return False
    threadpool_limits(limits=1, user_api="blas")
    return True


if TYPE_CHECKING:
    from cadel.config import Scenario, load_scenario


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, __all__)
