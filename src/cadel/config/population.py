"""The ``[population]`` table: each patient value of a population study as a distribution.

A population study (issue 14) simulates the scenario's controllers on many patients.
Each patient value is given here as a distribution of the values a therapist meets:

* ``body_mass_kg`` and ``forearm_length_m`` (elbow axis to ulnar styloid, the segment
  "forearm and hand" of Winter's Table 4.1);
* ``mass_fraction``, ``com_fraction`` and ``gyration_fraction``: the segment's mass as
  a fraction of the body mass, and its centre of mass and radius of gyration about the
  elbow (the proximal joint) as fractions of the segment length, from an anthropometric
  table: Winter, *Biomechanics and Motor Control of Human Movement*, 4th ed. (2009),
  Table 4.1, "forearm and hand": 0.022, 0.682 and 0.827 (Dempster's cadaver data as
  Winter tabulates it; :data:`WINTER_FOREARM_HAND`);
* ``joint_damping_nm_s_per_rad``, the passive viscous resistance of the elbow;
* ``anchor_fraction``: where the wrist ring (the cable anchor H) sits, as a fraction of
  the forearm length.

A patient's scenario values follow from them (:func:`patient_values`)::

    patient.forearm_mass_kg      = mass_fraction * body_mass_kg
    patient.com_distance_m       = com_fraction * forearm_length_m
    patient.gyration_radius_m    = gyration_fraction * forearm_length_m
    device.cable.anchor_distance_m = anchor_fraction * forearm_length_m,
                                     rounded to anchor_step_m

A value is a bare number (fixed) or an inline table:

* ``{dist = "normal", mean = M, sd = S, min = A, max = B}``: a normal truncated to
  ``[A, B]``;
* ``{dist = "lognormal", median = M, sigma = S, min = A, max = B}``: ``ln x`` normal
  with mean ``ln M`` and standard deviation ``S``, truncated to ``[A, B]``;
* ``{dist = "uniform", min = A, max = B}``.

Every random distribution names its bounds, and they must lie in the key's physical
range (:data:`QUANTITIES`), so that every draw is a physical value; a patient is then
still checked by ``[patient]``'s bounds and by the planner
(:mod:`cadel.sim.population`), and a refused one is listed with its reason.

``mode = "sample"`` draws ``n`` patients with ``seed``; ``mode = "grid"`` takes every
combination of the values listed in ``[population.grid]`` (the keys not listed there
at the centre of their distribution: the mean of a normal, the median of a lognormal,
the middle of a uniform).

This module is pydantic only (the sampling, with SciPy, is in
:mod:`cadel.sim.population`): reading a scenario imports no numerics.  It must not import
:mod:`cadel.config.schema`, which imports it.

Long module: the table's keys with their physical ranges and reasons, the checks of
every distribution, and the commented block of the default file
(:data:`POPULATION_TOML`) that documents the same keys; split, the defaults, their
bounds and their sources would be read in three places.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictFloat,
    StrictInt,
    model_serializer,
    model_validator,
)

from cadel.config.controllers import show_value

__all__ = [
    "DISTRIBUTION_NAMES",
    "MAX_GRID_VALUES",
    "MAX_PATIENTS",
    "POPULATION_TOML",
    "QUANTITIES",
    "WINTER_FOREARM_HAND",
    "AnthropometricRow",
    "Distribution",
    "GridSection",
    "PopulationSection",
    "Quantity",
    "patient_values",
]


@dataclass(frozen=True)
class AnthropometricRow:
    """One segment of an anthropometric table (fractions, dimensionless).

    Attributes
    ----------
    mass_fraction : float
        Segment mass / body mass.
    com_fraction : float
        Distance of the segment's centre of mass from its proximal joint / segment length.
    gyration_fraction : float
        Radius of gyration about the proximal joint / segment length.
    source : str
        The table, its edition and row.
    """

    mass_fraction: float
    com_fraction: float
    gyration_fraction: float
    source: str


#: Winter (2009), Table 4.1, row "forearm and hand" (segment: elbow axis to ulnar
#: styloid): mass 0.022 of the body mass, centre of mass 0.682 of the segment length
#: from the elbow, radius of gyration about the proximal end (the elbow) 0.827.  The
#: row is consistent with the parallel-axis theorem: its radius about the centre of
#: mass, 0.468, gives sqrt(0.468^2 + 0.682^2) = 0.827.
WINTER_FOREARM_HAND = AnthropometricRow(
    mass_fraction=0.022,
    com_fraction=0.682,
    gyration_fraction=0.827,
    source=(
        "Winter (2009), Biomechanics and Motor Control of Human Movement, 4th ed., "
        "Table 4.1, forearm and hand"
    ),
)

#: Most patients of one population: 100,000.  One study simulates every patient under
#: every controller: 1e5 patients x 10 controllers of the 50 s default cycle at 1 kHz is
#: 5e10 controller steps, hours on a 2-core machine; more is a typo, not a study.
MAX_PATIENTS = 100_000
#: Most values of one key on the grid: 100 (a sweep of a single key at 1 % steps).
MAX_GRID_VALUES = 100
#: Widest lognormal, sigma of ln x: 3 (a factor e^3 = 20 per standard deviation).
#: Wider, the truncated distribution is in effect log-uniform between its bounds.
MAX_LOG_SIGMA = 3.0

DISTRIBUTION_NAMES: tuple[str, ...] = ("normal", "lognormal", "uniform")


@dataclass(frozen=True)
class Quantity:
    """A key of the population table: its physical range and the reason for it.

    ``low_open``: the range excludes ``low`` (``(low, high]``), else ``[low, high]``.
    """

    key: str
    unit: str
    low: float
    high: float
    low_open: bool
    reason: str

    def contains(self, v: float) -> bool:
        """Whether ``v`` lies in the key's physical range."""
        above = v > self.low if self.low_open else v >= self.low
        return above and v <= self.high

    @property
    def range_text(self) -> str:
        """``(0.1, 0.5]`` or ``[0, 10]``, as an error sentence writes it."""
        return f"{'(' if self.low_open else '['}{self.low:g}, {self.high:g}]"


