"""Internal-model servo: exosystems, the error-space system and its realisation (thesis 3.35-3.55).

Sign convention (errata 12): ``u = -K x`` throughout, the tracking error is
``e = y - r`` (eq. 3.46), and the controller in original coordinates is
``u = -K_xi x + H(s) e`` with ``H(s) = -(k_{q-1} s^{q-1} + ... + k_0)/p(s)`` (eq. 3.55,
H carrying the minus sign).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from cadel.errors import ConfigError, DesignError
from cadel.model.linear import LinearPlant

__all__ = [
    "Exosystem",
    "ErrorSpaceSystem",
    "InternalModel",
    "constant_exosystem",
    "ramp_exosystem",
    "sine_exosystem",
    "constant_plus_sine_exosystem",
    "polynomial_exosystem",
    "exosystem_from_name",
    "EXOSYSTEM_NAMES",
    "error_space_system",
    "check_error_space_reachability",
    "invariant_zeros",
    "internal_model",
]

EXOSYSTEM_NAMES = ("constant", "ramp", "sine", "constant+sine", "polynomial")


@dataclass(frozen=True)
class Exosystem:
    """A reference model ``r^(q) + beta_{q-1} r^(q-1) + ... + beta_0 r = 0`` (eq. 3.35).

    Attributes
    ----------
    name : str
        E.g. ``"constant+sine"``.
    coefficients : ndarray, shape (q+1,)
        Monic ``p(s) = s^q + beta_{q-1} s^{q-1} + ... + beta_0`` (eq. 3.39), highest power first.
    """

    name: str
    coefficients: NDArray[np.float64]

    def __post_init__(self) -> None:
        c = np.asarray(self.coefficients, dtype=float).ravel()
        if c.size < 2 or c[0] != 1.0 or not np.all(np.isfinite(c)):
            raise ConfigError(
                f"exosystem coefficients must be monic, finite, of degree >= 1, got {c.tolist()}"
            )
        object.__setattr__(self, "coefficients", c)

    @property
    def order(self) -> int:
        """``q``, the degree of ``p(s)``."""
        return self.coefficients.size - 1

    @property
    def roots(self) -> NDArray[np.complex128]:
        """Roots of ``p(s)`` [rad/s] (the modes the loop tracks without error)."""
        return np.roots(self.coefficients).astype(complex)

    @property
    def beta(self) -> NDArray[np.float64]:
        """``(beta_0, ..., beta_{q-1})``, lowest power first."""
        return self.coefficients[1:][::-1].copy()

    def companion(self) -> NDArray[np.float64]:
        """Companion matrix (q, q) with ones on the superdiagonal and ``-beta`` in the last row."""
        q = self.order
        a = np.zeros((q, q))
        a[:-1, 1:] = np.eye(q - 1)
        a[-1, :] = -self.beta
        return a


def constant_exosystem() -> Exosystem:
    """Constant reference: ``p(s) = s`` (eq. 3.41)."""
    return Exosystem("constant", np.array([1.0, 0.0]))


def ramp_exosystem() -> Exosystem:
    """Ramp (and constant): ``p(s) = s^2``."""
    return Exosystem("ramp", np.array([1.0, 0.0, 0.0]))


def _check_frequency(omega0: float) -> float:
    if not (isinstance(omega0, (int, float)) and math.isfinite(omega0) and omega0 > 0):
        raise ConfigError(f"exosystem_frequency_rad_s must be a finite number > 0, got {omega0!r}")
    return float(omega0)


def sine_exosystem(omega0_rad_s: float) -> Exosystem:
    """Sinusoid of frequency ``w_0``: ``p(s) = s^2 + w_0^2`` (eq. 3.42)."""
    w = _check_frequency(omega0_rad_s)
    return Exosystem("sine", np.array([1.0, 0.0, w * w]))


def constant_plus_sine_exosystem(omega0_rad_s: float) -> Exosystem:
    """Constant plus sinusoid: ``p(s) = s^3 + w_0^2 s`` (eq. 3.43, ``w_0`` a parameter, errata 13)."""
    w = _check_frequency(omega0_rad_s)
    return Exosystem("constant+sine", np.array([1.0, 0.0, w * w, 0.0]))


def polynomial_exosystem(order: int) -> Exosystem:
    """Polynomial in time of degree ``order - 1``: ``p(s) = s^order``."""
    if not (isinstance(order, int) and not isinstance(order, bool) and 1 <= order <= 6):
        raise ConfigError(f"exosystem_order must be an integer in [1, 6], got {order!r}")
    c = np.zeros(order + 1)
    c[0] = 1.0
    return Exosystem(f"polynomial{order}", c)


def exosystem_from_name(
    name: str, *, frequency_rad_s: float | None = None, order: int = 3
) -> Exosystem:
    """Exosystem by name (one of :data:`EXOSYSTEM_NAMES`)."""
    if name == "constant":
        return constant_exosystem()
    if name == "ramp":
        return ramp_exosystem()
    if name == "polynomial":
        return polynomial_exosystem(order)
    if name in ("sine", "constant+sine"):
        if frequency_rad_s is None:
            raise ConfigError(f"exosystem {name!r} needs exosystem_frequency_rad_s")
        return (
            sine_exosystem(frequency_rad_s)
            if name == "sine"
            else constant_plus_sine_exosystem(frequency_rad_s)
        )
    raise ConfigError(f"exosystem must be one of {EXOSYSTEM_NAMES}, got {name!r}")


@dataclass(frozen=True)
class ErrorSpaceSystem:
    """The error-space model of eq. 3.51: ``z' = A z + B u_xi``.

    ``z = [e, e', ..., e^(q-1), xi]`` with ``xi = sum_i beta_i x^(i)`` (eq. 3.48) and
    ``u_xi = sum_i beta_i u^(i)``.

    Attributes
    ----------
    A : ndarray, shape (q+n, q+n)
    B : ndarray, shape (q+n, 1)
    exosystem : Exosystem
    plant : LinearPlant
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    exosystem: Exosystem
    plant: LinearPlant

    @property
    def order(self) -> int:
        """``q + n``."""
        return self.A.shape[0]

    @property
    def state_names(self) -> tuple[str, ...]:
        """``("e", "e'", ..., "xi_theta", "xi_omega", ...)``."""
        q = self.exosystem.order
        return tuple("e" + "'" * i for i in range(q)) + tuple(
            "xi_" + s for s in self.plant.state_names
        )


def error_space_system(plant: LinearPlant, exosystem: Exosystem) -> ErrorSpaceSystem:
    """Build the error-space system of thesis eq. 3.51.

    ``e^(q) = -sum_{i<q} beta_i e^(i) + C xi`` (from eq. 3.47) and ``xi' = A xi + B u_xi``
    (eq. 3.50), so ``A_z = [[companion(p), [0; C]], [0, A]]``, ``B_z = [0; B]``.
    """
    q, n = exosystem.order, plant.n_states
    a = np.zeros((q + n, q + n))
    a[:q, :q] = exosystem.companion()
    a[q - 1, q:] = plant.C[0]
    a[q:, q:] = plant.A
    b = np.zeros((q + n, 1))
    b[q:, :] = plant.B
    return ErrorSpaceSystem(A=a, B=b, exosystem=exosystem, plant=plant)


def invariant_zeros(
    A: NDArray[np.float64],
    B: NDArray[np.float64],
    C: NDArray[np.float64],
    D: NDArray[np.float64] | None = None,
) -> NDArray[np.complex128]:
    """Finite invariant zeros of ``(A, B, C, D)``: generalized eigenvalues of the Rosenbrock pencil.

    Returns
    -------
    ndarray of complex, shape (n_z,) [rad/s]
    """
    n, m = B.shape
    p = C.shape[0]
    D = np.zeros((p, m)) if D is None else D
    M = np.block([[A, B], [C, D]])
    N = np.zeros_like(M)
    N[:n, :n] = np.eye(n)
    w = scipy.linalg.eigvals(M, N)
    return w[np.isfinite(w) & (np.abs(w) < 1e12)]


def _unreachable_modes(
    A: NDArray[np.float64], B: NDArray[np.float64], tol: float = 1e-9
) -> list[complex]:
    """Eigenvalues failing the PBH test ``rank [A - lambda I, B] = n``."""
    n = A.shape[0]
    bad = []
    for lam in np.linalg.eigvals(A):
        m = np.hstack([A - lam * np.eye(n), B])
        s = np.linalg.svd(m, compute_uv=False)
        scale = max(1.0, float(np.linalg.norm(A, 2)), float(np.linalg.norm(B, 2)))
        if s[-1] < tol * scale:
            bad.append(complex(lam))
    return bad


def check_error_space_reachability(plant: LinearPlant, exosystem: Exosystem) -> ErrorSpaceSystem:
    """Check that the error-space system is reachable and return it.

    Errata 13: ``(A_z, B_z)`` is reachable if and only if ``(A, B)`` is reachable and the
    plant has no (invariant) zero at a root of the exosystem polynomial ``p(s)``.

    Raises
    ------
    DesignError
        Naming the cause: the unreachable plant mode, or the zero that coincides with
        an exosystem root.
    """
    bad = _unreachable_modes(plant.A, plant.B)
    if bad:
        lam = bad[0]
        raise DesignError(
            f"the plant (A, B) is not reachable: its mode at s = {lam:.6g} cannot be moved by the input, "
            "so no state feedback can place the servo's poles"
        )
    zeros = invariant_zeros(plant.A, plant.B, plant.C)
    for root in exosystem.roots:
        if zeros.size:
            k = int(np.argmin(np.abs(zeros - root)))
            if abs(zeros[k] - root) < 1e-7 * max(1.0, abs(root)):
                raise DesignError(
                    f"the plant has a zero at s = {zeros[k]:.6g} that coincides with the exosystem root "
                    f"s = {root:.6g} of {exosystem.name!r}, so the error-space system is not reachable (errata 13)"
                )
    es = error_space_system(plant, exosystem)
    bad = _unreachable_modes(es.A, es.B)
    if bad:
        raise DesignError(
            f"the error-space system of {exosystem.name!r} is not reachable at s = {bad[0]:.6g}"
        )
    return es


@dataclass(frozen=True)
class InternalModel:
    """State-space realisation of ``H(s) = -(k_{q-1} s^{q-1} + ... + k_0)/p(s)`` (eq. 3.54).

    ``x_h' = A x_h + B e``, ``H(s) e = C x_h`` (controllable canonical form, errata 12:
    the minus sign is inside C).

    Attributes
    ----------
    A : ndarray, shape (q, q)
    B : ndarray, shape (q, 1)
    C : ndarray, shape (1, q)
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    C: NDArray[np.float64]

    def transfer_function_coefficients(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(num, den)`` of H(s), highest power first."""
        den = np.concatenate([[1.0], -self.A[-1, ::-1]])
        num = self.C[0, ::-1].copy()
        return num, den


def internal_model(exosystem: Exosystem, k: NDArray[np.float64]) -> InternalModel:
    """Realise ``H(s)`` from the error gains ``k = (k_0, ..., k_{q-1})`` (eq. 3.54-3.55)."""
    q = exosystem.order
    k = np.asarray(k, dtype=float).ravel()
    if k.size != q:
        raise ConfigError(f"internal model needs {q} error gains, got {k.size}")
    a = exosystem.companion()
    b = np.zeros((q, 1))
    b[-1, 0] = 1.0
    return InternalModel(A=a, B=b, C=-k.reshape(1, q))
