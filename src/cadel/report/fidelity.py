"""The fidelity report of an identification: each log beside the calibrated and the
datasheet model.

Every log (those the fit used and those held out of it, BAM's validation: Duclusaud et
al., ICRA 2025) is cut into the fit's segments and replayed through both models
(:func:`cadel.identify.replay.replay`: the logged applied voltage, multiple shooting),
and the predicted motor angle and speed are compared with the measured ones:

* MAE, the mean absolute error [rad, rad/s];
* NRMSE, the RMS error over the measured range of the signal in the log's segments
  (``max - min``), dimensionless.

Present PWM is the replay's *input* in ``pwm`` mode (the host wrote it), so it cannot
be predicted there.  A ``position-stream`` log is replayed through the servo's own
position loop (:func:`cadel.identify.replay.replay_outputs`: the logged goal positions
drive the firmware's law of :mod:`cadel.model.servo`, the one the emulated servos run,
closed around each model with its ``device.servo`` divisors), which predicts its
Present PWM too.  ``profile`` mode's PWM is not predicted (the servo's profile generator
is not modelled here).

:func:`fidelity_html` writes the self-contained report (figures embedded as PNG).

Long module: the comparisons of the logs and the page that shows them (its figures and
tables) are one feature.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cadel._version import __version__
from cadel.config.scenario import unit_of
from cadel.identify.calibrated import significant_digits
from cadel.identify.fit import OutputErrorFit
from cadel.identify.logdata import IdentLog
from cadel.identify.replay import Segments, make_segments, replay_outputs
from cadel.model.plant import DeviceModel
from cadel.report.html import _CSS, fmt

__all__ = [
    "SIGNALS",
    "MODELS",
    "SignalError",
    "LogComparison",
    "compare_log",
    "pooled_errors",
    "residual_autocorrelation",
    "fidelity_html",
    "MAX_LAG",
]

FloatArray = NDArray[np.float64]

#: The signals compared, with their unit.
SIGNALS: dict[str, str] = {"motor_angle": "rad", "motor_speed": "rad/s", "pwm": "duty"}
#: The two models every log is replayed through.
MODELS: tuple[str, ...] = ("calibrated", "datasheet")
#: Largest lag of the residual autocorrelation shown [control periods].
MAX_LAG = 50
#: Segments drawn per log in its figure.
FIGURE_SEGMENTS = 3
#: The report's own table cells: the calibrated model closer (green) or farther (red).
_MORE_CSS = "td.closer{background:#e3f4e1} td.farther{background:#fde8e8}"
#: Why a log has no predicted PWM, by mode.
PWM_NOTES: dict[str, str] = {
    "pwm": "PWM is the input in pwm mode (the host wrote it): it is replayed, not predicted",
    "profile": "PWM is not predicted in profile mode (the servo's profile generator is not "
    "modelled)",
}


@dataclass(frozen=True)
class SignalError:
    """How far a model's prediction of one signal is from the measurement.

    Attributes
    ----------
    mae : float
        Mean absolute error, in the signal's unit (:data:`SIGNALS`).
    nrmse : float
        RMS error over the measured range (max - min), dimensionless.
    n : int
        Samples compared (the finite predictions).
    lost : int
        Samples whose prediction was lost (the replay left the cable geometry).
    """

    mae: float
    nrmse: float
    n: int
    lost: int

    @staticmethod
    def of(predicted: FloatArray, measured: FloatArray) -> SignalError:
        p, m = np.asarray(predicted, dtype=float).ravel(), np.asarray(measured, dtype=float).ravel()
        ok = np.isfinite(p) & np.isfinite(m)
        if not ok.any():
            return SignalError(math.nan, math.nan, 0, int(p.size))
        e = p[ok] - m[ok]
        span = float(np.ptp(m[ok]))
        rms = float(np.sqrt(np.mean(e**2)))
        return SignalError(
            float(np.mean(np.abs(e))),
            rms / span if span > 0 else math.inf,
            int(ok.sum()),
            int(np.count_nonzero(~np.isfinite(p) & np.isfinite(m))),
        )

    def as_dict(self) -> dict[str, Any]:
        return {"mae": self.mae, "nrmse": self.nrmse, "n": self.n, "lost": self.lost}


@dataclass(frozen=True)
class LogComparison:
    """One log replayed through each model (:func:`compare_log`).

    Attributes
    ----------
    name, role, mode : str
        The log's file name, ``"fit"`` or ``"held-out"``, its session mode.
    segments : Segments or None
        Its segments (None: none of ``segment_s`` in it; then nothing is compared).
    predicted : dict of str to dict of str to ndarray
        Model -> signal -> prediction, shape (L, S); ``pwm`` only where predicted.
    measured : dict of str to ndarray
        Signal -> measurement, shape (L, S) (``pwm``: Present PWM, mean of the motors).
    errors : dict of str to dict of str to SignalError
        Model -> signal -> error.
    pwm_note : str
        Why PWM is not compared ("" where it is).
    """

    name: str
    role: str
    mode: str
    segments: Segments | None
    predicted: dict[str, dict[str, FloatArray]]
    measured: dict[str, FloatArray]
    errors: dict[str, dict[str, SignalError]]
    pwm_note: str

    def as_dict(self) -> dict[str, Any]:
        return {
            "log": self.name,
            "role": self.role,
            "mode": self.mode,
            "n_segments": 0 if self.segments is None else self.segments.n_segments,
            "pwm_note": self.pwm_note,
            "errors": {
                model: {sig: e.as_dict() for sig, e in errs.items()}
                for model, errs in self.errors.items()
            },
        }


def compare_log(
    log: IdentLog,
    models: Mapping[str, DeviceModel],
    *,
    role: str,
    segment_s: float,
    phases: Sequence[str] | None = None,
) -> LogComparison:
    """Replay one log's segments through each model and compare with the measurement.

    Parameters
    ----------
    log : IdentLog
    models : mapping of str to DeviceModel
        Label -> model (:data:`MODELS`).
    role : str
        ``"fit"`` or ``"held-out"``.
    segment_s : float
        Segment length [s] (the fit's).
    phases : sequence of str, optional
        Only rows of these phases (the fit's).

    Raises
    ------
    ConfigError
        A held-out log without one segment of ``segment_s`` (a fit log gives an empty
        comparison instead: the fit used the others); a position-stream log whose header
        holds no servo gains.
    """
    from cadel.errors import ConfigError

    try:
        segs = make_segments([log], segment_s, phases=phases)
    except ConfigError:
        if role != "fit":
            raise
        return LogComparison(log.name, role, log.mode, None, {}, {}, {}, "no segment")
    measured: dict[str, FloatArray] = {
        "motor_angle": segs.theta_rad,
        "motor_speed": segs.omega_rad_s,
    }
    predicted: dict[str, dict[str, FloatArray]] = {}
    note = PWM_NOTES.get(log.mode, "")
    rows = segs.start_row[None, :] + 1 + np.arange(segs.length)[:, None]
    if log.mode == "position-stream":
        measured["pwm"] = log.pwm_duty[rows].mean(axis=2)
    for label, model in models.items():
        r = replay_outputs(model, segs)
        predicted[label] = {"motor_angle": r.theta_rad, "motor_speed": r.omega_rad_s}
        if "pwm" in measured:
            predicted[label]["pwm"] = r.pwm_duty.mean(axis=2)
    errors = {
        label: {sig: SignalError.of(pred[sig], measured[sig]) for sig in measured}
        for label, pred in predicted.items()
    }
    return LogComparison(log.name, role, log.mode, segs, predicted, measured, errors, note)


def pooled_errors(comparisons: Sequence[LogComparison]) -> dict[str, dict[str, SignalError]]:
    """Model -> signal -> the error over all samples of these logs together (the NRMSE
    over the pooled range)."""
    out: dict[str, dict[str, SignalError]] = {}
    for label in MODELS:
        for sig in SIGNALS:
            pairs = [
                (c.predicted[label][sig], c.measured[sig])
                for c in comparisons
                if label in c.predicted and sig in c.predicted[label]
            ]
            if pairs:
                p = np.concatenate([a.ravel() for a, _ in pairs])
                m = np.concatenate([b.ravel() for _, b in pairs])
                out.setdefault(label, {})[sig] = SignalError.of(p, m)
    return out


def residual_autocorrelation(
    comparisons: Sequence[LogComparison], model: str = "calibrated", max_lag: int = MAX_LAG
) -> FloatArray:
    """Autocorrelation of the motor-angle residual within the segments, lags 0..max_lag.

    Lag ``k`` pairs every residual with the one ``k`` periods later in the same segment
    (as the fit's lag-1 figure does), over the segments of every log given.

    Returns
    -------
    ndarray, shape (max_lag + 1,)
        1 at lag 0; NaN for a lag no segment is long enough for.
    """
    res = [
        c.predicted[model]["motor_angle"] - c.measured["motor_angle"]
        for c in comparisons
        if c.segments is not None and model in c.predicted
    ]
    out = np.full(max_lag + 1, math.nan)
    if not res:
        return out
    for k in range(max_lag + 1):
        long_enough = [r for r in res if r.shape[0] > k]
        if not long_enough:
            break  # segments shorter than the lag: NaN from here on
        a = np.concatenate([r[: r.shape[0] - k].ravel() for r in long_enough])
        b = np.concatenate([r[k:].ravel() for r in long_enough])
        ok = np.isfinite(a) & np.isfinite(b)
        a, b = a[ok], b[ok]
        if a.size < 2:
            continue
        den = float(np.std(a) * np.std(b) * a.size)
        out[k] = float(np.dot(a - a.mean(), b - b.mean()) / den) if den > 0 else math.nan
    return out


# ------------------------------------------------------------------------ the report


def _png(fig: Any) -> str:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _log_figure(c: LogComparison) -> str:
    """Measured vs both models over the first few segments of a log (PNG data URL)."""
    from cadel.report.figures import plt

    assert c.segments is not None
    segs = c.segments
    sigs = [s for s in SIGNALS if s in c.measured]
    n = min(FIGURE_SEGMENTS, segs.n_segments)
    fig, axs = plt.subplots(
        len(sigs),
        n,
        figsize=(3.6 * n + 1, 2.2 * len(sigs) + 0.8),
        squeeze=False,
        layout="constrained",
    )
    t = np.arange(1, segs.length + 1) * segs.dt_s
    for j in range(n):
        for i, sig in enumerate(sigs):
            ax = axs[i][j]
            ax.plot(t, c.measured[sig][:, j], color="k", lw=1.4, label="measured")
            ax.plot(
                t,
                c.predicted["datasheet"][sig][:, j],
                color="C1",
                ls="--",
                lw=1.0,
                label="datasheet model",
            )
            ax.plot(
                t,
                c.predicted["calibrated"][sig][:, j],
                color="C0",
                lw=1.0,
                label="calibrated model",
            )
            if j == 0:
                ax.set_ylabel(f"{sig.replace('_', ' ')} [{SIGNALS[sig]}]")
            if i == 0:
                ax.set_title(f"segment from row {int(segs.start_row[j])}", fontsize=9)
            if i == len(sigs) - 1:
                ax.set_xlabel("time in segment [s]")
    axs[0][0].legend(fontsize=7)
    fig.suptitle(f"{c.role} log {c.name} ({c.mode} mode)", fontsize=10)
    return _png(fig)


def _autocorrelation_figure(ac: FloatArray, n_residuals: int) -> str:
    from cadel.report.figures import plt

    fig, ax = plt.subplots(figsize=(7, 3), layout="constrained")
    lags = np.arange(ac.size)
    ax.vlines(lags, 0, ac, color="C0")
    ax.plot(lags, ac, "o", color="C0", ms=3)
    band = 1.96 / math.sqrt(max(n_residuals, 1))
    ax.axhspan(-band, band, color="0.85", label="±1.96/√N (white residual)")
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlabel("lag [control periods]")
    ax.set_ylabel("autocorrelation")
    ax.set_title("motor-angle residual of the calibrated model on the fit logs", fontsize=10)
    ax.legend(fontsize=8)
    return _png(fig)


def _figure(src: str, caption: str, role: str) -> str:
    return (
        f'<figure data-role="{role}"><img alt="{html.escape(caption)}" src="{src}">'
        f"<figcaption>{html.escape(caption)}</figcaption></figure>"
    )


def _errors_table(comparisons: Sequence[LogComparison], role: str) -> str:
    sig_head = "".join(
        f"<th colspan=4>{html.escape(s.replace('_', ' '))} [{SIGNALS[s]}]</th>" for s in SIGNALS
    )
    sub = "<th>MAE calibrated</th><th>MAE datasheet</th><th>NRMSE calibrated</th><th>NRMSE datasheet</th>"
    rows = [
        f'<table class="errors" data-role="{role}"><tr><th class=l rowspan=2>log</th>'
        f"<th class=l rowspan=2>mode</th><th rowspan=2>segments</th>{sig_head}</tr>"
        f"<tr>{sub * len(SIGNALS)}</tr>"
    ]
    pooled = pooled_errors([c for c in comparisons if c.segments is not None])
    items: list[tuple[str, str, str, Mapping[str, Mapping[str, SignalError]]]] = [
        (c.name, c.mode, str(0 if c.segments is None else c.segments.n_segments), c.errors)
        for c in comparisons
    ]
    if len(comparisons) > 1:
        items.append(("all together", "", "", pooled))
    for name, mode, nseg, errs in items:
        cells = []
        for s in SIGNALS:
            cal, dat = errs.get("calibrated", {}).get(s), errs.get("datasheet", {}).get(s)
            if cal is None or dat is None:
                cells.append("<td colspan=4 class=l>–</td>")
                continue
            better = "closer" if cal.nrmse <= dat.nrmse else "farther"
            cells.append(
                f"<td class={better}>{fmt(cal.mae)}</td><td>{fmt(dat.mae)}</td>"
                f"<td class={better}>{fmt(cal.nrmse)}</td><td>{fmt(dat.nrmse)}</td>"
            )
        rows.append(
            f"<tr><td class=l>{html.escape(name)}</td><td class=l>{html.escape(mode)}</td>"
            f"<td>{nseg}</td>{''.join(cells)}</tr>"
        )
    rows.append("</table>")
    notes = sorted({f"{c.name}: {c.pwm_note}" for c in comparisons if c.pwm_note})
    if notes:
        rows.append("<p class=note>" + "<br>".join(html.escape(n) for n in notes) + "</p>")
    return "".join(rows)


def _parameter_table(fit: OutputErrorFit) -> str:
    head = (
        '<table id="parameters"><tr><th class=l>parameter</th><th class=l>unit</th>'
        "<th>initial (datasheet)</th><th>estimate</th><th>± SE</th><th>95 % interval</th>"
        "<th>relative SE</th><th>bounds</th><th>at bound</th></tr>"
    )
    body = []
    for p in fit.parameters:
        lo, hi = p.interval()
        d = significant_digits(p.value, lo, hi)
        body.append(
            f'<tr data-key="{html.escape(p.key)}"><td class=l>{html.escape(p.key)}</td>'
            f"<td class=l>{html.escape(unit_of(p.key))}</td><td>{fmt(p.initial)}</td>"
            f"<td>{p.value:.{d}g}</td><td>{p.stderr:.2g}</td>"
            f"<td>{lo:.{d}g} .. {hi:.{d}g}</td>"
            f"<td>{fmt(p.relative_stderr)}</td><td>{fmt(p.lower)} .. {fmt(p.upper)}</td>"
            f"<td>{'yes' if p.at_bound else 'no'}</td></tr>"
        )
    return head + "".join(body) + "</table>"


def _correlation_table(fit: OutputErrorFit) -> str:
    """The correlation matrix of the estimates (their errors move together where large)."""
    corr = getattr(fit, "correlation", None)
    if corr is None or len(fit.parameters) < 2:
        return ""
    c = np.asarray(corr, dtype=float)
    names = [p.key.rsplit(".", 1)[-1] for p in fit.parameters]
    head = "".join(f"<th>{html.escape(n)}</th>" for n in names)
    body = "".join(
        f"<tr><td class=l>{html.escape(n)}</td>"
        + "".join(f"<td>{c[i, j]:.3f}</td>" for j in range(len(names)))
        + "</tr>"
        for i, n in enumerate(names)
    )
    return (
        '<table id="correlation"><caption>correlation of the estimates</caption>'
        f"<tr><th></th>{head}</tr>{body}</table>"
    )


def _fit_table(fit: OutputErrorFit, ac: FloatArray) -> str:
    items = [
        ("simulations run (each replays every segment)", fit.n_simulations),
        ("fit wall time [s]", fit.wall_time_s),
        ("segments", fit.n_segments),
        ("residuals", fit.n_residuals),
        ("RMS motor-angle residual before [rad]", fit.rms_initial_rad),
        ("RMS motor-angle residual after [rad]", fit.rms_final_rad),
        ("condition number (normalised Jacobian)", fit.condition_number),
        ("residual lag-1 autocorrelation", fit.residual_autocorrelation),
        (
            "residual lag-1 autocorrelation, each fit log replayed alone",
            float(ac[1]) if ac.size > 1 else math.nan,
        ),
        ("optimiser", fit.message),
    ]
    return (
        '<table id="fit"><tr><th class=l>figure</th><th>value</th></tr>'
        + "".join(f"<tr><td class=l>{html.escape(k)}</td><td>{fmt(v)}</td></tr>" for k, v in items)
        + "</table>"
    )


def fidelity_html(
    fit: OutputErrorFit,
    comparisons: Sequence[LogComparison],
    *,
    base_source: str,
    notes: Sequence[str] = (),
) -> str:
    """The fidelity report as one self-contained HTML page.

    Parameters
    ----------
    fit : OutputErrorFit
    comparisons : sequence of LogComparison
        Every log, fit and held-out (:func:`compare_log`), in the order to show.
    base_source : str
        Where the base (datasheet) scenario came from.
    notes : sequence of str
        More lines for the top of the report (warnings ...).
    """
    fit_logs = [c for c in comparisons if c.role == "fit"]
    held = [c for c in comparisons if c.role != "fit"]
    ac = residual_autocorrelation(fit_logs)
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    title = "cadel identify: fidelity of the calibrated model"
    parts = [
        "<!DOCTYPE html><html lang=en><head><meta charset=utf-8>",
        f"<title>{html.escape(title)}</title><style>{_CSS}{_MORE_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f"<p>fit on {len(fit_logs)} log(s): <code>{html.escape(', '.join(c.name for c in fit_logs))}"
        f"</code>; held out: <code>{html.escape(', '.join(c.name for c in held) or 'none')}</code>; "
        f"base (datasheet) scenario <code>{html.escape(base_source)}</code>; cadel {__version__}; "
        f"{now}</p>",
        "<p>Each log is cut into segments of the fit's length, each replayed open loop from its "
        "measured start (the logged applied voltage through the nonlinear plant). MAE is the "
        "mean absolute error; NRMSE the RMS error over the measured range of the signal in the "
        "log's segments. Green: the calibrated model is the closer one.</p>",
    ]
    for n in [*notes, *(f"warning: {w}" for w in fit.warnings)]:
        parts.append(f"<p class=note>{html.escape(n)}</p>")
    parts.append('<section id="parameters-section"><h2>Parameters</h2>')
    parts.append(
        "<p>Standard errors from the Jacobian at the optimum, assuming independent "
        "residuals: the residual is correlated in time (see below), so they are "
        "optimistic.</p>"
    )
    parts.append(_parameter_table(fit) + _correlation_table(fit) + "</section>")
    parts.append('<section id="fit-section"><h2>The fit</h2>')
    parts.append(_fit_table(fit, ac))
    parts.append(
        _figure(
            _autocorrelation_figure(ac, fit.n_residuals),
            f"autocorrelation of the calibrated model's motor-angle residual on the fit logs, "
            f"lags 0..{ac.size - 1} control periods",
            "autocorrelation",
        )
        + "</section>"
    )
    for role, items, head in (
        ("fit", fit_logs, "Fit logs (the fit saw them)"),
        ("held-out", held, "Held-out logs (the fit never saw them)"),
    ):
        parts.append(f'<section id="{role}-logs"><h2>{html.escape(head)}</h2>')
        if not items:
            parts.append(
                "<p class=note>No held-out log: name one with --holdout LOG for a validation "
                "on data the fit did not see.</p>"
            )
        else:
            parts.append(_errors_table(items, role))
            for c in items:
                if c.segments is None:
                    parts.append(
                        f"<p class=note>{html.escape(c.name)}: no segment of the fit's length "
                        "(the fit used the other logs).</p>"
                    )
                    continue
                parts.append(
                    _figure(
                        _log_figure(c),
                        f"{role} log {c.name}: measured (black), the datasheet model (dashed) "
                        f"and the calibrated model over its first "
                        f"{min(FIGURE_SEGMENTS, c.segments.n_segments)} segments",
                        role,
                    )
                )
        parts.append("</section>")
    parts.append("</body></html>\n")
    return "\n".join(parts)