#: The keys of a patient, in the order their random streams are spawned (never
#: reorder: the same seed must give the same patients), with their physical ranges.
QUANTITIES: tuple[Quantity, ...] = (
    Quantity(
        "body_mass_kg",
        "kg",
        20.0,
        250.0,
        False,
        "a child of 20 kg to the heaviest adult; the forearm mass it gives is then "
        "checked against patient.forearm_mass_kg's 0.2-5 kg",
    ),
    Quantity(
        "forearm_length_m",
        "m",
        0.1,
        0.5,
        True,
        "patient.forearm_length_m's range",
    ),
    Quantity(
        "mass_fraction",
        "",
        0.0,
        0.1,
        True,
        "a fraction of the body mass; every table gives forearm and hand about 0.02",
    ),
    Quantity(
        "com_fraction",
        "",
        0.0,
        1.5,
        True,
        "a fraction of the forearm length; the hand's mass lies beyond the wrist, "
        "patient.com_distance_m may exceed the forearm length by at most 0.1 m",
    ),
    Quantity(
        "gyration_fraction",
        "",
        0.0,
        2.0,
        True,
        "a fraction of the forearm length; patient.gyration_radius_m is at most 0.6 m",
    ),
    Quantity(
        "joint_damping_nm_s_per_rad",
        "N*m*s/rad",
        0.0,
        10.0,
        False,
        "patient.joint_damping_nm_s_per_rad's range",
    ),
    Quantity(
        "anchor_fraction",
        "",
        0.0,
        1.0,
        True,
        "the anchor lies on the forearm: device.cable.anchor_distance_m <= "
        "patient.forearm_length_m",
    ),
)
_QUANTITY = {q.key: q for q in QUANTITIES}


