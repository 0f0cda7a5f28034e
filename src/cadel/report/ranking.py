"""How the simulation report ranks the controllers: a stated, two-objective criterion.

:func:`ranking` orders the clean runs (whole cycle, tracked, sampled loop stable, no
event, within the session's safety limits) by Pareto fronts on tracking and smoothness
(:data:`RANKING_CRITERION` says it in words; the report and ``cadel simulate`` print it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any


def is_partial(row: dict[str, Any]) -> bool:
    """True for a run whose metrics cover a part of the cycle only."""
    return row.get("partial") is True


def is_troubled(row: dict[str, Any]) -> bool:
    """True for a run that is not a clean therapy cycle: an event, a partial record, an unstable sampled loop."""
    return (
        not row.get("stable", True)
        or row.get("sampled_stable") is False
        or is_partial(row)
        or bool(row.get("event_list"))
    )


#: The objectives of :func:`ranking`, in order: (metric key, what it is), lower is better.
RANKING_OBJECTIVES: tuple[tuple[str, str], ...] = (
    ("peak_error_elbow_deg", "tracking: the peak elbow-angle error [deg]"),
    (
        "rms_jerk_after_1s_elbow_deg_s3",
        "smoothness: the RMS elbow jerk after the first second [deg/s³]",
    ),
)

#: Relative margin under which two values of an objective count as equal in
#: :func:`ranking` (differences smaller than this are no evidence of a better controller).
RANKING_TOLERANCE = 0.05

#: Default of the ``max_saturated_fraction`` limit of :func:`ranking`: a run whose
#: command is saturated for more than this fraction of the cycle is not ranked
#: (sustained saturation: the loop runs open, its linear design no longer holds).
MAX_SATURATED_FRACTION = 0.1

#: The limits :func:`ranking` checks, by key of its ``limits`` mapping: (metric key,
#: unit, what the limit is).  ``max_saturated_fraction`` defaults to
#: :data:`MAX_SATURATED_FRACTION`; the others apply only when given
#: (:func:`ranking_limits` takes them from a scenario).
RANKING_LIMITS: dict[str, tuple[str, str, str]] = {
    "max_tracking_error_deg": (
        "peak_error_elbow_deg",
        "deg",
        "the session's tracking-error limit",
    ),
    "max_elbow_speed_deg_s": (
        "peak_speed_elbow_deg_s",
        "deg/s",
        "the session's elbow-speed limit",
    ),
    "max_saturated_fraction": ("saturated_fraction", "", "the sustained-saturation limit"),
}

#: How :func:`ranking` orders the runs, in words (the report and ``cadel simulate`` show it).
RANKING_CRITERION: str = (
    "Pareto ranking on two objectives, lower is better for both: "
    + " and ".join(d for _, d in RANKING_OBJECTIVES)
    + f". A run beats another when it is better on one objective (lower by more than "
    f"{RANKING_TOLERANCE:.0%}) and not worse on the other. Front 1 holds the runs no run "
    "beats, front 2 those beaten only by front 1, and so on. Within a front the order is "
    "by the worse of the run's two normalised scores (each objective divided by its best "
    "value among the ranked runs, so 1 is the best), then by the RMS elbow error. Only "
    "clean runs are ranked: the whole cycle completed and tracked, the sampled loop "
    "stable, no event, and nothing the session's safety monitors would stop the device "
    "for: the peak elbow tracking error within session.safety.max_tracking_error_deg, "
    "the peak elbow speed within the session's speed limit (speed_limit_factor x "
    "patient.max_speed_deg_s), no slack cable (minimum tension below the pretension), "
    f"and the command saturated for at most {MAX_SATURATED_FRACTION:.0%} of the cycle."
)


def ranking_limits(scenario: Any) -> dict[str, float]:
    """The limits of :func:`ranking` from a scenario's ``[session.safety]`` and ``[patient]``.

    ``max_tracking_error_deg`` is ``session.safety.max_tracking_error_deg``;
    ``max_elbow_speed_deg_s`` is ``session.safety.speed_limit_factor`` times
    ``patient.max_speed_deg_s`` (the speed monitor's threshold).  A section the
    scenario lacks leaves its limit out.
    """
    out: dict[str, float] = {"max_saturated_fraction": MAX_SATURATED_FRACTION}
    safety = getattr(getattr(scenario, "session", None), "safety", None)
    if safety is not None:
        out["max_tracking_error_deg"] = float(safety.max_tracking_error_deg)
        patient = getattr(scenario, "patient", None)
        if patient is not None and hasattr(patient, "max_speed_deg_s"):
            out["max_elbow_speed_deg_s"] = float(safety.speed_limit_factor) * float(
                patient.max_speed_deg_s
            )
    return out


def _limit_value(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


def exceeded_limits(row: dict[str, Any], limits: Mapping[str, float] | None = None) -> list[str]:
    """Why the session's safety monitors would stop the run of ``row``, one phrase each.

    ``limits`` as in :func:`ranking`; an unknown key is refused (``ValueError``); a
    metric the row lacks (or NaN) is not checked.  A slack cable is read from the
    row's ``slack`` flag, and from ``min_tension_n`` against a ``pretension_n`` entry
    of the row when it has one.
    """
    lim = {"max_saturated_fraction": MAX_SATURATED_FRACTION, **dict(limits or {})}
    out = []
    for name, bound in lim.items():
        if name not in RANKING_LIMITS:
            raise ValueError(
                f"ranking limits: unknown limit {name!r}, expected one of {sorted(RANKING_LIMITS)}"
            )
        key, unit, what = RANKING_LIMITS[name]
        v, b = _limit_value(row.get(key)), _limit_value(bound)
        if v is None or b is None or v <= b:
            continue
        if unit:
            out.append(f"exceeds {what} ({v:.3g} {unit} > {b:.3g} {unit})")
        else:
            out.append(f"exceeds {what} ({v:.3g} > {b:.3g} of the cycle saturated)")
    tmin, pre = _limit_value(row.get("min_tension_n")), _limit_value(row.get("pretension_n"))
    if row.get("slack") is True or (tmin is not None and pre is not None and tmin < pre):
        text = "slack cable (minimum cable tension below the pretension"
        if tmin is not None:
            text += f": {tmin:.3g} N" + (f" < {pre:.3g} N" if pre is not None else "")
        out.append(text + ")")
    return out


def not_ranked_reason(row: dict[str, Any], limits: Mapping[str, float] | None = None) -> str:
    """``"not ranked: ..."`` for a run :func:`ranking` leaves out, ``""`` for a ranked one."""
    reasons = []
    if not row.get("stable"):
        reasons.append("did not complete the cycle tracking")
    if row.get("sampled_stable") is False:
        reasons.append("sampled loop unstable")
    if is_partial(row):
        reasons.append("ended before the cycle did")
    if row.get("event_list"):
        reasons.append("had an event")
    reasons += exceeded_limits(row, limits)
    return "not ranked: " + "; ".join(reasons) if reasons else ""


def _objective(row: dict[str, Any], key: str) -> float:
    """An objective's value; a missing or non-finite one ranks after every known one."""
    v = row.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return math.inf
    return float(v)


def _better(a: float, b: float) -> bool:
    """``a`` is lower than ``b`` by more than :data:`RANKING_TOLERANCE` of ``b``."""
    return a < b * (1.0 - RANKING_TOLERANCE) if math.isfinite(b) else math.isfinite(a)


def _beats(a: Sequence[float], b: Sequence[float]) -> bool:
    better = any(_better(x, y) for x, y in zip(a, b, strict=True))
    worse = any(_better(y, x) for x, y in zip(a, b, strict=True))
    return better and not worse


def ranking_details(
    rows: Sequence[dict[str, Any]], *, limits: Mapping[str, float] | None = None
) -> list[tuple[dict[str, Any], int, float]]:
    """The ranked runs with their Pareto front (1 = best) and normalised score.

    ``limits`` as in :func:`ranking`.

    Returns
    -------
    list of (row, front, score)
        In the order of :data:`RANKING_CRITERION`; ``score`` is the worse of the run's
        normalised objectives (1 = the best value on that objective).
    """
    ok = [
        r for r in rows if r.get("stable") and not is_troubled(r) and not exceeded_limits(r, limits)
    ]
    if not ok:
        return []
    objs = [[_objective(r, k) for k, _ in RANKING_OBJECTIVES] for r in ok]
    best = [min(o[i] for o in objs) for i in range(len(RANKING_OBJECTIVES))]

    def norm(v: float, b: float) -> float:
        if not math.isfinite(v):
            return math.inf
        if b <= 0.0:
            return 1.0 if v <= 0.0 else math.inf
        return v / b

    scores = [max(norm(v, b) for v, b in zip(o, best, strict=True)) for o in objs]
    front = [0] * len(ok)
    left = set(range(len(ok)))
    level = 0
    while left:
        level += 1
        this = {i for i in left if not any(_beats(objs[j], objs[i]) for j in left if j != i)}
        if not this:  # cannot happen (beating is acyclic), but never loop forever
            this = set(left)
        for i in this:
            front[i] = level
        left -= this
    order = sorted(
        range(len(ok)),
        key=lambda i: (front[i], scores[i], _objective(ok[i], "rms_error_elbow_deg"), i),
    )
    return [(ok[i], front[i], scores[i]) for i in order]


def ranking(
    rows: Sequence[dict[str, Any]], *, limits: Mapping[str, float] | None = None
) -> list[dict[str, Any]]:
    """The clean runs, best first, by :data:`RANKING_CRITERION`.

    A run is ranked when it completed the cycle tracking (``stable``), its sampled loop
    is not known to be unstable, it had no event (left the range of motion, lost
    tracking, ended early), and nothing in its metrics would make the session's safety
    monitors stop the device (:func:`exceeded_limits`): no slack cable (``slack``), the
    command saturated for at most ``max_saturated_fraction`` of the cycle
    (``saturated_fraction``), and, when ``limits`` gives them, the peak elbow error
    within ``max_tracking_error_deg`` [deg] and the peak elbow speed within
    ``max_elbow_speed_deg_s`` [deg/s] (:func:`ranking_limits` builds them from a
    scenario).  The rows are returned as given (not copied).

    Parameters
    ----------
    rows : sequence of dict
        Metric rows (:data:`cadel.sim.metrics.METRICS` keys).
    limits : mapping of str to float, optional
        Keys of :data:`RANKING_LIMITS`; ``max_saturated_fraction`` defaults to
        :data:`MAX_SATURATED_FRACTION`.
    """
    return [r for r, _, _ in ranking_details(rows, limits=limits)]


#: The study summary's metrics a population row takes at the percentile patient: the
#: objectives, the limits' metrics and the tie-break of :func:`ranking`.
POPULATION_ROW_METRICS: tuple[str, ...] = (
    "peak_error_elbow_deg",
    "rms_error_elbow_deg",
    "rms_jerk_after_1s_elbow_deg_s3",
    "saturated_fraction",
    "peak_speed_elbow_deg_s",
    "min_tension_n",
    "peak_voltage_v",
)


def population_rows(
    summary: Sequence[Mapping[str, Any]], percentile_key: str = "p95"
) -> list[dict[str, Any]]:
    """Rows :func:`ranking` ranks from a population study's summary, one per controller.

    Each metric of :data:`POPULATION_ROW_METRICS` is the controller's value at its
    percentile patient on the worse side (``*_p95`` of
    :func:`cadel.sim.population_study.summarise`: the 95th-percentile peak error, the
    5th-percentile tension); a controller counts as ``stable`` only when it was stable
    (the whole cycle tracked, the sampled loop stable) for every patient, and as
    ``slack`` when any patient's cable went slack, so that :func:`ranking` ranks only
    the controllers that are clean for the whole population.

    Parameters
    ----------
    summary : sequence of mapping
        Rows of :func:`~cadel.sim.population_study.summarise` (one setting).
    percentile_key : str
        The summary's percentile suffix (:func:`~cadel.sim.population_study.percentile_key`).
    """
    out = []
    for s in summary:
        row: dict[str, Any] = {"controller": s["controller"], "patients": s["patients"]}
        for key in POPULATION_ROW_METRICS:
            row[key] = s.get(f"{key}_{percentile_key}")
            row[f"{key}_median"] = s.get(f"{key}_median")
            row[f"{key}_worst"] = s.get(f"{key}_worst")
        row["fraction_stable"] = s.get("fraction_stable")
        row["fraction_tension"] = s.get("fraction_tension")
        row["stable"] = s.get("fraction_stable") == 1.0
        row["partial"] = False
        row["slack"] = s.get("fraction_tension") != 1.0
        out.append(row)
    return out
