"""Fixed-step, batched simulation of a digital controller on the nonlinear device.

The loop is the one that runs on the hardware: at every sample ``t_k = k dt`` the motor
angle (and speed) is measured, optionally quantised and delayed, the controller
computes a voltage, the voltage is held (zero-order hold) and the plant is integrated
over the period.  The plant's linear part is integrated exactly; gravity, the varying
reflected inertia and friction are held to first order across a step (see
:class:`cadel.model.plant.NonlinearPlant`).  A single run is a batch of one; a batch of
load variants runs in one call, in parallel over the cores, each row bit-identical to
its single run.

Long module: the two runs of the one sampled loop (:func:`simulate` with its record,
:func:`simulate_metrics` with the metrics accumulated instead) share their argument
preparation, options, result type and the chunking over cores; the continuous-controller
option sits beside them because it returns the same result.
"""

from __future__ import annotations

import math
import os
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cadel.errors import ConfigError
from cadel.model.plant import DeviceModel, NonlinearPlant
from cadel.sim._loop import MAX_LANES, N_RECORD, RECORD, run_chunk, run_continuous_chunk
from cadel.sim._stream import N_ACC, N_SREF, finish, initial_acc, stream_inputs
from cadel.sim.events import LOST_TRACKING_DEG, reachable_motor_angles
from cadel.trajectory.plan import MotorReference, Trajectory
from cadel.units import RAD_PER_TICK, RAD_S_PER_VELOCITY_UNIT

if TYPE_CHECKING:
    from cadel.config import Scenario
    from cadel.control.base import LinearController

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SimOptions:
    """How a run is simulated.

    Parameters
    ----------
    plant_substeps : int
        Plant integration steps per controller sample (>= 1); each is cut into as many
        equal steps as the dry friction's linear zone needs
        (:meth:`~cadel.model.plant.NonlinearPlant.friction_substeps`).
    encoder_quantisation : bool
        Measure the angle in steps of one encoder tick (4096 per turn).
    velocity_quantisation : bool
        Measure the speed in steps of 0.229 rpm (only used by controllers that read it).
    measurement_delay_s : float
        Delay of the measurement, rounded to whole samples [s].
    seed : int
        Seed of the random sub-tick encoder offset of each row (deterministic).
    record_every : int
        Record one sample in ``record_every`` (1 = every sample).
    start : {"rest", "hold"}
        ``"rest"``: drivers at 0 V at the start (the arm starts to sag until the
        controller acts, as in the thesis's Simulink runs); ``"hold"``: the drivers
        already hold the arm's weight.
    extra_time_s : float
        Time simulated after the trajectory ends [s].
    continuous_controller : bool
        Run the controller in continuous time (for comparisons with continuous designs
        and ODE solvers; :mod:`cadel.sim.continuous`): its states are integrated with
        the plant's, the closed loop's linear part exactly, in steps of
        ``continuous_step_s`` (default ``dt / plant_substeps``).
    continuous_step_s : float, optional
        Step of the continuous-controller option [s].  Records are taken every
        ``record_every`` controller periods ``dt`` when the step divides them, else at
        every ``record_every``-th step.
    """

    plant_substeps: int = 1
    encoder_quantisation: bool = False
    velocity_quantisation: bool = False
    measurement_delay_s: float = 0.0
    seed: int = 0
    record_every: int = 1
    start: str = "rest"
    extra_time_s: float = 0.0
    continuous_controller: bool = False
    continuous_step_s: float | None = None

    def __post_init__(self) -> None:
        if self.plant_substeps < 1:
            raise ConfigError(f"simulation.plant_substeps must be >= 1, got {self.plant_substeps}")
        if self.record_every < 1:
            raise ConfigError(f"record_every must be >= 1, got {self.record_every}")
        if self.start not in ("rest", "hold"):
            raise ConfigError(f"start must be 'rest' or 'hold', got {self.start!r}")
        if self.continuous_step_s is not None and not (
            math.isfinite(self.continuous_step_s) and self.continuous_step_s > 0
        ):
            raise ConfigError(
                f"continuous_step_s must be a number > 0, got {self.continuous_step_s!r}"
            )
        if not (math.isfinite(self.measurement_delay_s) and self.measurement_delay_s >= 0):
            raise ConfigError(
                f"simulation.measurement_delay_s must be >= 0, got {self.measurement_delay_s!r}"
            )

    @classmethod
    def from_scenario(cls, scenario: Scenario, **changes: Any) -> SimOptions:
        s = scenario.simulation
        base: dict[str, Any] = {
            "plant_substeps": s.plant_substeps,
            "encoder_quantisation": s.encoder_quantisation,
            "velocity_quantisation": s.velocity_quantisation,
            "measurement_delay_s": s.measurement_delay_s,
            "seed": s.seed,
            "continuous_controller": s.continuous_controller,
        }
        base.update(changes)
        return cls(**base)


