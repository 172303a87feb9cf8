"""One sample -> one result row. Importable by process-pool and Dask workers.

A row is a flat mapping of plain Python values (see
:data:`cavlc.experiments.results.SCHEMA` for the columns and their
meaning). Nothing in a row depends on where or when the sample ran (no wall
time, no host), so that results are the same bit for bit whatever the
executor. Missing numbers are ``None`` (Parquet null), never NaN.

An exception raised by the model is caught here and becomes an *error row*:
its coordinates, ``status = "error"``, the exception text in ``error`` and
null outcomes; the sweep goes on.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from cavlc.core.config import Scenario
from cavlc.core.loop import run_batch as run_closed_loop
from cavlc.core.records import RunResult
from cavlc.core.safety import check_trace
from cavlc.core.ssm import RunMeasures, run_measures
from cavlc.experiments.plan import SampleSpec, SweepPlan, sample_scenario

Row = dict[str, Any]


def _num(x: float) -> float | None:
    return None if math.isnan(x) else float(x)


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def coordinates(plan: SweepPlan, spec: SampleSpec) -> Row:
    """The columns that say which sample a row is."""
    row: Row = {
        "index": spec.index,
        "id": spec.id,
        "cell": list(spec.cell),
        "variant": spec.variant,
        "variant_index": spec.variant_index,
        "sample": spec.sample,
        "seed": spec.seed,
    }
    for name, value in zip(plan.axis_fields, spec.axis_values, strict=True):
        row[name] = float(value)
    return row


def outcome_columns(result: RunResult, violations: dict[str, int]) -> Row:
    """The outcome columns of a finished run (see the column docs in :mod:`results`)."""
    oc = result.outcomes
    attempted = [o for o in oc if o.status != "not_attempted"]
    completed = bool(oc) and all(o.status == "completed" for o in oc)
    first_bad = next((o for o in oc if o.status != "completed"), None)
    distances = [d for o in oc for d in o.min_center_distance_m.values() if not math.isnan(d)]
    total = oc[-1].end_t_s if completed else math.nan
    return {
        "status": "completed" if completed else (first_bad.status if first_bad else "completed"),
        "reason": "" if first_bad is None else (first_bad.reason or first_bad.status),
        "feasible_first_try": bool(oc) and all(o.feasible_first_try for o in oc),
        "feasible_within_wait": bool(oc) and all(o.became_feasible for o in oc),
        "completed": completed,
        "failed": not completed,
        "lane_changes": len(oc),
        "lc_status": [o.status for o in oc],
        "lc_feasible_first_try": [o.feasible_first_try for o in oc],
        "lc_feasible_within_wait": [o.became_feasible for o in oc],
        "lc_waited_s": [float(o.waited_s) for o in oc],
        "lc_duration_s": [_num(o.duration_s) for o in oc],
        "waiting_time_s": float(sum(o.waited_s for o in attempted)),
        "total_time_s": _num(total),
        "over_10s_or_failed": (not completed) or total > 10.0,
        "sim_time_s": float(result.end_t_s),
        "steps": int(result.steps),
        "min_center_distance_m": min(distances) if distances else None,
        "max_abs_jerk_mps3": max((float(o.max_abs_jerk_mps3) for o in oc), default=None),
        "tcav_max_abs_jerk_mps3": max((float(o.tcav_max_abs_jerk_mps3) for o in oc), default=None),
        "max_abs_accel_mps2": max((float(o.max_abs_accel_mps2) for o in oc), default=None),
        "qp_solved": sum(o.qp_solved for o in oc),
        "solver_failures": sum(o.qp_failed for o in oc),
        "relaxations": sum(o.relaxations for o in oc),
        "fallbacks": sum(o.fallbacks for o in oc),
        "comfort_limited": sum(o.comfort_limited for o in oc),
        "safety_brakes": sum(o.safety_brakes for o in oc),
        "safety_violations": sum(violations.values()),
        "overlaps": violations.get("overlap", 0),
        "buffer_contacts": violations.get("buffer_contact", 0),
        "gap_violations": violations.get("gap_l1", 0) + violations.get("gap_l2", 0),
        "error": None,
    }


def measure_columns(m: RunMeasures) -> Row:
    """The surrogate safety measure columns of a run (see the column docs in :mod:`results`)."""
    return {
        "min_ttc_s": _finite(m.min_ttc_s),
        "min_thw_s": _finite(m.min_thw_s),
        "max_drac_mps2": _finite(m.max_drac_mps2),
        "min_pet_s": _finite(m.min_pet_s),
        "ttc_below_s": float(m.ttc_below_s),
        "thw_below_s": float(m.thw_below_s),
        "drac_above_s": float(m.drac_above_s),
        "pet_below": int(m.pet_below),
    }


def _outcome_row(row: Row, scenario: Scenario, result: RunResult) -> Row:
    """``row`` completed with the outcome of ``result``, the safety check of its trace and its
    surrogate safety measures."""
    columns = result.trace_columns()
    report = check_trace(columns, scenario)
    kinds: dict[str, int] = {}
    for v in report.violations:
        kinds[v.kind] = kinds.get(v.kind, 0) + 1
    row.update(outcome_columns(result, kinds))
    row.update(measure_columns(run_measures(columns, scenario)))
    return row


def _error_row(row: Row, exc: Exception) -> Row:
    row.update({"status": "error", "error": f"{type(exc).__name__}: {exc}"})
    return row


def run_sample(plan: SweepPlan, spec: SampleSpec) -> Row:
    """Run one sample and check its trace; an exception becomes an error row.

    The run is a batch of one (:func:`cavlc.core.loop.run_batch`): a
    run's numbers there do not depend on its batch, so this gives the row the
    sample has in any sweep.
    """
    row = coordinates(plan, spec)
    try:
        scenario = sample_scenario(plan, spec)
        return _outcome_row(row, scenario, run_closed_loop([scenario], events=False)[0])
    except Exception as exc:  # the model failed on this sample: record it, go on
        return _error_row(row, exc)


def run_batch(plan: SweepPlan, specs: Sequence[SampleSpec]) -> list[Row]:
    """Run samples together as one batch of the closed loop (the unit of work sent to a worker).

    If the batch raises, its samples are run again one at a time
    (:func:`run_sample`), so that only the samples that fail become error rows.
    """
    try:
        scenarios = [sample_scenario(plan, spec) for spec in specs]
        results = run_closed_loop(scenarios, events=False)  # rows hold outcomes and the trace check, no events
    except Exception:  # some sample failed: find which, one by one
        return [run_sample(plan, spec) for spec in specs]
    rows = []
    for spec, scenario, result in zip(specs, scenarios, results, strict=True):
        row = coordinates(plan, spec)
        try:
            rows.append(_outcome_row(row, scenario, result))
        except Exception as exc:
            rows.append(_error_row(row, exc))
    return rows


# Process-pool workers receive the plan once, through the pool's initializer.
_PLAN: SweepPlan | None = None


def init_process(plan: SweepPlan) -> None:
    """Pool initializer: keep the plan, and leave Ctrl-C to the parent process."""
    import signal

    global _PLAN
    _PLAN = plan
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_batch_in_process(specs: Sequence[SampleSpec]) -> list[Row]:
    """A batch in a process-pool worker set up by :func:`init_process`."""
    if _PLAN is None:  # pragma: no cover - a pool without its initializer
        raise RuntimeError("run_batch_in_process: the worker has no plan (init_process was not called)")
    return run_batch(_PLAN, specs)
