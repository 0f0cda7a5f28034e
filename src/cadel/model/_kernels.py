"""Compiled kernels of the nonlinear plant: the single implementation of its dynamics.

:class:`cadel.model.plant.NonlinearPlant` calls these for every step and output, and the
simulator's closed loop (:mod:`cadel.sim.engine`) calls the same functions from its own
compiled loop, so the simulator, the emulator and the tests run one copy of the physics.

Layout: *lanes*.  A batch is stored variable-major, ``X[i, r]`` = state ``i`` of row
``r`` (shape ``(n_x, rows)``), and every kernel is a sequence of loops over the rows.
The rows of a loop are independent, so the processor overlaps them (and the compiler
turns them into SIMD instructions) instead of waiting on the latency of one row's
chain of divisions and square roots.  Every row still goes through exactly the same
IEEE operations in the same order whatever the batch (no fused multiply-adds,
no reassociation: ``fastmath`` is off), so a batch of N equals N single runs bit for bit.

Parameter vectors (float64):

``geo``  = ``[c0, rho, psi, l0, R, cos psi, sin psi]``: the cable geometry of
:class:`~cadel.model.geometry.CableGeometry` (``l^2 = c0 - 2 rho sin(alpha + psi)``,
``theta = (l0 - l)/R``);
``mot``  = ``[k_t, k_e, R_a, L_a, F_m, I_m, k_drv, T_drv, tau_c, w_c, law, tau_s, w_s,
alpha, K_l, K_ls]``: the motor and driver of :class:`~cadel.model.motor.MotorParams` /
``DriverParams``, then the friction block ``mot[8:16]``
(:data:`cadel.model._friction.FRICTION_BLOCK`, built by
:meth:`cadel.model.motor.FrictionParams.vector` of ``DeviceModel.friction``): the
Coulomb level ``tau_c`` [N*m], its linear zone ``w_c`` [rad/s], the law's code
(:data:`~cadel.model._friction.LAW_CODES`), the static (breakaway) level ``tau_s``
[N*m], the Stribeck speed ``w_s`` [rad/s] and exponent ``alpha``, the load
coefficients ``K_l`` and ``K_ls`` (:func:`friction_torque`);
``lay``  = ``[n_dof, n_motors, has_driver, has_current, coupled]`` (int64);
``LD``   = array (5, rows) of ``[m, l_c, I_e, b, g]`` per row (forearm load of each row,
with the local gravity ``g`` of :class:`~cadel.model.load.ForearmLoad`).

Every entry point of :class:`~cadel.model.plant.NonlinearPlant` -- ``step`` (and the
simulator's loop), ``acceleration``, ``derivatives``, ``outputs`` -- evaluates the forces
through :func:`forces_lanes` with the same parameter vectors, so they share one law for
every torque (no entry point gets its own friction zone or its own ``g``).  The friction
of a shaft is :func:`friction_torque` wherever it is computed: in the forces (step,
acceleration, derivatives), in the outputs' cable balance (:func:`shaft_friction_rows`),
in the simulator's record (:mod:`cadel.sim._loop`) and in :func:`friction_array` for
numpy callers; :func:`shaft_friction_lanes` gives it the gearbox torque from the state.

The exact step blocks (see :meth:`NonlinearPlant.discretise`) come split into the
entries that do not depend on the inverse inertia, ``c0`` (n_x, n_c), and those that
do, ``var`` (n_var, 2) indices with their monomial coefficients ``cvar`` (K, n_var).

Long module: every compiled expression of the plant (pose terms, friction, armature,
forces, the fused predictor-corrector step and their row wrappers) in the one file whose
hash stamps the numba cache of every kernel that inlines it.
"""

from __future__ import annotations

import math

import numpy as np

from cadel._jit import njit

# error_model "numpy": a division by zero gives inf/NaN (caught by the loop's divergence
# check) instead of raising, and removes a branch from every division.
_NB = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}
# Small functions are inlined into their callers: a call between compiled functions
# passes every array argument, which costs more than the arithmetic here.  The two large
# kernels (forces_lanes, step_lanes: over 300 Numba IR statements) are compiled once and
# called instead: inlined, each caller got its own copy (forces_lanes three times in the
# simulator's loop), which doubled the first compilation (first `cadel simulate` 27 -> 15 s
# of CPU, `cadel emulate` 14 -> 8.5 s) for +10 ms per 50 s single run (26 -> 36 ms; a batch
# of 512 unchanged).  The results are bit-identical either way (no fast-math).
_INL = {
    **_NB,
    "inline": lambda expr, caller, callee: (
        sum(len(block.body) for block in callee.blocks.values()) < 300
    ),
}


