"""Statistics of a sweep's results: Wilson intervals, per-cell aggregates, per-variant headlines.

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
"""

from __future__ import annotations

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
            )
        )
    return out
