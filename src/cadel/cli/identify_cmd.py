"""``cadel identify``: fit the device and patient values to session logs.

The command loads and checks every log first (:func:`cadel.identify.logdata.load_logs`),
fits the free parameters (:func:`cadel.identify.fit.output_error_fit`), replays every
log through the calibrated and the datasheet model (:mod:`cadel.report.fidelity`),
and only then writes its folder, whole or not at all (:func:`cadel.io.atomic_directory`):
``calibrated.toml`` (:mod:`cadel.identify.calibrated`), ``report.html`` and
``fit.json``.

Held-out validation (BAM, Duclusaud et al., ICRA 2025): ``--holdout`` keeps data out of
the fit, and the report gives its figures apart from the fit's:

* ``--holdout PATH``: a log.  One of the LOGs is then not fitted; a path that is not
  one of them is an extra log, checked like the others (the same device and patient),
  replayed only.
* ``--holdout phase=LABEL``: the rows of that phase in every log (one amplitude of an
  experiment, e.g. ``phase=doublet+0.4V`` of ``pwm-steps``): the fit uses the other
  phases.
* ``--holdout NAME=VALUE``: the logs whose experiment (the log header's ``experiment``)
  has ``label``, ``servo_p_gain_table`` or parameter NAME equal to VALUE (one gain of a
  gain sweep, e.g. ``servo_p_gain_table=171``).

A holdout that leaves no log (or no phase) to fit is refused, and so is a held-out log
(or phase) without one segment of ``--segment-s``: it would validate nothing.

Long module: the command and its one library function (:func:`identify_logs`: the
holdout's split, the fit, the comparisons and fit.json, computed before anything is
written) read best together; the function moves to the library when a second caller
needs it.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from cadel.cli.common import console, err_console

if TYPE_CHECKING:
    from cadel.config import Scenario
    from cadel.identify.fit import FreeParameter, OutputErrorFit
    from cadel.identify.logdata import IdentLog
    from cadel.model.plant import DeviceModel
    from cadel.report.fidelity import LogComparison

#: The free parameters without ``--free`` (those of the base scenario that are > 0).
#: ``device.motor.stall_torque_nm`` is not among them: with the datasheet estimate, the
#: motor's torque per volt (stall torque / voltage) scales with the forearm's mass and
#: the rotor inertia alike, so motion logs with a known voltage do not separate them
#: (a fit of all four on a 3-minute emulator log found 2.1 times each, with the same
#: residual); give it with --free when another parameter is fixed.
DEFAULT_FREE: tuple[str, ...] = (
    "device.motor.rotor_inertia_kg_m2",
    "device.motor.no_load_speed_rpm",
    "patient.forearm_mass_kg",
)
#: The files the command writes into its folder.
OUTPUT_FILES: tuple[str, ...] = ("calibrated.toml", "report.html", "fit.json")
#: The experiment header fields a ``--holdout NAME=VALUE`` may name besides parameters.
HOLDOUT_FIELDS: tuple[str, ...] = ("name", "label", "servo_p_gain_table")


@dataclass
class Holdout:
    """What ``--holdout`` keeps out of the fit."""

    paths: list[Path] = field(default_factory=list)
    phases: list[str] = field(default_factory=list)
    selectors: list[tuple[str, str]] = field(default_factory=list)


def parse_holdout(items: Sequence[str]) -> Holdout:
    """Sort the ``--holdout`` values into paths, phases and experiment selectors.

    A value is a path when a file of that name exists or it holds no ``=``.
    """
    from cadel.errors import ConfigError

    out = Holdout()
    for raw in items:
        if Path(raw).exists() or "=" not in raw:
            out.paths.append(Path(raw))
            continue
        name, _, value = raw.partition("=")
        name, value = name.strip(), value.strip()
        if not name or not value:
            raise ConfigError(
                f"--holdout must be a log's path, phase=LABEL or NAME=VALUE, got {raw!r}"
            )
        if name == "phase":
            out.phases.append(value)
        else:
            out.selectors.append((name, value))
    return out


def _header(path: Path) -> dict[str, Any]:
    """A log's header line (the log was read and checked already)."""
    try:
        with open(path, "rb") as fh:
            h = json.loads(fh.readline(1 << 24))
    except (OSError, ValueError):
        return {}
    return h if isinstance(h, dict) else {}


