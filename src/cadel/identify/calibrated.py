"""The calibrated scenario: the fit's estimates written as a scenario file.

``cadel identify`` writes the scenario the logs were fitted against (the first log's, or
the ``--scenario`` file) with only the fitted ``device.*`` and ``patient.*`` values
changed, each changed value preceded by a comment with its estimate, standard error,
95 % interval and the logs it came from::

    # identified: 3.911e-08 ± 1.4e-11 (95 % interval 3.908e-08..3.914e-08) from
    # fit.jsonl (cadel identify, 2026-01-01); was 3e-08
    rotor_inertia_kg_m2 = 3.911060171830097e-08

Two ways to write it, both read back by :func:`cadel.config.load_scenario` to exactly
the fitted scenario (:func:`calibrated_scenario_text` checks that before it returns):

* from a scenario file's own text (``--scenario FILE``): the fitted keys' lines are
  edited in place, so every comment of the file is kept;
* from a :class:`~cadel.config.Scenario` (the scenario a log's header holds, which has
  no text): every value is written as TOML, each key and table under the comment the
  built-in default file (``cadel config init``) gives it.

Values are written with ``repr`` (the shortest text that reads back to the same float),
so a calibrated file holds the fit's numbers bit for bit.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import re
import textwrap
from collections.abc import Mapping, Sequence
from typing import Any

from cadel.config import Scenario, default_scenario_text
from cadel.config.scenario import validate
from cadel.config.source import parse_toml
from cadel.errors import CadelError, ConfigError
from cadel.identify.fit import OutputErrorFit, ParameterEstimate
from cadel.identify.logdata import IDENTIFIED_SECTIONS

__all__ = [
    "calibrated_scenario_text",
    "identified_comment",
    "significant_digits",
    "toml_value",
]

#: Comment lines are wrapped at this width (the default file's).
COMMENT_WIDTH = 90
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_TABLE = re.compile(r"^\s*\[\s*([^\[\]]+?)\s*\]\s*(#.*)?$")
_ARRAY_TABLE = re.compile(r"^\s*\[\[\s*([^\[\]]+?)\s*\]\]\s*(#.*)?$")
_KEY_LINE = re.compile(r"^(\s*)([A-Za-z0-9_.\-\"' ]+?)(\s*=\s*)([^#\s]+)(.*)$")


def significant_digits(value: float, lo: float, hi: float) -> int:
    """Significant digits that show an interval ``lo..hi`` around ``value`` with distinct
    ends (at least 4, at most 15): a value known to 1e-5 shows its fifth digit.

    >>> significant_digits(50.006, 50.0053, 50.0067)
    7
    """
    span = max(abs(value), abs(lo), abs(hi))
    width = hi - lo
    if not (span > 0 and math.isfinite(span) and math.isfinite(width) and width > 0):
        return 4
    return min(max(4, math.ceil(math.log10(span / width)) + 2), 15)


def identified_comment(
    p: ParameterEstimate, log_names: Sequence[str], date: str, n_sigma: float = 1.96
) -> str:
    """The comment of one identified value (``# identified: ...``), wrapped at
    COMMENT_WIDTH (continuation lines start ``#   ``), without a final newline."""
    lo, hi = p.interval(n_sigma)
    digits = significant_digits(p.value, lo, hi)
    logs = ", ".join(log_names) if log_names else "the logs given"
    text = (
        f"# identified: {p.value:.{digits}g} ± {p.stderr:.2g} (95 % interval "
        f"{lo:.{digits}g}..{hi:.{digits}g}) from {logs} (cadel identify, {date}); "
        f"was {p.initial:.6g}" + ("; ended on its bound" if p.at_bound else "")
    )
    return "\n".join(
        textwrap.wrap(text, width=COMMENT_WIDTH, subsequent_indent="#   ", break_on_hyphens=False)
    )


def calibrated_scenario_text(
    base: Scenario | str,
    fit: OutputErrorFit,
    log_names: Sequence[str],
    *,
    date: str | None = None,
    header: Sequence[str] = (),
    measured: Mapping[str, str] | None = None,
) -> str:
    """The calibrated scenario as TOML text: ``base`` with the fit's estimates.

    Parameters
    ----------
    base : Scenario or str
        The scenario the fit kept its other values from: a :class:`Scenario` (e.g. the
        one a log's header holds; written in full under the default file's comments) or
        the text of a scenario file (edited in place, its comments kept).
    fit : OutputErrorFit
        The fit (:func:`cadel.identify.fit.output_error_fit`) made on ``base``.
    log_names : sequence of str
        The logs the fit used (named in each value's comment).
    date : str, optional
        Date in the comments; default today's (UTC, ISO 8601).
    header : sequence of str
        More lines for the comment at the top of the file (without ``#``).
    measured : mapping of str to str, optional
        Keys (device or patient) the fit's scenario holds from a measurement other than
        the fit, e.g. ``device.servo.position_p_gain_divisor`` from the servo loop's
        identification, each with its comment (without ``#``).

    Returns
    -------
    str
        TOML that :func:`cadel.config.load_scenario` reads back to ``fit.scenario``'s
        values exactly.

    Raises
    ------
    ConfigError
        A fitted key outside ``device`` and ``patient``, or a fit whose scenario differs
        from ``base`` in a key it did not fit (it was made on another scenario).
    """
    when = date or _dt.datetime.now(_dt.UTC).date().isoformat()
    measured = dict(measured or {})
    for key in [p.key for p in fit.parameters] + list(measured):
        if key.split(".", 1)[0] not in IDENTIFIED_SECTIONS:
            raise ConfigError(
                f"free parameter {key} is not a device or patient value: a calibrated "
                f"scenario changes only the {' and '.join(IDENTIFIED_SECTIONS)} tables"
            )
    if isinstance(base, str):
        base_dict = validate(parse_toml(base, "the base scenario text")).model_dump(mode="json")
    else:
        base_dict = base.as_dict()
    expected = fit.scenario.as_dict()
    fitted = {p.key for p in fit.parameters} | set(measured)
    extra = [k for k in _differing_keys(base_dict, expected) if k not in fitted]
    if extra:
        raise ConfigError(
            f"the fit's scenario differs from the base scenario in {extra[0]}, which it did "
            "not fit: write the calibrated scenario from the scenario the fit was made on"
        )
    comments = {p.key: identified_comment(p, log_names, when) for p in fit.parameters}
    for key, why in measured.items():
        comments[key] = "\n".join(
            textwrap.wrap(
                f"# {why}", width=COMMENT_WIDTH, subsequent_indent="#   ", break_on_hyphens=False
            )
        )
    values = {p.key: _lookup(expected, p.key) for p in fit.parameters}
    values.update({key: _lookup(expected, key) for key in measured})
    top = [
        f"# cadel scenario calibrated by `cadel identify` ({when}): only the values marked",
        "# 'identified' or 'measured' below differ from the scenario the logs were fitted",
        "# against.",
    ]
    for ln in header:
        top += textwrap.wrap(
            ln,
            width=COMMENT_WIDTH,
            initial_indent="# ",
            subsequent_indent="#   ",
            break_on_hyphens=False,
        )
        top += [] if ln else ["#"]
    text = None
    if isinstance(base, str):
        text = _edit_in_place(base, values, comments)
        if text is not None:
            text = "\n".join(top) + "\n#\n" + text
            try:
                same = _reads_back(text) == expected
            except ConfigError:
                same = False  # e.g. a table added that the file defines inline
            if not same:
                text = None  # an unusual layout: write the values in full instead
    if text is None:
        text = "\n".join(top) + "\n" + _serialise(expected, comments)
    got = _reads_back(text)
    if got != expected:  # pragma: no cover - a bug of the writer, never a user's input
        diff = _differing_keys(got, expected)
        raise CadelError(
            f"the calibrated scenario does not read back to the fitted values ({diff[:3]})"
        )
    return text


# ---------------------------------------------------------------- checks


def _reads_back(text: str) -> dict[str, Any]:
    return validate(parse_toml(text, "the calibrated scenario")).model_dump(mode="json")


def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    if isinstance(d, Mapping):
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(d, list) and d and all(isinstance(x, Mapping) for x in d):
        for i, x in enumerate(d):
            out.update(_flat(x, f"{prefix}[{i}]"))
    else:
        out[prefix] = d
    return out


def _differing_keys(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[str]:
    fa, fb = _flat(a), _flat(b)
    return [k for k in dict.fromkeys([*fb, *fa]) if fa.get(k, _MISSING) != fb.get(k, _MISSING)]


_MISSING = object()


def _lookup(d: Mapping[str, Any], key: str) -> Any:
    cur: Any = d
    for part in key.split("."):
        cur = cur[part]
    return cur


# ---------------------------------------------------------------- in place


def _split_dotted(key: str) -> list[str]:
    """``a."b.c".d`` -> ``["a", "b.c", "d"]`` (quoted parts kept whole)."""
    parts = re.findall(r'"(?:[^"\\]|\\.)*"|\'[^\']*\'|[^.]+', key)
    return [p.strip().strip("\"'") for p in parts if p.strip()]


def _edit_in_place(text: str, values: Mapping[str, Any], comments: Mapping[str, str]) -> str | None:
    """The scenario text with each key of ``values`` set, its comment above it; None when
    a key's line or table cannot be found unambiguously (the caller writes in full)."""
    lines = text.splitlines()
    table: list[str] | None = []
    found: dict[str, int] = {}
    headers: dict[str, int] = {}
    for i, line in enumerate(lines):
        if _ARRAY_TABLE.match(line):
            table = None  # keys of an array of tables are never device/patient scalars
            continue
        m = _TABLE.match(line)
        if m:
            table = _split_dotted(m.group(1))
            headers.setdefault(".".join(table), i)
            continue
        k = _KEY_LINE.match(line)
        if k and table is not None and not line.lstrip().startswith("#"):
            full = ".".join([*table, *_split_dotted(k.group(2))])
            if full in values:
                if full in found:
                    return None
                found[full] = i
    inserts: dict[int, list[str]] = {}
    for key, value in values.items():
        new = toml_value(value)
        if key in found:
            i = found[key]
            k = _KEY_LINE.match(lines[i])
            assert k is not None  # matched above
            lines[i] = f"{k.group(1)}{k.group(2)}{k.group(3)}{new}{k.group(5)}"
            inserts.setdefault(i, []).extend(k.group(1) + c for c in comments[key].splitlines())
        else:
            parent, _, name = key.rpartition(".")
            if parent not in headers:
                # a table the file does not have (an older scenario: [device.servo]) is
                # added at its end; the caller's read-back refuses an unusual layout
                lines += ["", f"[{parent}]"]
                headers[parent] = len(lines) - 1
            at = headers[parent] + 1
            inserts.setdefault(at, []).extend(
                [*comments[key].splitlines(), f"{_key(name)} = {new}"]
            )
    out: list[str] = []
    for i, line in enumerate(lines):
        out.extend(inserts.get(i, []))
        out.append(line)
    out.extend(inserts.get(len(lines), []))
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------- in full


def toml_value(v: Any) -> str:
    """One value as TOML (floats by ``repr``: they read back bit for bit).

    >>> toml_value([1.5, "a", True])
    '[1.5, "a", true]'
    """
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v).replace("\x7f", "\\u007f")
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise CadelError(f"cannot write {v!r} ({type(v).__name__}) as a TOML value")


def _key(k: str) -> str:
    return k if _BARE_KEY.fullmatch(k) else json.dumps(k)


def _default_comments() -> tuple[list[str], dict[str, list[str]]]:
    """The default file's preamble (without its first line) and, for each key, table and
    array of tables (its first element), the comment lines just above it."""
    lines = default_scenario_text().splitlines()
    pre: list[str] = []
    i = 0
    while i < len(lines) and lines[i].startswith("#"):
        pre.append(lines[i])
        i += 1
    notes: dict[str, list[str]] = {}
    block: list[str] = []
    table: list[str] = []
    for line in lines[i:]:
        s = line.strip()
        if s.startswith("#"):
            block.append(line)
            continue
        if not s:
            block = []
            continue
        a = _ARRAY_TABLE.match(line)
        m = _TABLE.match(line)
        k = _KEY_LINE.match(line)
        if a:
            table = _split_dotted(a.group(1))
            notes.setdefault("[[" + ".".join(table) + "]]", block)
        elif m:
            table = _split_dotted(m.group(1))
            notes.setdefault(".".join(table), block)
        elif k:
            notes.setdefault(".".join([*table, *_split_dotted(k.group(2))]), block)
        block = []
    return pre[1:], notes


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, Mapping) for x in v)


