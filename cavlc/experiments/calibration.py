"""Calibration of the model's two free parameters to two of the paper's numbers.

The paper fixes neither the initial headway policy (assumption 1 only says it
depends on the initial speed) nor how much narrower an inactive CHDV's input
range is. Both are calibrated on the feasibility sweep of Figure 7
(``scenarios/fig7_feasibility.yaml``) to the paper's feasibility with **100%
active** CHDVs (0.94) and with **0% active** CHDVs (0.35):

- the headway's ``traffic.headway.time_gap`` ``T``;
- the inactive half-range ``r`` (``cooperation.inactive.a_max = r``,
  ``cooperation.inactive.d_max = -r``).

The 100%-active feasibility uses no inactive profile, so it depends on ``T``
only; but it is flat (about 0.92-0.95) over a wide range of ``T``, so it
cannot fix ``T`` alone. The 0%-active feasibility depends on both. The
calibration therefore evaluates a grid: F100(T) for each ``T`` and F0(T, r)
for each pair; it takes the ``T`` that minimises ``(F100 - 0.94)^2 + m^2``,
where ``m`` is how far F0 stays from 0.35 over the r grid at that ``T`` (0
when the grid brackets it; ties: the smaller ``T``), then finds ``r`` at that
``T`` by bisection on F0 between the grid values that bracket 0.35.
Feasibility is the share of samples feasible within the waiting limit; a
sweep's seeds depend only on the cell and the sample (paired variants), so
every estimate is a deterministic function of the parameters and the
calibration is repeatable. The paper's other numbers (50% FHDV, 50% PHDV,
the bi-lane and location shares) are then *predicted*.
"""

from __future__ import annotations

import dataclasses
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from cavlc.core.config import Scenario
from cavlc.experiments.executors import run_sweep
from cavlc.experiments.plan import SweepError, plan_sweep
from cavlc.scenario.fields import set_path

#: The paper's numbers the calibration aims at (its Figure 7 text).
TARGET_100 = 0.94
TARGET_0 = 0.35

Overrides = dict[str, float]

#: The band of time gaps ``T`` [s] a calibration may search (issue 13; docs/model.md section 7):
#: the effective time gap of point 1's generator floor (0.5 s, SUMO SSM's TGAP) up to a light
#: 2 s (ISO 15622 ACC settings from 0.8 s; CACC field tests at 0.6-1.1 s, Milanes et al. 2013;
#: the IDM's published 1.5 s). A value outside is refused: a fit that needs a jam spacing at
#: freeway speed is a finding, not a default.
PLAUSIBLE_TIME_GAP_S = (0.5, 2.0)

#: The calibration behind the defaults in :mod:`cavlc.core.config` (``Headway.time_gap_s``,
#: ``INACTIVE_RANGE_MPS2``) and the one reading chosen by fit: ``cavlc calibrate`` on the shipped
#: ``fig7_feasibility.yaml`` under the defaults (the plausible preset; 8 x 8 grid, waiting limit 4 s),
#: 10 samples per cell (640 runs per evaluation), grid T in {0.5, 0.6, 0.8, 1.0, 1.2, 1.5} s x r in
#: {0.1, 0.25, 0.5, 0.75, 1.0, 1.5} m/s^2, at commit bbddbe9. The command exits 1, "not calibrated":
#: F100 = 0.938..0.997 brackets its target between the first two T, but F0 >= 0.522 does not. ``how``
#: says what each value is; ``achieved`` is the feasibility at the shipped value in that run.
CALIBRATED: tuple[dict[str, object], ...] = (
    {
        "parameter": "traffic.headway.time_gap",
        "value": 0.5,
        "unit": "s",
        "target": "feasibility, 100% active",
        "paper": TARGET_100,
        "achieved": 0.9375,
        "n": 640,
        "how": "the plausible band's dense edge, the grid value closest to the target (F100 rises from "
        "0.938 at 0.5 s, 0.953 at 0.6 s, to 0.997 at 1.5 s)",
    },
    {
        "parameter": "cooperation.inactive.a_max = -d_max (INACTIVE_RANGE_MPS2)",
        "value": 0.25,
        "unit": "m/s^2",
        "target": "feasibility, 0% active",
        "paper": TARGET_0,
        "achieved": 0.5688,
        "n": 640,
        "how": "chosen, not fitted: the target is out of reach at T = 0.5 s (F0 falls with r to 0.522 at "
        "r = 0.1 m/s^2); 0.25 is kept as advice an inactive driver still takes (5% of the active range)",
    },
    {
        "parameter": "reading fifty_percent",
        "value": "FHDVs",
        "unit": "",
        "target": "bi-lane share > 10 s, 50/50 and 50/100",
        "paper": "0.42, 0.33",
        "achieved": "see the reproduction",
        "n": 0,
        "how": "chosen by fit among Figure 7's two 50% patterns (the text rules out the near pair: "
        "docs/experiments.md, readings)",
    },
)


