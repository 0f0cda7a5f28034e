"""Population studies: every controller of a scenario on every patient of its population.

The library behind ``cadel study``.  The controllers are designed once, on the
scenario's nominal patient, and planned with the nominal model, as a therapist would
configure the device; each then meets every valid patient of the population
(:func:`cadel.sim.population.build_population`), under each imperfection setting
(``"real"``: the scenario's sensors and friction, ``"ideal"``:
:func:`cadel.sim.imperfections.ideal_scenario`).  A patient group (one anchor: one
cable geometry) is cut into equal chunks of at most ``chunk_rows`` rows, each one batched
engine call per controller; a patient's metrics are accumulated in the compiled loop
(:func:`cadel.sim.engine.simulate_metrics`, the definitions of
:func:`cadel.sim.metrics.run_metrics`, which the nominal rows use on their record).

Per patient and controller the study also analyses the sampled loop linearised about
that patient (:func:`cadel.control.analysis.sampled_closed_loop` and the margins of
:func:`~cadel.control.analysis.sampled_loop_transfer`, with the setting's measurement
delay): its spectral radius and its gain and phase margins, the robustness figures of
the linear design across the population.

A row counts as

* ``ok_stable``: the run completed and tracked the whole cycle (``stable``, not
  ``partial``) and the patient's sampled loop is stable;
* ``ok_unsaturated``: the command never reached the supply (``saturated_fraction`` 0);
* ``ok_tension``: no cable went below the pretension (``slack`` false).

The work is cut into :class:`ChunkTask` objects (a group's patients, one setting, every
controller), run by an executor (:mod:`cadel.sim.executors`): in this process by
default, or on Dask workers; the results come back in patient order either way, and
they are the same bit for bit (the same chunks, the same compiled loop).

Long module: the study's one pipeline -- its chunk tasks, their runner, the row
layout, the summary's percentiles and the worst patients -- which all read the same
rows; the figures and files are in :mod:`cadel.report.study`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from cadel.config import Scenario
from cadel.errors import ConfigError
from cadel.model.plant import DeviceModel, NonlinearPlant
from cadel.sim.population import Patient, Population, build_population

__all__ = [
    "SETTINGS",
    "SUMMARY_METRICS",
    "ChunkTask",
    "StudyResult",
    "check_percentile",
    "percentile_key",
    "run_chunk_task",
    "run_study",
    "summarise",
    "worst_patients",
]

#: The imperfection settings a study can run.
SETTINGS: tuple[str, ...] = ("real", "ideal")

#: The metrics summarised per controller (percentiles), with "worse" = larger except
#: ``min_tension_n`` (smaller is worse) and the margins (smaller is worse).
SUMMARY_METRICS: tuple[str, ...] = (
    "peak_error_elbow_deg",
    "rms_error_elbow_deg",
    "max_reversal_overshoot_elbow_deg",
    "peak_voltage_v",
    "saturated_fraction",
    "min_tension_n",
    "rms_jerk_after_1s_elbow_deg_s3",
    "peak_speed_elbow_deg_s",
    "spectral_radius",
    "min_damping",
    "gain_margin_abs_db",
    "phase_margin_deg",
)
# the gain margin by its size: python-control's gain_margin_db is negative when the
# loop's nearest phase crossover is a gain *reduction* (a conditionally stable loop,
# cadel.control.analysis.Margins), and -7 dB is then as far from instability as +7 dB
_SMALLER_IS_WORSE = frozenset(
    {"min_tension_n", "min_damping", "gain_margin_abs_db", "phase_margin_deg"}
)

#: Patients of one chunk at most (one engine call per controller; the metrics are
#: accumulated in the loop, so a chunk keeps no record).  Large enough that the
#: engine's loops over rows run long, small enough that a 10 000-patient study has
#: tens of chunks to spread over Dask workers.
DEFAULT_CHUNK_ROWS = 256

#: The summary's default percentile on the worse side of each metric.
DEFAULT_PERCENTILE = 95.0


@dataclass(frozen=True)
class StudyResult:
    """The runs of a population study, one row per (setting, controller, patient).

    Attributes
    ----------
    scenario : Scenario
        The base scenario (its ``[population]`` as used).
    population : Population
        The patients: the valid ones simulated, the refused ones with their reasons.
    settings : tuple of str
        The imperfection settings run (:data:`SETTINGS`).
    controllers : tuple of str
        The controllers, in the scenario's order.
    rows : list of dict
        ``setting``, ``controller``, the patient's fields (:meth:`Patient.as_dict`,
        ``index`` its sample position) and the metrics (SI as in :data:`METRICS`, plus
        ``gain_margin_db``, ``phase_margin_deg``, ``ok_stable``, ``ok_unsaturated``,
        ``ok_tension``), in setting, controller, patient order.
    nominal : list of dict
        The same metrics for the scenario's own patient, one row per (setting,
        controller): the row kept beside the population's figures.
    n_simulations : int
        Cycle simulations run (patients x controllers x settings, plus the nominal rows).
    wall_time_s : float
        Time of the simulations and analyses [s].
    percentile : float
        The summary's percentile on the worse side (:func:`summarise`).
    executor : str
        What ran the chunks (local threads, or the Dask cluster).
    chunks : int
        Chunk tasks run.
    """

    scenario: Scenario
    population: Population
    settings: tuple[str, ...]
    controllers: tuple[str, ...]
    rows: list[dict[str, Any]]
    nominal: list[dict[str, Any]]
    n_simulations: int
    wall_time_s: float
    percentile: float = 95.0
    executor: str = "local"
    chunks: int = 0


def _setting_scenario(scenario: Scenario, setting: str) -> Scenario:
    from cadel.sim.imperfections import ideal_scenario

    if setting == "real":
        return scenario
    if setting == "ideal":
        return ideal_scenario(scenario)
    raise ConfigError(f"study setting must be one of {', '.join(SETTINGS)}, got {setting!r}")


def _patient_models(pop: Population, setting_model: DeviceModel) -> list[DeviceModel]:
    """Each valid patient's device (its group's anchor, its load, the setting's friction)."""
    out: list[DeviceModel | None] = [None] * len(pop.patients)
    for g in pop.groups():
        gm = _with_friction(g.model, setting_model)
        for row, ld in zip(g.rows, g.loads, strict=True):
            out[row] = replace(gm, load=ld)
    return [m for m in out if m is not None]