def _matches(header: dict[str, Any], name: str, value: str) -> bool:
    exp = header.get("experiment")
    if not isinstance(exp, dict):
        return False
    raw = exp.get("parameters")
    params: dict[str, Any] = raw if isinstance(raw, dict) else {}
    got = exp.get(name) if name in HOLDOUT_FIELDS else params.get(name)
    if got is None:
        return False
    try:
        a, b = float(got), float(value)
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
    except (TypeError, ValueError):
        return str(got) == value


@dataclass(frozen=True)
class Identification:
    """Everything ``cadel identify`` writes, computed before anything is written."""

    fit: OutputErrorFit
    comparisons: tuple[LogComparison, ...]
    fit_logs: tuple[IdentLog, ...]
    held_logs: tuple[IdentLog, ...]
    held_phases: tuple[str, ...]
    calibrated_toml: str
    report_html: str
    payload: dict[str, Any]
    datasheet_model: DeviceModel


def identify_logs(
    log_paths: Sequence[Path],
    *,
    free_specs: Sequence[str] = (),
    holdout: Sequence[str] = (),
    segment_s: float = 2.0,
    scenario_path: Path | None = None,
    max_simulations: int = 400,
) -> Identification:
    """Load, fit, compare and render: every output of ``cadel identify``, in memory.

    Raises
    ------
    ConfigError
        Any bad input, in one sentence: an unreadable, empty or incomplete log, logs of
        different devices or patients, a bad or unidentifiable free parameter, a
        holdout that leaves nothing to fit.
    """
    from cadel.config import load_scenario
    from cadel.config.source import read_text
    from cadel.errors import ConfigError
    from cadel.identify.calibrated import calibrated_scenario_text
    from cadel.identify.fit import output_error_fit
    from cadel.identify.logdata import IDENTIFIED_SECTIONS, load_logs
    from cadel.model.plant import DeviceModel
    from cadel.report.fidelity import compare_log, fidelity_html, residual_autocorrelation

    started = time.perf_counter()
    hold = parse_holdout(holdout)
    given = [Path(p) for p in log_paths]
    keys = {p.resolve(): i for i, p in enumerate(given)}
    extra = [p for p in hold.paths if p.resolve() not in keys]
    logs = load_logs([*given, *extra])
    headers = [_header(lg.path) for lg in logs]
    held_idx = {keys[p.resolve()] for p in hold.paths if p.resolve() in keys}
    held_idx |= {len(given) + i for i in range(len(extra))}
    for name, value in hold.selectors:
        hit = {i for i, h in enumerate(headers[: len(given)]) if _matches(h, name, value)}
        if not hit:
            raise ConfigError(
                f"--holdout {name}={value} matches no log: its experiment's {name} (name, label, "
                "servo_p_gain_table or a parameter of the log header's experiment) is "
                f"{value} in none of the {len(given)} logs given"
            )
        held_idx |= hit
    fit_logs = [lg for i, lg in enumerate(logs) if i not in held_idx]
    held_logs = [lg for i, lg in enumerate(logs) if i in held_idx]
    if not fit_logs:
        raise ConfigError(
            f"--holdout keeps all {len(logs)} logs out of the fit: at least one log must be "
            "left to fit (hold out fewer, or give more logs)"
        )
    phases: list[str] | None = None
    if hold.phases:
        present = sorted({str(p) for lg in fit_logs for p in set(lg.phase.tolist())})
        unknown = [p for p in hold.phases if p not in present]
        if unknown:
            raise ConfigError(
                f"--holdout phase={unknown[0]} is not a phase of the logs to fit (they hold "
                f"{', '.join(present)})"
            )
        phases = [p for p in present if p not in hold.phases]
        if not phases:
            raise ConfigError(
                "--holdout keeps every phase of the logs out of the fit: at least one phase "
                "must be left to fit"
            )
    if scenario_path is not None:
        base: Scenario = load_scenario(scenario_path)
        base_text: str | Scenario = read_text(Path(scenario_path))
        base_source = str(scenario_path)
    else:
        base = fit_logs[0].scenario
        base_text = base
        base_source = f"the scenario logged in {fit_logs[0].name} ({base.source})"
    free = _free_parameters(free_specs, base)
    for p in free:
        if p.key.split(".", 1)[0] not in IDENTIFIED_SECTIONS:
            raise ConfigError(
                f"free parameter {p.key} is not a device or patient value: cadel identify "
                "fits only the device and patient tables"
            )
    # the servo's P divisor, measured from the position-stream logs to fit (P only), is
    # the one their replay through the servo's loop uses, and the calibrated scenario's
    servo = _servo_loops([*fit_logs, *held_logs])
    base, measured, divisor_note, divisor_found = _with_measured_divisor(
        base, servo, {lg.name for lg in fit_logs}, fit_logs
    )
    fit = output_error_fit(
        fit_logs,
        free,
        base=base,
        segment_s=segment_s,
        phases=phases,
        max_simulations=max_simulations,
    )
    models = {"calibrated": fit.model, "datasheet": DeviceModel.from_scenario(base)}
    comparisons = [
        compare_log(
            lg,
            models,
            role="fit",
            segment_s=segment_s,
            phases=phases,
        )
        for lg in fit_logs
    ]
    for lg in held_logs:
        comparisons.append(
            compare_log(
                lg,
                models,
                role="held-out",
                segment_s=segment_s,
                phases=None,  # every row of a held-out log is unseen
            )
        )
    if hold.phases:
        found = []
        for lg in fit_logs:
            try:
                c = compare_log(
                    lg,
                    models,
                    role="held-out",
                    segment_s=segment_s,
                    phases=hold.phases,
                )
            except ConfigError:
                continue  # this log holds no segment of the held-out phases
            found.append(
                type(c)(
                    f"{c.name} [{', '.join(hold.phases)}]",
                    c.role,
                    c.mode,
                    c.segments,
                    c.predicted,
                    c.measured,
                    c.errors,
                    c.pwm_note,
                )
            )
        if not found:
            raise ConfigError(
                f"the held-out phase(s) {', '.join(hold.phases)} hold no stretch of "
                f"{segment_s:g} s in any log: a shorter --segment-s"
            )
        comparisons += found
    fit_names = [lg.name for lg in fit_logs]
    held_names = [lg.name for lg in held_logs] + [f"phase {p}" for p in hold.phases]
    header_lines = [
        f"Base: {base_source}.",
        f"Fitted on: {', '.join(fit_names)}"
        + (f" (phases {', '.join(phases)})" if phases else "")
        + f"; held out: {', '.join(held_names) or 'none'}.",
        f"Output-error fit: {fit.n_simulations} simulations in {fit.wall_time_s:.1f} s, RMS "
        f"motor-angle residual {fit.rms_initial_rad:.3g} -> {fit.rms_final_rad:.3g} rad; "
        "the standard errors assume independent residuals (lag-1 autocorrelation "
        f"{fit.residual_autocorrelation:.2f}), so they are optimistic.",
    ]
    if divisor_note:
        header_lines.append(divisor_note)
    toml_text = calibrated_scenario_text(
        base_text, fit, fit_names, header=header_lines, measured=measured
    )
    report = fidelity_html(
        fit,
        comparisons,
        base_source=base_source,
        notes=[r["sentence"] for r in servo] + ([divisor_note] if divisor_note else []),
    )
    ac = residual_autocorrelation([c for c in comparisons if c.role == "fit"])
    payload = _payload(
        fit=fit,
        free=free,
        comparisons=comparisons,
        fit_logs=fit_logs,
        held_logs=held_logs,
        held_phases=hold.phases,
        fit_phases=phases,
        base_source=base_source,
        segment_s=segment_s,
        max_simulations=max_simulations,
        autocorrelation=[float(v) for v in ac],
        total_wall_time_s=time.perf_counter() - started,
    )
    payload["servo_loop"] = [{k: v for k, v in r.items() if k != "sentence"} for r in servo]
    payload["servo_divisor"] = {
        "position_p_gain_divisor": int(base.device.servo.position_p_gain_divisor),
        "measured_in_fit_logs": divisor_found,
        "note": divisor_note,
    }
    return Identification(
        fit,
        tuple(comparisons),
        tuple(fit_logs),
        tuple(held_logs),
        tuple(hold.phases),
        toml_text,
        report,
        payload,
        models["datasheet"],
    )