@dataclass(frozen=True)
class SimResult:
    """The recorded run of one controller on a batch of plant variants.

    Attributes
    ----------
    name : str
        Controller name.
    t_s : ndarray, shape (n,)
        Times of the records [s].
    signals : dict of str to ndarray, shape (rows, n)
        The columns of :data:`cadel.sim._loop.RECORD` (SI).
    reference : MotorReference
        The reference at ``t_s`` (nominal model).
    model : DeviceModel
        The plant's model (first variant's load).
    dt_s : float
        Controller sample period [s].
    u_max_v : float
        Saturation of the command [V].
    diverged : ndarray of bool, shape (rows,)
        Rows whose state blew up (an unstable loop); their records end in NaN.
    options : SimOptions
    """

    name: str
    t_s: FloatArray
    signals: dict[str, FloatArray]
    reference: MotorReference
    model: DeviceModel
    dt_s: float
    u_max_v: float
    diverged: NDArray[np.bool_]
    options: SimOptions
    trajectory: Trajectory = field(repr=False, default=None)  # type: ignore[assignment]

    @property
    def rows(self) -> int:
        return int(self.diverged.shape[0])

    def __getitem__(self, name: str) -> FloatArray:
        return self.signals[name]

    def elbow_angle(self) -> FloatArray:
        """Elbow angle of every row [rad], shape (rows, n)."""
        return self.signals["alpha"]

    def error(self, frame: str = "motor") -> FloatArray:
        """Tracking error ``reference - actual`` in the motor (shaft) or elbow frame [rad]."""
        if frame == "motor":
            return self.reference.theta[None, :] - self.signals["theta"]
        if frame == "elbow":
            return self.reference.elbow.alpha[None, :] - self.signals["alpha"]
        raise ConfigError(f"frame must be 'motor' or 'elbow', got {frame!r}")


def simulate(
    controller: LinearController,
    plant: NonlinearPlant,
    trajectory: Trajectory,
    *,
    reference_model: DeviceModel | None = None,
    options: SimOptions | None = None,
    batch: int | None = None,
) -> SimResult:
    """Simulate ``controller`` on ``plant`` along ``trajectory``.

    Parameters
    ----------
    controller : LinearController
        The digital controller (its sample period is the loop's).
    plant : NonlinearPlant
        The device; one row per load variant, or one load for a batch of ``batch``.
    trajectory : Trajectory
        The planned elbow motion.
    reference_model : DeviceModel, optional
        The model the reference and its load torque come from (the controller's
        nominal model, default the plant's): different from the plant's for a
        model-mismatch study.
    options : SimOptions, optional
    batch : int, optional
        Number of rows (default: the plant's number of load variants).

    Returns
    -------
    SimResult
    """
    opts, rows, ref_model = _run_inputs(plant, reference_model, options, batch)
    if opts.continuous_controller:
        return _simulate_continuous(controller, plant, trajectory, ref_model, opts, rows)
    prep = _prepare(controller, plant, trajectory, ref_model, opts, rows, record=True)
    args, mref, t_all, n_rec = prep
    _run_chunks(run_chunk, rows, (*args, False, *_NO_STREAM))
    record_every = opts.record_every
    idx = np.arange(n_rec) * record_every
    reference = mref if record_every == 1 else _take(mref, idx)
    t_rec = np.asarray(t_all[idx], dtype=np.float64)
    rec = args[-1]
    return _result(controller, plant, trajectory, opts, t_rec, reference, controller.dt_s, rec)