@njit(**_INL)
def _sine(theta: float, c0: float, i2rho: float, l0: float, R: float) -> tuple[float, float]:
    """Cable length ``l = l0 - R theta`` and ``sin(alpha + psi) = (c0 - l^2) / (2 rho)``
    (``i2rho = 1 / (2 rho)``), clipped to [-1, 1]."""
    l = l0 - R * theta
    s = (c0 - l * l) * i2rho
    return l, min(max(s, -1.0), 1.0)


@njit(**_INL)
def elbow_from_motor(theta: float, geo: np.ndarray) -> float:
    """Elbow angle of a motor angle (closed form on the monotone branch)."""
    _, s = _sine(theta, geo[0], 0.5 / geo[1], geo[3], geo[4])
    return math.asin(s) - geo[2]


@njit(**_INL)
def pose_terms(
    theta: float,
    c0: float,
    rho: float,
    i2rho: float,
    l0: float,
    R: float,
    iR: float,
    cpsi: float,
    spsi: float,
) -> tuple[float, float, float]:
    """``(J, dJ/dalpha, cos alpha)`` at a motor angle, with one square root.

    ``sin(alpha + psi) = (c0 - l^2) / (2 rho)`` follows from the cable length
    ``l = l0 - R theta`` and ``cos(alpha + psi) >= 0`` on the monotone branch, so no
    inverse or direct trigonometric function is needed (same formulas as
    :meth:`CableGeometry.motor_angle_derivatives`).  The geometry comes as scalars
    (``geo`` unpacked once, outside the loops over rows).
    """
    l, s = _sine(theta, c0, i2rho, l0, R)
    c = math.sqrt(1.0 - s * s)
    il = 1.0 / l
    l1 = -rho * c * il
    l2 = (rho * s - l1 * l1) * il
    # cos(alpha) = cos((alpha + psi) - psi)
    return -l1 * iR, -l2 * iR, c * cpsi + s * spsi


@njit(**_INL)
def arm_torque(
    theta: float,
    w: float,
    m: float,
    lc: float,
    ie: float,
    b: float,
    g: float,
    c0: float,
    rho: float,
    i2rho: float,
    l0: float,
    R: float,
    iR: float,
    cpsi: float,
    spsi: float,
) -> tuple[float, float, float, float]:
    """``(J, dJ/dalpha, 1/J, arm)`` at a coupled state: ``arm`` [N*m] is the torque the
    forearm applies to the motor shafts of its degree of freedom other than through its
    inertia, ``-b w / J^2 - tau_g / J + I_e J_alpha w^2 / J^4`` (the joint damping, the
    gravity ``m g l_c cos(alpha)`` (errata 4-5) and the centripetal term; ``w`` the motor
    speed [rad/s], ``m, l_c, I_e, b, g`` the load's, the geometry as in
    :func:`pose_terms`).  The forces and the friction's gearbox torque both use this."""
    J, Ja, cos_a = pose_terms(theta, c0, rho, i2rho, l0, R, iR, cpsi, spsi)
    iJ = 1.0 / J
    iJ2 = iJ * iJ
    tau_g = m * g * lc * cos_a  # m g l_c cos(alpha), errata 4-5
    return J, Ja, iJ, -b * w * iJ2 - tau_g * iJ + ie * Ja * w * w * (iJ2 * iJ2)


# The friction laws' names and constants (``FrictionLaw``, ``LAW_CODES``,
# ``COULOMB_ZONE_RAD_S``, ``COULOMB_STEP_LIMIT``) are defined in the numba-free
# cadel.model._friction.