class _Table(BaseModel):
    # the same configuration as cadel.config.schema._Section (which this module cannot
    # import): unknown keys are errors, values are frozen, no inf or nan
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


#: The parameters each distribution takes, in the order a dump writes them.
_PARAMETERS: dict[str, tuple[str, ...]] = {
    "fixed": ("value",),
    "normal": ("mean", "sd", "min", "max"),
    "lognormal": ("median", "sigma", "min", "max"),
    "uniform": ("min", "max"),
}


class Distribution(_Table):
    """One patient value: fixed, or a truncated normal, a truncated lognormal, a uniform.

    Written in TOML as a bare number (fixed) or an inline table
    ``{dist = "normal", mean = 0.26, sd = 0.02, min = 0.20, max = 0.32}``; which
    parameters a ``dist`` takes, and the bounds of each key, are checked by
    :class:`PopulationSection` (which knows the key, so that an error names it).
    """

    #: "fixed" is what a bare number becomes; a table may also write it with ``value``.
    dist: Literal["fixed", "normal", "lognormal", "uniform"]
    value: StrictFloat | None = None
    mean: StrictFloat | None = None
    #: Standard deviation of the normal before truncation, >= 0 (0: the mean itself).
    sd: StrictFloat | None = Field(None, ge=0)
    #: Median of a lognormal, > 0 (the logarithm's mean is ln median).
    median: StrictFloat | None = Field(None, gt=0)
    #: Standard deviation of ln x of a lognormal, 0..MAX_LOG_SIGMA.
    sigma: StrictFloat | None = Field(None, ge=0, le=MAX_LOG_SIGMA)
    min: StrictFloat | None = None
    max: StrictFloat | None = None

    @model_serializer
    def _as_written(self) -> float | dict[str, Any]:
        # a fixed value dumps as the bare number, a distribution as its own parameters
        # (no None: a dump is written back as TOML, which has no null)
        if self.dist == "fixed" and self.value is not None:
            return self.value
        out: dict[str, Any] = {"dist": self.dist}
        for name in _PARAMETERS[self.dist]:
            if getattr(self, name) is not None:
                out[name] = getattr(self, name)
        return out

    @property
    def centre(self) -> float:
        """The value a grid holds a key at: the fixed value, the mean of a normal, the
        median of a lognormal, the middle of a uniform (validated parameters)."""
        if self.dist == "fixed":
            return _float(self.value)
        if self.dist == "normal":
            return _float(self.mean)
        if self.dist == "lognormal":
            return _float(self.median)
        return 0.5 * (_float(self.min) + _float(self.max))

    @property
    def support(self) -> tuple[float, float]:
        """``(low, high)``: the interval every draw lies in."""
        if self.dist == "fixed":
            return (_float(self.value), _float(self.value))
        return (_float(self.min), _float(self.max))


def _float(v: float | None) -> float:
    if v is None:  # only on an unvalidated distribution: PopulationSection checks
        raise ValueError("a distribution parameter is missing")
    return float(v)


def _as_distribution(v: Any) -> Any:
    """A bare number is a fixed value; a table is validated as a :class:`Distribution`."""
    if isinstance(v, (bool, str)):
        hint = ""
        if isinstance(v, str) and v in DISTRIBUTION_NAMES:
            hint = f" or a table such as {{dist = {v!r}, ...}}"
        raise ValueError(f"must be a number{hint}, got {show_value(v)}")
    if isinstance(v, (int, float)):
        try:
            x = float(v)
        except OverflowError:  # an integer beyond the largest float
            x = math.inf
        if not math.isfinite(x):
            raise ValueError(f"must be a finite number, got {show_value(v)}")
        return {"dist": "fixed", "value": x}
    if isinstance(v, (list, tuple)):
        raise ValueError(
            "must be a number or a table such as {dist = 'normal', mean = ..., sd = ..., "
            f"min = ..., max = ...}}, got {show_value(list(v))}"
        )
    return v