def _servo_loops(logs: Sequence[IdentLog]) -> list[dict[str, Any]]:
    """The servos' P-gain divisor measured in every position-stream log run P only
    (:func:`cadel.identify.servo_loop.servo_gain_fits`), one entry per log and motor with
    a sentence for the summary and the report.  A log too still to measure is named."""
    from cadel.errors import ConfigError
    from cadel.identify.servo_loop import servo_gain_fits

    out: list[dict[str, Any]] = []
    for lg in logs:
        try:
            fits = servo_gain_fits(lg)
        except ConfigError as err:
            out.append(
                {
                    "log": lg.name,
                    "motor": None,
                    "error": str(err),
                    "sentence": f"servo P-gain divisor not measured in {lg.name}: {err}",
                }
            )
            continue
        for m, f in enumerate(fits or ()):
            exact = f.divisor_exact
            differs = exact is not None and exact != f.emanual_divisor
            sentence = (
                f"servo {m + 1} P-gain divisor in {lg.name}: {f.divisor:.5g} ± "
                f"{f.divisor_stderr:.2g}"
                + (f", the power of two {exact}" if exact is not None else ", no power of two")
                + f" (e-manual {f.emanual_divisor})"
                + (
                    f": the servo's position loop is {f.emanual_divisor / exact:g}x the "
                    "strength the e-manual's conversion gives; [device.servo] "
                    f"position_p_gain_divisor = {exact} makes cadel convert its gains with "
                    "it (a log fitted writes it there), [emulator] position_p_gain_divisor "
                    "makes the emulator carry it"
                    if differs and exact
                    else ""
                )
            )
            out.append(
                {
                    "log": lg.name,
                    "motor": m + 1,
                    "divisor": f.divisor,
                    "divisor_stderr": f.divisor_stderr,
                    "divisor_exact": exact,
                    "emanual_divisor": f.emanual_divisor,
                    "position_lag_ticks": f.position_lag_ticks,
                    "goal_lag_periods": f.goal_lag_periods,
                    "rows_used": f.n_used,
                    "warnings": list(f.warnings),
                    "sentence": sentence,
                }
            )
    return out


