"""Compiled step of :class:`~cadel.control.base.LinearController`: one implementation.

``LinearController.step`` and the simulator's compiled closed loop both call
:func:`controller_step_lanes`, so the controller that is simulated is the controller
that runs on the motors.  Like the plant kernels (:mod:`cadel.model._kernels`) it works
on *lanes*: ``X[i, r]`` is state ``i`` of row ``r``, every operation a loop over the
rows (or, for one or two rows, one loop over the rows with the products inside), each
row through the same IEEE operations in the same order whatever the batch (a batch
of N equals N single runs bit for bit).
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numba.core import caching

from cadel._jit import njit
from cadel.model._kernels import FUSED_MAX_ROWS

_NB = {"cache": True, "nogil": True, "error_model": "numpy"}


# -- on-disk cache of the kernels that embed other modules' kernels -------------------------
# Numba stamps a cached function with the source of its own file only, while the code it
# stores embeds every function it calls and every global it reads, from other files too
# (numba documents this limitation: "Cache invalidation fails to recognize changes in
# functions defined in a different file").  The controller step below reads
# ``FUSED_MAX_ROWS`` of the plant kernels, and the simulator's loop (:mod:`cadel.sim._loop`,
# which imports this module first) embeds both: without a wider stamp, an edit of
# ``model/_kernels.py`` would leave the simulator running the old physics.  The locator
# below is numba's own (it keeps the folder numba picks), with a stamp that also covers
# the sources of all of cadel's kernel modules.

#: The kernel modules (relative to the cadel package) whose code the stamped functions embed.
KERNEL_SOURCES = (
    "model/_kernels.py",
    "model/_friction.py",
    "control/_kernel.py",
    "sim/_loop.py",
    "sim/_stream.py",
)
_PACKAGE = Path(__file__).resolve().parent.parent


@functools.cache
def _source_hash(path: Path, mtime_ns: int, size: int) -> bytes:
    return hashlib.sha256(path.read_bytes()).digest()


def kernel_sources_stamp() -> tuple[bytes, ...]:
    """SHA-256 of each of :data:`KERNEL_SOURCES` (as they are on disk now)."""
    out = []
    for rel in KERNEL_SOURCES:
        path = _PACKAGE / rel
        try:
            st = path.stat()
        except OSError:  # not a plain file (a zipped install): numba's own stamp only
            out.append(b"")
            continue
        out.append(_source_hash(path, st.st_mtime_ns, st.st_size))
    return tuple(out)


class _KernelSourcesLocator(caching._CacheLocator):
    """Numba's locator for a function of cadel, stamped also with :data:`KERNEL_SOURCES`."""

    def __init__(self, inner: caching._CacheLocator) -> None:
        self._inner = inner

    def ensure_cache_path(self) -> None:
        self._inner.ensure_cache_path()

    def get_cache_path(self) -> str:
        return self._inner.get_cache_path()

    def get_source_stamp(self) -> object:
        return (self._inner.get_source_stamp(), kernel_sources_stamp())

    def get_disambiguator(self) -> str:
        return self._inner.get_disambiguator()

    @classmethod
    def from_function(
        cls, py_func: Callable[..., Any], py_file: str
    ) -> _KernelSourcesLocator | None:
        if not py_func.__module__.startswith("cadel."):
            return None
        for other in _LOCATORS:
            if other is not cls:
                inner = other.from_function(py_func, py_file)
                if inner is not None:
                    return cls(inner)
        return None


# numba >= 0.61 names the class CacheImpl, 0.60 _CacheImpl.  A locator is chosen when a
# function is decorated: this runs before the decorators below and those of _loop.
_CACHE_IMPL: Any = getattr(caching, "CacheImpl", None)
if _CACHE_IMPL is None:  # numba 0.60 (numba's own types name the class of the newer versions)
    _CACHE_IMPL = getattr(caching, "_CacheImpl")  # noqa: B009
_LOCATORS: list[type[caching._CacheLocator]] = _CACHE_IMPL._locator_classes
_LOCATORS[:] = [c for c in _LOCATORS if c.__qualname__ != _KernelSourcesLocator.__qualname__]
_LOCATORS.insert(0, _KernelSourcesLocator)