#: Poles with ``|z|`` at most this are the delay line's (exactly ``z = 0``; eigvals puts a
#: repeated zero at about ``sqrt(eps) ~ 1e-8``): they have no continuous equivalent.
_ZERO_POLE_ABS = 1e-6


def _continuous_poles(poles: Any, dt_s: float) -> np.ndarray:
    """The continuous equivalents ``s = ln(z) / dt`` of sampled poles ``z`` [rad/s].

    For ``z = r e^{i theta}`` (``theta`` in ``(-pi, pi]``), ``s = (ln r + i theta) / dt``:
    the pole a continuous loop would need for its sampled response to match, so that
    ``w_n = |s|`` is its natural frequency [rad/s] and ``zeta = -Re(s) / |s|`` its damping
    ratio.  Two kinds of pole have no equivalent and give ``nan + nan j``:

    * a real negative ``z`` (``Im z == 0``, exact for a real matrix's eigenvalues): it
      alternates sign each sample, a response at the Nyquist frequency that no single
      continuous pole produces (``ln z`` would need ``theta = pi`` for a pole with no
      conjugate);
    * ``|z| <= 1e-6``: the delay line's poles at ``z = 0`` (``ln 0 = -inf``).

    Parameters
    ----------
    poles : array_like of complex, shape (n,)
        z-plane poles.
    dt_s : float
        Sampling period [s].

    Returns
    -------
    ndarray of complex, shape (n,)
        ``s`` [rad/s], ``nan + nan j`` where there is no equivalent.
    """
    z = np.asarray(poles, dtype=np.complex128).ravel()
    ok = (np.abs(z) > _ZERO_POLE_ABS) & ~((z.imag == 0.0) & (z.real < 0.0))
    s = np.full(z.shape, complex(math.nan, math.nan), dtype=np.complex128)
    s[ok] = np.log(z[ok]) / float(dt_s)  # principal branch: theta in (-pi, pi]
    return s