DIVISOR_KEY = "device.servo.position_p_gain_divisor"


def _with_measured_divisor(
    base: Scenario,
    servo: Sequence[dict[str, Any]],
    fit_names: set[str],
    fit_logs: Sequence[IdentLog],
) -> tuple[Scenario, dict[str, str], str, int | None]:
    """``base`` with the P-gain divisor the fit logs measured (:func:`_servo_loops`), the
    calibrated scenario's comment for it (when it changed), a sentence for the report
    ('' if none) and the divisor measured (None if none).

    Raises
    ------
    ConfigError
        The fit logs' servos measure different divisors (one device has one firmware).
    """
    from cadel.errors import ConfigError

    found = {
        int(r["divisor_exact"]): r["log"]
        for r in servo
        if r["log"] in fit_names and r.get("divisor_exact")
    }
    assumed = int(base.device.servo.position_p_gain_divisor)
    looped = [lg.name for lg in fit_logs if lg.mode == "position-stream"]
    if len(found) > 1:
        a, b = sorted(found)[:2]
        raise ConfigError(
            f"the servos' P-gain divisor is {a} in {found[a]} and {b} in {found[b]}: the "
            "logs to fit come from different firmware (fit each device on its own logs)"
        )
    if not found:
        note = (
            f"The position-stream logs ({', '.join(looped)}) are replayed through the "
            f"servo's loop with {DIVISOR_KEY} = {assumed}, as the scenario assumes: no log "
            "to fit measured it (the bam-* experiments do)."
            if looped
            else ""
        )
        return base, {}, note, None
    (div,) = found
    names = sorted({r["log"] for r in servo if r["log"] in fit_names and r.get("divisor_exact")})
    why = (
        f"measured: the servos' position loop divides KPP(TBL) by {div} (the power of two "
        f"nearest the P gain measured from Goal Position, Present Position and Present PWM "
        f"in {', '.join(names)}); was {assumed}"
    )
    note = (
        f"Servo P-gain divisor {div} measured in {', '.join(names)} (the scenario assumed "
        f"{assumed}); the fit replays the position-stream logs with it and the calibrated "
        "scenario carries it."
    )
    if div == assumed:
        return base, {}, note, div
    return base.with_overrides([f"{DIVISOR_KEY}={div}"]), {DIVISOR_KEY: why}, note, div