@njit(**_INL)
def friction_torque(speed_rad_s: float, gearbox_nm: float, fp: tuple) -> float:
    """Friction torque of one output shaft [N*m]: the one friction law of cadel.

    ``tau_f = -tau_fm * clip(omega / w_c, -1, 1)`` with the friction level (BAM's
    friction budget, Duclusaud et al., ICRA 2025, arXiv 2410.08650, eqs of M1-M4;
    ``github.com/Rhoban/bam``, ``bam/model.py``, ``Model.compute_frictions``)::

        law 0, coulomb-viscous (M1):         tau_fm = tau_c
        law 1, stribeck (M2):                tau_fm = tau_c + (tau_s - tau_c) s
        law 2, load-dependent (M3):          tau_fm = tau_c + K_l G
        law 3, stribeck-load-dependent (M4): tau_fm = tau_c + K_l G + s ((tau_s - tau_c) + K_ls G)

    ``s = exp(-|omega / w_s|^alpha)`` (1 at standstill, 0 in motion).  BAM writes the
    Stribeck level as an excess ``K_cs = tau_s - tau_c`` over the Coulomb level; cadel
    keys the static (breakaway) level ``tau_s`` itself.  The viscous part of BAM's
    budget is the motor's ``F_m omega``, kept apart (:class:`MotorParams`).  Where BAM
    clips the torque that would stop the shaft within a step (a stiction model tied to
    the integrator's step), cadel keeps its linear zone ``|omega| < w_c``
    (:func:`coulomb_friction_torque`): a property of the model, the same ODE at any step.

    Parameters
    ----------
    speed_rad_s : float
        Output-shaft speed ``omega`` [rad/s].
    gearbox_nm : float
        ``G = |tau_m - tau_e|`` [N*m], >= 0: BAM's torque through the gearbox, from the
        motor's torque ``tau_m = k_t i_a`` and the external torque on the shaft
        ``tau_e`` (both applied torques at the output shaft; :func:`shaft_friction_lanes`).
        Unused by laws 0 and 1.
    fp : tuple of 8 float
        The friction block ``mot[8:16]`` = ``(tau_c, w_c, law, tau_s, w_s, alpha, K_l,
        K_ls)`` (SI; :data:`cadel.model._friction.FRICTION_BLOCK`).

    Returns
    -------
    float
        ``tau_f`` [N*m]: odd in ``omega`` for a given ``G``, continuous, 0 at standstill.
        Law 0 is exactly the Coulomb law of :func:`coulomb_friction_torque`, operation
        for operation.
    """
    tau_c, code = fp[0], fp[2]
    level = tau_c
    if code >= 2.0:
        level = tau_c + fp[6] * gearbox_nm
    if code == 1.0 or code == 3.0:
        s = math.exp(-(abs(speed_rad_s / fp[4]) ** fp[5]))
        excess = fp[3] - tau_c
        if code == 3.0:
            excess = excess + fp[7] * gearbox_nm
        level = level + s * excess
    return -level * min(max(speed_rad_s / fp[1], -1.0), 1.0)


@njit(**_INL)
def coulomb_friction_torque(speed_rad_s: float, coulomb_nm: float, zone_rad_s: float) -> float:
    """Coulomb (dry) friction torque of one output shaft [N*m]: :func:`friction_torque`
    of the coulomb-viscous law (law 0).

    ``tau_f = -tau_c * clip(omega / w_c, -1, 1)``: the dry friction ``-tau_c sign(omega)``
    with a linear zone of half-width ``w_c`` around standstill (a viscous regularisation,
    Karnopp-style without the stiction state).

    Parameters
    ----------
    speed_rad_s : float
        Output-shaft speed ``omega`` [rad/s].
    coulomb_nm : float
        ``tau_c`` [N*m], >= 0 (``DeviceModel.coulomb_friction_nm``).
    zone_rad_s : float
        ``w_c`` [rad/s], > 0 (``DeviceModel.coulomb_zone_rad_s``, default
        :data:`COULOMB_ZONE_RAD_S` = 0.05 rad/s).

    Notes
    -----
    Why a zone of 0.05 rad/s (0.48 rpm at the output shaft):

    * it is a property of the model, not of the integrator: every entry point (the
      step, the continuous right-hand side a reference solver integrates, the outputs)
      uses the same ODE, and halving the step converges to it (a zone that shrank with
      the step, as cadel had, gives every step size its own ODE);
    * it is about two Present Velocity units of the XL430 (0.229 rpm = 0.024 rad/s each):
      the servo reads a shaft inside the zone as at most 2 units, so hardly anything it
      measures tells this law from the ideal ``sign``; and it is under 2 % of the motor
      speeds of a therapy motion (about 3 rad/s at the default trajectory's peak);
    * inside the zone the friction acts as a damping ``tau_c / w_c`` per motor that the
      step treats explicitly (in ``N``), so a step ``h`` must keep
      ``r = h tau_c / (w_c I_m)`` small (``I_m`` bounds the inertia per motor from
      below).  The simulator's multistep ETD2 stops settling to rest at about ``r = 1``
      (a speed left creeping inside the zone; the lone predictor-corrector step of
      :meth:`~cadel.model.plant.NonlinearPlant.step` holds to ``r = 2``), so the limit is
      ``r <= 1/2`` (:data:`COULOMB_STEP_LIMIT`; the old step-dependent zone
      ``2 tau_c h / I`` gave a lone motor the same 1/2).  At the simulator's and the
      emulator's 1 ms step this allows ``tau_c`` up to 0.05 N*m (``I_m`` = 2.0e-3
      kg*m^2), above the dry friction reported for a servo of this class (0.013 N*m for
      the XL330, Rhoban BAM, in ``xl430-protocol2.md``);
      :meth:`~cadel.model.plant.NonlinearPlant.kernel_args` refuses a longer step with a
      sentence that says so.  For the other laws ``tau_c / w_c`` becomes the largest
      slope of :func:`friction_torque` with the speed (the Stribeck peak ``tau_s`` and
      the load term at the largest gearbox torque;
      :meth:`~cadel.model.plant.NonlinearPlant.check_friction_step`).
    """
    return friction_torque(speed_rad_s, 0.0, (coulomb_nm, zone_rad_s, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0))


