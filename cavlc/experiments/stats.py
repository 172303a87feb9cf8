"""Statistics of a sweep's results: Wilson intervals, per-cell aggregates, per-variant headlines, paired tests.

Rates are over the samples that ran (error rows are counted apart, never as
successes or failures). A rate's 95% interval is Wilson's score interval

.. math::

    \\frac{\\hat p + \\frac{z^2}{2n} \\pm z \\sqrt{\\frac{\\hat p (1 - \\hat p)}{n} + \\frac{z^2}{4 n^2}}}
         {1 + \\frac{z^2}{n}}

which, unlike the normal approximation, stays inside [0, 1] and is sensible
at 0/n and n/n. Means come with their sample standard deviation and n.

A cell's *mean total time* counts a sample that did not complete as the
scenario's ``max_time`` (a lower bound of its time: the run was cut there),
so that a cell of failures is slow, not missing; a cell is *over 10 s* when
that mean exceeds 10 s. Both the share of such cells and the share of
samples over 10 s or failed are reported (``docs/experiments.md``).

Surrogate safety measures (``docs/model.md`` 8; :data:`SAFETY_MEASURES`), per cell and per variant
(:func:`measure_stats`): the median and the bad tail of each sample's extreme (5th percentile of its least
TTC, THW, PET; 95th of its largest DRAC), the share of samples past the threshold with its Wilson interval
(PET: of the samples with a merge) and the mean time past it; absent from results that predate them.

Paired comparisons: the variants of a cell meet the same initial states for
each sample index (:mod:`cavlc.experiments.plan`), so two variants are compared
pair by pair (:func:`paired_comparisons`): the exact McNemar test on the
discordant pairs (:func:`mcnemar_exact_p`) and Newcombe's hybrid score interval
for the difference of paired proportions (:func:`paired_difference_interval`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

#: z of a two-sided 95% interval.
Z95 = 1.959963984540054
#: The paper's threshold of an acceptable bi-lane total time [s].
TIME_LIMIT_S = 10.0


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of ``successes`` out of ``n``; ``(0, 1)`` when ``n == 0``."""
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"expected 0 <= successes <= n, found successes={successes}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    lo, hi = max(0.0, centre - half), min(1.0, centre + half)
    if successes == 0:
        lo = 0.0
    if successes == n:
        hi = 1.0
    return lo, hi


@dataclass(frozen=True)
class Rate:
    successes: int
    n: int
    rate: float | None  # None when n == 0
    lo: float
    hi: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def rate(values: Sequence[bool | None]) -> Rate:
    """The share of true values among the non-null ones, with its Wilson interval."""
    known = [bool(v) for v in values if v is not None]
    k, n = sum(known), len(known)
    lo, hi = wilson_interval(k, n)
    return Rate(k, n, (k / n) if n else None, lo, hi)


def rate_of(successes: int, n: int) -> Rate:
    lo, hi = wilson_interval(successes, n)
    return Rate(successes, n, (successes / n) if n else None, lo, hi)


@dataclass(frozen=True)
class Mean:
    mean: float | None
    std: float | None  # sample standard deviation (n - 1); None when n < 2
    n: int

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def mean(values: Sequence[float | None]) -> Mean:
    """Mean, sample standard deviation and count of the non-null values."""
    xs = [float(v) for v in values if v is not None and not math.isnan(v)]
    n = len(xs)
    if n == 0:
        return Mean(None, None, 0)
    m = math.fsum(xs) / n
    sd = math.sqrt(math.fsum((x - m) ** 2 for x in xs) / (n - 1)) if n > 1 else None
    return Mean(m, sd, n)


@dataclass(frozen=True)
class Spread:
    """Median and 95th percentile (linear interpolation) of a per-sample quantity, over the samples that
    have it."""

    p50: float | None
    p95: float | None
    n: int


def spread(values: Sequence[float | None]) -> Spread:
    xs = [float(x) for x in values if x is not None and not math.isnan(float(x))]
    if not xs:
        return Spread(None, None, 0)
    p50, p95 = np.percentile(xs, [50.0, 95.0])
    return Spread(float(p50), float(p95), len(xs))


# --------------------------------------------------------------------------- aggregation