#: A patient value: a number, or a distribution table.
PatientValue = Annotated[Distribution, BeforeValidator(_as_distribution)]

#: The values of one key on the grid: at most MAX_GRID_VALUES numbers.
_GridValues = tuple[StrictFloat, ...]


def _grid_values() -> Any:
    return Field((), max_length=MAX_GRID_VALUES)


class GridSection(_Table):
    """``[population.grid]``: the values of each key swept in ``mode = "grid"``.

    A key listed here takes each of its values, every combination of the listed keys
    (the Cartesian product, the last key in :data:`QUANTITIES` order varying fastest);
    a key not listed (an empty list) stays at the centre of its distribution.
    """

    body_mass_kg: _GridValues = _grid_values()
    forearm_length_m: _GridValues = _grid_values()
    mass_fraction: _GridValues = _grid_values()
    com_fraction: _GridValues = _grid_values()
    gyration_fraction: _GridValues = _grid_values()
    joint_damping_nm_s_per_rad: _GridValues = _grid_values()
    anchor_fraction: _GridValues = _grid_values()

    def listed(self) -> dict[str, tuple[float, ...]]:
        """The keys with values, in :data:`QUANTITIES` order."""
        return {q.key: getattr(self, q.key) for q in QUANTITIES if getattr(self, q.key)}

    @property
    def size(self) -> int:
        """Patients of the grid: the product of the listed keys' value counts."""
        return math.prod(len(v) for v in self.listed().values())


class PopulationSection(_Table):
    """The ``[population]`` table (defaults: :data:`POPULATION_TOML`, the default file's).

    See the module docstring for the keys and how a patient follows from them.
    """

    #: "sample": n patients drawn with seed; "grid": every combination of [population.grid].
    mode: Literal["sample", "grid"] = "sample"
    #: Patients drawn in "sample" mode, 1..MAX_PATIENTS.
    n: StrictInt = Field(300, ge=1, le=MAX_PATIENTS)
    #: Seed of the draws: numpy's SeedSequence takes an integer >= 0 (as simulation.seed).
    seed: StrictInt = Field(0, ge=0, le=2**64 - 1)
    #: Patients ``cadel simulate`` ranks the controllers over (the first rank_n draws of
    #: seed), 0..MAX_PATIENTS; 0 ranks on the nominal patient only.
    rank_n: StrictInt = Field(300, ge=0, le=MAX_PATIENTS)
    body_mass_kg: PatientValue = Distribution(
        dist="normal", mean=73.0, sd=12.0, min=45.0, max=120.0
    )
    forearm_length_m: PatientValue = Distribution(
        dist="normal", mean=0.26, sd=0.02, min=0.20, max=0.32
    )
    mass_fraction: PatientValue = Distribution(
        dist="fixed", value=WINTER_FOREARM_HAND.mass_fraction
    )
    com_fraction: PatientValue = Distribution(dist="fixed", value=WINTER_FOREARM_HAND.com_fraction)
    gyration_fraction: PatientValue = Distribution(
        dist="fixed", value=WINTER_FOREARM_HAND.gyration_fraction
    )
    joint_damping_nm_s_per_rad: PatientValue = Distribution(
        dist="lognormal", median=0.05, sigma=0.5, min=0.01, max=0.5
    )
    anchor_fraction: PatientValue = Distribution(dist="uniform", min=0.92, max=1.0)
    #: The anchor is rounded to this step [m], 1 mm .. 5 cm: the plant's cable geometry
    #: is common to a batch, so each distinct anchor is one simulation batch.  5 mm: the
    #: ring's place on the wrist is not known better (the strap sits on soft tissue),
    #: and it changes the lever arm of the cable by 2 % of a 0.25 m anchor at most.
    anchor_step_m: StrictFloat = Field(0.005, ge=0.001, le=0.05)
    grid: GridSection = GridSection(
        body_mass_kg=(55.0, 73.0, 95.0), forearm_length_m=(0.23, 0.26, 0.29)
    )

    def distribution(self, key: str) -> Distribution:
        """The distribution of a key of :data:`QUANTITIES`."""
        if key not in _QUANTITY:
            raise KeyError(key)
        d: Distribution = getattr(self, key)
        return d

    @model_validator(mode="after")
    def _distributions_in_range(self) -> PopulationSection:
        for q in QUANTITIES:
            _check_distribution(q, getattr(self, q.key))
        for key, values in self.grid.listed().items():
            q = _QUANTITY[key]
            for i, v in enumerate(values):
                if not q.contains(v):
                    raise ValueError(
                        f"population.grid.{key}[{i}] must lie in {q.range_text}"
                        f"{' ' + q.unit if q.unit else ''} ({q.reason}), got {show_value(v)}"
                    )
            if len(set(values)) != len(values):
                raise ValueError(
                    f"population.grid.{key} must list each value once, got {show_value(list(values))}"
                )
        size = self.grid.size
        if self.mode == "grid" and not self.grid.listed():
            raise ValueError(
                "population.grid must list the values of at least one key for "
                "population.mode = 'grid' (e.g. forearm_length_m = [0.23, 0.26, 0.29]), got none"
            )
        if self.mode == "grid" and size > MAX_PATIENTS:
            counts = " x ".join(str(len(v)) for v in self.grid.listed().values())
            raise ValueError(
                f"population.grid must give at most {MAX_PATIENTS} patients (the most of "
                f"one population), got {counts} = {size}"
            )
        return self