@njit(**_NB)
def coulomb_friction_array(
    speed_rad_s: np.ndarray, coulomb_nm: float, zone_rad_s: float
) -> np.ndarray:
    """:func:`coulomb_friction_torque` of every element of a 1-D array of speeds."""
    out = np.empty(speed_rad_s.shape[0])
    for k in range(speed_rad_s.shape[0]):
        out[k] = coulomb_friction_torque(speed_rad_s[k], coulomb_nm, zone_rad_s)
    return out


@njit(**_NB)
def friction_array(speed_rad_s: np.ndarray, gearbox_nm: np.ndarray, fp: tuple) -> np.ndarray:
    """:func:`friction_torque` of every element of 1-D arrays of speeds [rad/s] and
    gearbox torques [N*m] (same length), for the friction block ``fp``; [N*m]."""
    out = np.empty(speed_rad_s.shape[0])
    for k in range(speed_rad_s.shape[0]):
        out[k] = friction_torque(speed_rad_s[k], gearbox_nm[k], fp)
    return out


@njit(**_INL)
def friction_params(mot: np.ndarray) -> tuple:
    """The friction block ``mot[8:16]`` as the tuple :func:`friction_torque` takes."""
    return (mot[8], mot[9], mot[10], mot[11], mot[12], mot[13], mot[14], mot[15])


@njit(**_INL)
def shaft_friction_lanes(
    X: np.ndarray,
    i: int,
    mot: np.ndarray,
    lay: np.ndarray,
    geo: np.ndarray,
    LD: np.ndarray,
    T: np.ndarray,
    out: np.ndarray,
    add: bool,
) -> None:
    """The friction torque of motor ``i``'s shaft of every row into ``out`` (rows,),
    added to it with ``add``: :func:`friction_torque` at the shaft's speed and, for the
    load-dependent laws, BAM's gearbox torque ``G = |tau_m - tau_e|``.

    ``tau_m = k_t i_a`` is the motor's torque (``T[1]`` must hold motor ``i``'s current,
    :func:`armature_lanes`); ``tau_e`` the forearm's torque on that shaft, its share
    ``1/n`` of :func:`arm_torque` (the load each motor carries at rest, errata 5), 0 for
    an uncoupled motor on the bench.  Both are applied torques at the output shaft, known
    before the friction (the cable's torque ``R T`` would contain the friction and the
    acceleration: an implicit law).
    """
    nd, n_mot, coupled = lay[0], lay[1], lay[4]
    iw = nd + (0 if coupled else i)
    fp = friction_params(mot)
    L = X.shape[1]
    if mot[10] == 0.0:
        # the Coulomb law (law 0, the default) through coulomb_friction_torque: its law
        # code is a constant there, so the compiler drops the Stribeck branch (exp, pow)
        # from the loop.  With the code read from ``fp`` the loop evaluated exp and pow
        # for every row and motor (if-converted): 2/3 of the simulator's time.  The same
        # operations as friction_torque's law 0, so the same result bit for bit.
        tc, wc = mot[8], mot[9]
        if add:
            for r in range(L):
                out[r] += coulomb_friction_torque(X[iw, r], tc, wc)
        else:
            for r in range(L):
                out[r] = coulomb_friction_torque(X[iw, r], tc, wc)
        return
    if mot[10] < 2.0:  # no load term: G is not read
        if add:
            for r in range(L):
                out[r] += friction_torque(X[iw, r], 0.0, fp)
        else:
            for r in range(L):
                out[r] = friction_torque(X[iw, r], 0.0, fp)
        return
    if mot[10] == 2.0:
        # the load-dependent law with its code a constant (no Stribeck exp in the loop)
        fp2 = (mot[8], mot[9], 2.0, mot[11], mot[12], mot[13], mot[14], mot[15])
        _gearbox_friction_lanes(X, iw, mot[0], coupled, n_mot, geo, LD, T, fp2, out, add)
    else:
        _gearbox_friction_lanes(X, iw, mot[0], coupled, n_mot, geo, LD, T, fp, out, add)


@njit(**_INL)
def _gearbox_friction_lanes(
    X: np.ndarray,
    iw: int,
    kt: float,
    coupled: int,
    n_mot: int,
    geo: np.ndarray,
    LD: np.ndarray,
    T: np.ndarray,
    fp: tuple,
    out: np.ndarray,
    add: bool,
) -> None:
    """The load-dependent laws' loop of :func:`shaft_friction_lanes` (speed in row
    ``iw`` of ``X``, BAM's gearbox torque from the current ``T[1]`` and the forearm)."""
    L = X.shape[1]
    if not coupled:
        for r in range(L):
            f = friction_torque(X[iw, r], abs(kt * T[1, r]), fp)
            out[r] = out[r] + f if add else f
        return
    share = 1.0 / n_mot
    c0, rho, l0, R, cpsi, spsi = geo[0], geo[1], geo[3], geo[4], geo[5], geo[6]
    i2rho, iR = 0.5 / rho, 1.0 / R
    for r in range(L):
        _, _, _, arm = arm_torque(
            X[0, r],
            X[1, r],
            LD[0, r],
            LD[1, r],
            LD[2, r],
            LD[3, r],
            LD[4, r],
            c0,
            rho,
            i2rho,
            l0,
            R,
            iR,
            cpsi,
            spsi,
        )
        f = friction_torque(X[iw, r], abs(kt * T[1, r] - arm * share), fp)
        out[r] = out[r] + f if add else f


