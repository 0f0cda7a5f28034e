"""The compiled sampled-data closed loop: plant kernel + controller kernel, lane by lane.

No physics and no control law is written here: the plant step is
:func:`cadel.model._kernels.step_lanes` and the controller step
:func:`cadel.control._kernel.controller_step_lanes`.  This module only sequences them:
measure (quantise, delay), control, hold, integrate, record.

The rows are cut into chunks (one per core) that run in parallel;
within a chunk the time loop is outside and every operation is a loop over the chunk's
rows (see :mod:`cadel.model._kernels`).  Rows never mix, and each goes through the
same IEEE operations in the same order, so every row equals its single run bit for bit.

Long module: the compiled closed loops (sampled and continuous controller), whose
helpers must sit in the same module to be inlined into them; the plant's and the
controller's arithmetic come from :mod:`cadel.model._kernels` and
:mod:`cadel.control._kernel`.
"""

from __future__ import annotations

import math

import numpy as np

from cadel._jit import njit
from cadel.control._kernel import controller_output_lanes, controller_step_lanes
from cadel.model._kernels import (
    armature_lanes,
    elbow_from_motor,
    forces_lanes,
    load_lanes,
    shaft_friction_lanes,
    step_lanes,
    step_work,
)
from cadel.sim._stream import accumulate_lanes, lanes_acc, store_acc

#: Columns of the recorded signals, per row and recorded sample.
RECORD = (
    "theta",  # motor angle [rad]
    "omega",  # motor speed [rad/s]
    "theta_meas",  # measured motor angle (quantised, delayed) [rad]
    "u",  # saturated command [V]
    "v",  # unsaturated command [V]
    "u_arm",  # armature voltage, motor 1 [V]
    "current",  # armature current, motor 1 [A]
    "accel",  # motor acceleration [rad/s^2]
    "alpha",  # elbow angle [rad]
    "tension_min",  # lowest cable tension over the motors [N]
    "load_torque",  # cable torque on motor 1's shaft, R T [N*m]
)
N_RECORD = len(RECORD)

#: Most rows per chunk (the engine gives each core one chunk): a chunk's work arrays
#: stay in the second-level cache.
MAX_LANES = 1024

#: Plant steps between re-evaluations of the exact linear blocks at the current inverse
#: inertia (see :func:`cadel.model._kernels.step_lanes`): the inertia changes by a
#: fraction of a per cent in that time and the difference is integrated to second
#: order with the other nonlinear terms.
REFRESH_EVERY = 32

_NB = {"cache": True, "nogil": True, "error_model": "numpy"}


@njit(**{**_NB, "inline": "always"})
def _copy(src: np.ndarray, dst: np.ndarray) -> None:
    for i in range(src.shape[0]):
        for r in range(src.shape[1]):
            dst[i, r] = src[i, r]


@njit(**{**_NB, "inline": "always"})
def _quantise_lanes(
    X: np.ndarray, row: int, step: float, offset: np.ndarray, lo: int, dst: np.ndarray
) -> None:
    """``dst = X[row]`` rounded to steps of ``step`` shifted by each row's offset (0 = off)."""
    L = dst.shape[0]
    if step <= 0.0:
        for r in range(L):
            dst[r] = X[row, r]
    else:
        for r in range(L):
            dst[r] = math.floor((X[row, r] + offset[lo + r]) / step + 0.5) * step - offset[lo + r]