def _free_parameters(specs: Sequence[str], base: Scenario) -> list[FreeParameter]:
    from cadel.identify.fit import parse_free

    if specs:
        return [parse_free(s, base) for s in specs]
    flat = dict(base.flat_items())
    return [
        parse_free(k, base)
        for k in DEFAULT_FREE
        if isinstance(flat.get(k), (int, float)) and float(flat[k]) > 0
    ]


def _payload(
    *,
    fit: OutputErrorFit,
    free: Sequence[FreeParameter],
    comparisons: Sequence[LogComparison],
    fit_logs: Sequence[IdentLog],
    held_logs: Sequence[IdentLog],
    held_phases: Sequence[str],
    fit_phases: Sequence[str] | None,
    base_source: str,
    segment_s: float,
    max_simulations: int,
    autocorrelation: list[float],
    total_wall_time_s: float,
) -> dict[str, Any]:
    import datetime as _dt

    from cadel._version import __version__
    from cadel.config.scenario import unit_of
    from cadel.report.fidelity import pooled_errors

    def pooled(role: str) -> dict[str, Any]:
        got = pooled_errors([c for c in comparisons if c.role == role and c.segments])
        return {m: {s: e.as_dict() for s, e in errs.items()} for m, errs in got.items()}

    return {
        "format": "cadel-identify",
        "cadel_version": __version__,
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(),
        "base_scenario": base_source,
        "logs": {
            "fit": [str(lg.path) for lg in fit_logs],
            "held_out": [str(lg.path) for lg in held_logs],
            "held_out_phases": list(held_phases),
            "fit_phases": None if fit_phases is None else list(fit_phases),
        },
        "settings": {"segment_s": segment_s, "max_simulations": max_simulations},
        "free": [
            {
                "key": p.key,
                "initial": p.initial,
                "lower": p.lower,
                "upper": p.upper,
                "log_scale": p.log_scale,
            }
            for p in free
        ],
        "parameters": [
            {
                "key": p.key,
                "unit": unit_of(p.key),
                "value": p.value,
                "stderr": p.stderr,
                "interval_95": list(p.interval()),
                "relative_stderr": p.relative_stderr,
                "initial": p.initial,
                "lower": p.lower,
                "upper": p.upper,
                "at_bound": p.at_bound,
            }
            for p in fit.parameters
        ],
        "n_simulations": fit.n_simulations,
        "wall_time_s": fit.wall_time_s,
        "total_wall_time_s": total_wall_time_s,
        "n_segments": fit.n_segments,
        "n_residuals": fit.n_residuals,
        "rms_initial_rad": fit.rms_initial_rad,
        "rms_final_rad": fit.rms_final_rad,
        "residual_autocorrelation": fit.residual_autocorrelation,
        "residual_autocorrelation_lags": autocorrelation,
        "condition_number": fit.condition_number,
        "correlation": getattr(fit, "correlation", None),
        "optimiser_message": fit.message,
        "warnings": list(fit.warnings),
        "metrics": {
            "units": {"motor_angle": "rad", "motor_speed": "rad/s", "pwm": "duty"},
            "per_log": [c.as_dict() for c in comparisons],
            "fit": pooled("fit"),
            "held_out": pooled("held-out"),
        },
    }