def _serialise(data: Mapping[str, Any], comments: Mapping[str, str]) -> str:
    """Every value of ``data`` as TOML, under the default file's comments."""
    pre, notes = _default_comments()
    default = _flat(
        validate(parse_toml(default_scenario_text(), "the default")).model_dump(mode="json")
    )
    out: list[str] = [*pre]

    def note(path: str, lines: list[str]) -> None:
        lines.extend(notes.get(path, ()))

    def table(
        path: list[str], d: Mapping[str, Any], header: str | None, body: list[str], first: bool
    ) -> None:
        dotted = ".".join(path)
        if header is not None:
            body.append("")
            if header.startswith("[["):
                # an array's comment describes the default elements: only above the
                # first of them, and only when they are the default's
                if first and _same_array(data, default, dotted):
                    note("[[" + dotted + "]]", body)
            else:
                note(dotted, body)
            body.append(header)
        subs = []
        for k, v in d.items():
            if v is None:
                continue  # not set: the schema's default (TOML has no null)
            if isinstance(v, Mapping) or _is_table_array(v):
                subs.append((k, v))
            else:
                key = f"{dotted}.{k}" if dotted else k
                note(key, body)
                if key in comments:
                    body.append(comments[key])
                body.append(f"{_key(k)} = {toml_value(v)}")
        for k, v in subs:
            sub = [*path, k]
            name = ".".join(_key(p) for p in sub)
            if isinstance(v, Mapping):
                table(sub, v, f"[{name}]", body, True)
            else:
                for i, item in enumerate(v):
                    table(sub, item, f"[[{name}]]", body, i == 0)

    table([], data, None, out, True)
    return "\n".join(out).rstrip() + "\n"


def _same_array(data: Mapping[str, Any], default: Mapping[str, Any], dotted: str) -> bool:
    """Whether the array of tables at ``dotted`` holds the default file's elements."""
    mine = {k: v for k, v in _flat(data).items() if k.startswith(dotted + "[")}
    theirs = {k: v for k, v in default.items() if k.startswith(dotted + "[")}
    return mine == theirs
