"""One self-contained HTML report: figures embedded, every parameter listed, metrics tables.

It opens from disk in any browser, with no server and no network (no external CSS,
fonts or scripts).
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from cadel._version import __version__
from cadel.config.scenario import unit_of
from cadel.report.ranking import MAX_SATURATED_FRACTION as MAX_SATURATED_FRACTION
from cadel.report.ranking import RANKING_CRITERION as RANKING_CRITERION
from cadel.report.ranking import RANKING_LIMITS as RANKING_LIMITS
from cadel.report.ranking import RANKING_OBJECTIVES as RANKING_OBJECTIVES
from cadel.report.ranking import RANKING_TOLERANCE as RANKING_TOLERANCE
from cadel.report.ranking import exceeded_limits as exceeded_limits
from cadel.report.ranking import is_partial as is_partial
from cadel.report.ranking import is_troubled as is_troubled
from cadel.report.ranking import not_ranked_reason as not_ranked_reason
from cadel.report.ranking import ranking as ranking
from cadel.report.ranking import ranking_details as ranking_details
from cadel.report.ranking import ranking_limits as ranking_limits
from cadel.sim.metrics import METRICS

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:2em auto;max-width:1500px;color:#222;padding:0 1em}
h1{font-size:1.6em} h2{margin-top:2em;border-bottom:1px solid #ccc;padding-bottom:.2em}
table{border-collapse:collapse;margin:1em 0;font-size:.8em}
div.wide{overflow-x:auto;max-width:100%}
th,td{border:1px solid #ccc;padding:.3em .6em;text-align:right}
th{background:#f3f3f3} td.l,th.l{text-align:left} th.obj{background:#dde8f6}
tr.bad td{background:#fde8e8} tr.best td{background:#e3f4e1;font-weight:600}
td.rank{text-align:center;white-space:nowrap}
td.partial{color:#a15c00;font-style:italic} td.ev{white-space:nowrap}
figure{margin:1.5em 0} figure img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:.9em;color:#555}
.note{background:#f6f8fa;border-left:4px solid #888;padding:.6em 1em}
code{background:#f3f3f3;padding:0 .2em}
"""

#: The columns of the main metrics table: the two objectives of :func:`ranking` first.
KEY_COLUMNS = (
    "peak_error_elbow_deg",
    "rms_jerk_after_1s_elbow_deg_s3",
    "sampled_stable",
    "rms_error_elbow_deg",
    "peak_error_after_1s_elbow_deg",
    "peak_error_motor_rad",
    "rms_error_motor_rad",
    "max_reversal_overshoot_elbow_deg",
    "peak_voltage_v",
    "saturated_fraction",
    "min_tension_n",
    "covers_s",
    "events",
)

#: Keys that describe the run rather than measure it: never marked as partial.
_RUN_KEYS = frozenset(
    {
        "stable",
        "sampled_stable",
        "spectral_radius",
        "partial",
        "covers_s",
        "ended_at_s",
        "left_range_at_s",
        "lost_tracking_at_s",
        "events",
    }
)

PARTIAL_NOTE = (
    "* the run ended before the cycle did (it reached the geometric limit or "
    "diverged): its metrics cover the time in 'time the metrics cover' only."
)