def _check_distribution(q: Quantity, d: Distribution) -> None:
    """Raise ``ValueError`` naming ``population.KEY.PARAM`` for a parameter that is
    missing, not used by its ``dist``, or out of the key's range or order."""
    name = f"population.{q.key}"
    takes = _PARAMETERS[d.dist]
    unit = f" {q.unit}" if q.unit else ""
    if d.dist == "fixed":
        if d.value is None:
            raise ValueError(f"{name}.value is required for dist = 'fixed'")
        extra = [
            p for p in ("mean", "sd", "median", "sigma", "min", "max") if getattr(d, p) is not None
        ]
        if extra:
            raise ValueError(
                f"{name}.{extra[0]} is not a parameter of dist = 'fixed' (it takes value only)"
            )
        if not q.contains(d.value):
            raise ValueError(
                f"{name} must lie in {q.range_text}{unit} ({q.reason}), got {show_value(d.value)}"
            )
        return
    listed = ", ".join(takes[:-1]) + " and " + takes[-1]
    for p in ("value", "mean", "sd", "median", "sigma", "min", "max"):
        given = getattr(d, p) is not None
        if p in takes and not given:
            raise ValueError(f"{name}.{p} is required for dist = {d.dist!r} (it takes {listed})")
        if p not in takes and given:
            raise ValueError(
                f"{name}.{p} is not a parameter of dist = {d.dist!r} (it takes {listed})"
            )
    lo, hi = _float(d.min), _float(d.max)
    for p, v in (("min", lo), ("max", hi)):
        if not q.contains(v):
            raise ValueError(
                f"{name}.{p} must lie in {q.range_text}{unit} ({q.reason}), got {show_value(v)}"
            )
    if lo > hi:
        raise ValueError(f"{name}.min must be <= {name}.max ({hi:g}), got {show_value(lo)}")
    if d.dist == "normal":
        mean = _float(d.mean)
        if not lo <= mean <= hi:
            raise ValueError(
                f"{name}.mean must lie within its bounds [min, max] = [{lo:g}, {hi:g}], "
                f"got {show_value(mean)}"
            )
        width = q.high - q.low
        if _float(d.sd) > width:
            raise ValueError(
                f"{name}.sd must be <= {width:g}{unit}, the width of the key's range "
                f"{q.range_text} (a wider normal truncated to its bounds is in effect "
                f"uniform: write dist = 'uniform'), got {show_value(d.sd)}"
            )
    if d.dist == "lognormal":
        if lo <= 0:
            raise ValueError(
                f"{name}.min must be > 0 for dist = 'lognormal' (ln x must exist), got {show_value(lo)}"
            )
        median = _float(d.median)
        if not lo <= median <= hi:
            raise ValueError(
                f"{name}.median must lie within its bounds [min, max] = [{lo:g}, {hi:g}], "
                f"got {show_value(median)}"
            )


