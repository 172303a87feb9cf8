"""What ``cavlc sweep`` and ``cavlc reproduce`` do, apart from parsing options.

Messages go through ``echo`` (the CLI passes ``typer.echo``), progress to
standard error.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from cavlc.experiments.executors import default_workers, run_sweep
from cavlc.experiments.plan import SweepPlan
from cavlc.experiments.progress import progress_for
from cavlc.experiments.report import (
    SweepSummary,
    grid_text,
    plans_for_reproduction,
    reproduction_report,
    reproduction_summary,
    summarize_sweep,
)

Echo = Callable[[str], None]


def sweep_and_report(
    plan: SweepPlan,
    out: Path,
    *,
    workers: int | None,
    scheduler: str | None,
    resume: bool,
    echo: Echo,
    figures: bool = True,
    batch_size: int | None = None,
) -> SweepSummary:
    """Run (or complete) a sweep into ``out``, then write its summary, figures and report."""
    where = f"Dask scheduler {scheduler}" if scheduler else f"{workers or default_workers()} worker(s)"
    echo(f"sweep {plan.base.name!r}: {grid_text(plan)}; {where}; results in {out}")
    run = run_sweep(
        plan,
        out,
        workers=workers,
        scheduler=scheduler,
        resume=resume,
        progress=progress_for(label=plan.base.name),
        batch_size=batch_size,
    )
    info = {"executor": run.executor, "ran": run.ran, "skipped": run.skipped, "wall_time_s": round(run.wall_time_s, 3)}
    summary = summarize_sweep(out, plan, figures=figures, run_info=info)
    skipped = f", {run.skipped} already done" if run.skipped else ""
    echo(f"ran {run.ran} sample(s){skipped} in {run.wall_time_s:.1f} s ({run.executor}); {summary.errors} error row(s)")
    for v in summary.variants:
        r = v.feasible_within_wait
        c = v.completed
        o = v.samples_over_10s_or_failed
        echo(
            f"  {v.variant}: feasible first try {_share(v.feasible_first_try.rate)}, within wait {_share(r.rate)} "
            f"[{r.lo:.2f}, {r.hi:.2f}], completed {_share(c.rate)}, > 10 s or failed {_share(o.rate)}, "
            f"collisions {v.collisions}, n={r.n}"
        )
    if summary.errors:
        ids = [row["id"] for row in run.results.select(["id", "error"]).to_pylist() if row["error"] is not None]
        echo(f"  error rows: {', '.join(ids[:10])}{' ...' if len(ids) > 10 else ''} (cavlc run FILE --sample ID)")
    echo(f"results: {out / 'results.parquet'}; summary: {out / 'summary.json'}; report: {out / 'report.md'}")
    return summary


def _share(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.2f}"


def reproduce(
    out: Path,
    scenarios_dir: Path,
    *,
    quick_run: bool,
    workers: int | None,
    scheduler: str | None,
    resume: bool,
    echo: Echo,
) -> dict[str, object]:
    """Run the three shipped sweeps into ``out/fig7`` ... and write ``out/summary.json`` and ``out/report.md``."""
    t0 = time.perf_counter()
    summaries: list[tuple[str, SweepSummary]] = []
    for name, plan in plans_for_reproduction(scenarios_dir, quick_run=quick_run):
        summaries.append(
            (name, sweep_and_report(plan, out / name, workers=workers, scheduler=scheduler, resume=resume, echo=echo))
        )
    wall = time.perf_counter() - t0
    by = dict(summaries)
    doc = reproduction_summary(by["fig7"], by["fig9"], by["fig10"])
    doc["quick"] = quick_run
    doc["wall_time_s"] = round(wall, 3)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(doc, indent=2) + "\n")
    (out / "report.md").write_text(reproduction_report(doc, summaries, quick_run=quick_run, wall_time_s=wall))
    echo(f"reproduction ({'quick' if quick_run else 'full'}) in {wall:.1f} s: {out / 'report.md'}")
    for key in ("feasibility", "bilane_share_over_10s", "location_share_within_10s"):
        paper = doc["paper"][key]
        echo(
            f"  {key}: "
            + ", ".join(
                f"{k} {_share(v)} (paper {'-' if paper[k] is None else format(paper[k], '.2f')})"
                for k, v in doc[key].items()
            )
        )
    calibrated = ", ".join(f"{c['target']} (paper {c['paper']})" for c in doc["calibrated"])
    echo(f"  collisions: {doc['collisions']}; calibrated to: {calibrated}; every other number is predicted")
    return doc