def fmt(v: Any) -> str:
    """A metric value for a table cell."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "–"
        return f"{v:.4g}"
    return html.escape(str(v))


def _img(path: Path) -> str:
    data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return f"data:image/png;base64,{data}"


def _metric_table(
    rows: Sequence[dict[str, Any]],
    keys: Sequence[str],
    rank: bool = True,
    limits: Mapping[str, float] | None = None,
) -> str:
    """The metrics of ``rows``; with ``rank``, in :func:`ranking` order with its rank column.

    The ranked runs come first, best first (the best row highlighted), then the runs
    that are not ranked (troubled or beyond a safety limit: red, with the reason), in
    the given order.  ``limits`` as in :func:`ranking`.
    """
    defs = {m.key: m for m in METRICS}
    objectives = {k for k, _ in RANKING_OBJECTIVES} if rank else set()
    head = "".join(
        f"<th{' class=obj' if k in objectives else ''}>{html.escape(defs[k].label)}"
        f"{'<br><i>ranking objective</i>' if k in objectives else ''}"
        f"<br><small>{html.escape(defs[k].frame)}"
        f"{' [' + html.escape(defs[k].unit) + ']' if defs[k].unit else ''}</small></th>"
        for k in keys
    )
    places: dict[int, tuple[int, int, float]] = {}
    ordered = list(rows)
    if rank:
        details = ranking_details(rows, limits=limits)
        places = {id(r): (n, front, score) for n, (r, front, score) in enumerate(details, 1)}
        ordered = [r for r, _, _ in details] + [r for r in rows if id(r) not in places]
    body = []
    for r in ordered:
        place = places.get(id(r))
        cls = (
            ' class="bad"'
            if is_troubled(r) or (rank and place is None)
            else ' class="best"'
            if place is not None and place[0] == 1
            else ""
        )
        part = is_partial(r)
        cells = "".join(
            f"<td class=partial>{fmt(r.get(k))}*</td>"
            if part and k not in _RUN_KEYS
            else f"<td class='l ev'>{_events_cell(r)}</td>"
            if k == "events"
            else f"<td>{fmt(r.get(k))}</td>"
            for k in keys
        )
        rank_cell = ""
        if rank:
            if place is None:
                text = html.escape(not_ranked_reason(r, limits) or "not ranked")
            else:
                n, front, score = place
                text = ("best" if n == 1 else str(n)) + (
                    f"<br><small>front {front}<br>score {score:.3g}</small>"
                )
            rank_cell = f"<td class=rank>{text}</td>"
        body.append(
            f"<tr{cls}>{rank_cell}<td class=l>{html.escape(r['controller'])}</td>"
            f"<td class=l>{html.escape(r['method'])}</td>{cells}</tr>"
        )
    foot = (
        f"<p class=note>{html.escape(PARTIAL_NOTE)}</p>" if any(is_partial(r) for r in rows) else ""
    )
    rank_head = "<th>rank</th>" if rank else ""
    return (
        f"<div class=wide><table><tr>{rank_head}<th class=l>controller</th>"
        f"<th class=l>method</th>{head}</tr>" + "".join(body) + "</table></div>" + foot
    )


def _events_cell(row: dict[str, Any]) -> str:
    """The events of a row, a few words each (the sentences are in the notes above the table)."""
    items = row.get("event_list") or ()
    if not items:
        return fmt(row.get("events"))
    return "<br>".join(html.escape(str(e.get("short", e.get("text", "")))) for e in items)


def html_report(
    *,
    title: str,
    scenario,
    rows: Sequence[dict[str, Any]],
    figures: Sequence[tuple[str, Path]],
    designs: Sequence[Any] = (),
    trajectory=None,
    notes: Sequence[str] = (),
    analyses: Sequence[Any] | None = None,
    rank: bool = True,
    population: Mapping[str, Any] | None = None,
) -> str:
    """The report as one HTML string.

    With ``rank`` (a comparison of controllers) the metric tables are in the order of
    :func:`ranking`, the best run highlighted and :data:`RANKING_CRITERION` stated above
    them; without (a session beside its simulation) the rows keep their order.

    ``analyses`` (one :class:`~cadel.control.analysis.DesignAnalysis` per design, with
    its sampled loop) fill the design table; without them each design is analysed on
    its own plant with no measurement delay.

    ``population`` (the ``population.json`` payload of ``cadel simulate``) adds the
    ranking over the population's patients beside the nominal one.
    """
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    parts = [
        "<!DOCTYPE html><html lang=en><head><meta charset=utf-8>",
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f"<p>scenario <code>{html.escape(scenario.source)}</code>"
        + (
            f" with overrides <code>{html.escape(', '.join(scenario.overrides))}</code>"
            if scenario.overrides
            else ""
        )
        + f"; cadel {__version__}; {now}"
        + (f"; cycle {trajectory.duration_s:g} s" if trajectory is not None else "")
        + "</p>",
    ]
    for n in notes:
        parts.append(f"<p class=note>{html.escape(n)}</p>")
    limits = ranking_limits(scenario) if rank else None
    best = ranking(rows, limits=limits) if rank else []
    if best:
        b = best[0]
        parts.append(
            f"<p class=note><b>Which controller is best?</b> <b>{html.escape(b['controller'])}</b> "
            f"({fmt(b['peak_error_elbow_deg'])} deg peak elbow error, "
            f"{fmt(b['rms_error_elbow_deg'])} deg RMS, "
            f"{fmt(b.get('rms_jerk_after_1s_elbow_deg_s3'))} deg/s³ RMS jerk after 1 s, "
            f"{fmt(b['peak_voltage_v'])} V peak). Order: "
            + ", ".join(html.escape(r["controller"]) for r in best)
            + ". Ranked on tracking and smoothness together (Pareto fronts): the criterion "
            "is stated above the metrics table.</p>"
        )
    if population:
        parts.append(_population_section(population, rows))
    sampled_bad = [
        f"{r['controller']} (spectral radius {fmt(r.get('spectral_radius'))})"
        for r in rows
        if r.get("sampled_stable") is False
    ]
    if sampled_bad:
        parts.append(
            "<p class=note>Sampled loop unstable (the linear loop as it runs, at the "
            "controller's rate): " + html.escape(", ".join(sampled_bad)) + "</p>"
        )
    evented = [f"{r['controller']}: {r['events']}" for r in rows if r.get("event_list")]
    if evented:
        parts.append(
            "<p class=note>Events: " + "<br>".join(html.escape(e) for e in evented) + "</p>"
        )
    beyond = [
        f"{r['controller']}: {'; '.join(exceeded_limits(r, limits))}"
        for r in rows
        if rank and exceeded_limits(r, limits)
    ]
    if beyond:
        parts.append(
            "<p class=note>Not ranked: the session's safety monitors would stop the device "
            "(" + "<br>".join(html.escape(b) for b in beyond) + ")</p>"
        )
    ended = [r["controller"] for r in rows if is_partial(r)]
    if ended:
        parts.append(
            "<p class=note>Ended before the cycle did (metrics and figures cover the part "
            "before only): " + html.escape(", ".join(ended)) + "</p>"
        )
    parts.append(
        "<h2>Metrics</h2><p>Errors are reference − actual; the motor frame is the "
        "output shaft (winding positive), the elbow frame the forearm angle.</p>"
    )
    if rank:
        parts.append(
            f"<p><b>Order of the table:</b> {html.escape(RANKING_CRITERION)} The best run is "
            "highlighted in green; runs that are not ranked (red) come last.</p>"
        )
    parts.append(_metric_table(rows, KEY_COLUMNS, rank, limits))
    parts.append("<details><summary>all metrics</summary>")
    parts.append(_metric_table(rows, [m.key for m in METRICS], rank, limits))
    parts.append("</details>")
    if designs:
        parts.append("<h2>Designs</h2>")
        parts.append(_design_table(designs, analyses))
    parts.append("<h2>Figures</h2>")
    for caption, path in figures:
        parts.append(
            f'<figure><img alt="{html.escape(caption)}" src="{_img(path)}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>"
        )
    parts.append(
        "<h2>Scenario</h2><table><tr><th class=l>setting</th><th>value</th><th class=l>unit</th></tr>"
    )
    for key, value in scenario.flat_items():
        parts.append(
            f"<tr><td class=l>{html.escape(key)}</td><td>{fmt(value)}</td>"
            f"<td class=l>{html.escape(unit_of(key))}</td></tr>"
        )
    parts.append("</table>")
    if scenario.controllers:
        parts.append(
            "<h3>controllers</h3><table><tr><th class=l>name</th><th class=l>parameters</th></tr>"
        )
        for c in scenario.controllers:
            params = ", ".join(f"{k} = {v}" for k, v in c.as_table().items() if k != "name")
            parts.append(
                f"<tr><td class=l>{html.escape(c.name)}</td><td class=l>{html.escape(params)}</td></tr>"
            )
        parts.append("</table>")
    # a few lines of inline script (no network) that record, once the page has loaded,
    # how many figures decoded: lets a headless-browser test check the report
    parts.append(
        "<script>window.addEventListener('load',function(){var im=document.images,n=0;"
        "for(var i=0;i<im.length;i++){if(im[i].complete&&im[i].naturalWidth>0)n++;}"
        "document.body.setAttribute('data-figures',im.length);"
        "document.body.setAttribute('data-figures-loaded',n);});</script>"
    )
    parts.append("</body></html>\n")
    return "\n".join(parts)


def _design_table(designs: Sequence[Any], analyses: Sequence[Any] | None = None) -> str:
    from cadel.control.analysis import analyse
    from cadel.report.design import gain_margin_lines

    head = (
        "<tr><th class=l>controller</th><th class=l>gains</th><th class=l>closed-loop poles (linear)</th>"
        "<th class=l>gain margins</th><th>PM [deg]</th><th>sampled loop stable</th><th>spectral radius</th>"
        "<th class=l>sampled gain margins</th><th>sampled PM [deg]</th></tr>"
    )
    body = []
    for i, d in enumerate(designs):
        try:
            a = analyses[i] if analyses is not None and analyses[i] is not None else analyse(d)
            r = a.row()
        except Exception as err:  # noqa: BLE001 - a report must not fail on one analysis
            body.append(
                f"<tr><td class=l>{html.escape(d.name)}</td><td class=l colspan=8>analysis failed: {html.escape(str(err))}</td></tr>"
            )
            continue
        cls = ' class="bad"' if r.get("sampled_stable") is False or not r.get("stable") else ""
        gm = "<br>".join(
            html.escape(t) for t in gain_margin_lines(a.margins, stable=bool(r["stable"]))
        )
        sampled = getattr(a, "sampled_margins", None)
        sgm = (
            "<br>".join(
                html.escape(t)
                for t in gain_margin_lines(
                    sampled, stable=bool(r.get("sampled_stable")), sampled=True
                )
            )
            if sampled is not None
            else fmt(r.get("sampled_gain_margin_db"))
        )
        body.append(
            f"<tr{cls}><td class=l>{html.escape(d.name)}</td><td class=l>{html.escape(str(r['gains']))}</td>"
            f"<td class=l>{html.escape(str(r['poles']))}</td><td class=l>{gm}</td>"
            f"<td>{fmt(r['phase_margin_deg'])}</td><td>{fmt(r.get('sampled_stable'))}</td>"
            f"<td>{fmt(r.get('spectral_radius'))}</td><td class=l>{sgm}</td>"
            f"<td>{fmt(r.get('sampled_phase_margin_deg'))}</td></tr>"
        )
    return "<table>" + head + "".join(body) + "</table>"


def _population_section(pop: Mapping[str, Any], rows: Sequence[dict[str, Any]]) -> str:
    """The ranking over the population's patients, with each controller's nominal error."""
    nominal = {r["controller"]: r for r in rows}
    pk = pop["percentile_key"]
    best = pop["ranking"]
    head = (
        f"<h2>Over {pop['patients']} patients of the population</h2>"
        f"<p class=note>Each controller at its {html.escape(pk)} patient (the worse side: "
        "the largest errors, the smallest tension), ranked as above; a controller is "
        "ranked only if every patient's run was stable, tracked and kept the cables "
        "taut. "
        + (
            f"<b>Best over the population: {html.escape(best[0])}</b>; "
            if best
            else "<b>No controller is clean for every patient.</b> "
        )
        + (
            f"on the nominal patient: {html.escape(pop['nominal_best'])}."
            if pop.get("nominal_best")
            else ""
        )
        + f" {html.escape(pop['imperfections'])}.</p>"
    )
    cols = (
        ("peak_error_elbow_deg", f"peak elbow error {pk} [deg]"),
        ("peak_error_elbow_deg_worst", "worst [deg]"),
        ("nominal", "nominal patient [deg]"),
        ("rms_jerk_after_1s_elbow_deg_s3", f"RMS jerk after 1 s {pk} [deg/s³]"),
        ("min_tension_n", f"min tension {pk} [N]"),
        ("fraction_stable", "stable"),
        ("fraction_tension", "tension ok"),
    )
    order = {name: i for i, name in enumerate(best)}
    prow = sorted(pop["rows"], key=lambda r: order.get(r["controller"], len(order)))
    out = [head, "<table><tr><th class=l>controller</th>"]
    out += [f"<th>{html.escape(label)}</th>" for _, label in cols]
    out.append("</tr>")
    for r in prow:
        cls = ' class="best"' if best and r["controller"] == best[0] else ""
        out.append(f"<tr{cls}><td class=l>{html.escape(r['controller'])}</td>")
        for key, _ in cols:
            if key == "nominal":
                v = nominal.get(r["controller"], {}).get("peak_error_elbow_deg")
                out.append(f"<td>{fmt(v)}</td>")
            elif key.startswith("fraction_"):
                v = r.get(key)
                out.append(f"<td>{'' if v is None else f'{100 * v:.0f} %'}</td>")
            else:
                out.append(f"<td>{fmt(r.get(key))}</td>")
        out.append("</tr>")
    out.append("</table>")
    return "".join(out)
