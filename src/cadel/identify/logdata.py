"""Session logs as identification data: the signals in SI arrays, checked once.

:func:`load_logs` reads the logs an identification is given (``cadel identify LOG...``)
and returns one :class:`IdentLog` each: the measured motor angles, speeds, Present PWM,
supply voltage and commands as ``(N, n_motors)`` arrays on the servos' own time axis,
the scenario the session ran (its header's, read by today's schema), and which rows are
usable.  Everything an identification cannot work with is refused here, before any fit,
in one sentence that names the log and what is missing: no log, a log without rows, a
log without the signals needed, logs of different devices (the device and patient
values are what the fit estimates, so the logs must share them), a log too short.

The time axis is the servos' Realtime Tick (1 ms, wrapping at 32768), unwrapped: the
time the servo itself saw between two reads, which a loaded host's clock does not give;
the host's clock is used when a log holds no tick.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cadel.config import Scenario
from cadel.errors import ConfigError
from cadel.hardware.log import EXPERIMENT_COLUMNS, SessionLog, command_unit, read_log
from cadel.hardware.log_scenario import log_scenario, scenario_differences

__all__ = [
    "IdentLog",
    "load_logs",
    "position_gains_table",
    "MIN_ROWS",
    "IDENTIFIED_SECTIONS",
    "TICK_WRAP_MS",
]

FloatArray = NDArray[np.float64]

#: Fewest usable rows a log must hold (half a second at 100 Hz).
MIN_ROWS = 50
#: The scenario sections an identification estimates: logs fitted together must agree
#: on them (their trajectories, sessions and experiments may differ).
IDENTIFIED_SECTIONS: tuple[str, ...] = ("device", "patient")
#: The Realtime Tick wraps at this many milliseconds (XL430 e-manual, Realtime Tick(120)).
TICK_WRAP_MS = 32768
#: Per-motor signals every identification needs (the log's column bases).
NEEDED = ("theta_rad", "omega_rad_s", "pwm_duty", "voltage_v")


#: The Position PID items of a log header's ``gains_table`` and their table range.
POSITION_GAIN_ITEMS = ("position_p_gain", "position_i_gain", "position_d_gain")
GAIN_TABLE_MAX = 16383


@dataclass(frozen=True)
class IdentLog:
    """One session log as identification data.

    Attributes
    ----------
    path : Path
    scenario : Scenario
        The scenario the session ran (its header's).
    mode : str
        Session mode (``"pwm"``, ``"position-stream"`` or ``"profile"``).
    n_motors : int
    dt_s : float
        Control period [s].
    t_s : ndarray, shape (N,)
        Time of each row from the first [s] (the servos' tick, see ``time_source``).
    time_source : str
        ``"servo tick"`` or ``"host clock"``.
    theta_rad, omega_rad_s : ndarray, shape (N, n_motors)
        Present Position and Present Velocity [rad, rad/s of the output shafts, the
        host's winding-positive frame].
    pwm_duty : ndarray, shape (N, n_motors)
        Present PWM as a signed fraction of full scale.
    voltage_v : ndarray, shape (N, n_motors)
        Present Input Voltage [V].
    command : ndarray, shape (N, n_motors)
        The command written each period, in ``command_unit`` (V in pwm mode, rad in the
        position modes).
    command_unit : str
        ``"v"`` or ``"rad"``.
    alpha_rad : ndarray, shape (N,)
        Elbow angle estimated by the host from the motor angles [rad].
    phase : ndarray of str, shape (N,)
        The row's phase (``settle``, ``cycle``, an experiment's labels ...).
    usable : ndarray of bool, shape (N,)
        Rows whose read succeeded and whose signals are all finite.
    extra : dict of str to ndarray
        The experiment columns the log holds (``excitation_v``, ``servo_p_gain_table``
        ...), shape (N,) each.
    experiment : str or None
        The experiment's name from the header, None for a therapy session.
    header : dict
        The log's header as read (its fields of the wrong type dropped).
    """

    path: Path
    scenario: Scenario
    mode: str
    n_motors: int
    dt_s: float
    t_s: FloatArray
    time_source: str
    theta_rad: FloatArray
    omega_rad_s: FloatArray
    pwm_duty: FloatArray
    voltage_v: FloatArray
    command: FloatArray
    command_unit: str
    alpha_rad: FloatArray
    phase: NDArray[Any]
    usable: NDArray[np.bool_]
    extra: dict[str, FloatArray] = field(default_factory=dict)
    experiment: str | None = None
    header: dict[str, Any] = field(default_factory=dict)

    @property
    def n_rows(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def name(self) -> str:
        return self.path.name


def position_gains_table(log: IdentLog) -> dict[str, int] | None:
    """The Position PID gains the session wrote, from the log header's ``gains_table``.

    Returns
    -------
    dict of str to int or None
        ``position_p_gain``, ``position_i_gain``, ``position_d_gain`` table values (an
        absent I or D is 0); None when the header holds no P gain (absent or null).

    Raises
    ------
    ConfigError
        A ``gains_table`` that is not a table, or an item that is not a whole number
        0..16383 (named, with its value).
    """
    table = log.header.get("gains_table")
    if table is None:
        return None
    if not isinstance(table, dict):
        raise ConfigError(
            f"session log {log.name!r}: gains_table must be a table of servo gains, got "
            f"{type(table).__name__} {table!r}"
        )
    if table.get("position_p_gain") is None:
        return None
    out: dict[str, int] = {}
    for k in POSITION_GAIN_ITEMS:
        v = table.get(k, 0)
        v = 0 if v is None else v
        ok = isinstance(v, (int, float)) and not isinstance(v, bool)
        if not (ok and float(v).is_integer() and 0 <= v <= GAIN_TABLE_MAX):
            raise ConfigError(
                f"session log {log.name!r}: gains_table.{k} must be a table value, a whole "
                f"number 0..{GAIN_TABLE_MAX}, got {type(v).__name__} {v!r}"
            )
        out[k] = int(v)
    return out


def load_logs(paths: Sequence[str | Path]) -> list[IdentLog]:
    """Read and check the logs of one identification.

    Parameters
    ----------
    paths : sequence of str or Path
        The session logs (``cadel run`` or ``cadel run --experiment``).

    Returns
    -------
    list of IdentLog
        In the order given.

    Raises
    ------
    ConfigError
        No log; a log that cannot be read (one sentence from
        :func:`cadel.hardware.log.read_log`), without rows, without the signals needed,
        with fewer than MIN_ROWS usable rows, or whose scenario cannot be read; logs that
        differ in the device or patient values, or in their number of motors.
    """
    if not paths:
        raise ConfigError("an identification needs at least one session log, got none")
    seen: dict[Path, int] = {}
    out: list[IdentLog] = []
    for i, p in enumerate(paths):
        path = Path(p)
        key = path.resolve()
        if key in seen:
            raise ConfigError(
                f"session log {str(path)!r} is given twice (arguments {seen[key] + 1} and "
                f"{i + 1}): each log counts once in a fit"
            )
        seen[key] = i
        out.append(_ident_log(read_log(path)))
    _check_same_device(out)
    return out


def _ident_log(log: SessionLog) -> IdentLog:
    where = f"session log {str(log.path)!r}"
    if log.n_rows == 0:
        raise ConfigError(f"{where} holds no control periods: there is nothing to identify from")
    sc = log_scenario(log)
    n = log.n_motors
    if n == 0:
        raise ConfigError(f"{where} holds no motor columns (theta_rad_1 ...)")
    mode = str(log.header.get("mode", sc.session.mode.value))
    unit = command_unit(mode)
    cols = log.columns
    missing = [
        f"{base}_{k}"
        for base in (*NEEDED, f"command_{unit}")
        for k in range(1, n + 1)
        if not np.any(np.isfinite(np.asarray(cols[f"{base}_{k}"], dtype=float)))
    ]
    if missing:
        shown = ", ".join(missing[:4]) + (
            f" and {len(missing) - 4} more" if len(missing) > 4 else ""
        )
        raise ConfigError(
            f"{where} lacks signals an identification needs: {shown} "
            "(no value in any row; a log of an older cadel, or of a session that never read "
            "its servos)"
        )

    def per_motor(base: str) -> FloatArray:
        return np.column_stack(
            [np.asarray(cols[f"{base}_{k}"], dtype=float) for k in range(1, n + 1)]
        )

    theta, omega = per_motor("theta_rad"), per_motor("omega_rad_s")
    pwm, volt, cmd = per_motor("pwm_duty"), per_motor("voltage_v"), per_motor(f"command_{unit}")
    ok = np.asarray(cols["ok"], dtype=float)
    usable = (
        (np.nan_to_num(ok, nan=0.0) != 0)
        & np.all(np.isfinite(theta), axis=1)
        & np.all(np.isfinite(omega), axis=1)
        & np.all(np.isfinite(pwm), axis=1)
        & np.all(np.isfinite(volt), axis=1)
    )
    if int(np.count_nonzero(usable)) < MIN_ROWS:
        raise ConfigError(
            f"{where} holds {int(np.count_nonzero(usable))} usable rows (a successful read with "
            f"every signal finite), at least {MIN_ROWS} needed"
        )
    dt = float(log.header.get("dt_s", 1.0 / sc.session.rate_hz))
    t, source = _time_axis(log, dt)
    extra = {
        c: np.asarray(cols[c], dtype=float)
        for c in EXPERIMENT_COLUMNS
        if c in log.columns and np.any(np.isfinite(np.asarray(cols[c], dtype=float)))
    }
    exp = log.header.get("experiment")
    name = exp.get("name") if isinstance(exp, dict) else exp if isinstance(exp, str) else None
    return IdentLog(
        path=log.path,
        scenario=sc,
        mode=mode,
        n_motors=n,
        dt_s=dt,
        t_s=t,
        time_source=source,
        theta_rad=theta,
        omega_rad_s=omega,
        pwm_duty=pwm,
        voltage_v=volt,
        command=cmd,
        command_unit=unit,
        alpha_rad=np.asarray(cols["alpha_rad"], dtype=float),
        phase=np.asarray(cols["phase"], dtype=object),
        usable=usable,
        extra=extra,
        experiment=None if name is None else str(name),
        header=dict(log.header),
    )


def _time_axis(log: SessionLog, dt_s: float) -> tuple[FloatArray, str]:
    """Row times from the first row [s]: the unwrapped Realtime Tick of motor 1, else the
    host clock, else the period count."""
    tick = np.asarray(log.columns["tick_ms_1"], dtype=float)
    if tick.size and np.all(np.isfinite(tick)):
        step = np.mod(np.diff(tick), TICK_WRAP_MS)
        return np.concatenate([[0.0], np.cumsum(step)]) / 1000.0, "servo tick"
    host = np.asarray(log.columns["host_time_s"], dtype=float)
    if host.size and np.all(np.isfinite(host)):
        return host - host[0], "host clock"
    period = np.asarray(log.columns["period"], dtype=float)
    return (period - period[0]) * dt_s, "host clock"


def _check_same_device(logs: Iterable[IdentLog]) -> None:
    """Logs fitted together must share the device and patient values (and motor count)."""
    items = list(logs)
    first = items[0]
    ref = {k: first.scenario.as_dict()[k] for k in IDENTIFIED_SECTIONS}
    for other in items[1:]:
        if other.n_motors != first.n_motors:
            raise ConfigError(
                f"session logs {first.name!r} and {other.name!r} hold {first.n_motors} and "
                f"{other.n_motors} motors: logs fitted together must be of one device"
            )
        cand = {k: other.scenario.as_dict()[k] for k in IDENTIFIED_SECTIONS}
        diffs = scenario_differences(cand, ref, ignore=())
        if diffs:
            shown = "; ".join(diffs[:3]) + (
                f"; and {len(diffs) - 3} more" if len(diffs) > 3 else ""
            )
            shown = shown.replace(" in the log, ", f" in {other.name}, ").replace(
                " given", f" in {first.name}"
            )
            raise ConfigError(
                f"session logs {first.name!r} and {other.name!r} were recorded with different "
                f"device or patient values ({shown}): logs fitted together must be of one "
                "device and patient (fit each set on its own)"
            )