def _damping_and_frequency(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(zeta, w_n / 2 pi [Hz])`` of continuous poles ``s`` [rad/s] (NaN stays NaN).

    ``zeta = -Re(s) / |s|`` is 1 for a stable real pole, -1 for an unstable one, and
    negative for any pole in the right half plane.
    """
    wn = np.abs(s)
    with np.errstate(invalid="ignore", divide="ignore"):
        zeta = -s.real / wn
    return zeta, wn / (2.0 * math.pi)


def _pole_figures(poles: Any, dt_s: float) -> dict[str, float]:
    """The dominant pole's damping and frequency, and the smallest damping, of a sampled loop.

    ``dominant_damping`` and ``dominant_frequency_hz`` [Hz] belong to the pole of largest
    ``|z|`` (whose ``|z|`` is the spectral radius; conjugates tie and give the same
    figures); NaN when that pole has no continuous equivalent (a real negative pole, or
    every pole at ``z = 0``).  ``min_damping`` is the smallest ``zeta`` over every pole
    with an equivalent (:func:`_continuous_poles`: the delay line's ``z = 0`` and real
    negative poles left out), NaN when none has one.
    """
    z = np.asarray(poles, dtype=np.complex128).ravel()
    nan = {"dominant_damping": math.nan, "dominant_frequency_hz": math.nan}
    if z.size == 0:
        return nan | {"min_damping": math.nan}
    zeta, f_hz = _damping_and_frequency(_continuous_poles(z, dt_s))
    i = int(np.argmax(np.abs(z)))
    have = np.isfinite(zeta)
    return {
        "dominant_damping": float(zeta[i]),
        "dominant_frequency_hz": float(f_hz[i]),
        "min_damping": float(zeta[have].min()) if have.any() else math.nan,
    }


def _linear_figures(design: Any, lin: Any, delay: int, with_margins: bool) -> dict[str, Any]:
    """Spectral radius, dominant-pole figures (and margins) of ``design``'s sampled loop
    on the linear plant ``lin``.

    The keys: ``sampled_stable``, ``spectral_radius`` (the dominant pole's ``|z|``),
    ``dominant_damping``, ``dominant_frequency_hz`` [Hz] and ``min_damping``
    (:func:`_pole_figures`), ``gain_margin_db`` (python-control's, negative for a
    conditionally stable loop whose nearest crossover is a gain reduction), its size
    ``gain_margin_abs_db`` (what the summaries rank: the distance to instability either
    way) and ``phase_margin_deg`` (NaN without ``with_margins``).  The poles themselves
    stay out of the rows (a tidy table): the report recomputes them for a bounded
    sample of patients (:func:`_sampled_poles`).
    """
    from cadel.control.analysis import margins, sampled_closed_loop, sampled_loop_transfer

    sl = sampled_closed_loop(design.controller, lin, delay_samples=delay)
    gm = pm = math.nan
    if with_margins:
        mg = margins(sampled_loop_transfer(design.controller, lin, delay_samples=delay))
        gm, pm = float(mg.gain_margin_db), float(mg.phase_margin_deg)
    return {
        "sampled_stable": bool(sl.stable),
        "spectral_radius": float(sl.spectral_radius),
        **_pole_figures(sl.poles, sl.dt_s),
        "gain_margin_db": gm,
        "gain_margin_abs_db": abs(gm),
        "phase_margin_deg": pm,
    }


#: The report's pole sample: every patient up to this many, else a random draw of this
#: many (seed :data:`_POLE_SAMPLE_SEED`) and each controller's worst few.
_POLE_SAMPLE_RANDOM = 200
_POLE_SAMPLE_WORST = 20
_POLE_SAMPLE_SEED = 0


@dataclass(frozen=True)
class _PoleSample:
    """The sampled-loop poles of some patients of a study under one setting.

    Attributes
    ----------
    setting : str
    rows : tuple of int
        The patients' positions in ``population.patients``, ascending.
    dt_s : dict of str to float
        Each controller's period [s].
    poles : dict of str to list of ndarray of complex
        Per controller, one array of z-plane poles per patient of ``rows``.
    nominal : dict of str to ndarray of complex
        Per controller, the poles on the scenario's own patient.
    """

    setting: str
    rows: tuple[int, ...]
    dt_s: dict[str, float]
    poles: dict[str, list[np.ndarray]]
    nominal: dict[str, np.ndarray]


def _pole_sample_rows(result: StudyResult, setting: str) -> tuple[int, ...]:
    """Which patients :func:`_sampled_poles` recomputes: all of them up to
    ``_POLE_SAMPLE_RANDOM``; else that many drawn at random (a fixed seed: the same
    figure each time), with each controller's ``_POLE_SAMPLE_WORST`` largest spectral
    radii and smallest ``min_damping`` added (the patients the figure must not miss)."""
    n = len(result.population.patients)
    if n <= _POLE_SAMPLE_RANDOM:
        return tuple(range(n))
    rng = np.random.default_rng(_POLE_SAMPLE_SEED)
    chosen = set(rng.choice(n, size=_POLE_SAMPLE_RANDOM, replace=False).tolist())
    sel = [r for r in result.rows if r["setting"] == setting]
    for name in result.controllers:
        rs = [r for r in sel if r["controller"] == name]  # patient order: position = j
        for key, sign in (("spectral_radius", -1.0), ("min_damping", 1.0)):
            v = np.array([float(r.get(key, math.nan)) for r in rs])
            v = np.where(np.isfinite(v), sign * v, math.inf)
            chosen.update(np.argsort(v, kind="stable")[:_POLE_SAMPLE_WORST].tolist())
    return tuple(sorted(int(j) for j in chosen))


def _sampled_poles(result: StudyResult, setting: str) -> _PoleSample:
    """The sampled-loop poles of a bounded sample of the study's patients
    (:func:`_pole_sample_rows`), recomputed as the study computed its rows.

    The controllers are designed again on the nominal patient
    (:func:`cadel.control.factory.design_all`, deterministic), each patient's device is
    :func:`_patient_models` under the setting's friction, linearised, and closed with the
    setting's measurement delay.  Cost: the designs (about 0.1 s for ten controllers)
    and one linearisation and eigenvalue problem per (patient, controller), about 0.25
    ms: at most ``200 + 40 x controllers`` patients, so a few seconds at most whatever
    the population's size.
    """
    from cadel.control.analysis import measurement_delay_samples, sampled_closed_loop
    from cadel.control.factory import design_all

    scenario = result.scenario
    sc = _setting_scenario(scenario, setting)
    designs = design_all(scenario, DeviceModel.from_scenario(scenario), list(result.controllers))
    dt = 1.0 / sc.simulation.controller_rate_hz
    delay = measurement_delay_samples(sc.simulation.measurement_delay_s, dt)
    base_model = DeviceModel.from_scenario(sc)
    rows = _pole_sample_rows(result, setting)
    models = _patient_models(result.population, base_model)
    lins = [models[j].linearise() for j in rows]
    base_lin = base_model.linearise()
    poles: dict[str, list[np.ndarray]] = {}
    nominal: dict[str, np.ndarray] = {}
    dts: dict[str, float] = {}
    for d in designs:
        dts[d.name] = float(d.controller.dt_s)
        poles[d.name] = [
            sampled_closed_loop(d.controller, lin, delay_samples=delay).poles for lin in lins
        ]
        nominal[d.name] = sampled_closed_loop(d.controller, base_lin, delay_samples=delay).poles
    return _PoleSample(setting, rows, dts, poles, nominal)


def _flags(m: dict[str, Any]) -> dict[str, bool]:
    return {
        "ok_stable": bool(m.get("stable") is True)
        and m.get("partial") is not True
        and bool(m.get("sampled_stable") is True),
        "ok_unsaturated": bool(float(m.get("saturated_fraction", math.nan)) == 0.0),
        "ok_tension": m.get("slack") is False,
    }


@dataclass(frozen=True)
class ChunkTask:
    """One chunk of a study: some patients of one group (one cable geometry) under one
    imperfection setting, and every controller; what a Dask worker receives.

    Everything in it is plain data (the designs, models, loads and the motion), so it
    pickles in a few kilobytes and :func:`run_chunk_task` gives the same numbers in any
    process.
    """

    index: int
    setting: str
    rows: tuple[int, ...]
    model: DeviceModel
    loads: tuple[Any, ...]
    designs: tuple[tuple[str, Any], ...]
    trajectory: Any
    reference_model: DeviceModel
    options: Any
    delay: int
    with_margins: bool


def run_chunk_task(task: ChunkTask) -> dict[str, list[dict[str, Any]]]:
    """The metrics and linear figures of every patient of ``task`` for every controller.

    One plant for the chunk (its discretisation is shared by every controller of the
    same period); per controller one batched run whose metrics are accumulated in the
    loop (:func:`cadel.sim.engine.simulate_metrics`), or taken from the record when the
    streamed metrics cannot follow the run.

    Returns
    -------
    dict of str to list of dict
        Per controller name, one dict per patient of the chunk (in ``task.rows`` order).
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):  # see cadel's docstring
        return _run_chunk_task(task)


def _run_chunk_task(task: ChunkTask) -> dict[str, list[dict[str, Any]]]:
    from cadel.sim.engine import simulate, simulate_metrics
    from cadel.sim.metrics import run_metrics

    plant = NonlinearPlant(task.model, loads=list(task.loads))
    out: dict[str, list[dict[str, Any]]] = {}
    for name, design in task.designs:
        kw = {"reference_model": task.reference_model, "options": task.options}
        ms = simulate_metrics(design.controller, plant, task.trajectory, **kw)
        if ms is None:
            res = simulate(design.controller, plant, task.trajectory, **kw)
            ms = [run_metrics(res, j) for j in range(len(task.rows))]
        out[name] = ms
    for j, ld in enumerate(task.loads):
        lin = replace(task.model, load=ld).linearise()
        for name, design in task.designs:
            out[name][j] = out[name][j] | _linear_figures(
                design, lin, task.delay, task.with_margins
            )
    return out


def run_study(
    scenario: Scenario,
    *,
    population: Population | None = None,
    names: Sequence[str] | None = None,
    settings: Sequence[str] = ("real",),
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    with_margins: bool = False,
    percentile: float = DEFAULT_PERCENTILE,
    executor: Any = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> StudyResult:
    """Simulate every (or the named) controller on every valid patient.

    Parameters
    ----------
    scenario : Scenario
        The scenario: its nominal patient designs the controllers, its ``[population]``
        gives the patients (unless ``population``).
    population : Population, optional
        Default :func:`build_population` of ``scenario``.
    names : sequence of str, optional
        Only these controllers.
    settings : sequence of str
        Imperfection settings, each of :data:`SETTINGS`.
    chunk_rows : int
        Most patients per chunk (>= 1): one batched engine call per controller, and the
        unit a Dask worker receives.
    with_margins : bool
        Also the gain and phase margins of each patient's sampled loop (about 30 ms a
        loop: a minute for 300 patients and 10 controllers; NaN without).  The spectral
        radius is always computed.
    percentile : float
        The summary's percentile on the worse side of each metric, in (0, 100): 95 gives
        the 95th percentile of an error and the 5th of a margin (``*_p95`` keys).
    executor : optional
        Runs the chunks: :class:`cadel.sim.executors.LocalExecutor` (default, in this
        process, its engine threads over the cores) or a
        :class:`~cadel.sim.executors.DaskExecutor`.  The results are the same, bit for
        bit, in patient order.
    progress : callable, optional
        ``progress(what, done, total)`` after each chunk (``what`` says chunks).

    Returns
    -------
    StudyResult

    Raises
    ------
    ConfigError
        An unknown setting or controller name, ``chunk_rows < 1``, a percentile outside
        (0, 100), or a population with no valid patient.
    """
    from cadel.control.analysis import measurement_delay_samples
    from cadel.control.factory import design_all
    from cadel.sim.engine import SimOptions, simulate
    from cadel.sim.executors import LocalExecutor
    from cadel.sim.metrics import run_metrics
    from cadel.trajectory.plan import plan_trajectory

    if isinstance(chunk_rows, bool) or not isinstance(chunk_rows, int) or chunk_rows < 1:
        raise ConfigError(f"chunk_rows must be >= 1, got {chunk_rows!r}")
    check_percentile(percentile)
    if scenario.simulation.plant_overrides:
        raise ConfigError(
            "simulation.plant_overrides must be empty for a population study, got "
            f"{list(scenario.simulation.plant_overrides)}: the study's plants are its "
            "patients (describe a mismatch in [population])"
        )
    settings = tuple(dict.fromkeys(settings))
    if not settings:
        raise ConfigError(f"study settings must name at least one of {', '.join(SETTINGS)}")
    scen = {s: _setting_scenario(scenario, s) for s in settings}
    nominal = DeviceModel.from_scenario(scenario)
    traj = plan_trajectory(scenario, nominal)  # the scenario's own motion first: its error
    pop = build_population(scenario) if population is None else population
    if not pop.patients:
        raise ConfigError(
            f"the population has no valid patient to simulate: all {pop.drawn} were refused"
            + (f" (the first: {pop.refused[0].reason})" if pop.refused else "")
        )
    t0 = time.perf_counter()
    designs = design_all(scenario, nominal, names)
    named = tuple((d.name, d) for d in designs)
    groups = pop.groups()
    tasks: list[ChunkTask] = []
    nominal_rows: list[dict[str, Any]] = []
    for setting in settings:
        sc = scen[setting]
        opts = SimOptions.from_scenario(sc)
        dt = 1.0 / sc.simulation.controller_rate_hz
        delay = measurement_delay_samples(sc.simulation.measurement_delay_s, dt)
        # the device under this setting (its friction off for "ideal")
        base_model = DeviceModel.from_scenario(sc)
        base_plant = NonlinearPlant(base_model)
        base_lin = base_model.linearise()
        for d in designs:
            res = simulate(d.controller, base_plant, traj, reference_model=nominal, options=opts)
            nrow = {"setting": setting, "controller": d.name, **run_metrics(res)}
            nrow |= _linear_figures(d, base_lin, delay, with_margins)
            nominal_rows.append(nrow | _flags(nrow))
        for g in groups:
            gmodel = _with_friction(g.model, base_model)
            # a group cut into equal chunks of at most chunk_rows (300 rows: 150 + 150,
            # not 256 + 44): as many chunks, so the same fixed cost per step, but no short
            # tail chunk, and chunks of like duration for the workers that share them
            n_parts = -(-len(g.rows) // chunk_rows)
            size = -(-len(g.rows) // n_parts)
            for lo in range(0, len(g.rows), size):
                part = slice(lo, lo + size)
                tasks.append(
                    ChunkTask(
                        index=len(tasks),
                        setting=setting,
                        rows=tuple(g.rows[part]),
                        model=gmodel,
                        loads=tuple(g.loads[part]),
                        designs=named,
                        trajectory=traj,
                        reference_model=nominal,
                        options=opts,
                        delay=delay,
                        with_margins=with_margins,
                    )
                )
    ex = LocalExecutor() if executor is None else executor

    def tick(done: int, total: int) -> None:
        if progress:
            progress("chunks", done, total)

    results = ex.map(run_chunk_task, tasks, progress=tick)
    n_sim = len(nominal_rows) + sum(len(t.rows) for t in tasks) * len(designs)
    # per (setting, controller), the patients in their order
    per: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for task, result in zip(tasks, results, strict=True):
        for name, ms in result.items():
            slot = per.setdefault((task.setting, name), [{}] * len(pop.patients))
            for row, m in zip(task.rows, ms, strict=True):
                slot[row] = m
    rows: list[dict[str, Any]] = []
    for setting in settings:
        for d in designs:
            for p, m in zip(pop.patients, per[(setting, d.name)], strict=True):
                rows.append(
                    {"setting": setting, "controller": d.name, **p.as_dict(), **m, **_flags(m)}
                )
    return StudyResult(
        scenario=scenario,
        population=pop,
        settings=settings,
        controllers=tuple(d.name for d in designs),
        rows=rows,
        nominal=nominal_rows,
        n_simulations=n_sim,
        wall_time_s=time.perf_counter() - t0,
        percentile=float(percentile),
        executor=str(getattr(ex, "description", "local")),
        chunks=len(tasks),
    )


def check_percentile(percentile: Any, field: str = "percentile") -> float:
    """``percentile`` as a float in (0, 100), or one clear :class:`ConfigError`."""
    try:
        p = float(percentile)
    except (TypeError, ValueError):
        p = math.nan
    if isinstance(percentile, bool) or not (0.0 < p < 100.0):
        raise ConfigError(
            f"{field} must be a number strictly between 0 and 100 (95 for the 95th "
            f"percentile), got {percentile:g}"
            if isinstance(percentile, (int, float))
            else f"{field} must be a number strictly between 0 and 100, got {percentile!r}"
        )
    return p


def percentile_key(percentile: float) -> str:
    """The summary's key suffix of a percentile: ``p95``, ``p99.5``."""
    return f"p{float(percentile):g}"


def _with_friction(group_model: DeviceModel, setting_model: DeviceModel) -> DeviceModel:
    """The group's device (its anchor) with the setting's friction law."""
    return replace(
        group_model,
        coulomb_friction_nm=setting_model.coulomb_friction_nm,
        friction_model=setting_model.friction_model,
        stribeck_friction_nm=setting_model.stribeck_friction_nm,
        load_friction_coefficient=setting_model.load_friction_coefficient,
        load_stribeck_coefficient=setting_model.load_stribeck_coefficient,
    )


def _finite(values: Sequence[Any]) -> np.ndarray:
    v = np.array([float(x) if isinstance(x, (int, float)) else math.nan for x in values])
    return v[np.isfinite(v)]


def summarise(result: StudyResult) -> list[dict[str, Any]]:
    """Per (setting, controller): median, percentile and worst of each
    :data:`SUMMARY_METRICS`, and the fractions of patients with ``ok_stable``,
    ``ok_unsaturated``, ``ok_tension``.

    The percentile is ``result.percentile`` (keys ``*_p95`` for 95, see
    :func:`percentile_key`).  It and "worst" are on the worse side of each metric (for
    95: the 5th percentile and the minimum for the minimum tension and the margins).  A
    metric with no finite value (e.g. a margin of a loop with no crossover) is NaN.
    """
    q = check_percentile(result.percentile)
    pk = percentile_key(q)
    out = []
    for setting in result.settings:
        for name in result.controllers:
            sel = [r for r in result.rows if r["setting"] == setting and r["controller"] == name]
            s: dict[str, Any] = {"setting": setting, "controller": name, "patients": len(sel)}
            for key in SUMMARY_METRICS:
                v = _finite([r.get(key) for r in sel])
                low = key in _SMALLER_IS_WORSE
                if v.size == 0:
                    med = pq = worst = math.nan
                else:
                    med = float(np.median(v))
                    pq = float(np.percentile(v, 100.0 - q if low else q))
                    worst = float(v.min() if low else v.max())
                s[f"{key}_median"], s[f"{key}_{pk}"], s[f"{key}_worst"] = med, pq, worst
            for flag in ("ok_stable", "ok_unsaturated", "ok_tension"):
                s[f"fraction_{flag[3:]}"] = (
                    float(np.mean([bool(r[flag]) for r in sel])) if sel else math.nan
                )
            out.append(s)
    return out


def worst_patients(
    result: StudyResult, metric: str = "peak_error_elbow_deg", count: int = 3
) -> list[dict[str, Any]]:
    """The ``count`` worst patients of each (setting, controller) on ``metric``, each with
    its values and the ``cadel simulate --set ...`` line that re-runs it alone."""
    if metric not in SUMMARY_METRICS:
        raise ConfigError(f"metric must be one of {', '.join(SUMMARY_METRICS)}, got {metric!r}")
    low = metric in _SMALLER_IS_WORSE
    by_index = {p.index: p for p in result.population.patients}
    out = []
    for setting in result.settings:
        for name in result.controllers:
            sel = [r for r in result.rows if r["setting"] == setting and r["controller"] == name]

            def key(r: dict[str, Any]) -> float:
                v = r.get(metric)
                x = float(v) if isinstance(v, (int, float)) else math.nan
                if not math.isfinite(x):
                    return -math.inf if not low else math.inf
                return x

            ranked = sorted(sel, key=key, reverse=not low)[: max(int(count), 0)]
            for rank, r in enumerate(ranked, 1):
                patient: Patient = by_index[int(r["index"])]
                cmd = result.population.simulate_command(patient, as_plant=True)
                if setting == "ideal":
                    cmd += " --ideal"
                out.append(
                    {
                        "setting": setting,
                        "controller": name,
                        "rank": rank,
                        "metric": metric,
                        "value": r.get(metric),
                        "patient": patient.as_dict(),
                        "command": cmd + f" --controllers {name}",
                    }
                )
    return out