@njit(**_NB, inline="always")
def controller_output_lanes(
    X: np.ndarray,
    W: np.ndarray,
    C: np.ndarray,
    D: np.ndarray,
    u_max: float,
    Uo: np.ndarray,
    Vo: np.ndarray,
) -> None:
    """``v = C x + D w`` and ``u = clip(v, -u_max, u_max)`` of every row into ``Vo``, ``Uo``.

    ``X`` (n_c, rows), ``W`` (7, rows).  Every product is a loop over the rows (zero
    coefficients skipped, the same for every row).
    """
    nc = X.shape[0]
    nw = W.shape[0]
    L = W.shape[1]
    if L <= FUSED_MAX_ROWS:
        for r in range(L):
            v = 0.0
            for j in range(nc):
                c = C[0, j]
                if c != 0.0:
                    v += c * X[j, r]
            for j in range(nw):
                c = D[0, j]
                if c != 0.0:
                    v += c * W[j, r]
            Vo[r] = v
            Uo[r] = min(max(v, -u_max), u_max)
        return
    for r in range(L):
        Vo[r] = 0.0
    for j in range(nc):
        c = C[0, j]
        if c != 0.0:
            for r in range(L):
                Vo[r] += c * X[j, r]
    for j in range(nw):
        c = D[0, j]
        if c != 0.0:
            for r in range(L):
                Vo[r] += c * W[j, r]
    for r in range(L):
        Uo[r] = min(max(Vo[r], -u_max), u_max)


@njit(**_NB, inline="always")
def controller_step_lanes(
    X: np.ndarray,
    W: np.ndarray,
    Ad: np.ndarray,
    Bd: np.ndarray,
    C: np.ndarray,
    D: np.ndarray,
    Ld: np.ndarray,
    u_max: float,
    XN: np.ndarray,
    Uo: np.ndarray,
    Vo: np.ndarray,
) -> None:
    """One sample of ``v = C x + D w; u = clip(v); x+ = Ad x + Bd w + Ld (u - v)``.

    ``X`` (n_c, rows), ``W`` (7, rows) -> ``XN`` (may not alias ``X``), the saturated
    ``Uo`` and unsaturated ``Vo`` commands (rows,) [V].
    """
    nc = X.shape[0]
    nw = W.shape[0]
    L = W.shape[1]
    controller_output_lanes(X, W, C, D, u_max, Uo, Vo)
    if L <= FUSED_MAX_ROWS:
        for r in range(L):
            du = Uo[r] - Vo[r]
            for i in range(nc):
                acc = 0.0
                for j in range(nc):
                    c = Ad[i, j]
                    if c != 0.0:
                        acc += c * X[j, r]
                for j in range(nw):
                    c = Bd[i, j]
                    if c != 0.0:
                        acc += c * W[j, r]
                c = Ld[i, 0]
                if c != 0.0:
                    acc += c * du
                XN[i, r] = acc
        return
    for i in range(nc):
        for r in range(L):
            XN[i, r] = 0.0
        for j in range(nc):
            c = Ad[i, j]
            if c != 0.0:
                for r in range(L):
                    XN[i, r] += c * X[j, r]
        for j in range(nw):
            c = Bd[i, j]
            if c != 0.0:
                for r in range(L):
                    XN[i, r] += c * W[j, r]
        c = Ld[i, 0]
        if c != 0.0:
            for r in range(L):
                XN[i, r] += c * (Uo[r] - Vo[r])


@njit(**_NB)
def controller_step_rows(
    X: np.ndarray,
    W: np.ndarray,
    Ad: np.ndarray,
    Bd: np.ndarray,
    C: np.ndarray,
    D: np.ndarray,
    Ld: np.ndarray,
    u_max: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`controller_step_lanes` for row-major ``X`` (rows, n_c), ``W`` (rows, 7):
    ``(X_next, u, v)``."""
    n = X.shape[0]
    Xl = np.ascontiguousarray(X.T)
    Wl = np.ascontiguousarray(W.T)
    XN = np.empty_like(Xl)
    u = np.empty(n)
    v = np.empty(n)
    controller_step_lanes(Xl, Wl, Ad, Bd, C, D, Ld, u_max, XN, u, v)
    return np.ascontiguousarray(XN.T), u, v