@njit(**{**_NB, "inline": "always"})
def _record(
    X: np.ndarray,
    U: np.ndarray,
    Uo: np.ndarray,
    Vo: np.ndarray,
    TM: np.ndarray,
    alive: np.ndarray,
    geo: np.ndarray,
    mot: np.ndarray,
    lay: np.ndarray,
    LD: np.ndarray,
    F: np.ndarray,
    T: np.ndarray,
    A: np.ndarray,
    lo: int,
    ir: int,
    rec: np.ndarray,
    write: bool,
) -> None:
    """The sample values of a chunk's rows from the forces ``F`` of that state into ``A``
    (6, rows): acceleration, lowest tension, armature voltage and current of motor 1,
    cable torque on its shaft; with ``write``, record the live rows at record ``ir``."""
    nd, n_mot = lay[0], lay[1]
    kt, fm, im, iR = mot[0], mot[4], mot[5], 1.0 / geo[4]
    fric = mot[8] > 0.0 or mot[10] != 0.0  # as forces_lanes
    L = X.shape[1]
    for r in range(L):
        A[0, r] = F[2 * nd, r] * (F[0, r] + F[nd, r])  # acceleration
        A[1, r] = math.inf  # lowest tension
    for i in range(n_mot):
        armature_lanes(X, U, i, mot, lay, T)
        # R T_i = k_t i_i - F_m omega + tau_f - I_m omega' (NonlinearPlant.outputs): the
        # shaft's friction by the plant's one law
        if fric:
            shaft_friction_lanes(X, i, mot, lay, geo, LD, T, A[5], False)
        for r in range(L):
            load = kt * T[1, r] - fm * X[1, r] - im * A[0, r]
            if fric:
                load += A[5, r]
            A[1, r] = min(A[1, r], load * iR)
            if i == 0:
                A[2, r] = T[0, r]
                A[3, r] = T[1, r]
                A[4, r] = load
    if not write:
        return
    for r in range(L):
        if alive[r]:
            q = lo + r
            rec[q, ir, 0] = X[0, r]
            rec[q, ir, 1] = X[1, r]
            rec[q, ir, 2] = TM[r]
            rec[q, ir, 3] = Uo[r]
            rec[q, ir, 4] = Vo[r]
            rec[q, ir, 5] = A[2, r]
            rec[q, ir, 6] = A[3, r]
            rec[q, ir, 7] = A[0, r]
            rec[q, ir, 8] = elbow_from_motor(X[0, r], geo)
            rec[q, ir, 9] = A[1, r]
            rec[q, ir, 10] = A[4, r]


@njit(**_NB)
def run_chunk(
    lo: int,
    hi: int,
    X0: np.ndarray,
    ref: np.ndarray,
    n_steps: int,
    dt: float,
    substeps: int,
    c0: np.ndarray,
    var: np.ndarray,
    cvar: np.ndarray,
    s_mid: float,
    s_half: float,
    geo: np.ndarray,
    mot: np.ndarray,
    lay: np.ndarray,
    load: np.ndarray,
    Ad: np.ndarray,
    Bd: np.ndarray,
    C: np.ndarray,
    D: np.ndarray,
    Ld: np.ndarray,
    u_max: float,
    uses_velocity: bool,
    tick: float,
    vel_unit: float,
    enc_offset: np.ndarray,
    delay: int,
    record_every: int,
    rec: np.ndarray,
    stream: bool,
    sref: np.ndarray,
    wtab: np.ndarray,
    sp: np.ndarray,
    acc: np.ndarray,
) -> None:
    """Simulate rows ``lo:hi`` for ``n_steps`` controller samples; fill their ``rec``.

    Parameters
    ----------
    lo, hi : the chunk's rows.
    X0 : (rows, n_x) initial plant states.
    ref : (n_steps, N_W - 2) reference ``[theta, dtheta, ddtheta, dddtheta, load_torque,
        dload_torque]`` at each sample (shared by every row): the reference part of ``w``.
    c0, var, cvar, s_mid, s_half, geo, mot, lay, load :
        the plant's kernel arguments (:meth:`NonlinearPlant.kernel_args`).
    Ad, Bd, C, D, Ld, u_max : the controller's (:meth:`LinearController.kernel_args`).
    tick, vel_unit : quantisation steps of angle and speed (0 = off).
    enc_offset : (rows,) sub-tick offset of each row's encoder zero [rad].
    delay : measurement delay in samples.
    rec : (rows, n_rec, N_RECORD) output, one record every ``record_every`` samples,
        pre-filled with NaN: a row whose state diverges keeps NaN from there on.
    stream, sref, wtab, sp, acc : with ``stream``, every sample is added to the rows'
        accumulators ``acc`` (rows, N_ACC) by :func:`cadel.sim._stream.accumulate_lanes`
        (its per-sample inputs ``sref``, windows ``wtab`` and scalars ``sp``); ``rec`` may
        then have no record (n_rec 0).
    """
    rows, nx = X0.shape
    nm = lay[1]
    nd = lay[0]
    nc = Ad.shape[0]
    nu = nm
    h = dt / substeps
    zero = np.zeros(rows)
    L = hi - lo
    X = np.ascontiguousarray(X0[lo : lo + L].T)
    XN = np.empty((nx, L))
    LD = load_lanes(load, lo, L)
    XC = np.zeros((nc, L))
    XCN = np.empty((nc, L))
    W = np.zeros((2 + ref.shape[1], L))
    Vo = np.empty(L)
    U = np.empty((nu, L))
    F, T, SM, M, P, N0, DN, HA, HB = step_work(nx, nd, var.shape[0], L)
    A = np.empty((6, L))
    TH = np.empty(L)
    alive = np.ones(L, dtype=np.bool_)
    # the controller's output is the first motor's command; W[0] the measured angle
    U0 = U[0]
    TM = W[0]
    # measurement delay line (angle, speed), filled with the first measurement
    buf_th = np.empty((delay + 1, L))
    buf_om = np.empty((delay + 1, L))
    _quantise_lanes(X, 0, tick, enc_offset, lo, TH)
    for q in range(delay + 1):
        for r in range(L):
            buf_th[q, r] = TH[r]
    _quantise_lanes(X, 1, vel_unit, zero, lo, TH)
    for q in range(delay + 1):
        for r in range(L):
            buf_om[q, r] = TH[r]
    # the streamed accumulators of the chunk's rows as lanes (written back at the end)
    AC = lanes_acc(acc, lo, L if stream else 0)
    AL = np.empty((4, L))
    _sampled_steps(
        X,
        XN,
        LD,
        XC,
        XCN,
        W,
        Vo,
        U,
        U0,
        TM,
        TH,
        F,
        T,
        SM,
        M,
        P,
        N0,
        DN,
        HA,
        HB,
        A,
        alive,
        buf_th,
        buf_om,
        zero,
        ref,
        n_steps,
        h,
        substeps,
        c0,
        var,
        cvar,
        s_mid,
        s_half,
        geo,
        mot,
        lay,
        Ad,
        Bd,
        C,
        D,
        Ld,
        u_max,
        uses_velocity,
        tick,
        vel_unit,
        enc_offset,
        lo,
        delay,
        record_every,
        rec,
        stream,
        sref,
        wtab,
        sp,
        AL,
        AC,
    )
    if stream:
        store_acc(AC, lo, acc)