@njit(**_INL)
def armature_lanes(
    X: np.ndarray, U: np.ndarray, i: int, mot: np.ndarray, lay: np.ndarray, T: np.ndarray
) -> None:
    """Armature voltage ``T[0]`` and current ``T[1]`` of motor ``i`` of every row
    (eqs 2.12, 2.15 with errata 3): the driver state or ``k_drv u``; the current state or
    ``(u_a - k_e omega) / R_a``.  The layout's branches are outside the loops over rows
    (so that those vectorise)."""
    n_dof, n_mot, has_drv, has_cur, coupled = lay[0], lay[1], lay[2], lay[3], lay[4]
    L = X.shape[1]
    off_u = 2 * n_dof
    off_i = off_u + (n_mot if has_drv else 0)
    iw = n_dof + (0 if coupled else i)
    kd, ke, ira = mot[6], mot[1], 1.0 / mot[2]
    if has_drv:
        for r in range(L):
            T[0, r] = X[off_u + i, r]
    else:
        for r in range(L):
            T[0, r] = kd * U[i, r]
    if has_cur:
        for r in range(L):
            T[1, r] = X[off_i + i, r]
    else:
        for r in range(L):
            T[1, r] = (T[0, r] - ke * X[iw, r]) * ira


@njit(**_INL)
def forces_lanes(
    X: np.ndarray,
    U: np.ndarray,
    geo: np.ndarray,
    mot: np.ndarray,
    lay: np.ndarray,
    LD: np.ndarray,
    F: np.ndarray,
    T: np.ndarray,
) -> None:
    """Torques, inverse inertia and Jacobian of every row into ``F``, shape
    (4 n_dof + 3, rows): the linear motor torque, every other torque, the inverse
    inertia and its slope with the elbow angle (``n_dof`` rows each), then the Jacobian
    ``J = dtheta/dalpha``, ``1/J`` and ``dJ/dalpha`` (NaN when uncoupled).  ``T`` (2, rows) is scratch."""
    nd, n_mot, coupled = lay[0], lay[1], lay[4]
    kt, fm, im = mot[0], mot[4], mot[5]
    # the friction is on with a Coulomb level or any extended law (whose parameters the
    # model validated; law 0 with tau_c = 0 is no friction at all)
    fric = mot[8] > 0.0 or mot[10] != 0.0
    L = X.shape[1]
    for i in range(n_mot):
        d = 0 if coupled else i
        iw = nd + d
        first = i == 0 or not coupled
        armature_lanes(X, U, i, mot, lay, T)
        # motor torque k_t i_a - F_m omega, and the friction of the shaft (the one law,
        # friction_torque; the first motor of a dof assigns, the others add)
        if first:
            for r in range(L):
                F[d, r] = kt * T[1, r] - fm * X[iw, r]
            if fric:
                shaft_friction_lanes(X, i, mot, lay, geo, LD, T, F[nd + d], False)
            else:
                for r in range(L):
                    F[nd + d, r] = 0.0
        else:
            for r in range(L):
                F[d, r] += kt * T[1, r] - fm * X[iw, r]
            if fric:
                shaft_friction_lanes(X, i, mot, lay, geo, LD, T, F[nd + d], True)
    if not coupled:
        for d in range(nd):
            for r in range(L):
                F[2 * nd + d, r] = 1.0 / im
                F[3 * nd + d, r] = 0.0
        for r in range(L):
            F[4 * nd, r] = math.nan
            F[4 * nd + 1, r] = math.nan
            F[4 * nd + 2, r] = math.nan
        return
    nim = n_mot * im
    c0, rho, l0, R, cpsi, spsi = geo[0], geo[1], geo[3], geo[4], geo[5], geo[6]
    i2rho, iR = 0.5 / rho, 1.0 / R
    for r in range(L):
        ie = LD[2, r]
        J, Ja, iJ, arm = arm_torque(
            X[0, r],
            X[1, r],
            LD[0, r],
            LD[1, r],
            ie,
            LD[3, r],
            LD[4, r],
            c0,
            rho,
            i2rho,
            l0,
            R,
            iR,
            cpsi,
            spsi,
        )
        iJ2 = iJ * iJ
        F[nd, r] += arm
        s = 1.0 / (nim + ie * iJ2)
        F[2 * nd, r] = s
        F[3 * nd, r] = s * s * 2.0 * ie * Ja * (iJ2 * iJ)
        F[4 * nd, r] = J
        F[4 * nd + 1, r] = iJ
        F[4 * nd + 2, r] = Ja