Columns = dict[str, list[Any]]

RATE_COLUMNS = ("feasible_first_try", "feasible_within_wait", "completed", "over_10s_or_failed")
MEAN_COLUMNS = (
    "waiting_time_s",
    "total_time_s",
    "min_center_distance_m",
    "max_abs_jerk_mps3",
    "solver_failures",
)


# --------------------------------------------------------------------------- surrogate safety measures


@dataclass(frozen=True)
class SafetyMeasure:
    """One surrogate safety measure of ``results.parquet`` (``docs/model.md`` 8): the column of each
    sample's extreme (its least value, ``kind="min"``, or its largest, ``"max"``), the column of its
    exposure past the threshold (a time [s]; for PET the lane changes), the field of
    ``scenario.safety_measures`` holding the threshold, and whether the share past it is over the
    samples that have a value (PET: those with a merge) rather than over every sample (a sample without
    a TTC never closed in: it is not below any threshold)."""

    name: str
    label: str
    extreme_column: str
    kind: str  # "min" | "max"
    exposure_column: str
    threshold_field: str
    unit: str
    relation: str  # "<" | ">": past the threshold
    over_samples_with_value: bool = False

    @property
    def tail_percentile(self) -> float:
        """5th percentile of a minimum, 95th of a maximum: the bad tail."""
        return 5.0 if self.kind == "min" else 95.0


SAFETY_MEASURES: tuple[SafetyMeasure, ...] = (
    SafetyMeasure("ttc", "TTC", "min_ttc_s", "min", "ttc_below_s", "ttc_s", "s", "<"),
    SafetyMeasure("thw", "THW", "min_thw_s", "min", "thw_below_s", "thw_s", "s", "<"),
    SafetyMeasure("drac", "DRAC", "max_drac_mps2", "max", "drac_above_s", "drac_mps2", "m/s^2", ">"),
    SafetyMeasure("pet", "PET", "min_pet_s", "min", "pet_below", "pet_s", "s", "<", over_samples_with_value=True),
)


@dataclass(frozen=True)
class MeasureStats:
    """A surrogate safety measure over a group of samples (error rows left out):

    - ``median``, ``tail``: the median and the bad tail (5th percentile of a minimum, 95th of a maximum;
      numpy's linear interpolation) of each sample's extreme, over the ``n`` samples that have one;
    - ``past``: the share of samples past the threshold, with its Wilson interval: some time past it
      (``exposure > 0``); for PET some lane change below it, over the samples with a merge only;
    - ``exposure``: mean, std and n of the time past the threshold per sample [s] (PET: of the lane
      changes below it per sample with a merge)."""

    median: float | None
    tail: float | None
    n: int
    past: Rate
    exposure: Mean

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _finite(x: Any) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


def measure_stats(m: SafetyMeasure, cols: Columns, rows: Sequence[int]) -> MeasureStats | None:
    """``m`` over the rows ``rows`` (error rows among them left out); ``None`` when the results have
    neither of its columns (results written before the measures existed)."""
    if m.extreme_column not in cols and m.exposure_column not in cols:
        return None
    ok = [i for i in rows if cols["error"][i] is None]
    extreme, exposure = column(cols, m.extreme_column), column(cols, m.exposure_column)
    xs = [v for i in ok if (v := _finite(extreme[i])) is not None]
    median: float | None = None
    tail: float | None = None
    if xs:
        median, tail = (float(q) for q in np.percentile(xs, [50.0, m.tail_percentile]))
    counted = [i for i in ok if not m.over_samples_with_value or _finite(extreme[i]) is not None]
    amounts = [None if exposure[i] is None else float(exposure[i]) for i in counted]
    return MeasureStats(
        median=median,
        tail=tail,
        n=len(xs),
        past=rate([None if a is None else a > 0 for a in amounts]),
        exposure=mean(amounts),
    )


def safety_measures_of(cols: Columns, rows: Sequence[int]) -> dict[str, MeasureStats] | None:
    """Every measure of :data:`SAFETY_MEASURES` the results have, over ``rows``; ``None``: none."""
    out = {m.name: st for m in SAFETY_MEASURES if (st := measure_stats(m, cols, rows)) is not None}
    return out or None