#: Significant digits of a patient's values: the ``--set`` line that re-runs a patient
#: is short and reads back the very same floats (a draw moves by 5e-6 relative at most).
PATIENT_DIGITS = 6


def rounded(v: float) -> float:
    """``v`` to :data:`PATIENT_DIGITS` significant digits (``1.60611 -> 1.60611``).

    >>> rounded(0.022 * 73.0)
    1.606
    """
    return float(f"{v:.{PATIENT_DIGITS}g}")


def patient_values(
    body_mass_kg: float,
    forearm_length_m: float,
    mass_fraction: float,
    com_fraction: float,
    gyration_fraction: float,
    anchor_fraction: float,
    anchor_step_m: float,
) -> dict[str, float]:
    """A patient's scenario values [SI] from the population keys.

    The forearm mass, centre of mass and radius of gyration are the table's fractions
    of the body mass and the forearm length; the anchor is ``anchor_fraction`` of the
    forearm length rounded to ``anchor_step_m``, one step less where the rounding would
    put it beyond the forearm (``device.cable.anchor_distance_m <=
    patient.forearm_length_m``).  Each value to :data:`PATIENT_DIGITS` digits.

    Returns
    -------
    dict
        ``forearm_mass_kg``, ``com_distance_m``, ``gyration_radius_m`` and
        ``anchor_distance_m``.

    Examples
    --------
    Winter's fractions (Table 4.1) for a 73 kg body and a 0.26 m forearm:

    >>> v = patient_values(73.0, 0.26, 0.022, 0.682, 0.827, 0.96, 0.005)
    >>> v["forearm_mass_kg"], v["com_distance_m"], v["gyration_radius_m"], v["anchor_distance_m"]
    (1.606, 0.17732, 0.21502, 0.25)
    """
    steps = round(anchor_fraction * forearm_length_m / anchor_step_m)
    anchor = rounded(steps * anchor_step_m)
    if anchor > forearm_length_m:
        anchor = rounded((steps - 1) * anchor_step_m)
    return {
        "forearm_mass_kg": rounded(mass_fraction * body_mass_kg),
        "com_distance_m": rounded(com_fraction * forearm_length_m),
        "gyration_radius_m": rounded(gyration_fraction * forearm_length_m),
        "anchor_distance_m": anchor,
    }