#: Up to this many rows the small matrix products run row by row with the matrix loops
#: inside (a single run: the values stay in registers); above, as loops over the rows
#: (which vectorise).  Both do the same operations in the same order for every row.
FUSED_MAX_ROWS = 2


@njit(**_INL)
def _predict_fused(
    X: np.ndarray,
    U: np.ndarray,
    N0: np.ndarray,
    c0: np.ndarray,
    var: np.ndarray,
    M: np.ndarray,
    P: np.ndarray,
) -> None:
    """``P = B[:, :nv] [X; U; N0]`` row by row (``B`` = ``c0`` + fitted ``M``)."""
    nx, nu, nd = X.shape[0], U.shape[0], N0.shape[0]
    n_var = var.shape[0]
    for r in range(X.shape[1]):
        p = 0
        for i in range(nx):
            acc = 0.0
            for j in range(nx):
                c = c0[i, j]
                if c != 0.0:
                    acc += c * X[j, r]
            for j in range(nu):
                c = c0[i, nx + j]
                if c != 0.0:
                    acc += c * U[j, r]
            for d in range(nd):
                c = c0[i, nx + nu + d]
                if c != 0.0:
                    acc += c * N0[d, r]
            # var is sorted by row then column
            while p < n_var and var[p, 0] == i:
                j = var[p, 1]
                if j < nx:
                    acc += M[p, r] * X[j, r]
                elif j < nx + nu:
                    acc += M[p, r] * U[j - nx, r]
                elif j < nx + nu + nd:
                    acc += M[p, r] * N0[j - nx - nu, r]
                p += 1
            P[i, r] = acc


@njit(**_INL)
def _correct_fused(
    P: np.ndarray,
    DN: np.ndarray,
    c0: np.ndarray,
    var: np.ndarray,
    M: np.ndarray,
    nv: int,
    OUT: np.ndarray,
) -> None:
    """``OUT = P + B[:, nv:] DN`` row by row."""
    nx, nd = P.shape[0], DN.shape[0]
    n_var = var.shape[0]
    for r in range(P.shape[1]):
        p = 0
        for i in range(nx):
            acc = P[i, r]
            for d in range(nd):
                c = c0[i, nv + d]
                if c != 0.0:
                    acc += c * DN[d, r]
            while p < n_var and var[p, 0] == i:
                j = var[p, 1]
                if j >= nv:
                    acc += M[p, r] * DN[j - nv, r]
                p += 1
            OUT[i, r] = acc