#: The stream arguments of a recorded run (none).
_NO_STREAM = (np.zeros((1, N_SREF)), np.zeros((0, 3)), np.zeros(5), np.zeros((1, N_ACC)))


def simulate_metrics(
    controller: LinearController,
    plant: NonlinearPlant,
    trajectory: Trajectory,
    *,
    reference_model: DeviceModel | None = None,
    options: SimOptions | None = None,
    batch: int | None = None,
) -> list[dict[str, Any]] | None:
    """The metrics of every row of :func:`simulate`, accumulated in the loop (no record).

    The same loop as :func:`simulate` with the same arguments, so the rows' states are
    the same; the metrics (:data:`cadel.sim._stream.STREAM_METRICS`, the others NaN)
    are taken sample by sample instead of from a record (:mod:`cadel.sim._stream`):
    what a population study needs, at a fraction of the time and memory.

    Returns
    -------
    list of dict or None
        One metrics dict per row; None when the streamed metrics cannot follow this run
        (the continuous-controller option, or two reversal windows that overlap): use
        :func:`simulate` and :func:`cadel.sim.metrics.run_metrics`.
    """
    opts, rows, ref_model = _run_inputs(plant, reference_model, options, batch)
    if opts.continuous_controller:
        return None
    args, mref, t_all, _ = _prepare(controller, plant, trajectory, ref_model, opts, rows, False)
    inputs = stream_inputs(t_all, mref.elbow.alpha, trajectory, plant.model.geometry)
    if inputs is None:
        return None
    sref, wtab = inputs
    th_lo, th_hi = reachable_motor_angles(plant.model.geometry)
    sp = np.array([controller.dt_s, float(controller.u_max_v), th_lo, th_hi, LOST_TRACKING_DEG])
    acc = initial_acc(rows)
    _run_chunks(run_chunk, rows, (*args, True, sref, wtab, sp, acc))
    return finish(acc, t_all, pretension_n=plant.model.pretension_n, geometry=plant.model.geometry)


def _run_inputs(
    plant: NonlinearPlant,
    reference_model: DeviceModel | None,
    options: SimOptions | None,
    batch: int | None,
) -> tuple[SimOptions, int, DeviceModel]:
    """The options, rows and reference model of a run, checked (both entry points)."""
    opts = SimOptions() if options is None else options
    rows = plant.batch_params if batch is None else int(batch)
    if rows < 1:
        raise ConfigError(f"batch must be >= 1, got {rows}")
    ref_model = plant.model if reference_model is None else reference_model
    if plant.n_states == 0 or not plant.coupled:
        raise ConfigError("simulate needs a coupled device plant (the motors on the forearm)")
    return opts, rows, ref_model


def _prepare(
    controller: LinearController,
    plant: NonlinearPlant,
    trajectory: Trajectory,
    ref_model: DeviceModel,
    opts: SimOptions,
    rows: int,
    record: bool,
) -> tuple[tuple, MotorReference, FloatArray, int]:
    """The arguments of :func:`cadel.sim._loop.run_chunk` up to its record (``rec``, of
    no sample without ``record``), the reference, the sample times and the records."""
    dt = controller.dt_s
    # the scenario's substeps, each in as many equal steps as the dry friction's zone needs
    substeps = opts.plant_substeps * plant.friction_substeps(dt / opts.plant_substeps)
    record_every = opts.record_every
    duration = trajectory.duration_s + opts.extra_time_s
    n_steps = int(round(duration / dt)) + 1
    t_all: FloatArray = np.arange(n_steps, dtype=np.float64) * dt
    mref = trajectory.motor_reference(ref_model, t_all)
    ref = np.ascontiguousarray(
        np.stack(
            [
                mref.theta,
                mref.dtheta,
                mref.ddtheta,
                mref.dddtheta,
                mref.load_torque,
                mref.dload_torque,
            ],
            axis=1,
        )
    )
    x0 = plant.initial_state(
        rows, elbow_angle_rad=trajectory.start_angle_rad, hold=opts.start == "hold"
    )
    rng = np.random.default_rng(opts.seed)
    tick = RAD_PER_TICK if opts.encoder_quantisation else 0.0
    enc_offset = rng.uniform(-0.5, 0.5, rows) * tick if tick > 0 else np.zeros(rows)
    vel_unit = RAD_S_PER_VELOCITY_UNIT if opts.velocity_quantisation else 0.0
    delay = int(round(opts.measurement_delay_s / dt))
    n_rec = (n_steps - 1) // record_every + 1 if record else 0
    rec = np.full((rows, n_rec, N_RECORD), np.nan)
    h = dt / substeps
    c0, var, cvar, s_mid, s_half, geo, mot, lay, load = plant.kernel_args(h)
    Ad, Bd, C, D, Ld, umax = controller.kernel_args()
    args = (
        np.ascontiguousarray(x0),
        ref,
        n_steps,
        dt,
        substeps,
        c0,
        var,
        cvar,
        s_mid,
        s_half,
        geo,
        mot,
        lay,
        load,
        Ad,
        Bd,
        C,
        D,
        Ld,
        float(umax),
        bool(controller.uses_velocity),
        tick,
        vel_unit,
        enc_offset,
        delay,
        record_every,
        rec,
    )
    return args, mref, t_all, n_rec