def thresholds_of(scenario: Any) -> dict[str, float | None]:
    """The thresholds of ``scenario.safety_measures`` by measure name (``None`` where the scenario has
    none: a version before the measures)."""
    sm = getattr(scenario, "safety_measures", None)
    return {m.name: getattr(sm, m.threshold_field, None) for m in SAFETY_MEASURES}


@dataclass(frozen=True)
class CellStats:
    """One (grid cell, variant)."""

    cell: tuple[int, ...]
    axis_values: tuple[float, ...]
    variant: str
    variant_index: int
    samples: int  # rows, errors included
    errors: int
    rates: dict[str, Rate]
    means: dict[str, Mean]
    lane_change_duration: Mean  # over every attempted lane change with a duration
    censored_mean_time_s: float | None  # failed samples count as max_time [s]
    safety_violations: int
    solver_failures: int
    safety_measures: dict[str, MeasureStats] | None = None  # by measure name; None: results without them

    @property
    def over_limit(self) -> bool:
        return self.censored_mean_time_s is not None and self.censored_mean_time_s > TIME_LIMIT_S

    def as_dict(self) -> dict[str, Any]:
        return {
            "cell": list(self.cell),
            "axis_values": list(self.axis_values),
            "variant": self.variant,
            "samples": self.samples,
            "errors": self.errors,
            "rates": {k: r.as_dict() for k, r in self.rates.items()},
            "means": {k: m.as_dict() for k, m in self.means.items()},
            "lane_change_duration_s": self.lane_change_duration.as_dict(),
            "censored_mean_time_s": self.censored_mean_time_s,
            "over_10s": self.over_limit,
            "safety_violations": self.safety_violations,
            "solver_failures": self.solver_failures,
            "safety_measures": (
                None if self.safety_measures is None else {k: m.as_dict() for k, m in self.safety_measures.items()}
            ),
        }


def column(cols: Columns, name: str) -> list[Any]:
    """A column, or nulls where the results predate it (a sweep resumed from an older version)."""
    return cols[name] if name in cols else [None] * len(cols["variant_index"])


def columns_of(table: Any) -> Columns:
    """A pyarrow table as column name -> Python list."""
    return {name: table.column(name).to_pylist() for name in table.column_names}


def cell_stats(cols: Columns, axes: Sequence[str], max_time_s: float) -> list[CellStats]:
    """Aggregate rows by (cell, variant), in the order cells and variants first appear."""
    groups: dict[tuple[tuple[int, ...], int], list[int]] = {}
    for i, (cell, v) in enumerate(zip(cols["cell"], cols["variant_index"], strict=True)):
        groups.setdefault((tuple(cell), int(v)), []).append(i)
    out = []
    for (cell, v), rows in groups.items():

        def pick(name: str, rows: list[int] = rows) -> list[Any]:
            return [cols[name][i] for i in rows]

        ok = [i for i in rows if cols["error"][i] is None]
        times = [(cols["total_time_s"][i] if cols["completed"][i] else max_time_s) for i in ok]
        durations = [d for i in ok for d in (cols["lc_duration_s"][i] or []) if d is not None]
        out.append(
            CellStats(
                cell=cell,
                axis_values=tuple(float(cols[a][rows[0]]) for a in axes),
                variant=str(cols["variant"][rows[0]]),
                variant_index=v,
                samples=len(rows),
                errors=len(rows) - len(ok),
                rates={k: rate(pick(k)) for k in RATE_COLUMNS},
                means={k: mean(pick(k)) for k in MEAN_COLUMNS},
                lane_change_duration=mean(durations),
                censored_mean_time_s=(math.fsum(times) / len(times)) if times else None,
                safety_violations=sum(int(x or 0) for x in pick("safety_violations")),
                solver_failures=sum(int(x or 0) for x in pick("solver_failures")),
                safety_measures=safety_measures_of(cols, rows),
            )
        )
    return out