@njit(**_INL)
def step_lanes(
    X: np.ndarray,
    U: np.ndarray,
    dt: float,
    c0: np.ndarray,
    var: np.ndarray,
    cvar: np.ndarray,
    s_mid: float,
    s_half: float,
    geo: np.ndarray,
    mot: np.ndarray,
    lay: np.ndarray,
    LD: np.ndarray,
    refresh: bool,
    history: bool,
    OUT: np.ndarray,
    F: np.ndarray,
    T: np.ndarray,
    SM: np.ndarray,
    M: np.ndarray,
    P: np.ndarray,
    N0: np.ndarray,
    DN: np.ndarray,
    HA: np.ndarray,
    HB: np.ndarray,
) -> None:
    """One exact-linear / ETD2 step of every row (see :meth:`NonlinearPlant.step`).

    ``X`` (n_x, rows) -> ``OUT`` (may be ``X`` itself: ``X`` is not read once ``OUT`` is
    written); ``U`` (n_motors, rows) held voltages.  After ``OUT``, work arrays with
    rows as their last axis: ``F`` (4 n_dof + 3) the forces (ends with those of the
    start of the step), ``T`` (2), ``SM`` (n_dof) the inverse inertia of the linear
    part, ``M`` (max(n_var, 1)) the fitted entries of each row's blocks (the blocks
    ``[Phi, Gamma_B, Gamma1_G, Gamma2_G/h]`` are ``c0`` plus these at ``var``),
    ``P`` (n_x), ``N0``, ``DN``, ``HA``, ``HB`` (n_dof; ``HA``, ``HB`` carry the
    previous step's forces).

    The linear part is integrated exactly for the inverse inertia ``SM`` of each row.
    With ``refresh`` it is set to the value at the predicted mid-step pose and ``M``
    re-evaluated; without, the previous step's ``SM`` and ``M`` are kept (they must
    exist) and the small difference between the actual inverse inertia and ``SM`` is
    carried by the nonlinear term ``N``.  ``N`` varies linearly across the step; its
    slope comes from

    * ``history=False``: a predictor step and a second evaluation of the forces at its
      end (ETD2RK, Cox & Matthews 2002), for a first step or a lone step;
    * ``history=True``: the previous step's forces kept in ``HA``, ``HB`` (ETD2 in its
      multistep form, Cox & Matthews 2002): one evaluation of the forces a step.
    """
    nd = lay[0]
    nx = X.shape[0]
    nu = U.shape[0]
    L = X.shape[1]
    nv = nx + nu + nd
    K = cvar.shape[0]
    n_var = var.shape[0]
    forces_lanes(X, U, geo, mot, lay, LD, F, T)
    if refresh:
        h2 = 0.5 * dt
        if lay[4]:
            # inverse inertia at the predicted mid-step pose
            for r in range(L):
                SM[0, r] = F[2 * nd, r] + F[3 * nd, r] * (X[1, r] * F[4 * nd + 1, r]) * h2
        else:
            for d in range(nd):
                for r in range(L):
                    SM[d, r] = F[2 * nd + d, r]
        # the fitted entries of the exact blocks at each row's inverse inertia (Horner in z)
        if s_half > 0.0:
            for r in range(L):
                P[0, r] = min(max((SM[0, r] - s_mid) / s_half, -1.0), 1.0)
        else:
            for r in range(L):
                P[0, r] = 0.0
        for p in range(n_var):
            c = cvar[K - 1, p]
            for r in range(L):
                M[p, r] = c
            for k in range(K - 2, -1, -1):
                c = cvar[k, p]
                for r in range(L):
                    M[p, r] = M[p, r] * P[0, r] + c
    # N at the start, as s (tau_lin + tau_other) - SM tau_lin
    for d in range(nd):
        for r in range(L):
            a = F[2 * nd + d, r] * (F[d, r] + F[nd + d, r])
            b = F[d, r]
            N0[d, r] = a - SM[d, r] * b
            if history:
                # N of the previous step, split with this step's SM
                DN[d, r] = N0[d, r] - (HA[d, r] - SM[d, r] * HB[d, r])
            HA[d, r] = a
            HB[d, r] = b
    # the step with N held at N0: constant entries of the blocks, then the fitted ones
    if L <= FUSED_MAX_ROWS:
        _predict_fused(X, U, N0, c0, var, M, P)
    else:
        for i in range(nx):
            for r in range(L):
                P[i, r] = 0.0
            for j in range(nx):
                c = c0[i, j]
                if c != 0.0:
                    for r in range(L):
                        P[i, r] += c * X[j, r]
            for j in range(nu):
                c = c0[i, nx + j]
                if c != 0.0:
                    for r in range(L):
                        P[i, r] += c * U[j, r]
            for d in range(nd):
                c = c0[i, nx + nu + d]
                if c != 0.0:
                    for r in range(L):
                        P[i, r] += c * N0[d, r]
        for p in range(n_var):
            i, j = var[p, 0], var[p, 1]
            if j < nx:
                for r in range(L):
                    P[i, r] += M[p, r] * X[j, r]
            elif j < nx + nu:
                for r in range(L):
                    P[i, r] += M[p, r] * U[j - nx, r]
            elif j < nv:
                for r in range(L):
                    P[i, r] += M[p, r] * N0[j - nx - nu, r]
    if not history:
        # the change of N over the step from its value at the predicted end (ETD2RK)
        forces_lanes(P, U, geo, mot, lay, LD, F, T)
        for d in range(nd):
            for r in range(L):
                DN[d, r] = (
                    F[2 * nd + d, r] * (F[d, r] + F[nd + d, r]) - SM[d, r] * F[d, r] - N0[d, r]
                )
    if L <= FUSED_MAX_ROWS:
        _correct_fused(P, DN, c0, var, M, nv, OUT)
        return
    for i in range(nx):
        for r in range(L):
            OUT[i, r] = P[i, r]
        for d in range(nd):
            c = c0[i, nv + d]
            if c != 0.0:
                for r in range(L):
                    OUT[i, r] += c * DN[d, r]
    for p in range(n_var):
        i, j = var[p, 0], var[p, 1]
        if j >= nv:
            for r in range(L):
                OUT[i, r] += M[p, r] * DN[j - nv, r]


# -- row-major entry points for NonlinearPlant (and the emulator through it) ---------------
@njit(**_INL)
def load_lanes(load: np.ndarray, lo: int, L: int) -> np.ndarray:
    """The loads ``[m, l_c, I_e, b, g]`` of rows ``lo .. lo + L`` as lanes (5, L); one row
    of ``load`` is shared by every row."""
    nq = load.shape[1]
    LD = np.empty((nq, L))
    n_load = load.shape[0]
    for r in range(L):
        for q in range(nq):
            LD[q, r] = load[(lo + r) % n_load, q]
    return LD