def _check_out(out: Path) -> None:
    """Refuse a folder that holds anything but an earlier identification's files: the
    folder is replaced whole."""
    from cadel.errors import ConfigError

    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {str(out)!r} is a file, not a folder")
    if out.is_dir():
        other = sorted(p.name for p in out.iterdir() if p.name not in OUTPUT_FILES)
        if other:
            raise ConfigError(
                f"--out {str(out)!r} holds other files than cadel identify's ({other[0]} ...) "
                "and would be replaced whole: choose a new or an earlier identify folder"
            )


@click.command("identify")
@click.argument("logs", nargs=-1, metavar="LOG...", type=click.Path(path_type=Path))
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("cadel-out/identify"),
    show_default=True,
    help="Folder of calibrated.toml, report.html and fit.json (replaced whole).",
)
@click.option(
    "--free",
    "free_specs",
    multiple=True,
    metavar="KEY[=LO..HI]",
    help="A device or patient value to fit, with optional bounds (repeatable); default: "
    + ", ".join(DEFAULT_FREE)
    + ".",
)
@click.option(
    "--holdout",
    multiple=True,
    metavar="LOG|phase=LABEL|NAME=VALUE",
    help="Keep data out of the fit for validation (repeatable): a log (one of LOG... or "
    "an extra one), the rows of one phase (e.g. phase=doublet+0.4V), or the logs of one "
    "experiment run (e.g. servo_p_gain_table=171).",
)
@click.option(
    "--segment-s",
    type=float,
    default=2.0,
    show_default=True,
    help="Length of the replayed segments [s].",
)
@click.option(
    "--scenario",
    "scenario_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Base scenario (its other values kept, its comments too) instead of the first "
    "fitted log's.",
)
@click.option(
    "--max-simulations",
    type=int,
    default=400,
    show_default=True,
    help="Most replays the optimiser may run.",
)
def identify(
    logs: tuple[Path, ...],
    out_dir: Path,
    free_specs: tuple[str, ...],
    holdout: tuple[str, ...],
    segment_s: float,
    scenario_path: Path | None,
    max_simulations: int,
) -> None:
    """Fit the device and patient values to session LOGs; write the calibrated scenario.

    Replays the logged applied voltage through the model (segments of --segment-s,
    each from its measured start) and fits the --free values so that the replayed motor
    angle matches the logged one.  Writes into --out, whole or not at all:
    calibrated.toml (the base scenario with only the fitted values changed, each
    commented with its estimate ± standard error, 95 % interval and logs),
    report.html (every fit and held-out log beside the calibrated and the datasheet
    model: MAE and NRMSE of motor angle, speed and, in position-stream mode, PWM; the
    parameter table; the residual autocorrelation) and fit.json (all of it as data).

    \b
    Example:
      cadel run --fast --emulate-set patient.forearm_mass_kg=2.0 --cycles 3
      cadel identify cadel-out/sessions/*.jsonl --out cadel-out/identify
      cadel identify a.jsonl b.jsonl --holdout b.jsonl --free patient.forearm_mass_kg=1..3
    """
    from cadel.io import atomic_directory, atomic_write_text

    _check_out(out_dir)
    ident = identify_logs(
        logs,
        free_specs=free_specs,
        holdout=holdout,
        segment_s=segment_s,
        scenario_path=scenario_path,
        max_simulations=max_simulations,
    )
    from cadel.hardware.log import dumps

    files = {
        "calibrated.toml": ident.calibrated_toml,
        "report.html": ident.report_html,
        "fit.json": dumps(ident.payload, indent=2) + "\n",
    }

    def fill(tmp: Path) -> None:
        for name, text in files.items():
            atomic_write_text(tmp / name, text)

    atomic_directory(out_dir, fill)
    for w in ident.fit.warnings:
        err_console.print(f"warning: {w}", markup=False, highlight=False, soft_wrap=True)
    for line in summary_lines(ident, out_dir):
        console.print(line, markup=False, highlight=False, soft_wrap=True)


