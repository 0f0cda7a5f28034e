"""State feedback for the internal-model servo: eigenvalue allocation (Ackermann, place) and LQR.

Convention ``u = -K x`` (errata 12), as python-control's ``place``/``acker``/``lqr``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import control as ct
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from cadel.control._linalg import as_matrix, as_poles
from cadel.control.error_space import (
    ErrorSpaceSystem,
    Exosystem,
    InternalModel,
    check_error_space_reachability,
    internal_model,
)
from cadel.errors import ConfigError, DesignError
from cadel.model.linear import LinearPlant

__all__ = [
    "DesignWarning",
    "PolePlacement",
    "LqrWeights",
    "LqrDesign",
    "ServoDesign",
    "THESIS_LQR",
    "acker",
    "place_poles",
    "design_lqr",
    "bryson_weights",
    "design_servo_poles",
    "design_servo_lqr",
]

#: Relative tolerance on ``||K_acker - K_place|| / ||K||`` and on the achieved poles.
CROSS_CHECK_RTOL = 1e-6


class DesignWarning(UserWarning):
    """A design succeeded but a numerical cross-check was looser than its tolerance."""


@dataclass(frozen=True)
class PolePlacement:
    """Result of :func:`place_poles`.

    Attributes
    ----------
    K : ndarray, shape (1, n)
        Gain in use (``place``'s when it ran, else Ackermann's).
    K_acker : ndarray, shape (1, n)
    K_place : ndarray, shape (1, n) or None
        None when ``place`` cannot run (repeated poles).
    requested_poles : ndarray of complex, shape (n,)
    achieved_poles : ndarray of complex, shape (n,)
        ``eig(A - B K)``, sorted like ``requested_poles``.
    relative_disagreement : float
        ``||K_acker - K_place|| / ||K_place||`` (nan without place).
    """

    K: NDArray[np.float64]
    K_acker: NDArray[np.float64]
    K_place: NDArray[np.float64] | None
    requested_poles: NDArray[np.complex128]
    achieved_poles: NDArray[np.complex128]
    relative_disagreement: float


def acker(A: ArrayLike, B: ArrayLike, poles: ArrayLike) -> NDArray[np.float64]:
    """Ackermann's formula ``K = [0 ... 0 1] R^{-1} phi(A)`` (single input).

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, 1)
    poles : array_like, shape (n,)

    Returns
    -------
    ndarray, shape (1, n)
    """
    A = as_matrix(A, "A")
    n = A.shape[0]
    B = as_matrix(B, "B", (n, 1))
    p = as_poles(poles)
    if p.size != n:
        raise ConfigError(f"poles must hold {n} values, got {p.size}")
    coeffs = np.real(np.poly(p))
    # phi(A) by Horner
    phi = np.zeros((n, n))
    for c in coeffs:
        phi = phi @ A + c * np.eye(n)
    R = np.hstack([np.linalg.matrix_power(A, i) @ B for i in range(n)])
    if np.linalg.matrix_rank(R) < n:
        raise DesignError(
            "the system (A, B) is not reachable: its reachability matrix is rank deficient"
        )
    e = np.zeros((1, n))
    e[0, -1] = 1.0
    return np.linalg.solve(R.T, e.T).T @ phi


def _match(
    achieved: NDArray[np.complex128], requested: NDArray[np.complex128]
) -> NDArray[np.complex128]:
    """``achieved`` reordered to pair with ``requested`` greedily by distance."""
    left = list(achieved)
    out = []
    for r in requested:
        k = int(np.argmin([abs(a - r) for a in left]))
        out.append(left.pop(k))
    return np.array(out, dtype=complex)


def place_poles(
    A: ArrayLike, B: ArrayLike, poles: ArrayLike, *, rtol: float = CROSS_CHECK_RTOL
) -> PolePlacement:
    """Place the eigenvalues of ``A - B K`` by Ackermann, cross-checked with ``control.place``.

    ``place`` (Tits-Yang) refuses poles repeated more often than the input count, so
    repeated poles (e.g. the binomial polynomial) use Ackermann alone.  A disagreement
    above ``rtol`` warns (:class:`DesignWarning`).

    Raises
    ------
    DesignError
        Unreachable ``(A, B)``, or the achieved characteristic polynomial (coefficients
        scaled by the poles' geometric mean) misses the requested one by more than
        ``1e3 * rtol`` (a numerically hopeless pole set).
    """
    A = as_matrix(A, "A")
    n = A.shape[0]
    B = as_matrix(B, "B", (n, 1))
    p = as_poles(poles)
    if p.size != n:
        raise ConfigError(f"poles must hold {n} values, got {p.size}")
    k_ack = acker(A, B, p)
    k_place: NDArray[np.float64] | None = None
    rel = math.nan
    repeated = any(np.sum(np.abs(p - lam) <= 1e-9 * max(1.0, abs(lam))) > 1 for lam in p)
    if not repeated:
        try:
            k_place = np.asarray(ct.place(A, B, p), dtype=float).reshape(1, n)
        except (ValueError, np.linalg.LinAlgError):
            k_place = None
    k = k_ack
    if k_place is not None:
        rel = float(np.linalg.norm(k_ack - k_place)) / max(float(np.linalg.norm(k_place)), 1e-300)
        if rel > rtol:
            warnings.warn(
                f"ackermann and place gains differ by {rel:.3g} (relative) > {rtol:g}; using place's",
                DesignWarning,
                stacklevel=2,
            )
        k = k_place
    achieved = _match(np.linalg.eigvals(A - B @ k).astype(np.complex128), p)
    # compare characteristic polynomials (eigenvalues of a repeated root are
    # ill-conditioned: a 1e-16 perturbation moves a 5-fold root by ~1e-3)
    w0 = float(np.exp(np.mean(np.log(np.maximum(np.abs(p), 1e-300)))))
    scale = w0 ** np.arange(n + 1)
    c_req = np.real(np.poly(p)) / scale
    c_got = np.real(np.poly(A - B @ k)) / scale
    err = float(np.max(np.abs(c_got - c_req)) / np.max(np.abs(c_req)))
    if err > 1e3 * rtol:
        raise DesignError(
            f"the placed poles miss the requested ones by {err:.3g} (relative); the pole set is ill-conditioned"
        )
    return PolePlacement(
        K=k,
        K_acker=k_ack,
        K_place=k_place,
        requested_poles=p,
        achieved_poles=achieved,
        relative_disagreement=rel,
    )


@dataclass(frozen=True)
class LqrWeights:
    """LQR weights ``J = int x'Q x + u'R u dt``.

    Attributes
    ----------
    Q : ndarray, shape (n, n)
        Symmetric positive semi-definite state weight.
    R : float
        Input weight [1/V^2], > 0 (errata 14: R must be positive definite).
    """

    Q: NDArray[np.float64]
    R: float

    def __post_init__(self) -> None:
        q = as_matrix(self.Q, "lqr Q")
        if q.shape[0] != q.shape[1]:
            raise ConfigError(f"lqr Q must be square, got shape {q.shape}")
        if not np.allclose(q, q.T, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(q).max())):
            raise ConfigError("lqr Q must be symmetric")
        ev = np.linalg.eigvalsh(q)
        if ev.min() < -1e-12 * max(1.0, ev.max()):
            raise ConfigError(
                f"lqr Q must be positive semi-definite, got smallest eigenvalue {ev.min():.6g}"
            )
        r = self.R
        if not (isinstance(r, (int, float)) and math.isfinite(r) and r > 0):
            raise ConfigError(f"lqr R must be a finite number > 0, got {r!r}")
        object.__setattr__(self, "Q", q)
        object.__setattr__(self, "R", float(r))


#: The thesis's LQR weights (chapter 4) on ``z = [e, e', e'', xi_theta, xi_omega]``;
#: errata 14: R = 0.003 corresponds to an 18.3 V limit by Bryson's rule.
THESIS_LQR = LqrWeights(Q=np.diag([50000.0, 1000.0, 1000.0, 100.0, 10.0]), R=0.003)


@dataclass(frozen=True)
class LqrDesign:
    """Result of :func:`design_lqr`.

    Attributes
    ----------
    K : ndarray, shape (1, n)
        ``R^{-1} B' P``.
    P : ndarray, shape (n, n)
        Stabilising solution of the ARE (eq. 3.71).
    poles : ndarray of complex, shape (n,)
        ``eig(A - B K)``.
    riccati_residual : float
        ``||A'P + PA - P B R^{-1} B' P + Q||_F / max(||Q||_F, ||A'P + PA||_F, 1)``.
    """

    K: NDArray[np.float64]
    P: NDArray[np.float64]
    poles: NDArray[np.complex128]
    riccati_residual: float


def _sqrt_psd(Q: NDArray[np.float64]) -> NDArray[np.float64]:
    w, v = np.linalg.eigh(Q)
    return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def _pbh_fails(
    A: NDArray[np.float64], B: NDArray[np.float64], only_unstable: bool
) -> list[complex]:
    n = A.shape[0]
    out = []
    scale = max(1.0, float(np.linalg.norm(A, 2)), float(np.linalg.norm(B, 2)))
    for lam in np.linalg.eigvals(A):
        if only_unstable and lam.real < 0:
            continue
        s = np.linalg.svd(np.hstack([A - lam * np.eye(n), B]), compute_uv=False)
        if s[-1] < 1e-9 * scale:
            out.append(complex(lam))
    return out


def design_lqr(A: ArrayLike, B: ArrayLike, weights: LqrWeights) -> LqrDesign:
    """Infinite-horizon LQR (thesis Theorem 10 with the conditions of errata 14).

    Raises
    ------
    DesignError
        ``(A, B)`` not stabilisable or ``(A, sqrt Q)`` not detectable (names the mode).
    """
    A = as_matrix(A, "A")
    n = A.shape[0]
    B = as_matrix(B, "B", (n, 1))
    Q = weights.Q
    if Q.shape != (n, n):
        raise ConfigError(f"lqr Q must have shape {(n, n)}, got {Q.shape}")
    R = np.array([[weights.R]])
    bad = _pbh_fails(A, B, only_unstable=True)
    if bad:
        raise DesignError(
            f"(A, B) is not stabilisable: the mode at s = {bad[0]:.6g} is unstable and unreachable"
        )
    bad = _pbh_fails(A.T, _sqrt_psd(Q).T, only_unstable=True)
    if bad:
        raise DesignError(
            f"(A, sqrt Q) is not detectable: the mode at s = {bad[0]:.6g} is not weighted by Q (errata 14)"
        )
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    P = 0.5 * (P + P.T)
    K = np.linalg.solve(R, B.T @ P)
    atp = A.T @ P + P @ A
    res = atp - P @ B @ np.linalg.solve(R, B.T @ P) + Q
    scale = max(float(np.linalg.norm(Q)), float(np.linalg.norm(atp)), 1.0)
    return LqrDesign(
        K=K,
        P=P,
        poles=np.linalg.eigvals(A - B @ K).astype(np.complex128),
        riccati_residual=float(np.linalg.norm(res) / scale),
    )


def bryson_weights(max_deviations: ArrayLike, max_input_v: float) -> LqrWeights:
    """Bryson's rule (thesis eq. 3.73): ``q_ii = 1/xbar_i^2``, ``R = 1/ubar^2``.

    Parameters
    ----------
    max_deviations : array_like, shape (n,)
        Largest acceptable deviation of each state, > 0 (units of the state).
    max_input_v : float
        Largest acceptable input [V], e.g. the 12 V supply (R = 1/144, errata 14).
    """
    x = np.asarray(max_deviations, dtype=float).ravel()
    if x.size == 0 or not np.all(np.isfinite(x)) or np.any(x <= 0):
        raise ConfigError(f"max_deviations must be finite numbers > 0, got {x.tolist()}")
    if not (math.isfinite(max_input_v) and max_input_v > 0):
        raise ConfigError(f"max_input_v must be a finite number > 0, got {max_input_v!r}")
    return LqrWeights(Q=np.diag(1.0 / x**2), R=1.0 / max_input_v**2)


@dataclass(frozen=True)
class ServoDesign:
    """An internal-model servo gain (eq. 3.52) and its realisation (eq. 3.55).

    Attributes
    ----------
    error_space : ErrorSpaceSystem
        The (q+n)-state system of eq. 3.51.
    K_z : ndarray, shape (1, q+n)
        ``u_xi = -K_z z``.
    k : ndarray, shape (q,)
        Error gains ``(k_0, ..., k_{q-1})``.
    K_xi : ndarray, shape (1, n)
        State gain: ``u = -K_xi x + H(s) e``.
    internal_model : InternalModel
        Realisation of ``H(s)``.
    poles : ndarray of complex, shape (q+n,)
        ``eig(A_z - B_z K_z)``.
    method : str
        ``"poles"`` or ``"lqr"``.
    placement : PolePlacement or None
    lqr : LqrDesign or None
    """

    error_space: ErrorSpaceSystem
    K_z: NDArray[np.float64]
    k: NDArray[np.float64]
    K_xi: NDArray[np.float64]
    internal_model: InternalModel
    poles: NDArray[np.complex128]
    method: str
    placement: PolePlacement | None = None
    lqr: LqrDesign | None = None

    @property
    def exosystem(self) -> Exosystem:
        """The exosystem."""
        return self.error_space.exosystem


def _servo(
    es: ErrorSpaceSystem, K_z: NDArray[np.float64], method: str, **extra: object
) -> ServoDesign:
    q = es.exosystem.order
    k = K_z[0, :q].copy()
    return ServoDesign(
        error_space=es,
        K_z=K_z,
        k=k,
        K_xi=K_z[:, q:].copy(),
        internal_model=internal_model(es.exosystem, k),
        poles=np.linalg.eigvals(es.A - es.B @ K_z).astype(np.complex128),
        method=method,
        **extra,  # type: ignore[arg-type]
    )


def design_servo_poles(plant: LinearPlant, exosystem: Exosystem, poles: ArrayLike) -> ServoDesign:
    """Servo by eigenvalue allocation on the error-space system.

    Parameters
    ----------
    plant : LinearPlant
        Design plant (n states; usually ``plant.reduced()``).
    exosystem : Exosystem
    poles : array_like, shape (q+n,)
        Closed-loop poles [rad/s].

    Raises
    ------
    DesignError
        Unreachable error-space system (with the cause), or a hopeless pole set.
    """
    es = check_error_space_reachability(plant, exosystem)
    p = as_poles(poles)
    if p.size != es.order:
        raise ConfigError(f"poles must hold q + n = {es.order} values, got {p.size}")
    pl = place_poles(es.A, es.B, p)
    d = _servo(es, pl.K, "poles", placement=pl)
    return d


def design_servo_lqr(plant: LinearPlant, exosystem: Exosystem, weights: LqrWeights) -> ServoDesign:
    """Servo by LQR on the error-space system (``Q`` of shape (q+n, q+n))."""
    es = check_error_space_reachability(plant, exosystem)
    lq = design_lqr(es.A, es.B, weights)
    return _servo(es, lq.K, "lqr", lqr=lq)