def _simulate_continuous(
    controller: LinearController,
    plant: NonlinearPlant,
    trajectory: Trajectory,
    ref_model: DeviceModel,
    opts: SimOptions,
    rows: int,
) -> SimResult:
    """The continuous-controller option (see :mod:`cadel.sim.continuous`)."""
    from cadel.sim.continuous import continuous_kernel_args, reference_taylor

    if opts.encoder_quantisation or opts.velocity_quantisation or opts.measurement_delay_s > 0:
        raise ConfigError(
            "the continuous-controller option measures without sampling: encoder and velocity "
            "quantisation and the measurement delay need the sampled loop (the default "
            "scenario has them: add --ideal, or set simulation.encoder_quantisation, "
            "velocity_quantisation false and measurement_delay_s 0)"
        )
    dt = controller.dt_s
    h = (
        dt / opts.plant_substeps
        if opts.continuous_step_s is None
        else float(opts.continuous_step_s)
    )
    per_sample = dt / h
    if abs(per_sample - round(per_sample)) < 1e-9 and round(per_sample) >= 1:
        record_every = opts.record_every * int(round(per_sample))
    else:
        record_every = opts.record_every
    duration = trajectory.duration_s + opts.extra_time_s
    n_steps = int(round(duration / h)) + 1
    # the reference at t_k - h .. t_k + 2h of every step (at rest before the start)
    t_ext = np.maximum(np.arange(-1, n_steps + 2) * h, 0.0)
    mref = trajectory.motor_reference(ref_model, t_ext)
    samples = np.stack(
        [mref.theta, mref.dtheta, mref.ddtheta, mref.dddtheta, mref.load_torque, mref.dload_torque],
        axis=1,
    )
    RC = reference_taylor(samples, h)
    RV = np.ascontiguousarray(samples[1:-2])
    x0 = plant.initial_state(
        rows, elbow_angle_rad=trajectory.start_angle_rad, hold=opts.start == "hold"
    )
    z0 = np.ascontiguousarray(np.concatenate([x0, np.zeros((rows, controller.n_states))], axis=1))
    n_rec = (n_steps - 1) // record_every + 1
    rec = np.full((rows, n_rec, N_RECORD), np.nan)
    c0, var, cvar, s_mid, s_half = continuous_kernel_args(plant, controller, h)
    _, _, _, _, _, geo, mot, lay, load = plant.kernel_args(h)
    args = (
        z0,
        RV,
        RC,
        n_steps,
        h,
        plant.n_states,
        c0,
        var,
        cvar,
        s_mid,
        s_half,
        geo,
        mot,
        lay,
        load,
        controller.C,
        controller.D,
        float(controller.u_max_v),
        bool(controller.uses_velocity),
        record_every,
        rec,
    )
    _run_chunks(run_continuous_chunk, rows, args)
    idx = np.arange(n_rec) * record_every
    # the recorded grid's period per record_every
    period = float(h * record_every / opts.record_every)
    t_rec = np.asarray(idx * h, dtype=np.float64)
    return _result(controller, plant, trajectory, opts, t_rec, _take(mref, idx + 1), period, rec)