@dataclass(frozen=True)
class VariantSummary:
    """Headline numbers of one variant over the whole grid."""

    variant: str
    samples: int
    errors: int
    feasible_first_try: Rate
    feasible_within_wait: Rate
    completed: Rate
    samples_over_10s_or_failed: Rate
    samples_within_10s: Rate
    cells_over_10s: Rate  # share of cells whose censored mean time > 10 s
    mean_total_time_s: Mean  # completed samples
    mean_waiting_time_s: Mean
    collisions: int  # safety violations (check_trace) over every sample
    solver_failures: int
    jerk_mps3: Spread = Spread(None, None, 0)  # of each sample's largest CHDV |jerk|
    accel_mps2: Spread = Spread(None, None, 0)  # of each sample's largest CHDV |acceleration|
    comfort_limited: int = 0  # CHDV-steps whose driver's comfort limited the advice
    safety_brakes: int = 0  # CHDV-steps whose driver's safety layer braked
    safety_measures: dict[str, MeasureStats] | None = None  # surrogate safety measures; None: not in results

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in asdict(self).items():
            out[k] = v
        return out


def variant_summaries(cols: Columns, cells: Sequence[CellStats], variants: Sequence[str]) -> list[VariantSummary]:
    out = []
    for vi, name in enumerate(variants):
        rows = [i for i, v in enumerate(cols["variant_index"]) if v == vi]
        ok = [i for i in rows if cols["error"][i] is None]
        vcells = [c for c in cells if c.variant_index == vi and c.censored_mean_time_s is not None]
        over = [bool(cols["over_10s_or_failed"][i]) for i in ok]
        out.append(
            VariantSummary(
                variant=name,
                samples=len(rows),
                errors=len(rows) - len(ok),
                feasible_first_try=rate([cols["feasible_first_try"][i] for i in ok]),
                feasible_within_wait=rate([cols["feasible_within_wait"][i] for i in ok]),
                completed=rate([cols["completed"][i] for i in ok]),
                samples_over_10s_or_failed=rate(over),
                samples_within_10s=rate([not x for x in over]),
                cells_over_10s=rate_of(sum(1 for c in vcells if c.over_limit), len(vcells)),
                mean_total_time_s=mean([cols["total_time_s"][i] for i in ok]),
                mean_waiting_time_s=mean([cols["waiting_time_s"][i] for i in ok]),
                collisions=sum(int(cols["safety_violations"][i] or 0) for i in ok),
                solver_failures=sum(int(cols["solver_failures"][i] or 0) for i in ok),
                jerk_mps3=spread([cols["max_abs_jerk_mps3"][i] for i in ok]),
                accel_mps2=spread([column(cols, "max_abs_accel_mps2")[i] for i in ok]),
                comfort_limited=sum(int(column(cols, "comfort_limited")[i] or 0) for i in ok),
                safety_brakes=sum(int(column(cols, "safety_brakes")[i] or 0) for i in ok),
                safety_measures=safety_measures_of(cols, rows),
            )
        )
    return out


# --------------------------------------------------------------------------- paired comparisons

#: Significance level of the reports' paired tests.
ALPHA = 0.05

#: The outcomes compared between the variants of a sweep, pair by pair: name -> what it says of a sample.
PAIRED_OUTCOMES: dict[str, str] = {
    "feasible_within_wait": "feasible within the wait",
    "completed_within_10s": "completed within 10 s",
}