@dataclass(frozen=True)
class Evaluation:
    value: float  # the parameter tried
    rate: float  # feasibility within the wait
    n: int  # samples


@dataclass(frozen=True)
class Calibration:
    """The grid evaluated and the pair chosen."""

    samples: int  # per cell
    cells: int
    f100: tuple[Evaluation, ...]  # value = T
    f0: tuple[tuple[float, Evaluation], ...]  # (T, evaluation with value = r)
    refinement: tuple[Evaluation, ...]  # F0(r) at the chosen T
    time_gap_s: float
    inactive_range_mps2: float
    f100_rate: float
    f0_rate: float
    base_overrides: tuple[tuple[str, float], ...] = ()  # e.g. a TCAV acceleration reading
    f100_bracketed: bool = True  # the T grid's F100 reaches the target from both sides
    f0_bracketed: bool = True  # at the chosen T, the r grid's F0 does

    @property
    def bracketed(self) -> bool:
        """Both targets lie within what the grids reach: a calibration, not a grid edge."""
        return self.f100_bracketed and self.f0_bracketed

    def misses(self) -> tuple[str, ...]:
        """What the grids did not bracket, one sentence each (empty when calibrated)."""
        out = []
        if not self.f100_bracketed:
            rates = [e.rate for e in self.f100]
            grid = [e.value for e in self.f100]
            out.append(
                f"F100 = {TARGET_100} is not bracketed: over T = {min(grid):g}..{max(grid):g} s, F100 = "
                f"{min(rates):.3f}..{max(rates):.3f}; T = {self.time_gap_s:g} s is the closest grid value, not a fit"
            )
        if not self.f0_bracketed:
            at_t = [e for t, e in self.f0 if t == self.time_gap_s]
            rates = [e.rate for e in at_t] + [e.rate for e in self.refinement]
            grid = [e.value for e in at_t]
            out.append(
                f"F0 = {TARGET_0} is not bracketed at T = {self.time_gap_s:g} s: over r = {min(grid):g}.."
                f"{max(grid):g} m/s^2, F0 = {min(rates):.3f}..{max(rates):.3f}; r = {self.inactive_range_mps2:g} "
                "m/s^2 is the closest grid value, not a fit"
            )
        return tuple(out)

    def overrides(self) -> Overrides:
        return {**_time_gap(self.time_gap_s), **_inactive_range(self.inactive_range_mps2)}


def _time_gap(value: float) -> Overrides:
    return {"traffic.headway.time_gap": value}


def _inactive_range(value: float) -> Overrides:
    return {"cooperation.inactive.a_max": value, "cooperation.inactive.d_max": -value}


def with_overrides(scenario: Scenario, overrides: Overrides) -> Scenario:
    for path, value in overrides.items():
        scenario, count = set_path(scenario, path, value)
        if count == 0:
            raise SweepError(f"calibration: {path!r} matches no field of {scenario.name!r}")
    return scenario


def feasibility(
    sweep: Scenario, variant: str, overrides: Overrides, *, samples: int, workers: int | None = None
) -> tuple[float, int]:
    """Share of samples of ``variant`` feasible within the wait, over the sweep's grid."""
    if sweep.sweep is None:
        raise SweepError(f"scenario {sweep.name!r}: expected a sweep, found a single scenario")
    chosen = [v for v in sweep.sweep.variants if v.name == variant]
    if not chosen:
        names = ", ".join(v.name for v in sweep.sweep.variants)
        raise SweepError(f"calibration: expected a variant {variant!r} in {sweep.name!r}, found {names}")
    reduced = dataclasses.replace(
        with_overrides(sweep, overrides),
        sweep=dataclasses.replace(sweep.sweep, variants=tuple(chosen), samples=samples),
    )
    with tempfile.TemporaryDirectory(prefix="cavlc-calibration-") as tmp:
        run = run_sweep(plan_sweep(reduced), Path(tmp), workers=workers)
        rows = [r for r in run.results.to_pylist() if r.get("error") is None]
    n = len(rows)
    return (sum(1 for r in rows if r["feasible_within_wait"]) / n if n else 0.0), n


def bisect(
    rate_of: Callable[[float], tuple[float, int]], lo: float, hi: float, target: float, iterations: int
) -> tuple[float, float, tuple[Evaluation, ...]]:
    """The parameter in [lo, hi] whose (increasing) rate is closest to ``target``, by bisection.

    Returns ``(value, rate, evaluations)``; the ends are evaluated too, and the
    best point seen is returned.
    """
    seen: list[Evaluation] = []

    def evaluate(x: float) -> float:
        rate, n = rate_of(x)
        seen.append(Evaluation(x, rate, n))
        return rate

    r_lo, r_hi = evaluate(lo), evaluate(hi)
    if not r_lo <= target <= r_hi:
        best = min(seen, key=lambda e: abs(e.rate - target))
        return best.value, best.rate, tuple(seen)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        r_mid = evaluate(mid)
        if r_mid < target:
            lo = mid
        else:
            hi = mid
    best = min(seen, key=lambda e: (abs(e.rate - target), e.value))
    return best.value, best.rate, tuple(seen)


