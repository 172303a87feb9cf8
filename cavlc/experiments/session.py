"""What ``cavlc sweep`` and ``cavlc reproduce`` do, apart from parsing options.

Messages go through ``echo`` (the CLI passes ``typer.echo``), progress to
standard error. The documents of a reproduction and of a sensitivity study
(``summary.json``, ``report.md``, ``sensitivity.json``, ``sensitivity.md``)
carry their provenance (:mod:`cavlc.provenance`), with the hash of each sweep.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cavlc.experiments.executors import default_workers, run_sweep
from cavlc.experiments.plan import SweepPlan
from cavlc.experiments.progress import progress_for
from cavlc.experiments.readings import READINGS
from cavlc.experiments.report import (
    SweepSummary,
    fit_marks,
    grid_text,
    plans_for_reproduction,
    reproduction_report,
    reproduction_summary,
    summarize_sweep,
)
from cavlc.experiments.results import sweep_hash
from cavlc.outputs.tracefile import atomic_write_text
from cavlc.provenance import provenance, with_markdown_line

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
    for reason in run.dropped:
        echo(f"resume: not trusted, run again: {reason}")
    info = {"executor": run.executor, "ran": run.ran, "skipped": run.skipped, "wall_time_s": round(run.wall_time_s, 3)}
    if run.dropped:
        info["dropped_parts"] = list(run.dropped)
    write_sweep_file(out, plan)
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
        echo(
            f"  error rows: {', '.join(ids[:10])}{' ...' if len(ids) > 10 else ''} "
            f"(cavlc run {out / SWEEP_FILE} --sample ID)"
        )
    echo(
        f"results: {out / 'results.parquet'}; summary: {out / 'summary.json'}; report: {out / 'report.md'}; "
        f"the sweep as run: {out / SWEEP_FILE}"
    )
    return summary


#: The sweep as it ran, in its results directory: ``cavlc run DIR/sweep.yaml --sample ID`` replays a sample.
SWEEP_FILE = "sweep.yaml"


def write_sweep_file(out: Path, plan: SweepPlan) -> Path:
    """Write ``out/sweep.yaml``: the sweep exactly as it ran (readings, presets, ``--set`` and ``--quick``
    applied; SI units), which loads back to the same sweep (the same hash as ``sweep.json``'s), so that a
    sample ID of ``results.parquet`` names the same sample in it."""
    from cavlc.scenario import to_document
    from cavlc.scenario.yamlsource import dump_yaml

    head = (
        f"# The sweep {plan.base.name!r} as cavlc ran it into this directory (SI units; the readings, preset,\n"
        "# overrides and --quick it ran under applied); its hash is sweep.json's sweep_hash "
        f"{sweep_hash(plan.base)[:12]}.\n"
        f"# Replay one sample of results.parquet: cavlc run {SWEEP_FILE} --sample ID\n"
    )
    path = out / SWEEP_FILE
    atomic_write_text(path, head + dump_yaml(to_document(plan.base, speed_units=True)))
    return path


def _provenance_of(sweeps: Mapping[str, SweepSummary]) -> dict[str, Any]:
    """The provenance of a document made of ``sweeps``: the hash of each sweep, by its name."""
    return provenance({name: sweep_hash(s.plan.base) for name, s in sweeps.items()})


def _reproduction_doc(
    by: Mapping[str, SweepSummary], quick_run: bool, chosen: Mapping[str, str] | None, preset_name: str | None
) -> dict[str, Any]:
    doc = reproduction_summary(by["fig7"], by["fig9"], by["fig10"])
    doc["quick"] = quick_run
    doc["preset"] = preset_name
    doc["readings"] = {r.name: (chosen or {}).get(r.name, r.choices[0].name) for r in READINGS}
    return doc


@dataclass(frozen=True)
class Execution:
    """How the sweeps of a reproduction run: local workers or a Dask scheduler, resumed or not, and where
    messages go."""

    workers: int | None
    scheduler: str | None
    resume: bool
    echo: Echo

    def sweep(self, plan: SweepPlan, out: Path, *, figures: bool = True) -> SweepSummary:
        return sweep_and_report(
            plan, out, workers=self.workers, scheduler=self.scheduler, resume=self.resume, echo=self.echo,
            figures=figures,
        )  # fmt: skip


def sensitivity(
    out: Path,
    scenarios_dir: Path,
    run: Execution,
    *,
    quick_run: bool,
    chosen: Mapping[str, str],
    preset_name: str | None,
    readings: Sequence[str] = (),
) -> dict[str, Any]:
    """The baseline reproduction (``chosen``) into ``out/baseline``, then, one reading at a time (``readings``,
    default every one), each other choice of it on the sweeps it concerns, into ``out/READING/CHOICE/``;
    writes ``out/sensitivity.json``, ``.md``, ``.png`` and ``.svg`` (:mod:`cavlc.experiments.sensitivity`)."""
    from cavlc.experiments import sensitivity as study
    from cavlc.experiments.readings import reading

    t0 = time.perf_counter()
    base_doc, base = reproduce(out / "baseline", scenarios_dir, run, quick_run=quick_run, chosen=chosen,
                               preset_name=preset_name)  # fmt: skip
    rows = [study.Row("baseline", preset_name or "shipped", True, study.numbers_of(base_doc))]
    for r in [reading(n) for n in readings] if readings else READINGS:
        current = chosen.get(r.name, r.choices[0].name)
        for c in r.choices:
            if c.name == current:
                continue
            moved = {**chosen, r.name: c.name}
            by = dict(base)
            for key, plan in plans_for_reproduction(scenarios_dir, quick_run=quick_run, chosen=moved, only=r.sweeps):
                where = out / r.name / _slug(c.name) / key
                by[key] = run.sweep(plan, where, figures=False)
            rows.append(
                study.Row(r.name, c.name, False, study.numbers_of(_reproduction_doc(by, quick_run, moved, None)))
            )
    doc = study.document(rows, preset=preset_name, chosen=dict(chosen), quick=quick_run)
    doc["wall_time_s"] = round(time.perf_counter() - t0, 3)
    doc["provenance"] = _provenance_of(base)
    atomic_write_text(out / "sensitivity.json", json.dumps(doc, indent=2) + "\n")
    title = f"cavlc reproduce --sensitivity{' --quick' if quick_run else ''} (baseline: {preset_name or 'shipped'})"
    figures = study.figure(out, rows, title=title, caption=study.samples_caption(base_doc))
    atomic_write_text(
        out / "sensitivity.md",
        with_markdown_line(
            f"# Sensitivity of the headline numbers to the readings\n\n{title}; one reading at a time away from "
            "the baseline, the others as in it. Shares of samples; in brackets the change from the baseline.\n\n"
            + study.table(rows)
            + "\n"
            + "".join(f"![{p.stem}]({p.name})\n" for p in figures if p.suffix == ".png"),
            doc["provenance"],
        ),
    )
    run.echo(f"sensitivity: {len(rows) - 1} choice(s) in {doc['wall_time_s']:.1f} s: {out / 'sensitivity.md'}")
    return doc


def _slug(name: str) -> str:
    return "".join(ch if ch.isalnum() else "-" for ch in name).strip("-").lower() or "choice"


def _share(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.2f}"


def reproduce(
    out: Path,
    scenarios_dir: Path,
    run: Execution,
    *,
    quick_run: bool,
    chosen: Mapping[str, str] | None = None,
    preset_name: str | None = None,
) -> tuple[dict[str, Any], dict[str, SweepSummary]]:
    """Run the three shipped sweeps into ``out/fig7`` ... and write ``out/summary.json`` and ``out/report.md``;
    ``chosen``: readings (name -> choice) over the shipped sweeps' (``preset_name``: the preset they come from).
    Returns the summary document and each sweep's summary."""
    t0 = time.perf_counter()
    summaries: list[tuple[str, SweepSummary]] = []
    for name, plan in plans_for_reproduction(scenarios_dir, quick_run=quick_run, chosen=chosen):
        summaries.append((name, run.sweep(plan, out / name)))
    wall = time.perf_counter() - t0
    doc = _reproduction_doc(dict(summaries), quick_run, chosen, preset_name)
    doc["wall_time_s"] = round(wall, 3)
    doc["provenance"] = _provenance_of(dict(summaries))
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "summary.json", json.dumps(doc, indent=2) + "\n")
    from cavlc.experiments.figures import reproduction_figure

    figures = reproduction_figure(out, doc, marks=fit_marks(doc))
    report = reproduction_report(doc, summaries, quick_run=quick_run, wall_time_s=wall, figures=figures)
    atomic_write_text(out / "report.md", with_markdown_line(report, doc["provenance"]))
    echo = run.echo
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
    return doc, dict(summaries)