def mcnemar_exact_p(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value: the exact binomial test of ``only_a`` successes in the
    ``only_a + only_b`` discordant pairs at probability 1/2 (``scipy.stats.binomtest``); 1 when
    there is no discordant pair."""
    if only_a < 0 or only_b < 0:
        raise ValueError(f"expected counts >= 0, found only_a={only_a}, only_b={only_b}")
    if only_a + only_b == 0:
        return 1.0
    from scipy.stats import binomtest  # type: ignore[import-untyped]  # lazily: scipy is heavy

    return min(1.0, float(binomtest(only_a, only_a + only_b, 0.5).pvalue))


def paired_difference_interval(
    both: int, only_a: int, only_b: int, neither: int, z: float = Z95
) -> tuple[float, float]:
    """Interval of the difference of two paired proportions, ``p_A - p_B = (only_a - only_b) / n``.

    Newcombe's hybrid score interval for paired data, method 10 of R. G. Newcombe, "Improved confidence
    intervals for the difference between binomial proportions based on paired data", Statistics in
    Medicine 17 (1998) 2635-2650 (also called the *square-and-add* interval, Fagerland, Lydersen & Laake,
    Statistical Analysis of Contingency Tables, 2017, ch. 8). With ``e, f, g, h`` = ``both, only_a,
    only_b, neither``, ``p1 = (e + f) / n``, ``p2 = (e + g) / n``, ``(l1, u1)`` and ``(l2, u2)`` their
    Wilson intervals (:func:`wilson_interval`)::

        L = (p1 - p2) - sqrt((p1 - l1)^2 - 2 phi (p1 - l1)(u2 - p2) + (u2 - p2)^2)
        U = (p1 - p2) + sqrt((p2 - l2)^2 - 2 phi (p2 - l2)(u1 - p1) + (u1 - p1)^2)

    where ``phi`` estimates the correlation of the pair's two outcomes: with ``A = e h - f g`` and
    ``D = (e + f)(g + h)(e + g)(f + h)``, ``phi = (A - n/2) / sqrt(D)`` if ``A > n/2``, ``0`` if
    ``0 <= A <= n/2``, ``A / sqrt(D)`` if ``A < 0``, and ``0`` if ``D = 0`` (Newcombe's corrected
    ``phi``, as in the published implementations). Being built from Wilson intervals it is sensible
    for small ``n``, stays inside [-1, 1], contains the observed difference and is not degenerate at
    0 discordant pairs (an interval around 0) or at a margin of 0 or n; ``(-1, 1)`` when ``n = 0``.
    """
    counts = (both, only_a, only_b, neither)
    if min(counts) < 0:
        raise ValueError(f"expected counts >= 0, found {counts}")
    n = sum(counts)
    if n == 0:
        return -1.0, 1.0
    p1, p2 = (both + only_a) / n, (both + only_b) / n
    l1, u1 = wilson_interval(both + only_a, n, z)
    l2, u2 = wilson_interval(both + only_b, n, z)
    d = (both + only_a) * (only_b + neither) * (both + only_b) * (only_a + neither)
    a = both * neither - only_a * only_b
    excess = a - n / 2 if a > n / 2 else min(a, 0)  # Newcombe's correction of the correlation
    phi = excess / math.sqrt(d) if d else 0.0

    def root(x: float, y: float) -> float:
        return math.sqrt(max(0.0, x * x + y * y - 2.0 * phi * x * y))

    theta = (only_a - only_b) / n
    lo = theta - root(p1 - l1, u2 - p2)
    hi = theta + root(p2 - l2, u1 - p1)
    return max(-1.0, min(lo, theta)), min(1.0, max(hi, theta))


@dataclass(frozen=True)
class PairedDifference:
    """Variant A against variant B on the same initial states: the pairs (same cell, same sample) in
    which the outcome held for both, only A, only B or neither; the difference of the shares A - B with
    its 95% interval (:func:`paired_difference_interval`) and the exact McNemar p (:func:`mcnemar_exact_p`)."""

    both: int
    only_a: int
    only_b: int
    neither: int
    lo: float
    hi: float
    p_value: float

    @property
    def n(self) -> int:
        return self.both + self.only_a + self.only_b + self.neither

    @property
    def difference(self) -> float | None:
        return (self.only_a - self.only_b) / self.n if self.n else None

    def significant(self, alpha: float = ALPHA) -> bool:
        return self.p_value < alpha

    def swapped(self) -> PairedDifference:
        """The same pairs read as B against A."""
        return PairedDifference(self.both, self.only_b, self.only_a, self.neither, -self.hi, -self.lo, self.p_value)

    def as_dict(self) -> dict[str, Any]:
        return {
            "n": self.n,
            "both": self.both,
            "only_a": self.only_a,
            "only_b": self.only_b,
            "neither": self.neither,
            "difference": self.difference,
            "ci": [self.lo, self.hi],
            "mcnemar_p": self.p_value,
        }


def paired_difference(both: int, only_a: int, only_b: int, neither: int) -> PairedDifference:
    lo, hi = paired_difference_interval(both, only_a, only_b, neither)
    return PairedDifference(both, only_a, only_b, neither, lo, hi, mcnemar_exact_p(only_a, only_b))


def paired_of(pairs: Sequence[tuple[bool, bool]]) -> PairedDifference:
    """The :class:`PairedDifference` of ``(outcome of A, outcome of B)`` pairs."""
    both = sum(1 for a, b in pairs if a and b)
    only_a = sum(1 for a, b in pairs if a and not b)
    only_b = sum(1 for a, b in pairs if b and not a)
    return paired_difference(both, only_a, only_b, len(pairs) - both - only_a - only_b)


@dataclass(frozen=True)
class PairComparison:
    """One outcome, variant ``a`` against variant ``b`` (``a`` the earlier in the sweep file): over the
    whole grid (every pair of every cell) and per cell."""

    outcome: str
    a: str
    b: str
    overall: PairedDifference
    cells: dict[tuple[int, ...], PairedDifference]  # in the order cells first appear in the rows

    def significant_cells(self, alpha: float = ALPHA) -> tuple[int, int]:
        """How many cells differ at ``alpha``: with A higher, with B higher."""
        sig = [d for d in self.cells.values() if d.significant(alpha)]
        return sum(1 for d in sig if d.only_a > d.only_b), sum(1 for d in sig if d.only_b > d.only_a)


@dataclass(frozen=True)
class PairedSummary:
    """The paired comparisons of a sweep; none where the variants of a cell do not share initial states."""

    same_initial_states: bool
    comparisons: list[PairComparison]

    def between(self, outcome: str, a: str, b: str) -> PairedDifference | None:
        """The overall comparison of ``outcome``, read as ``a`` against ``b`` (``None``: not compared)."""
        for c in self.comparisons:
            if c.outcome == outcome and (c.a, c.b) == (a, b):
                return c.overall
            if c.outcome == outcome and (c.a, c.b) == (b, a):
                return c.overall.swapped()
        return None


def paired_value(cols: Columns, outcome: str, i: int) -> bool | None:
    """Row ``i``'s value of a paired outcome (:data:`PAIRED_OUTCOMES`); ``None`` for an error row, as the
    rates leave them out. Completion within 10 s is ``not over_10s_or_failed``, as in the headlines."""
    if cols["error"][i] is not None:
        return None
    if outcome == "feasible_within_wait":
        v = cols["feasible_within_wait"][i]
        return None if v is None else bool(v)
    if outcome == "completed_within_10s":
        v = cols["over_10s_or_failed"][i]
        return None if v is None else not bool(v)
    raise ValueError(f"expected one of {', '.join(PAIRED_OUTCOMES)}, found {outcome!r}")


def paired_comparisons(cols: Columns, variants: Sequence[str]) -> PairedSummary:
    """Every pair of variants, for each of :data:`PAIRED_OUTCOMES`, paired on (cell, sample): the rows of a
    cell's variants with the same sample index meet the same initial states when they have the same seed
    (``sweep.paired_variants``, the default; :mod:`cavlc.experiments.plan`). A pair counts where both rows
    ran without error. If some (cell, sample) has different seeds across its variants, nothing is paired."""
    groups: dict[tuple[tuple[int, ...], int], dict[int, int]] = {}
    for i, (cell, v, s) in enumerate(zip(cols["cell"], cols["variant_index"], cols["sample"], strict=True)):
        groups.setdefault((tuple(int(x) for x in cell), int(s)), {})[int(v)] = i
    same = all(len({cols["seed"][i] for i in rows.values()}) == 1 for rows in groups.values())
    if not same:
        return PairedSummary(False, [])
    out = []
    for outcome in PAIRED_OUTCOMES:
        for ia, ib in itertools.combinations(range(len(variants)), 2):
            by_cell: dict[tuple[int, ...], list[tuple[bool, bool]]] = {}
            for (cell, _), rows in groups.items():
                pairs = by_cell.setdefault(cell, [])
                if ia in rows and ib in rows:
                    a, b = paired_value(cols, outcome, rows[ia]), paired_value(cols, outcome, rows[ib])
                    if a is not None and b is not None:
                        pairs.append((a, b))
            overall = paired_of([p for pairs in by_cell.values() for p in pairs])
            cells = {cell: paired_of(pairs) for cell, pairs in by_cell.items()}
            out.append(PairComparison(outcome, variants[ia], variants[ib], overall, cells))
    return PairedSummary(True, out)