def motor_constants_line(calibrated: DeviceModel, datasheet: DeviceModel) -> str:
    """``k_m``, ``T_m`` (errata 2; the motor's own inertia) and the forearm's gravity
    moment ``m g l_c`` of the calibrated model, and the datasheet model's."""

    def consts(m: DeviceModel) -> tuple[float, float, float]:
        ld = m.load
        return (
            m.motor.gain_rad_per_v_s(m.driver),
            m.motor.time_constant_s(),
            ld.mass_kg * ld.gravity_m_s2 * ld.com_distance_m,
        )

    (km, tm, g), (km0, tm0, g0) = consts(calibrated), consts(datasheet)
    return (
        f"k_m = {km:.5g} rad/(V*s), T_m = {tm * 1e3:.4g} ms, m g l_c = {g:.5g} N*m "
        f"(datasheet model {km0:.5g}, {tm0 * 1e3:.4g} ms, {g0:.5g})"
    )


def summary_lines(ident: Identification, out_dir: Path) -> list[str]:
    """The command's summary: each parameter with its ±, the fit's cost, held-out NRMSE."""
    from cadel.config.scenario import unit_of
    from cadel.identify.calibrated import significant_digits

    fit = ident.fit
    held = [c.name for c in ident.comparisons if c.role == "held-out"]
    lines = [
        f"identified from {len(ident.fit_logs)} log(s): "
        + ", ".join(lg.name for lg in ident.fit_logs)
        + (f"; held out: {', '.join(held)}" if held else "; nothing held out (--holdout)")
    ]
    for p in fit.parameters:
        lo, hi = p.interval()
        d = significant_digits(p.value, lo, hi)
        lines.append(
            f"  {p.key} = {p.value:.{d}g} ± {p.stderr:.2g} {unit_of(p.key)} "
            f"(95 % {lo:.{d}g}..{hi:.{d}g}; was {p.initial:.5g})"
            + (" at its bound" if p.at_bound else "")
        )
    lines.append(motor_constants_line(fit.model, ident.datasheet_model))
    lines.append(
        f"{fit.n_simulations} simulations in {fit.wall_time_s:.1f} s; RMS motor-angle "
        f"residual {fit.rms_initial_rad:.3g} -> {fit.rms_final_rad:.3g} rad"
    )
    for role in ("fit", "held_out"):
        m = ident.payload["metrics"][role]
        if not m:
            continue
        parts = []
        for sig in ("motor_angle", "motor_speed", "pwm"):
            cal, dat = m.get("calibrated", {}).get(sig), m.get("datasheet", {}).get(sig)
            if cal and dat:
                parts.append(
                    f"{sig.replace('_', ' ')} {cal['nrmse']:.3g} (datasheet {dat['nrmse']:.3g})"
                )
        lines.append(f"{role.replace('_', '-')} NRMSE of the calibrated model: " + ", ".join(parts))
    for r in ident.payload.get("servo_loop", []):
        lines.append(
            f"servo {r['motor']} P-gain divisor ({r['log']}): {r['divisor']:.5g} ± "
            f"{r['divisor_stderr']:.2g} -> {r['divisor_exact']} (e-manual {r['emanual_divisor']})"
            if r.get("motor")
            else f"servo P-gain divisor not measured in {r['log']}: {r['error']}"
        )
    note = ident.payload.get("servo_divisor", {}).get("note")
    if note:
        lines.append(note)
    lines.append(f"wrote {out_dir}/calibrated.toml, report.html and fit.json")
    return lines