def _result(
    controller: LinearController,
    plant: NonlinearPlant,
    trajectory: Trajectory,
    opts: SimOptions,
    t: FloatArray,
    reference: MotorReference,
    dt: float,
    rec: FloatArray,
) -> SimResult:
    """Wrap a filled record (rows, n_rec, N_RECORD) as a :class:`SimResult`."""
    return SimResult(
        name=controller.name,
        t_s=t,
        signals={name: rec[:, :, j] for j, name in enumerate(RECORD)},
        reference=reference,
        model=plant.model,
        dt_s=dt,
        u_max_v=float(controller.u_max_v),
        diverged=~np.all(np.isfinite(rec[:, :, 0]), axis=1),
        options=opts,
        trajectory=trajectory,
    )


#: Fewest rows a thread of a batched run gets: below, the time loop's fixed cost per
#: step (the controller's and the plant's per-step set-up, about 1 us) outweighs the
#: rows, and one thread runs a batch faster than two (a 24-row batch of the default
#: cycle: 0.11 s on one thread, 0.17 s on two, on this project's 2-core machine).
MIN_ROWS_PER_THREAD = 32

_LIMIT = threading.local()


@contextmanager
def engine_thread_limit(n: int) -> Iterator[None]:
    """At most ``n`` engine threads for the batched runs of this thread, inside the block.

    :class:`cadel.sim.executors.LocalExecutor` runs several chunks at a time, each on
    ``cores // chunks`` threads (a row's result does not depend on its thread).
    """
    previous = getattr(_LIMIT, "n", None)
    _LIMIT.n = max(1, int(n))
    try:
        yield
    finally:
        _LIMIT.n = previous


def _run_chunks(kernel: Any, rows: int, args: tuple) -> None:
    """Run the compiled loop on chunks of rows, in parallel over the cores.

    One chunk per core (at most :data:`MAX_LANES` rows each, at least
    :data:`MIN_ROWS_PER_THREAD` per thread): the longer a chunk's loops over rows, the
    less their overhead counts.  The kernel releases the GIL, so plain threads run the
    chunks concurrently; each chunk writes only its own rows of the record, and a row's
    result does not depend on its chunk.
    """
    workers = max(1, min(rows // MIN_ROWS_PER_THREAD, engine_threads()))
    size = min(MAX_LANES, -(-rows // workers))
    chunks = [(lo, min(rows, lo + size)) for lo in range(0, rows, size)]
    if len(chunks) == 1:
        kernel(0, rows, *args)
        return
    with ThreadPoolExecutor(max_workers=min(workers, len(chunks))) as pool:
        for f in [pool.submit(kernel, lo, hi, *args) for lo, hi in chunks]:
            f.result()


def engine_threads() -> int:
    """Threads of a batched run: the cores, or ``CADEL_ENGINE_THREADS`` when set (a Dask
    worker with one thread per process sets it to 1, so that its processes do not
    oversubscribe the cores); at most the :func:`engine_thread_limit` of this thread."""
    env = os.environ.get("CADEL_ENGINE_THREADS", "").strip()
    if env:
        try:
            n = int(env)
        except ValueError:
            n = 0
        if n < 1:
            raise ConfigError(f"CADEL_ENGINE_THREADS must be an integer >= 1, got {env!r}")
    else:
        n = os.cpu_count() or 1
    limit = getattr(_LIMIT, "n", None)
    return n if limit is None else min(n, limit)


def _take(ref: MotorReference, idx: NDArray[np.int64]) -> MotorReference:
    from cadel.trajectory.plan import ElbowMotion

    e = ref.elbow
    return MotorReference(
        t_s=ref.t_s[idx],
        theta=ref.theta[idx],
        dtheta=ref.dtheta[idx],
        ddtheta=ref.ddtheta[idx],
        dddtheta=ref.dddtheta[idx],
        load_torque=ref.load_torque[idx],
        dload_torque=ref.dload_torque[idx],
        tension=ref.tension[idx],
        cable_length=ref.cable_length[idx],
        elbow=ElbowMotion(e.t_s[idx], e.alpha[idx], e.dalpha[idx], e.ddalpha[idx], e.dddalpha[idx]),
    )
