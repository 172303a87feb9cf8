"""The ``cavlc`` command line.

Start-up is kept light: ``cavlc --help``, ``cavlc validate`` and
``cavlc schema`` import neither numpy nor the solvers nor Rerun; commands
that need them import them inside their bodies.

Exit codes: 0 success, 1 a finding (for example a safety violation), 2 bad
input (every problem printed as ``file:line:column: error: ...``).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from cavlc.errors import CavlcError, ScenarioError

app = typer.Typer(
    name="cavlc",
    help="Cooperative CAV lane change in mixed traffic (Du et al., TRB 2021): scenarios, closed-loop MPC, "
    "recordings and experiments.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)

EXIT_BAD_INPUT = 2


def _summary(path: str) -> str:
    from cavlc.scenario import load_scenario

    s = load_scenario(path)
    lanes = " -> ".join(str(x) for x in [s.cav.lane, *(lc.target_lane for lc in s.lane_changes)])
    active = sum(1 for lc in s.lane_changes for c in lc.chdvs if c.cooperation == "active")
    total = sum(len(lc.chdvs) for lc in s.lane_changes)
    text = (
        f"{path}: ok: scenario {s.name!r}, {len(s.lane_changes)} lane change(s) (lanes {lanes}), "
        f"{active}/{total} CHDVs active, tau {s.timing.step_s:g} s, Np {s.timing.prediction_horizon}, "
        f"Nc {s.timing.control_horizon}, solver {s.solver.backend}"
    )
    if s.sweep is not None:
        cells = 1
        for axis in s.sweep.axes:
            cells *= len(axis.values)
        shape = " x ".join(str(len(a.values)) for a in s.sweep.axes) or "1"
        runs = cells * len(s.sweep.variants) * s.sweep.samples
        text += (
            f"; sweep: grid {shape}, {len(s.sweep.variants)} variant(s), {s.sweep.samples} sample(s) per cell"
            f" = {runs} runs"
        )
    return text


@app.command()
def validate(
    files: Annotated[list[Path], typer.Argument(help="Scenario or sweep files (YAML).", show_default=False)],
) -> None:
    """Check scenario files against the schema and the semantic rules; report every error at once."""
    failed = False
    for path in files:
        try:
            typer.echo(_summary(str(path)))
        except ScenarioError as exc:
            failed = True
            for d in exc.diagnostics:
                typer.echo(d.format(), err=True)
    if failed:
        raise typer.Exit(EXIT_BAD_INPUT)


@app.command()
def run(
    scenario_file: Annotated[Path, typer.Argument(metavar="SCENARIO", help="A scenario file (YAML).")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
    trace: Annotated[
        Path | None,
        typer.Option("--trace", help="Write the per-step table here: .csv or .parquet.", metavar="PATH"),
    ] = None,
) -> None:
    """Run the closed-loop cooperative MPC on a scenario and print a summary per lane change.

    Exit code 0 when the run completed (a failed lane change is a result), 2 for bad input.
    """
    import json

    from cavlc.scenario import load_scenario
    from cavlc.tracefile import trace_format

    if trace is not None:
        trace_format(trace)  # a bad extension is bad input, found before the run
    try:
        scenario = load_scenario(scenario_file)
    except ScenarioError as exc:
        for d in exc.diagnostics:
            typer.echo(d.format(), err=True)
        raise typer.Exit(EXIT_BAD_INPUT) from None

    from cavlc.core.loop import run_scenario
    from cavlc.core.safety import check_trace
    from cavlc.summary import summary_dict, summary_table, trace_metadata

    result = run_scenario(scenario)
    columns = result.trace_columns()
    safety = check_trace(columns, scenario)
    if trace is not None:
        from cavlc.tracefile import write_trace

        write_trace(trace, {k: v.tolist() for k, v in columns.items()}, trace_metadata(scenario))
    summary = summary_dict(scenario, result, safety)
    typer.echo(json.dumps(summary, indent=2) if as_json else summary_table(summary))


@app.command()
def check(
    trace: Annotated[Path, typer.Argument(metavar="TRACE", help="A trace written by 'cavlc run --trace'.")],
) -> None:
    """Independent safety check of a trace: overlaps, buffer-circle contacts, hard gaps.

    Exit code 0 when safe, 1 on a violation, 2 for a file that is not a trace.
    """
    from cavlc.tracefile import TraceFileError, read_trace

    columns, meta = read_trace(trace)
    from cavlc.core.loop import TRACE_COLUMNS
    from cavlc.core.safety import check_trace
    from cavlc.summary import scenario_from_metadata

    missing = [c for c in TRACE_COLUMNS if c not in columns]
    if missing:
        raise TraceFileError(f"{trace}: expected the trace columns {', '.join(missing)}, found none of that name")
    try:
        geometry = scenario_from_metadata(meta)
    except KeyError as exc:
        raise TraceFileError(f"{trace}: expected trace metadata {exc.args[0]}, found it missing") from None
    report = check_trace(columns, geometry)
    typer.echo(f"{trace}: {report.summary()}")
    for v in report.violations[:50]:
        typer.echo(
            f"  step {v.step} (t = {v.t:.2f} s): {v.kind} {v.vehicles[0]} / {v.vehicles[1]}: "
            f"{v.value:.3f} m against {v.limit:.3f} m"
        )
    if len(report.violations) > 50:
        typer.echo(f"  ... and {len(report.violations) - 50} more")
    if not report.ok:
        raise typer.Exit(1)


@app.command()
def schema() -> None:
    """Print the scenario JSON Schema (draft 2020-12)."""
    from cavlc.schema import schema_text

    sys.stdout.write(schema_text())


def main() -> None:
    """Entry point of the console script."""
    try:
        app()
    except CavlcError as exc:
        typer.echo(str(exc), err=True)
        raise SystemExit(EXIT_BAD_INPUT) from None