#: The ``[population]`` table of the default scenario file, as appended to
#: ``default.toml`` (tests check that the two agree and that it gives the defaults).
POPULATION_TOML = """\
[population]
# Patients of a population study: each patient value below is a distribution, sampled
# with a seed ("sample") or swept ("grid").  A value is a bare number (fixed) or a table:
#   {dist = "normal", mean, sd, min, max}        a normal truncated to [min, max]
#   {dist = "lognormal", median, sigma, min, max} ln x normal (mean ln median, sd sigma),
#                                                 truncated to [min, max]
#   {dist = "uniform", min, max}
# A patient's [patient] values follow from them: forearm_mass_kg = mass_fraction *
# body_mass_kg, com_distance_m = com_fraction * forearm_length_m, gyration_radius_m =
# gyration_fraction * forearm_length_m, and device.cable.anchor_distance_m =
# anchor_fraction * forearm_length_m (rounded to anchor_step_m).  Every patient is then
# checked by [patient]'s bounds and by the planner (range of motion, speed, a slack
# cable); a refused one is listed with its reason and never simulated.  The keys are
# drawn independently (a simplification: in people, length and mass correlate).
# "sample": n patients drawn with seed; "grid": every combination of [population.grid]
# (the keys not listed there at the centre of their distribution).
mode = "sample"
# Patients drawn in "sample" mode (1-100000): 300 give a p95 within about 1.3
# percentile points (the binomial standard error of p95 over 300 draws).
n = 300
# Seed of the draws (an integer >= 0): the same seed gives the same patients, and the
# first k patients of a larger n are the same k patients.
seed = 0
# Patients `cadel simulate` ranks its controllers over (0-100000): the first rank_n
# draws of seed, each controller judged by its 95th-percentile patient, the nominal
# patient's table kept beside; 0 ranks on the nominal patient only.  300, as n (the
# 95th percentile is then the 15th-worst patient), add about 15 s to `cadel simulate`
# on two cores (3010 cycle simulations); `cadel study` runs the full population.
rank_n = 300
# Body mass [kg]: mean 73 kg, the body of [patient]'s forearm (2.2 % of 73 kg = 1.6 kg,
# Winter 2009); the sd of 12 kg and the bounds 45-120 kg are an assumed adult spread,
# not from a table.
body_mass_kg = {dist = "normal", mean = 73.0, sd = 12.0, min = 45.0, max = 120.0}
# Forearm length [m], elbow axis to ulnar styloid (the "forearm and hand" segment of
# Winter's Table 4.1): mean 0.26 m, [patient]'s forearm_length_m; the sd of 0.02 m and
# the bounds 0.20-0.32 m are an assumed adult spread, not from a table.
forearm_length_m = {dist = "normal", mean = 0.26, sd = 0.02, min = 0.20, max = 0.32}
# Winter (2009), Biomechanics and Motor Control of Human Movement, 4th ed., Table 4.1,
# "forearm and hand" (Dempster's cadaver data): segment mass 0.022 of the body mass,
# centre of mass 0.682 of the segment length from the elbow, radius of gyration about
# the elbow (the proximal end) 0.827 of the segment length.  For 73 kg and 0.26 m: 1.606
# kg, l_c = 0.1773 m, rho = 0.2150 m ([patient] has rho = 0.215 m, but l_c = 0.15 m).
mass_fraction = 0.022
com_fraction = 0.682
gyration_fraction = 0.827
# Passive damping of the elbow [N*m*s/rad]: median 0.05, [patient]'s relaxed adult; a
# relaxed joint's viscosity is small and poorly known, so the spread is wide and assumed
# (sigma 0.5 of ln x: a factor 1.65 per sd) within 0.01-0.5 (a spastic elbow, a few
# N*m*s/rad, is another population).
joint_damping_nm_s_per_rad = {dist = "lognormal", median = 0.05, sigma = 0.5, min = 0.01, max = 0.5}
# Anchor H (the wrist ring) as a fraction of the forearm length: [device.cable]'s 0.25 m
# on a 0.26 m forearm is 0.96; the ring sits within 2 cm proximal of the styloid
# (0.92-1.0 of 0.26 m), an assumed placement spread.
anchor_fraction = {dist = "uniform", min = 0.92, max = 1.0}
# The anchor is rounded to this step [m] (0.001-0.05): the cable geometry is common to
# one simulation batch, so the patients are grouped by anchor, one batch per value.  5
# mm: the ring's place on the wrist is not known better.
anchor_step_m = 0.005

[population.grid]
# "grid" mode: each key listed here takes each of its values (at most 100), in every
# combination (the last key of the [population] order varying fastest); the other keys
# (mass_fraction, com_fraction, gyration_fraction, joint_damping_nm_s_per_rad,
# anchor_fraction may be listed too) stay at the centre of their distribution.  Three
# body masses and forearm lengths about the default patient's, 9 patients.
body_mass_kg = [55.0, 73.0, 95.0]
forearm_length_m = [0.23, 0.26, 0.29]
"""