def calibrate(
    fig7: Scenario,
    *,
    samples: int = 10,
    time_gaps_s: Sequence[float] = (0.5, 0.6, 0.8, 1.0, 1.2, 1.5),
    inactive_ranges_mps2: Sequence[float] = (0.1, 0.25, 0.5, 0.75, 1.0, 1.5),
    refine_iterations: int = 5,
    workers: int | None = None,
    base_overrides: Overrides | None = None,
    progress: Callable[[str], None] | None = None,
) -> Calibration:
    """Calibrate (T, r) to F100 = 0.94 and F0 = 0.35 (see the module docstring)."""
    say = progress or (lambda _: None)
    if fig7.sweep is None:
        raise SweepError(f"scenario {fig7.name!r}: expected the feasibility sweep, found a single scenario")
    lo_t, hi_t = PLAUSIBLE_TIME_GAP_S
    outside = [t for t in time_gaps_s if not lo_t <= t <= hi_t]
    if outside:
        raise SweepError(
            f"calibration: expected time gaps inside the plausible band {lo_t:g}..{hi_t:g} s, found "
            + ", ".join(f"{t:g} s" for t in outside)
        )
    d_max = -fig7.limits.d_max_mps2
    a_max = fig7.limits.a_max_mps2
    bad_r = [r for r in inactive_ranges_mps2 if not 0.0 < r <= min(d_max, a_max)]
    if bad_r:
        raise SweepError(
            f"calibration: expected inactive ranges in (0, {min(d_max, a_max):g}] m/s^2 (inside limits), found "
            + ", ".join(f"{r:g} m/s^2" for r in bad_r)
        )
    base = dict(base_overrides or {})
    cells = 1
    for axis in fig7.sweep.axes:
        cells *= len(axis.values)

    def rate(variant: str, t: float, r: float | None) -> Evaluation:
        o = {**base, **_time_gap(t), **({} if r is None else _inactive_range(r))}
        value, n = feasibility(fig7, variant, o, samples=samples, workers=workers)
        at = f"  T = {t:.3f} s" + ("" if r is None else f", r = {r:.3f} m/s^2")
        say(f"{at}: F[{variant}] = {value:.3f} (n = {n})")
        return Evaluation(t if r is None else r, value, n)

    say("F100(T): 100% active")
    f100 = tuple(rate("100%", t, None) for t in time_gaps_s)
    say("F0(T, r): 0% active")
    f0 = tuple((t, rate("0%", t, r)) for t in time_gaps_s for r in inactive_ranges_mps2)
    by_t = {e.value: e.rate for e in f100}

    def f0_miss(t: float) -> float:
        """How far F0 at ``t`` stays from its target over the r grid (0 when the grid brackets it)."""
        rates = [e.rate for tt, e in f0 if tt == t]
        return 0.0 if min(rates) <= TARGET_0 <= max(rates) else min(abs(r - TARGET_0) for r in rates)

    def loss(t: float) -> tuple[float, float]:
        return ((by_t[t] - TARGET_100) ** 2 + f0_miss(t) ** 2, t)

    t_best = min(time_gaps_s, key=loss)
    f100_rates = [e.rate for e in f100]
    f100_bracketed = min(f100_rates) <= TARGET_100 <= max(f100_rates)
    at_t = sorted(((e.value, e.rate) for tt, e in f0 if tt == t_best))
    e_best = min((e for tt, e in f0 if tt == t_best), key=lambda e: (abs(e.rate - TARGET_0), e.value))
    below = [r for r, rate in at_t if rate <= TARGET_0]
    above = [r for r, rate in at_t if rate >= TARGET_0]
    lo = max(below) if below else at_t[0][0]
    hi = min(above) if above else at_t[-1][0]

    def f0_at(r: float) -> tuple[float, int]:
        e = rate("0%", t_best, r)
        return e.rate, e.n

    f0_bracketed = bool(below) and bool(above)
    if f0_bracketed:
        say(f"refining r at T = {t_best:.3f} s in [{lo}, {hi}]")
        r_best, f0_best, refinement = bisect(f0_at, lo, hi, TARGET_0, refine_iterations)
    else:  # nothing to bisect: the closest grid value, reported as not bracketed
        r_best, f0_best, refinement = e_best.value, e_best.rate, ()
    if abs(e_best.rate - TARGET_0) <= abs(f0_best - TARGET_0):
        r_best, f0_best = e_best.value, e_best.rate
    return Calibration(
        samples=samples,
        cells=cells,
        f100=f100,
        f0=f0,
        refinement=refinement,
        time_gap_s=t_best,
        inactive_range_mps2=r_best,
        f100_rate=by_t[t_best],
        f0_rate=f0_best,
        base_overrides=tuple(sorted(base.items())),
        f100_bracketed=f100_bracketed,
        f0_bracketed=f0_bracketed,
    )