@njit(**_INL)
def step_work(nx: int, nd: int, n_var: int, L: int) -> tuple:
    """The work arrays ``(F, T, SM, M, P, N0, DN, HA, HB)`` of :func:`step_lanes` for
    ``L`` rows (allocated once per run, reused at every step)."""
    e = np.empty
    return (
        e((4 * nd + 3, L)),
        e((2, L)),
        e((nd, L)),
        e((max(n_var, 1), L)),
        e((nx, L)),
        e((nd, L)),
        e((nd, L)),
        e((nd, L)),
        e((nd, L)),
    )


@njit(**_NB)
def step_rows(
    X: np.ndarray,
    U: np.ndarray,
    dt: float,
    c0: np.ndarray,
    var: np.ndarray,
    cvar: np.ndarray,
    s_mid: float,
    s_half: float,
    geo: np.ndarray,
    mot: np.ndarray,
    lay: np.ndarray,
    load: np.ndarray,
) -> np.ndarray:
    """:func:`step_lanes` for row-major ``X`` (rows, n_x), ``U`` (rows, n_motors)."""
    rows, nx = X.shape
    Xl = np.ascontiguousarray(X.T)
    Ul = np.ascontiguousarray(U.T)
    OUT = np.empty((nx, rows))
    LD = load_lanes(load, 0, rows)
    F, T, SM, M, P, N0, DN, HA, HB = step_work(nx, lay[0], var.shape[0], rows)
    step_lanes(
        Xl,
        Ul,
        dt,
        c0,
        var,
        cvar,
        s_mid,
        s_half,
        geo,
        mot,
        lay,
        LD,
        True,
        False,
        OUT,
        F,
        T,
        SM,
        M,
        P,
        N0,
        DN,
        HA,
        HB,
    )
    return np.ascontiguousarray(OUT.T)


@njit(**_NB)
def forces_rows(
    X: np.ndarray,
    U: np.ndarray,
    geo: np.ndarray,
    mot: np.ndarray,
    lay: np.ndarray,
    load: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row: the full acceleration of each dof, the inverse inertia and the elbow angle."""
    rows = X.shape[0]
    nd = lay[0]
    Xl = np.ascontiguousarray(X.T)
    Ul = np.ascontiguousarray(U.T)
    F = np.empty((4 * nd + 3, rows))
    T = np.empty((2, rows))
    forces_lanes(Xl, Ul, geo, mot, lay, load_lanes(load, 0, rows), F, T)
    acc = np.empty((rows, nd))
    inv = np.empty((rows, nd))
    alpha = np.empty(rows)
    for r in range(rows):
        J = F[4 * nd, r]
        alpha[r] = math.nan if math.isnan(J) else elbow_from_motor(X[r, 0], geo)
        for d in range(nd):
            inv[r, d] = F[2 * nd + d, r]
            acc[r, d] = F[2 * nd + d, r] * (F[d, r] + F[nd + d, r])
    return acc, inv, alpha


@njit(**_NB)
def shaft_friction_rows(
    X: np.ndarray,
    U: np.ndarray,
    geo: np.ndarray,
    mot: np.ndarray,
    lay: np.ndarray,
    load: np.ndarray,
) -> np.ndarray:
    """The friction torque of every motor's shaft of every row, shape (rows, n_motors)
    [N*m]: :func:`shaft_friction_lanes`, as :func:`forces_lanes` adds it to the forces
    (for the cable balance of :meth:`~cadel.model.plant.NonlinearPlant.outputs`)."""
    rows = X.shape[0]
    n_mot = lay[1]
    Xl = np.ascontiguousarray(X.T)
    Ul = np.ascontiguousarray(U.T)
    LD = load_lanes(load, 0, rows)
    T = np.empty((2, rows))
    out = np.empty((n_mot, rows))
    for i in range(n_mot):
        armature_lanes(Xl, Ul, i, mot, lay, T)
        shaft_friction_lanes(Xl, i, mot, lay, geo, LD, T, out[i], False)
    return np.ascontiguousarray(out.T)


@njit(**_NB)
def armature_rows(
    X: np.ndarray, U: np.ndarray, mot: np.ndarray, lay: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Armature voltage and current of every motor of every row, shapes (rows, n_motors)."""
    rows = X.shape[0]
    Xl = np.ascontiguousarray(X.T)
    Ul = np.ascontiguousarray(U.T)
    T = np.empty((2, rows))
    ua = np.empty(U.shape)
    cur = np.empty(U.shape)
    for i in range(U.shape[1]):
        armature_lanes(Xl, Ul, i, mot, lay, T)
        for r in range(rows):
            ua[r, i] = T[0, r]
            cur[r, i] = T[1, r]
    return ua, cur
