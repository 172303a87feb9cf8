"""A sweep's summary (``summary.json``, ``cells.json``), figures and ``report.md``;
and the reproduction of the paper's headline numbers from the three shipped sweeps.

Everything here reads ``results.parquet`` only, so a report can be rebuilt
from a results directory at any time.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cavlc.core.config import Scenario
from cavlc.experiments.calibration import CALIBRATED
from cavlc.experiments.plan import SweepPlan, plan_sweep, with_reduced_grid
from cavlc.experiments.readings import DEFAULT_PRESET, reading
from cavlc.experiments.results import read_results, sweep_hash
from cavlc.experiments.stats import (
    ALPHA,
    PAIRED_OUTCOMES,
    SAFETY_MEASURES,
    TIME_LIMIT_S,
    CellStats,
    MeasureStats,
    PairComparison,
    PairedDifference,
    PairedSummary,
    Rate,
    VariantSummary,
    cell_stats,
    columns_of,
    paired_comparisons,
    thresholds_of,
    variant_summaries,
)
from cavlc.outputs.tracefile import atomic_write_text
from cavlc.scenario.units import MPS_PER_MPH


@dataclass(frozen=True)
class SweepSummary:
    plan: SweepPlan
    cells: list[CellStats]
    variants: list[VariantSummary]
    errors: int
    collisions: int
    figures: list[Path]
    samples_with_violations: int = 0
    rows: int = 0
    requested: dict[str, dict[str, str]] = field(default_factory=dict)  # variant -> outcome -> text
    paired: PairedSummary | None = None  # the paired comparisons of the variants (None: not computed)

    def variant(self, name: str) -> VariantSummary:
        return next(v for v in self.variants if v.variant == name)


def _json(obj: Any) -> Any:
    """JSON-ready: NaN -> null, tuples -> lists, dataclass dicts as they are."""
    if isinstance(obj, float):
        return None if math.isnan(obj) else obj
    if isinstance(obj, dict):
        return {str(k): _json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json(v) for v in obj]
    return obj


def _dumps(obj: Any, indent: str = "") -> str:
    """JSON as ``json.dumps(obj, indent=2)`` writes it, but a list of numbers, strings and nulls on one line
    (the per-cell columns of the paired comparisons)."""
    inner = indent + "  "
    if isinstance(obj, dict) and obj:
        items = (f"{inner}{json.dumps(str(k))}: {_dumps(v, inner)}" for k, v in obj.items())
        return "{\n" + ",\n".join(items) + "\n" + indent + "}"
    if isinstance(obj, list) and any(isinstance(v, dict | list) for v in obj):
        return "[\n" + ",\n".join(inner + _dumps(v, inner) for v in obj) + "\n" + indent + "]"
    return json.dumps(obj)


def _mph(path: str, values: Sequence[float]) -> str:
    if path.startswith("traffic.speed"):
        return ", ".join(f"{v / MPS_PER_MPH:g}" for v in values) + " mph"
    return ", ".join(f"{v:g}" for v in values)


def grid_text(plan: SweepPlan) -> str:
    axes = "; ".join(f"`{a.field}` = {_mph(a.field, a.values)}" for a in plan.sweep.axes) or "no grid axes"
    return (
        f"{axes}; {plan.n_cells} cell(s) x {plan.n_variants} variant(s) x {plan.sweep.samples} sample(s) "
        f"= {plan.n_samples} runs (sweep seed {plan.sweep.seed})"
    )


def summarize_sweep(
    out: Path, plan: SweepPlan, *, figures: bool = True, run_info: dict[str, Any] | None = None
) -> SweepSummary:
    """Read ``out/results.parquet``; write ``summary.json``, ``cells.json``, figures and ``report.md``."""
    table, axes = read_results(out / "results.parquet")
    cols = columns_of(table)
    max_time = plan.base.timing.max_time_s
    cells = cell_stats(cols, axes, max_time)
    names = [v.name for v in plan.sweep.variants]
    variants = variant_summaries(cols, cells, names)
    errors = sum(1 for e in cols["error"] if e is not None)
    collisions = sum(v.collisions for v in variants)
    violating = sum(1 for x in cols["safety_violations"] if x)
    requested = requested_outcomes(cols, names, plan.sweep.report)
    paired = paired_comparisons(cols, names)
    paths: list[Path] = []
    if figures and table.num_rows:
        from cavlc.experiments.figures import sweep_figures

        values = [a.values for a in plan.sweep.axes]
        paths = sweep_figures(
            out, cells, variants, axes, values, max_time,
            name=plan.base.name, paper=paper_of_sweep(plan.base.name), paired=paired,
            thresholds=thresholds_of(plan.base),
        )  # fmt: skip
    summary = SweepSummary(
        plan, cells, variants, errors, collisions, paths, violating, table.num_rows, requested, paired=paired
    )
    doc = {
        "sweep": plan.base.name,
        "sweep_hash": sweep_hash(plan.base),
        "grid": {a.field: list(a.values) for a in plan.sweep.axes},
        "samples_per_cell": plan.sweep.samples,
        "runs": plan.n_samples,
        "rows": table.num_rows,
        "errors": errors,
        "collisions": collisions,
        "samples_with_violations": violating,
        "time_limit_s": TIME_LIMIT_S,
        "failed_sample_time_s": max_time,
        "variants": {v.variant: v.as_dict() for v in variants},
        "report": requested,
        "paired": paired_doc(paired),
        "safety_measures": safety_doc(plan.base) if any(v.safety_measures for v in variants) else None,
        "run": run_info or {},
    }
    from cavlc.provenance import provenance, with_markdown_line  # what made them (docs/experiments.md)

    doc["provenance"] = provenance(sweep_hash(plan.base))
    atomic_write_text(out / "summary.json", _dumps(_json(doc)) + "\n")
    atomic_write_text(out / "cells.json", json.dumps(_json([c.as_dict() for c in cells]), indent=1) + "\n")
    atomic_write_text(out / "report.md", with_markdown_line(sweep_report(summary), doc["provenance"]))
    return summary


#: Each outcome a sweep file's ``report:`` may list: (column of results.parquet, what is shown).
_OUTCOME_COLUMNS: dict[str, tuple[str, str]] = {
    "feasible_first_try": ("feasible_first_try", "share"),
    "feasible_within_wait": ("feasible_within_wait", "share"),
    "completed": ("completed", "share"),
    "failed": ("failed", "share"),
    "waiting_time": ("waiting_time_s", "median"),
    "lane_change_duration": ("lc_duration_s", "median"),
    "total_time": ("total_time_s", "median"),
    "min_center_distance": ("min_center_distance_m", "min / median"),
    "max_abs_jerk": ("max_abs_jerk_mps3", "median / p95"),
    "solver_failures": ("solver_failures", "sum"),
}


def requested_outcomes(
    cols: dict[str, list[Any]], variants: Sequence[str], outcomes: Sequence[str]
) -> dict[str, dict[str, str]]:
    """Per variant, each outcome the sweep file's ``report:`` lists, over the variant's samples (error rows
    left out; durations and times over the samples that have one; numpy's percentiles)."""
    out: dict[str, dict[str, str]] = {}
    for v in variants:
        rows = [i for i, name in enumerate(cols["variant"]) if name == v and cols["error"][i] is None]
        shown: dict[str, str] = {}
        for outcome in outcomes:
            column, how = _OUTCOME_COLUMNS[outcome]
            raw = [cols[column][i] for i in rows]
            flat = [x for r in raw for x in (r if isinstance(r, list) else [r])]
            vals = np.array([float(x) for x in flat if x is not None and not math.isnan(float(x))])
            if how == "share":
                shown[outcome] = f"{vals.mean():.3f}" if vals.size else "n/a"
            elif not vals.size:
                shown[outcome] = "n/a"
            elif how == "median":
                shown[outcome] = f"{np.median(vals):.2f}"
            elif how == "min / median":
                shown[outcome] = f"{vals.min():.2f} / {np.median(vals):.2f}"
            elif how == "median / p95":
                shown[outcome] = f"{np.median(vals):.2f} / {np.percentile(vals, 95):.2f}"
            else:
                shown[outcome] = f"{int(vals.sum())}"
        out[v] = shown
    return out


def _requested_table(summary: SweepSummary) -> list[str]:
    """The table of the sweep file's ``report:`` outcomes (empty if none were computed)."""
    if not summary.requested:
        return []
    outcomes = list(next(iter(summary.requested.values())))
    units = {"waiting_time": " [s]", "lane_change_duration": " [s]", "total_time": " [s]",
             "min_center_distance": " [m]", "max_abs_jerk": " [m/s^3]"}  # fmt: skip
    head = [f"{o} ({_OUTCOME_COLUMNS[o][1]}){units.get(o, '')}" for o in outcomes]
    return [
        "The outcomes the sweep file asks for (`report:`), per variant:",
        "",
        "| variant | " + " | ".join(head) + " |",
        "| --- |" + " --- |" * len(head),
        *(f"| {v} | " + " | ".join(row[o] for o in outcomes) + " |" for v, row in summary.requested.items()),
        "",
    ]


def _pct(r: Rate) -> str:
    if r.rate is None:
        return "n/a"
    return f"{100 * r.rate:.1f}% [{100 * r.lo:.1f}, {100 * r.hi:.1f}] (n={r.n})"


def _variant_table(summary: SweepSummary) -> list[str]:
    lines = [
        "| variant | feasible first try | feasible within wait | completed | samples > 10 s or failed "
        "| cells mean > 10 s | mean total time [s] | collisions | errors |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for v in summary.variants:
        t = v.mean_total_time_s
        mt = "n/a" if t.mean is None else f"{t.mean:.2f} ± {t.std or 0:.2f} (n={t.n})"
        lines.append(
            f"| {v.variant} | {_pct(v.feasible_first_try)} | {_pct(v.feasible_within_wait)} | {_pct(v.completed)} "
            f"| {_pct(v.samples_over_10s_or_failed)} | {_pct(v.cells_over_10s)} | {mt} | {v.collisions} "
            f"| {v.errors} |"
        )
    return lines


def _g(x: float | None) -> float | None:
    """Six significant digits (the per-cell columns of summary.json)."""
    return None if x is None else float(f"{x:.6g}")


def _pair_key(c: PairComparison) -> str:
    return f"{c.a} vs {c.b}"


def paired_doc(paired: PairedSummary) -> dict[str, Any]:
    """``summary.json``'s ``paired``: per outcome, per pair of variants (A the earlier), the overall table of
    pairs, A - B, its interval and McNemar's p, how many cells differ at ``alpha``, and per cell the same as
    columns (the k-th value of each column is of the k-th cell of ``cells``, the cells' grid indices)."""
    doc: dict[str, Any] = {
        "same_initial_states": paired.same_initial_states,
        "alpha": ALPHA,
        "definitions": {
            "pairs": "the rows of two variants with the same cell and sample index (the same initial states), "
            "both without error",
            "both, only_a, only_b, neither": "pairs where the outcome held for both variants, A only, B only, neither",
            "difference": "share of A - share of B = (only_a - only_b) / n",
            "ci": "95% interval of the difference: Newcombe's hybrid score interval for paired proportions "
            "(Newcombe 1998, Stat. Med. 17:2635, method 10), from Wilson intervals",
            "mcnemar_p": "exact two-sided McNemar test: binomial test of only_a of only_a + only_b at 1/2; "
            "1 without discordant pairs",
            "feasible_within_wait": "every lane change became feasible within its wait (column feasible_within_wait)",
            "completed_within_10s": "completed with a total time <= 10 s (not over_10s_or_failed)",
        },
        "cells": [list(k) for k in paired.comparisons[0].cells] if paired.comparisons else [],
        "outcomes": {},
    }
    for c in paired.comparisons:
        a_higher, b_higher = c.significant_cells()
        ds = list(c.cells.values())
        doc["outcomes"].setdefault(c.outcome, {})[_pair_key(c)] = {
            "a": c.a,
            "b": c.b,
            **c.overall.as_dict(),
            "cells_significant": {"a_higher": a_higher, "b_higher": b_higher, "of": len(ds)},
            "cells": {
                "n": [d.n for d in ds],
                "both": [d.both for d in ds],
                "only_a": [d.only_a for d in ds],
                "only_b": [d.only_b for d in ds],
                "neither": [d.neither for d in ds],
                "difference": [_g(d.difference) for d in ds],
                "lo": [_g(d.lo) for d in ds],
                "hi": [_g(d.hi) for d in ds],
                "mcnemar_p": [_g(d.p_value) for d in ds],
            },
        }
    return doc


def safety_doc(scenario: Scenario) -> dict[str, Any]:
    """``summary.json``'s ``safety_measures``: the thresholds and what the per-variant (``variants``) and
    per-cell (``cells.json``) aggregates under ``safety_measures`` are."""
    thresholds = thresholds_of(scenario)
    return {
        "thresholds": {
            m.name: {"value": thresholds[m.name], "unit": m.unit, "past": m.relation} for m in SAFETY_MEASURES
        },
        "columns": {m.name: [m.extreme_column, m.exposure_column] for m in SAFETY_MEASURES},
        "definitions": {
            "median, tail, n": "median and bad tail (5th percentile of a minimum: TTC, THW, PET; 95th of a "
            "maximum: DRAC; numpy's linear interpolation) of each sample's extreme, over the n samples "
            "that have one (no TTC: no pair ever closed in; no PET: no merge)",
            "past": "share of samples past the threshold (some time with TTC or THW below it, DRAC above it; "
            "for PET some lane change below it, over the samples with a merge only), with its Wilson 95% "
            "interval; error rows left out",
            "exposure": "mean, sample std and n of the time past the threshold per sample [s] (ttc_below_s, "
            "thw_below_s, drac_above_s); for PET the lane changes below it per sample with a merge (pet_below)",
        },
    }


def _num(x: float | None, fmt: str = ".2f") -> str:
    return "n/a" if x is None else format(x, fmt)


def _safety_lines(summary: SweepSummary) -> list[str]:
    """The surrogate safety measures per variant (none for results that predate them)."""
    if not any(v.safety_measures for v in summary.variants):
        return []
    thresholds = thresholds_of(summary.plan.base)
    lines = [
        "Surrogate safety measures (SUMO's SSM definitions, `docs/model.md` 8), per variant over its samples "
        "without error: the share of samples past the threshold, with its Wilson 95% interval (PET: of the "
        "samples with a merge); the mean time past it per sample (PET: lane changes below it); and of each "
        "sample's extreme (its least TTC, THW, PET, its largest DRAC) the median and the bad tail, the 5th "
        "percentile of a minimum and the 95th of a maximum, over the samples that have one (no TTC: never "
        "closing in; no PET: no merge). Per cell in `cells.json`.",
        "",
        "| variant | measure | past the threshold | samples past it | mean time past it [s] "
        "| extreme: median / tail | samples with a value |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for v in summary.variants:
        for m in SAFETY_MEASURES:
            st: MeasureStats | None = (v.safety_measures or {}).get(m.name)
            if st is None:
                continue
            t = thresholds.get(m.name)
            bound = f"{m.label} {m.relation} {_num(t, 'g')} {m.unit}"
            e = st.exposure
            exposure = "n/a" if e.mean is None else f"{e.mean:.2f} ± {e.std or 0:.2f}"
            if m.name == "pet":
                exposure = "n/a" if e.mean is None else f"{e.mean:.2f} lane changes"
            extreme = f"{_num(st.median)} / {_num(st.tail)} {m.unit} ({m.kind}, p{m.tail_percentile:g})"
            lines.append(f"| {v.variant} | {m.label} | {bound} | {_pct(st.past)} | {exposure} | {extreme} | {st.n} |")
    return [*lines, ""]


def _p(p: float) -> str:
    return f"{p:.3g}"


def _diff(d: PairedDifference) -> str:
    if d.difference is None:
        return "n/a"
    return f"{100 * d.difference:+.1f} pp [{100 * d.lo:+.1f}, {100 * d.hi:+.1f}]"


def _paired_lines(summary: SweepSummary) -> list[str]:
    """The overall paired comparisons of a sweep's report.md, with how many cells differ (not each cell)."""
    paired = summary.paired
    if paired is None or summary.plan.n_variants < 2:
        return []
    if not paired.same_initial_states:
        return [
            "Paired comparisons: none; the variants of a cell do not share initial states "
            "(`sweep.paired_variants: false`).",
            "",
        ]
    lines = [
        "Paired comparisons: the variants of a cell meet the same initial states, sample by sample, so each pair "
        "of variants (A, B) is compared over the pairs of rows with the same cell and sample (both without "
        "error): in how many pairs the outcome held for both, A only, B only, neither; the difference of the "
        "shares A - B (percentage points) with Newcombe's hybrid score 95% interval for paired proportions; "
        "the exact two-sided McNemar test. Cells p < 0.05: the cells where the same test within the cell "
        "differs at 0.05, with A higher / B higher (where the variants do not differ, at most about 1 in 20 "
        "cells would by chance); per-cell numbers in `summary.json` (`paired`).",
        "",
        "| outcome | A | B | pairs | both | only A | only B | neither | A - B [95% CI] | McNemar p "
        "| cells p < 0.05 (A / B higher) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for c in paired.comparisons:
        d = c.overall
        a_higher, b_higher = c.significant_cells()
        lines.append(
            f"| {PAIRED_OUTCOMES[c.outcome]} | {c.a} | {c.b} | {d.n} | {d.both} | {d.only_a} | {d.only_b} "
            f"| {d.neither} | {_diff(d)} | {_p(d.p_value)} | {a_higher} / {b_higher} of {len(c.cells)} |"
        )
    return [*lines, ""]


def sweep_report(summary: SweepSummary, *, heading: str = "#", prefix: str = "") -> str:
    """Markdown of one sweep; figures are linked as ``prefix + file name``."""
    plan = summary.plan
    lines = [
        f"{heading} Sweep `{plan.base.name}`",
        "",
        *([plan.base.description, ""] if plan.base.description else []),
        f"Grid: {grid_text(plan)}. Rates are shares of samples with Wilson 95% intervals; a sample "
        f"that did not complete counts as {plan.base.timing.max_time_s:g} s (the time limit) in a cell's "
        f"mean total time. Collisions: safety violations found by the independent trace check.",
        "",
        *_variant_table(summary),
        "",
        *_requested_table(summary),
        *_paired_lines(summary),
        *_safety_lines(summary),
    ]
    for p in summary.figures:
        if p.suffix == ".png":
            lines += [f"![{p.stem}]({prefix}{p.name})", f"([SVG]({prefix}{p.stem}.svg))", ""]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- reproduction

#: The three shipped sweeps and where their results go under the reproduce directory.
SWEEPS = (("fig7", "fig7_feasibility.yaml"), ("fig9", "fig9_bilane.yaml"), ("fig10", "fig10_location.yaml"))

#: The reduced grid of ``cavlc reproduce --quick`` (documented in docs/experiments.md).
QUICK_MEANS_MPH = (50.0, 60.0, 70.0, 80.0)
QUICK_STDS_MPH = (1.0, 3.0, 5.0, 8.0)
QUICK_SAMPLES = 10

#: The paper's numbers (docs: /work/shared/design/model.md, "What the paper reports").
PAPER: dict[str, dict[str, float | None]] = {
    "feasibility": {"0%": 0.35, "50% FHDV": 0.59, "50% PHDV": 0.77, "100%": 0.94},
    "bilane_share_over_10s": {"0/0": 0.56, "50/50": 0.42, "50/100": 0.33, "100/100": None},
    "location_share_within_10s": {"near": 0.67, "far": 0.56},
}


#: Which of the paper's numbers each shipped sweep reproduces: sweep name -> (key of :data:`PAPER`, the
#: headline of :class:`VariantSummary` it is).
PAPER_OF_SWEEP: dict[str, tuple[str, str]] = {
    "fig7_feasibility": ("feasibility", "feasible_within_wait"),
    "fig9_bilane": ("bilane_share_over_10s", "samples_over_10s_or_failed"),
    "fig10_location": ("location_share_within_10s", "samples_within_10s"),
}


def paper_of_sweep(name: str) -> dict[str, dict[str, float | None]]:
    """The paper's numbers a sweep's figures mark, ``{headline: {variant: value}}`` (empty for a sweep that
    reproduces none of them)."""
    if name not in PAPER_OF_SWEEP:
        return {}
    key, headline = PAPER_OF_SWEEP[name]
    return {headline: {v: p for v, p in PAPER[key].items() if p is not None}}


#: The paper's orderings checked pair by pair: (sweep, figure, outcome, variants from the highest down);
#: each adjacent pair is one ordering.
ORDERINGS: tuple[tuple[str, str, str, tuple[str, ...]], ...] = (
    ("fig7", "Figure 7", "feasible_within_wait", ("100%", "50% PHDV", "50% FHDV", "0%")),
    ("fig9", "Figure 9", "completed_within_10s", ("100/100", "50/100", "50/50", "0/0")),
    ("fig10", "Figure 10", "completed_within_10s", ("near", "far")),
)


def quick(scenario: Scenario) -> Scenario:
    """The reduced grid and sample count of ``--quick``."""
    return with_reduced_grid(
        scenario,
        values={
            "traffic.speed_mean": tuple(v * MPS_PER_MPH for v in QUICK_MEANS_MPH),
            "traffic.speed_std": tuple(v * MPS_PER_MPH for v in QUICK_STDS_MPH),
        },
        samples=QUICK_SAMPLES,
    )


def paper_orderings(by: Mapping[str, SweepSummary]) -> list[dict[str, Any]]:
    """Each of the paper's orderings (:data:`ORDERINGS`), ``higher`` > ``lower``, by the paired comparison of
    the two variants over the whole grid: ``holds`` (higher - lower > 0, McNemar p < alpha), ``holds, not
    significant``, ``reversed`` (< 0; ``significant`` says whether p < alpha), ``equal`` (no difference), or
    ``not checked`` (a variant missing, or the variants not paired)."""
    out: list[dict[str, Any]] = []
    for key, figure, outcome, order in ORDERINGS:
        s = by.get(key)
        for higher, lower in itertools.pairwise(order):
            d = s.paired.between(outcome, higher, lower) if s is not None and s.paired is not None else None
            entry: dict[str, Any] = {"figure": figure, "outcome": outcome, "higher": higher, "lower": lower}
            if d is None or d.difference is None:
                out.append({**entry, "verdict": "not checked"})
                continue
            diff = d.difference
            verdict = (
                ("holds" if d.significant() else "holds, not significant")
                if diff > 0
                else ("reversed" if diff < 0 else "equal")
            )
            out.append(
                {**entry, "verdict": verdict, "significant": d.significant(), "difference": diff,
                 "ci": [d.lo, d.hi], "mcnemar_p": d.p_value, "pairs": d.n}
            )  # fmt: skip
    return out


def reproduction_summary(fig7: SweepSummary, fig9: SweepSummary, fig10: SweepSummary) -> dict[str, Any]:
    """The ``summary.json`` of ``cavlc reproduce`` (every rate a fraction 0..1)."""

    def pick(
        s: SweepSummary, names: Sequence[str], get: Callable[[VariantSummary], Rate]
    ) -> tuple[dict[str, Any], ...]:
        rates = {n: get(s.variant(n)) for n in names}
        return (
            {n: r.rate for n, r in rates.items()},
            {n: [r.lo, r.hi] for n, r in rates.items()},
            {n: r.n for n, r in rates.items()},
        )

    feas, feas_ci, feas_n = pick(fig7, list(PAPER["feasibility"]), lambda v: v.feasible_within_wait)
    first, first_ci, _ = pick(fig7, list(PAPER["feasibility"]), lambda v: v.feasible_first_try)
    bil, bil_ci, bil_n = pick(fig9, list(PAPER["bilane_share_over_10s"]), lambda v: v.samples_over_10s_or_failed)
    bil_cells, bil_cells_ci, _ = pick(fig9, list(PAPER["bilane_share_over_10s"]), lambda v: v.cells_over_10s)
    loc, loc_ci, loc_n = pick(fig10, list(PAPER["location_share_within_10s"]), lambda v: v.samples_within_10s)
    loc_cells = {n: _complement(fig10.variant(n).cells_over_10s.rate) for n in PAPER["location_share_within_10s"]}
    return {
        "feasibility": feas,
        "bilane_share_over_10s": bil,
        "location_share_within_10s": loc,
        "collisions": fig7.collisions + fig9.collisions + fig10.collisions,
        "samples_with_violations": {
            s.plan.base.name: {"samples": s.samples_with_violations, "of": s.rows} for s in (fig7, fig9, fig10)
        },
        "intervals": {
            "feasibility": feas_ci,
            "bilane_share_over_10s": bil_ci,
            "location_share_within_10s": loc_ci,
        },
        "n": {"feasibility": feas_n, "bilane_share_over_10s": bil_n, "location_share_within_10s": loc_n},
        "feasibility_first_try": first,
        "feasibility_first_try_intervals": first_ci,
        "bilane_share_of_cells_over_10s": bil_cells,
        "bilane_share_of_cells_over_10s_intervals": bil_cells_ci,
        "location_share_of_cells_within_10s": loc_cells,
        "errors": fig7.errors + fig9.errors + fig10.errors,
        "paper": PAPER,
        "calibrated": [dict(c) for c in CALIBRATED],
        "predicted": [
            *(f"feasibility {k}" for k in PAPER["feasibility"] if k not in ("0%", "100%")),
            *(f"bilane_share_over_10s {k}" for k in PAPER["bilane_share_over_10s"] if k in ("0/0", "100/100")),
            *(f"location_share_within_10s {k}" for k in PAPER["location_share_within_10s"]),
        ],
        "findings": qualitative_findings(fig7, fig9),
        "orderings": paper_orderings({"fig7": fig7, "fig9": fig9, "fig10": fig10}),
        "definitions": {
            "feasibility": "share of samples whose lane change became feasible within the waiting limit "
            "(first-try feasibility beside it)",
            "bilane_share_over_10s": "share of samples whose bi-lane total time > 10 s or that did not complete",
            "location_share_within_10s": "share of samples that completed with total time <= 10 s",
            "collisions": "safety violations (overlap, buffer contact, hard gaps) found by the independent "
            "trace check, over every sample of the three sweeps",
        },
        "grids": {s.plan.base.name: grid_text(s.plan) for s in (fig7, fig9, fig10)},
        "samples_per_cell": {s.plan.base.name: s.plan.sweep.samples for s in (fig7, fig9, fig10)},
        "comfort": {s.plan.base.name: comfort_summary(s) for s in (fig7, fig9, fig10)},
    }


def comfort_summary(s: SweepSummary) -> dict[str, Any]:
    """Per pattern: the median and 95th percentile of each sample's largest CHDV |jerk| and |acceleration|,
    how often the drivers' comfort limited the advice and their safety layer braked; and the profiles'
    comfort thresholds (``None``: none)."""
    return {
        "thresholds": {
            p.name: {"comfort_jerk_mps3": p.comfort_jerk_mps3, "comfort_accel_mps2": p.comfort_accel_mps2}
            for p in s.plan.base.cooperation
        },
        "variants": {
            v.variant: {
                "jerk_mps3": {"p50": v.jerk_mps3.p50, "p95": v.jerk_mps3.p95, "n": v.jerk_mps3.n},
                "accel_mps2": {"p50": v.accel_mps2.p50, "p95": v.accel_mps2.p95, "n": v.accel_mps2.n},
                "comfort_limited": v.comfort_limited,
                "safety_brakes": v.safety_brakes,
            }
            for v in s.variants
        },
    }


def _comfort_lines(comfort: dict[str, Any]) -> list[str]:
    def num(x: float | None) -> str:
        return "n/a" if x is None else f"{x:.2f}"

    lines = [
        "CHDV comfort per pattern: of each sample's largest |jerk| and |acceleration| (CHDVs, as applied), the",
        "median and the 95th percentile; CHDV-steps where a driver's comfort limited the advice, and where his",
        "safety layer braked.",
        "",
        "| sweep | pattern | \\|jerk\\| median / 95th [m/s^3] | \\|accel\\| median / 95th [m/s^2] "
        "| comfort limited | safety brakes |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for sweep, c in comfort.items():
        for name, v in c["variants"].items():
            j, a = v["jerk_mps3"], v["accel_mps2"]
            lines.append(
                f"| {sweep} | {name} | {num(j['p50'])} / {num(j['p95'])} | {num(a['p50'])} / {num(a['p95'])} "
                f"| {v['comfort_limited']} | {v['safety_brakes']} |"
            )
    thresholds = next(iter(comfort.values()))["thresholds"] if comfort else {}
    lines += [
        "",
        "Comfort thresholds of the cooperation profiles (`comfort_jerk`, `comfort_accel`; none: not limited): "
        + "; ".join(
            f"{name} {num(t['comfort_jerk_mps3'])} m/s^3, {num(t['comfort_accel_mps2'])} m/s^2".replace("n/a", "none")
            for name, t in thresholds.items()
        )
        + ".",
    ]
    return lines


def _by_axis(
    cells: Sequence[CellStats], variant: str, axis: int, value: Callable[[CellStats], float | None]
) -> dict[float, float]:
    """Mean of ``value`` over the cells of ``variant``, grouped by the value of grid axis ``axis``."""
    groups: dict[float, list[float]] = {}
    for c in cells:
        v = value(c)
        if c.variant == variant and v is not None and not math.isnan(v):
            groups.setdefault(c.axis_values[axis], []).append(v)
    return {k: sum(vs) / len(vs) for k, vs in sorted(groups.items())}


def _trend(series: dict[float, float]) -> float:
    """Least-squares slope of a series (per unit of its key)."""
    xs, ys = list(series), list(series.values())
    if len(xs) < 2:
        return math.nan
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    sxx = sum((x - mx) ** 2 for x in xs)
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx if sxx else math.nan


def qualitative_findings(fig7: SweepSummary, fig9: SweepSummary) -> dict[str, Any]:
    """The paper's qualitative findings, checked on our sweeps (axes: speed mean, speed std).

    - feasibility falls with the spread of initial speeds (slope per mph of std < 0 for every pattern);
    - it depends little on the mean (its range over the means is smaller than over the stds);
    - bi-lane total time is lowest for small spread and mean speeds of 55-70 mph (where the cell of
      lowest censored mean time lies, per pattern pair).
    """
    axes = [a.field for a in fig7.plan.sweep.axes]
    if axes != ["traffic.speed_mean", "traffic.speed_std"]:
        return {"checked": False, "why": f"expected the grid axes speed_mean, speed_std, found {axes}"}
    out: dict[str, Any] = {"checked": True, "feasibility": {}, "bilane_fastest_cell": {}}

    def feas(c: CellStats) -> float | None:
        return c.rates["feasible_within_wait"].rate

    for v in fig7.variants:
        by_std = _by_axis(fig7.cells, v.variant, 1, feas)
        by_mean = _by_axis(fig7.cells, v.variant, 0, feas)
        slope_std = _trend({k / MPS_PER_MPH: y for k, y in by_std.items()})
        out["feasibility"][v.variant] = {
            "by_std_mph": {f"{k / MPS_PER_MPH:g}": y for k, y in by_std.items()},
            "by_mean_mph": {f"{k / MPS_PER_MPH:g}": y for k, y in by_mean.items()},
            "slope_per_mph_of_std": slope_std,
            "falls_with_std": slope_std < 0,
            "range_over_std": max(by_std.values()) - min(by_std.values()) if by_std else math.nan,
            "range_over_mean": max(by_mean.values()) - min(by_mean.values()) if by_mean else math.nan,
        }
        f = out["feasibility"][v.variant]
        f["depends_little_on_mean"] = f["range_over_mean"] < f["range_over_std"]
    for v in fig9.variants:
        cells = [c for c in fig9.cells if c.variant == v.variant and c.censored_mean_time_s is not None]
        if not cells:
            continue
        best = min(cells, key=lambda c: (c.censored_mean_time_s, c.axis_values))
        mean_mph, std_mph = best.axis_values[0] / MPS_PER_MPH, best.axis_values[1] / MPS_PER_MPH
        stds = sorted({c.axis_values[1] for c in cells})
        out["bilane_fastest_cell"][v.variant] = {
            "mean_mph": mean_mph,
            "std_mph": std_mph,
            "censored_mean_time_s": best.censored_mean_time_s,
            "at_small_std": best.axis_values[1] <= stds[len(stds) // 2 - 1] if len(stds) > 1 else True,
            "at_55_70_mph": 55.0 - 1e-9 <= mean_mph <= 70.0 + 1e-9,
        }
    return out


def _complement(x: float | None) -> float | None:
    return None if x is None else 1.0 - x


def _differences_lines(doc: dict[str, Any]) -> list[str]:
    """Where the paper's number lies outside our 95% interval (for 50/100 the paper gives the share within)."""
    lines = ["## Where we differ", ""]
    outside = []
    for key in ("feasibility", "bilane_share_over_10s", "location_share_within_10s"):
        for name, paper in PAPER[key].items():
            ours, ci = doc[key][name], doc["intervals"][key][name]
            if paper is None or ours is None:
                continue
            if not ci[0] <= paper <= ci[1]:
                outside.append(f"`{key}` {name}: paper {paper:.2f}, ours {ours:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]")
    if outside:
        lines.append("The paper's number lies outside our 95% interval for:")
        lines.append("")
        lines += [f"- {o}" for o in outside]
    else:
        lines.append("Every number the paper gives lies inside our 95% interval.")
    lines += [
        "",
        "Why numbers can differ: the paper does not give its grid, its sample counts, its headway policy, its",
        "inactive input range, how its second lane's traffic is generated or how it counts a failed case in a",
        "cell; we chose, documented and (for two parameters) calibrated them (`docs/model.md` sections 3, 6 and 7,",
        "`docs/experiments.md`). Its intervals are not given either, so a number outside ours may still agree",
        "with the paper's own uncertainty.",
    ]
    return lines


def _findings_lines(findings: dict[str, Any]) -> list[str]:
    if not findings.get("checked"):
        return ["Qualitative findings: not checked (" + str(findings.get("why", "")) + ")."]
    lines = ["## The paper's qualitative findings, checked", ""]
    feas = findings["feasibility"]
    falls = [k for k, f in feas.items() if f["falls_with_std"]]
    little = [k for k, f in feas.items() if f["depends_little_on_mean"]]
    lines.append(
        f"- *Feasibility falls as the spread of initial speeds grows*: holds for {len(falls)} of {len(feas)} "
        "patterns (" + "; ".join(f"{k}: {f['slope_per_mph_of_std']:+.3f} per mph" for k, f in feas.items()) + ")."
    )
    lines.append(
        f"- *It depends little on the mean*: holds for {len(little)} of {len(feas)} patterns (range over the "
        "means against over the stds: "
        + "; ".join(f"{k}: {f['range_over_mean']:.2f} vs {f['range_over_std']:.2f}" for k, f in feas.items())
        + ")."
    )
    fast = findings["bilane_fastest_cell"]
    if fast:
        ok = [k for k, f in fast.items() if f["at_small_std"] and f["at_55_70_mph"]]
        lines.append(
            f"- *Bi-lane total time is lowest for small spread and 55-70 mph*: the fastest cell is there for "
            f"{len(ok)} of {len(fast)} pattern pairs ("
            + "; ".join(
                f"{k}: {f['mean_mph']:g} mph, std {f['std_mph']:g} mph, {f['censored_mean_time_s']:.1f} s"
                for k, f in fast.items()
            )
            + ")."
        )
    return lines


def _orderings_lines(orderings: Sequence[dict[str, Any]]) -> list[str]:
    if not orderings:
        return []
    lines = [
        "## The paper's orderings, paired",
        "",
        "Each ordering of adjacent patterns, tested on the pairs of samples that met the same initial states "
        "(same cell and sample) in both: the exact two-sided McNemar test, at 0.05, and the difference of the "
        "shares with Newcombe's hybrid score 95% interval for paired proportions (each sweep's report has every "
        "pair).",
        "",
    ]
    for o in orderings:
        what = {"feasible_within_wait": "feasibility", "completed_within_10s": "completion within 10 s"}
        head = f"- {o['figure']}, {what.get(o['outcome'], o['outcome'])}, {o['higher']} > {o['lower']}: "
        if o["verdict"] == "not checked":
            lines.append(head + "not checked (a pattern missing, or the patterns not paired).")
            continue
        numbers = (
            f"{o['higher']} - {o['lower']} = {o['difference']:+.3f} [{o['ci'][0]:+.3f}, {o['ci'][1]:+.3f}] "
            f"over {o['pairs']} pairs"
        )
        p = _p(o["mcnemar_p"])
        if o["verdict"] == "holds":
            lines.append(head + f"holds (p = {p}); {numbers}.")
        elif o["verdict"] == "holds, not significant":
            lines.append(head + f"holds, not significant (p = {p}); {numbers}.")
        elif o["verdict"] == "reversed":
            sig = "significant" if o["significant"] else "not significant"
            lines.append(head + f"reversed ({sig}, p = {p}); {numbers}.")
        else:
            lines.append(head + f"equal (p = {p}); {numbers}.")
    return lines


def _readings_lines(doc: dict[str, Any]) -> list[str]:
    from cavlc.experiments.readings import READINGS

    chosen = doc.get("readings", {})
    lines = [
        f'**Readings** (preset `{doc.get("preset") or DEFAULT_PRESET}`; `docs/experiments.md`, "Readings"): the '
        "questions the paper leaves open, as this run answers them; they are chosen, not fitted.",
        "",
        "| reading | question | this run | the shipped sweeps' |",
        "| --- | --- | --- | --- |",
    ]
    for r in READINGS:
        here = chosen.get(r.name, r.choices[0].name)
        lines.append(f"| `{r.name}` | {r.question} | {here} | {r.choices[0].name} |")
    return lines


def _shipped_readings(doc: dict[str, Any]) -> dict[str, bool]:
    """For the readings the calibration fixed, whether this run answers them as the shipped sweeps do."""
    chosen = doc.get("readings") or {}
    return {name: chosen.get(name, reading(name).choices[0].name) == reading(name).choices[0].name
            for name in ("headway", "inactive_range", "fifty_percent")}  # fmt: skip


def _cmp(ours: float | None, ci: Sequence[float], paper: float | None) -> str:
    o = "n/a" if ours is None else f"{ours:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]"
    p = "—" if paper is None else f"{paper:.2f}"
    d = "" if ours is None or paper is None else f"{ours - paper:+.2f}"
    return f"{p} | {o} | {d}"


def fit_marks(doc: dict[str, Any]) -> dict[tuple[str, str], str]:
    """(key of summary.json, pattern) -> "calibrated" or "reading chosen by fit", for the numbers the
    calibration or the choice of a reading fitted, where this run answers those readings as the shipped
    sweeps do."""
    shipped = _shipped_readings(doc)
    marks: dict[tuple[str, str], str] = {}
    if shipped["headway"] and shipped["inactive_range"]:
        marks.update({("feasibility", n): "calibrated" for n in ("0%", "100%")})
    if shipped["fifty_percent"]:
        marks.update({("bilane_share_over_10s", n): "reading chosen by fit" for n in ("50/50", "50/100")})
    return marks


def reproduction_report(
    doc: dict[str, Any],
    sweeps: Sequence[tuple[str, SweepSummary]],
    *,
    quick_run: bool,
    wall_time_s: float,
    figures: Sequence[Path] = (),
) -> str:
    """Markdown of a reproduction; ``figures``: its own (:func:`cavlc.experiments.figures.reproduction_figure`),
    linked by file name under the table."""
    shipped = _shipped_readings(doc)
    lines = [
        "# Reproduction of Du et al. (TRB 2021): our numbers beside the paper's",
        "",
        "**Calibrated and predicted.** Two free parameters of the model, which the paper does not give, were",
        "calibrated (`cavlc calibrate`, `docs/model.md` section 7) toward two of its numbers, inside plausible",
        "bands, and one reading was chosen by fit; every other number below is a prediction of the model"
        + (
            ":"
            if all(shipped.values())
            else " (this run answers "
            + ", ".join(f"`{name}`" for name, same in shipped.items() if not same)
            + " otherwise than the shipped sweeps: its rows are not marked as fitted):"
        ),
        "",
        *(
            f"- `{c['parameter']}` = {c['value']} {c['unit']}".rstrip()
            + f", toward the {c['target']} = {c['paper']}: {c.get('how', 'calibrated')}"
            + (f" (it gave {c['achieved']} on {c['n']} runs of the calibration)" if c["n"] else "")
            for c in doc["calibrated"]
        ),
        "",
        *_readings_lines(doc),
        "",
        ("This is a **quick** run on a reduced grid (" if quick_run else "This is a full run (")
        + (
            f"mean {', '.join(f'{v:g}' for v in QUICK_MEANS_MPH)} mph x std "
            f"{', '.join(f'{v:g}' for v in QUICK_STDS_MPH)} mph, {QUICK_SAMPLES} samples a cell): "
            "its intervals are wide and its numbers indicative only."
            if quick_run
            else "the shipped sweeps' grids and sample counts)."
        ),
        f" Wall time: {wall_time_s:.1f} s.",
        "",
        "Grids:",
        "",
        *(f"- `{name}`: {text}" for name, text in doc["grids"].items()),
        "",
        'Intervals are Wilson 95% intervals over samples. The paper\'s "cases" are cells of its grid, whose',
        "range it does not give; shares of cells are in each sweep's report.",
        "",
        "| quantity | paper | ours [95% CI] | ours - paper |",
        "| --- | --- | --- | --- |",
    ]
    labels = {
        "feasibility": "feasibility (within the wait), {}",
        "bilane_share_over_10s": "bi-lane, share > 10 s or failed, {}",
        "location_share_within_10s": "location, share completed within 10 s, {}",
    }
    marks = fit_marks(doc)
    for key, label in labels.items():
        for name, paper in PAPER[key].items():
            mark = f" *{marks[(key, name)]}*" if (key, name) in marks else ""
            lines.append(f"| {label.format(name)}{mark} | {_cmp(doc[key][name], doc['intervals'][key][name], paper)} |")
    lines += [
        f"| collisions (safety violations, step by step) | 0 (claimed) | {doc['collisions']} | |",
        "",
        *(
            line
            for p in figures
            if p.suffix == ".png"
            for line in (f"![{p.stem}]({p.name})", f"([SVG]({p.stem}.svg))", "")
        ),
        "Rows marked *calibrated* were calibrated toward (not necessarily reached), the rows of the reading "
        "chosen by fit depend on that choice; all others are predictions. Samples with any safety violation "
        "(the independent check, step by step): "
        + ", ".join(f"{k} {v['samples']} of {v['of']}" for k, v in doc["samples_with_violations"].items())
        + ".",
        "",
        "The paper's bi-lane 50/100 number is its share *within* 10 s (67%), shown here as 1 - 0.67 = 0.33 over 10 s;",
        'for 100/100 it reports only "little further gain".',
        "",
        "First-try feasibility (no waiting-adjusting): "
        + ", ".join(f"{k} {v:.2f}" if v is not None else f"{k} n/a" for k, v in doc["feasibility_first_try"].items())
        + ".",
        "",
        *_comfort_lines(doc.get("comfort", {})),
        "",
        f"Errors (samples where the model raised): {doc['errors']}.",
        "",
        *_findings_lines(doc["findings"]),
        "",
        *_orderings_lines(doc.get("orderings", [])),
        "",
        *_differences_lines(doc),
        "",
    ]
    for name, s in sweeps:
        lines.append(sweep_report(s, heading="##", prefix=f"{name}/"))
    return "\n".join(lines) + "\n"


def plans_for_reproduction(
    scenarios_dir: Path, *, quick_run: bool, chosen: Mapping[str, str] | None = None, only: Sequence[str] = ()
) -> list[tuple[str, SweepPlan]]:
    """The three sweeps' plans (or the ``only`` ones), each with the ``chosen`` readings
    (:mod:`cavlc.experiments.readings`) that concern it."""
    from cavlc.experiments.readings import apply_readings
    from cavlc.scenario import load_scenario

    out = []
    for name, file in SWEEPS:
        if only and name not in only:
            continue
        s = apply_readings(load_scenario(scenarios_dir / file), name, chosen or {})
        out.append((name, plan_sweep(quick(s) if quick_run else s)))
    return out