@njit(**_NB, _nrt=False)
def _sampled_steps(
    X: np.ndarray,
    XN: np.ndarray,
    LD: np.ndarray,
    XC: np.ndarray,
    XCN: np.ndarray,
    W: np.ndarray,
    Vo: np.ndarray,
    U: np.ndarray,
    U0: np.ndarray,
    TM: np.ndarray,
    TH: np.ndarray,
    F: np.ndarray,
    T: np.ndarray,
    SM: np.ndarray,
    M: np.ndarray,
    P: np.ndarray,
    N0: np.ndarray,
    DN: np.ndarray,
    HA: np.ndarray,
    HB: np.ndarray,
    A: np.ndarray,
    alive: np.ndarray,
    buf_th: np.ndarray,
    buf_om: np.ndarray,
    zero: np.ndarray,
    ref: np.ndarray,
    n_steps: int,
    h: float,
    substeps: int,
    c0: np.ndarray,
    var: np.ndarray,
    cvar: np.ndarray,
    s_mid: float,
    s_half: float,
    geo: np.ndarray,
    mot: np.ndarray,
    lay: np.ndarray,
    Ad: np.ndarray,
    Bd: np.ndarray,
    C: np.ndarray,
    D: np.ndarray,
    Ld: np.ndarray,
    u_max: float,
    uses_velocity: bool,
    tick: float,
    vel_unit: float,
    enc_offset: np.ndarray,
    lo: int,
    delay: int,
    record_every: int,
    rec: np.ndarray,
    stream: bool,
    sref: np.ndarray,
    wtab: np.ndarray,
    sp: np.ndarray,
    AL: np.ndarray,
    AC: np.ndarray,
) -> None:
    """The time loop of :func:`run_chunk` over arrays it allocated.

    Compiled without the runtime's reference counting (``_nrt=False``: it allocates
    nothing), so passing the arrays to the inlined kernels costs nothing; with
    counting, those atomic increments and decrements were most of a single run's time.
    """
    nu = U.shape[0]
    L = X.shape[1]
    n_rec = rec.shape[1]
    head = 0
    ir = 0
    for k in range(n_steps):
        # measure: W[0] angle, W[1] speed (if the controller reads it)
        if delay > 0:
            old = head + 1
            if old > delay:
                old = 0
            _quantise_lanes(X, 0, tick, enc_offset, lo, TH)
            for r in range(L):
                buf_th[head, r] = TH[r]
                W[0, r] = buf_th[old, r]
            if uses_velocity:
                _quantise_lanes(X, 1, vel_unit, zero, lo, TH)
                for r in range(L):
                    buf_om[head, r] = TH[r]
                    W[1, r] = buf_om[old, r]
            head = old
        else:
            _quantise_lanes(X, 0, tick, enc_offset, lo, TM)
            if uses_velocity:
                _quantise_lanes(X, 1, vel_unit, zero, lo, TH)
                for r in range(L):
                    W[1, r] = TH[r]
        for j in range(ref.shape[1]):
            rj = ref[k, j]
            for r in range(L):
                W[2 + j, r] = rj
        controller_step_lanes(XC, W, Ad, Bd, C, D, Ld, u_max, XCN, U0, Vo)
        _copy(XCN, XC)
        for i in range(1, nu):
            for r in range(L):
                U[i, r] = U0[r]
        for sub in range(substeps):
            first = k == 0 and sub == 0
            refresh = (k * substeps + sub) % REFRESH_EVERY == 0
            write = sub == 0 and k % record_every == 0 and ir < n_rec
            record = write or (sub == 0 and stream)
            # the step writes its result over X (it reads X only before writing), except
            # when the start state is still to be recorded
            step_lanes(
                X,
                U,
                h,
                c0,
                var,
                cvar,
                s_mid,
                s_half,
                geo,
                mot,
                lay,
                LD,
                refresh,
                not first,
                XN if record else X,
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
            if record:
                if first:
                    # the first step evaluated the forces again at its predicted end
                    forces_lanes(X, U, geo, mot, lay, LD, F, T)
                # F holds the forces of the state X at the start of the step
                _record(X, U, U0, Vo, TM, alive, geo, mot, lay, LD, F, T, A, lo, ir, rec, write)
                if stream:
                    accumulate_lanes(
                        X, alive, A, U0, Vo, ref[k, 0], k, sref, wtab, sp, geo, F, lay[0], AL, AC
                    )
                ir += write
                _copy(XN, X)
        # an unstable loop diverges: its row keeps NaN in the record from here on
        n_alive = 0
        for r in range(L):
            alive[r] = alive[r] and abs(X[0, r]) <= 1e6
            n_alive += alive[r]
        if n_alive == 0:
            break


@njit(**_NB)
def run_continuous_chunk(
    lo: int,
    hi: int,
    Z0: np.ndarray,
    RV: np.ndarray,
    RC: np.ndarray,
    n_steps: int,
    h: float,
    nx: int,
    c0: np.ndarray,
    var: np.ndarray,
    cvar: np.ndarray,
    s_mid: float,
    s_half: float,
    geo: np.ndarray,
    mot: np.ndarray,
    lay: np.ndarray,
    load: np.ndarray,
    C: np.ndarray,
    D: np.ndarray,
    u_max: float,
    uses_velocity: bool,
    record_every: int,
    rec: np.ndarray,
) -> None:
    """The continuous-controller option: plant and controller states stepped together.

    ``Z0`` (rows, n_x + n_c) holds the plant then the controller states.  The closed
    loop's linear part (plant, controller, their connection and the reference entering
    as a cubic polynomial over each step, Taylor coefficients ``RC`` (n_steps, 24)) is
    integrated exactly by the blocks ``c0, var, cvar`` of
    :func:`cadel.sim.continuous.continuous_kernel_args`; the plant's nonlinear terms
    and the saturation (``u - v``, held over a step) by the plant kernel's ETD2, the
    same :func:`~cadel.model._kernels.step_lanes`.  ``RV`` (n_steps, 6): the reference at
    each step, for the controller output recorded.
    """
    _, nz = Z0.shape
    nm = lay[1]
    nd = lay[0]
    nrc = RC.shape[1]
    nu = nrc + 1
    L = hi - lo
    Z = np.ascontiguousarray(Z0[lo : lo + L].T)
    ZN = np.empty((nz, L))
    LD = load_lanes(load, lo, L)
    ZC = Z[nx:]
    W = np.zeros((2 + RV.shape[1], L))
    Uo = np.empty(L)
    Vo = np.empty(L)
    U = np.empty((nu, L))
    UM = np.empty((nm, L))
    F, T, SM, M, P, N0, DN, HA, HB = step_work(nz, nd, var.shape[0], L)
    A = np.empty((6, L))
    TM = np.empty(L)
    alive = np.ones(L, dtype=np.bool_)
    _continuous_steps(
        Z,
        ZN,
        ZC,
        LD,
        W,
        Uo,
        Vo,
        U,
        UM,
        F,
        T,
        SM,
        M,
        P,
        N0,
        DN,
        HA,
        HB,
        A,
        TM,
        alive,
        RV,
        RC,
        n_steps,
        h,
        c0,
        var,
        cvar,
        s_mid,
        s_half,
        geo,
        mot,
        lay,
        C,
        D,
        u_max,
        uses_velocity,
        lo,
        record_every,
        rec,
    )


@njit(**_NB, _nrt=False)
def _continuous_steps(
    Z: np.ndarray,
    ZN: np.ndarray,
    ZC: np.ndarray,
    LD: np.ndarray,
    W: np.ndarray,
    Uo: np.ndarray,
    Vo: np.ndarray,
    U: np.ndarray,
    UM: np.ndarray,
    F: np.ndarray,
    T: np.ndarray,
    SM: np.ndarray,
    M: np.ndarray,
    P: np.ndarray,
    N0: np.ndarray,
    DN: np.ndarray,
    HA: np.ndarray,
    HB: np.ndarray,
    A: np.ndarray,
    TM: np.ndarray,
    alive: np.ndarray,
    RV: np.ndarray,
    RC: np.ndarray,
    n_steps: int,
    h: float,
    c0: np.ndarray,
    var: np.ndarray,
    cvar: np.ndarray,
    s_mid: float,
    s_half: float,
    geo: np.ndarray,
    mot: np.ndarray,
    lay: np.ndarray,
    C: np.ndarray,
    D: np.ndarray,
    u_max: float,
    uses_velocity: bool,
    lo: int,
    record_every: int,
    rec: np.ndarray,
) -> None:
    """The time loop of :func:`run_continuous_chunk` (no reference counting, as
    :func:`_sampled_steps`)."""
    nd = lay[0]
    nm = lay[1]
    nrc = RC.shape[1]
    L = Z.shape[1]
    n_rec = rec.shape[1]
    ir = 0
    for k in range(n_steps):
        for r in range(L):
            W[0, r] = Z[0, r]
            W[1, r] = Z[nd, r] if uses_velocity else 0.0
            TM[r] = Z[0, r]
        for j in range(RV.shape[1]):
            rj = RV[k, j]
            for r in range(L):
                W[2 + j, r] = rj
        controller_output_lanes(ZC, W, C, D, u_max, Uo, Vo)
        for j in range(nrc):
            rj = RC[k, j]
            for r in range(L):
                U[j, r] = rj
        for r in range(L):
            U[nrc, r] = Uo[r] - Vo[r]
        for i in range(nm):
            for r in range(L):
                UM[i, r] = Uo[r]
        first = k == 0
        step_lanes(
            Z,
            U,
            h,
            c0,
            var,
            cvar,
            s_mid,
            s_half,
            geo,
            mot,
            lay,
            LD,
            k % REFRESH_EVERY == 0,
            not first,
            ZN,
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
        if k % record_every == 0 and ir < n_rec:
            if first:
                forces_lanes(Z, UM, geo, mot, lay, LD, F, T)
            _record(Z, UM, Uo, Vo, TM, alive, geo, mot, lay, LD, F, T, A, lo, ir, rec, True)
            ir += 1
        _copy(ZN, Z)
        n_alive = 0
        for r in range(L):
            alive[r] = alive[r] and abs(Z[0, r]) <= 1e6
            n_alive += alive[r]
        if n_alive == 0:
            break
