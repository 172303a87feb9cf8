"""The ``cavlc`` command line.

Start-up is kept light: ``cavlc --help``, ``cavlc validate`` and
``cavlc schema`` import neither numpy nor the solvers nor Rerun; commands
that need them import them inside their bodies.

Exit codes, of every command:

- 0: success (a lane change that failed is a result, not an error);
- 1: a finding: the independent safety check found a violation (``run``,
  ``check``), or ``calibrate`` could not bracket a target;
- 2: bad input: a file, an option or a ``--set`` override that is not
  valid, every problem printed on stderr as ``file:line:column: error: ...``
  (or ``--set PATH: error: ...``), never a traceback;
- 130: interrupted (Ctrl-C); a sweep keeps its finished parts.

Under ``--json`` stdout holds one JSON document and nothing else; the exit
codes are the same (bad input leaves stdout empty, but for ``validate``,
whose report the diagnostics are).
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from typer.core import TyperCommand

from cavlc.errors import CavlcError, Diagnostic, ScenarioError, Terminated

if TYPE_CHECKING:
    from cavlc.core.config import Scenario

EXIT_FINDING = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


class _PlainCommand(TyperCommand):
    """A command whose help is plain text: an argument is shown by its name alone (``SCENARIO``, ``[SWEEP]``,
    ``FILE...``), where typer adds braces and a type (``{SCENARIO}``, ``SCENARIO <path>``); the docstrings'
    reStructuredText literals (double backticks) are shown in single quotes."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        if kwargs.get("help"):
            kwargs["help"] = _plain(kwargs["help"])
        super().__init__(*args, **kwargs)

    def collect_usage_pieces(self, ctx: Any) -> list[str]:
        pieces = [self.options_metavar] if self.options_metavar else []
        for param in self.get_params(ctx):
            if param.param_type_name == "argument":
                pieces.append(_argument_name(param) if param.required else f"[{_argument_name(param)}]")
            else:
                pieces.extend(param.get_usage_pieces(ctx))
        return pieces

    def format_options(self, ctx: Any, formatter: Any) -> None:
        arguments, options = [], []
        for param in self.get_params(ctx):
            record = param.get_help_record(ctx)
            if record is None:
                continue
            if param.param_type_name == "argument":
                arguments.append((_argument_name(param), record[1]))
            else:
                options.append(record)
        for title, rows in (("Arguments", arguments), ("Options", options)):
            if rows:
                with formatter.section(title):
                    formatter.write_dl(rows)


def _plain(text: str) -> str:
    """Help text without reStructuredText markup: ````x```` becomes ``'x'``."""
    import re

    return re.sub(r"``(.+?)``", r"'\1'", text)


def _argument_name(param: Any) -> str:
    name = str(param.metavar or (param.name or "").upper())
    return name + "..." if param.nargs != 1 and not name.endswith("...") else name


app = typer.Typer(
    name="cavlc",
    help="Cooperative CAV lane change in mixed traffic (Du et al., TRB 2021): scenarios, closed-loop MPC, "
    "recordings and experiments.\n\n"
    "Exit codes: 0 success, 1 a finding (a safety violation; calibrate not bracketing a target), "
    "2 bad input, 130 interrupted.",
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)


def _print_version(value: bool) -> None:
    if value:
        from cavlc._version import __version__

        typer.echo(f"cavlc {__version__}")
        raise typer.Exit()


@app.callback()
def _cavlc(
    version: Annotated[
        bool,
        typer.Option("--version", help="Print the version and exit.", is_eager=True, callback=_print_version),
    ] = False,
) -> None:
    """Cooperative CAV lane change in mixed traffic (Du et al., TRB 2021): scenarios, closed-loop MPC,
    recordings and experiments.

    Exit codes: 0 success, 1 a finding (a safety violation; calibrate not bracketing a target),
    2 bad input, 130 interrupted.
    """
    _show_scenario_warnings()


def _show_scenario_warnings() -> None:
    """A :class:`~cavlc.errors.ScenarioWarning` is printed on stderr as its one line
    (``file:line:column: warning: ...``), each time; other warnings as Python shows them."""
    import warnings

    from cavlc.errors import ScenarioWarning

    shown = warnings.showwarning

    def show(message: Any, category: Any, *args: Any, **kwargs: Any) -> None:
        if issubclass(category, ScenarioWarning):
            typer.echo(str(message), err=True)
        else:
            shown(message, category, *args, **kwargs)

    warnings.showwarning = show
    warnings.simplefilter("always", ScenarioWarning)


PresetOption = Annotated[
    str | None,
    typer.Option(
        "--preset",
        help="Answer the model's readings (traffic, drivers, far rows, ...) as this preset does; "
        "'cavlc readings' lists them.",
        metavar="NAME",
    ),
]
SetOption = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        help="Override a field of the scenario by its YAML path, e.g. --set traffic.speed_mean='75 mph' or "
        "--set lane_changes[0].target_lane=2; checked as the file is (units, schema, rules). Repeatable.",
        metavar="PATH=VALUE",
        show_default=False,
    ),
]


@contextmanager
def _bad_input() -> Iterator[None]:
    """A :class:`CavlcError` raised inside exits 2, its problems printed on stderr (the console script's
    :func:`main` does the same, but a caller of ``app`` such as typer's test runner bypasses it)."""
    try:
        yield
    except ScenarioError as exc:
        for d in exc.diagnostics:
            typer.echo(d.format(), err=True)
        raise typer.Exit(EXIT_BAD_INPUT) from None
    except CavlcError as exc:
        text = str(exc)
        typer.echo(text if "error:" in text else f"error: {text}", err=True)
        raise typer.Exit(exc.exit_code) from None


def _split_sets(items: list[str] | None) -> tuple[list[tuple[str, str]], list[Diagnostic]]:
    """``--set`` items as ``(PATH, VALUE)`` pairs, and the problems of those without a ``=``."""
    from cavlc.scenario.loader import split_override

    pairs: list[tuple[str, str]] = []
    problems: list[Diagnostic] = []
    for item in items or []:
        try:
            pairs.append(split_override(item))
        except ScenarioError as exc:
            problems.extend(exc.diagnostics)
    return pairs, problems


def _load(path: Path, sets: list[str] | None = None, *, preset: str | None = None) -> Scenario:
    """The scenario of ``path`` (or of a shipped scenario by name) with the ``--set`` overrides and the
    ``--preset``, through the API (:func:`cavlc.api.load_scenario`); raises :class:`ScenarioError` with every
    problem, :class:`CavlcError` for an unknown preset."""
    import dataclasses

    from cavlc import api

    overrides, problems = _split_sets(sets)
    if problems:
        raise ScenarioError([dataclasses.replace(d, file=str(path)) for d in problems])
    return api.load_scenario(path, overrides=overrides, preset=preset)


def _summary_fields(s: Scenario) -> dict[str, Any]:
    """What ``validate`` says of a valid scenario, as JSON-ready data."""
    sweep: dict[str, Any] | None = None
    if s.sweep is not None:
        cells = 1
        for axis in s.sweep.axes:
            cells *= len(axis.values)
        sweep = {
            "grid": {axis.field: len(axis.values) for axis in s.sweep.axes},
            "cells": cells,
            "variants": [v.name for v in s.sweep.variants],
            "samples_per_cell": s.sweep.samples,
            "runs": cells * len(s.sweep.variants) * s.sweep.samples,
        }
    return {
        "name": s.name,
        "lane_changes": len(s.lane_changes),
        "lanes": [s.cav.lane, *(lc.target_lane for lc in s.lane_changes)],
        "chdvs_active": sum(1 for lc in s.lane_changes for c in lc.chdvs if c.cooperation == "active"),
        "chdvs": sum(len(lc.chdvs) for lc in s.lane_changes),
        "step_s": s.timing.step_s,
        "prediction_horizon": s.timing.prediction_horizon,
        "control_horizon": s.timing.control_horizon,
        "solver": s.solver.backend,
        "sweep": sweep,
    }


def _summary_text(path: str, f: dict[str, Any]) -> str:
    lanes = " -> ".join(str(x) for x in f["lanes"])
    text = (
        f"{path}: ok: scenario {f['name']!r}, {f['lane_changes']} lane change(s) (lanes {lanes}), "
        f"{f['chdvs_active']}/{f['chdvs']} CHDVs active, tau {f['step_s']:g} s, Np {f['prediction_horizon']}, "
        f"Nc {f['control_horizon']}, solver {f['solver']}"
    )
    sweep = f["sweep"]
    if sweep is not None:
        shape = " x ".join(str(n) for n in sweep["grid"].values()) or "1"
        text += (
            f"; sweep: grid {shape}, {len(sweep['variants'])} variant(s), {sweep['samples_per_cell']} sample(s) "
            f"per cell = {sweep['runs']} runs"
        )
    return text


def _summary(path: str) -> str:
    return _summary_text(path, _summary_fields(_load(Path(path))))


def _json_text(doc: Any) -> str:
    """``doc`` as JSON that every reader takes: a number that is not finite (an infinite time to
    collision, a NaN) is null, as JSON has neither (``json.dumps`` would write ``Infinity``)."""
    import json
    import math

    def finite(x: Any) -> Any:
        if isinstance(x, float):
            return x if math.isfinite(x) else None
        if isinstance(x, dict):
            return {k: finite(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [finite(v) for v in x]
        return x

    return json.dumps(finite(doc), indent=2, allow_nan=False)


def _diagnostic_dict(d: Diagnostic) -> dict[str, Any]:
    """A diagnostic as JSON: an override's (``--set``) has no line and column but names the override."""
    from cavlc.scenario.loader import OverrideDiagnostic

    override = d.override if isinstance(d, OverrideDiagnostic) else None
    return {
        "file": d.file,
        "line": d.line if override is None else None,
        "column": d.column if override is None else None,
        "override": override,
        "path": d.path,
        "expected": d.expected,
        "found": d.found,
        "hint": d.hint,
        "message": d.format(),
    }


@app.command(cls=_PlainCommand)
def validate(
    files: Annotated[
        list[Path],
        typer.Argument(
            metavar="FILE...", help="Scenario or sweep files (YAML), or names of shipped scenarios.", show_default=False
        ),
    ],
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON document: per file, its summary or its problems.")
    ] = False,
    sets: SetOption = None,
) -> None:
    """Check scenario files against the schema and the semantic rules; report every problem at once.

    Exit code 0 when every file is valid, 2 otherwise.
    """

    from cavlc.scenario.shipped import resolve

    failed = False
    reports: list[dict[str, Any]] = []
    for given in files:
        path = resolve(given)
        try:
            fields = _summary_fields(_load(path, sets))
        except ScenarioError as exc:
            failed = True
            reports.append({"file": str(path), "ok": False, "problems": [_diagnostic_dict(d) for d in exc.diagnostics]})
            if not as_json:
                for d in exc.diagnostics:
                    typer.echo(d.format(), err=True)
            continue
        reports.append({"file": str(path), "ok": True, "scenario": fields})
        if not as_json:
            typer.echo(_summary_text(str(path), fields))
    if as_json:
        typer.echo(_json_text({"ok": not failed, "files": reports}))
    if failed:
        raise typer.Exit(EXIT_BAD_INPUT)


@app.command(cls=_PlainCommand)
def run(
    scenario_file: Annotated[
        Path, typer.Argument(metavar="SCENARIO", help="A scenario file (YAML), or the name of a shipped scenario.")
    ],
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
    trace: Annotated[
        Path | None,
        typer.Option("--trace", help="Write the per-step table here: .csv or .parquet.", metavar="PATH"),
    ] = None,
    sample: Annotated[
        str | None,
        typer.Option("--sample", help="Run one sample of a sweep file by its ID (e.g. c3-5.v1.s07).", metavar="ID"),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Write the Rerun recording here (default recordings/<name>.rrd).", metavar="PATH"),
    ] = None,
    no_record: Annotated[bool, typer.Option("--no-record", help="Write no Rerun recording.")] = False,
    spawn: Annotated[bool, typer.Option("--spawn", help="Also open the recording in the Rerun viewer.")] = False,
    timings: Annotated[
        bool,
        typer.Option(
            "--timings",
            help="Also record each CHDV's QP solve time per step [ms]. Wall-clock times: the recording then "
            "differs from run to run (without it, two runs of a scenario give equal recordings).",
        ),
    ] = False,
    preset: PresetOption = None,
    sets: SetOption = None,
) -> None:
    """Run the closed-loop cooperative MPC on a scenario and print a summary per lane change.

    Every step is recorded to a Rerun file (``rerun recordings/<name>.rrd`` shows it) unless --no-record;
    with --timings it also holds the QP solve times, and then differs from run to run.

    Exit code 0 when the run completed and its safety check passed (a failed lane change is a result),
    1 when the safety check found a violation, 2 for bad input.
    """

    from cavlc.outputs.tracefile import trace_format
    from cavlc.scenario.shipped import resolve

    scenario_file = resolve(scenario_file)
    if trace is not None:
        trace_format(trace)  # a bad extension is bad input, found before the run
    if no_record and (out is not None or spawn or timings):
        typer.echo("error: --no-record excludes --out, --spawn and --timings", err=True)
        raise typer.Exit(EXIT_BAD_INPUT)
    if out is not None and out.suffix.lower() != ".rrd":
        typer.echo(f"error: --out: expected a file name ending in .rrd, found {out.suffix or 'none'!r}", err=True)
        raise typer.Exit(EXIT_BAD_INPUT)
    with _bad_input():
        scenario = _load(scenario_file, sets, preset=preset)
        _runnable(scenario, scenario_file)
    if sample is not None:
        scenario = _sample_of(scenario, sample)

    from cavlc import api
    from cavlc.outputs.summary import summary_table, trace_metadata

    record: Path | None = None
    if not no_record:
        from cavlc.outputs.recording import default_path

        record = out if out is not None else default_path(scenario)
    with _bad_input():
        outcome = api.run(scenario, record=record, timings=timings)
    if trace is not None:
        from cavlc.outputs.tracefile import write_trace

        columns = outcome.result.trace_columns()
        write_trace(trace, {k: v.tolist() for k, v in columns.items()}, trace_metadata(scenario))
    summary = outcome.summary()
    typer.echo(_json_text(summary) if as_json else summary_table(summary))
    recorded = outcome.recording
    if recorded is not None:  # on stderr under --json, so that stdout stays JSON
        typer.echo(f"recording: {recorded} (view it with 'rerun {recorded}')", err=as_json)
        if spawn:
            from cavlc.outputs.recording import spawn_viewer

            typer.echo(spawn_viewer(recorded), err=as_json)
    if not outcome.safety.ok:
        typer.echo(f"safety check: {outcome.safety.summary()} (exit {EXIT_FINDING})", err=True)
        raise typer.Exit(EXIT_FINDING)


def _sample_of(scenario: Scenario, sample_id: str) -> Scenario:
    """The scenario of one sample of a sweep (``run --sample``); exit 2 if there is no such sample."""
    from cavlc.experiments.plan import SweepError, plan_sweep, sample_scenario

    try:
        plan = plan_sweep(scenario)
        spec = plan.spec_by_id(sample_id)
    except SweepError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(EXIT_BAD_INPUT) from None
    axes = ", ".join(f"{f} = {v:g}" for f, v in zip(plan.axis_fields, spec.axis_values, strict=True))
    typer.echo(
        f"sample {spec.id} (index {spec.index}): variant {spec.variant!r}, {axes or 'no grid'}, seed {spec.seed}",
        err=True,
    )
    return sample_scenario(plan, spec)


@app.command(cls=_PlainCommand)
def check(
    trace: Annotated[Path, typer.Argument(metavar="TRACE", help="A trace written by 'cavlc run --trace'.")],
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON document: the verdict and every violation.")
    ] = False,
) -> None:
    """Independent safety check of a trace: overlaps, buffer-circle contacts, hard gaps.

    Exit code 0 when safe, 1 on a violation, 2 for a file that is not a trace.
    """

    from cavlc.core.records import STATE_COLUMNS
    from cavlc.core.safety import check_trace
    from cavlc.outputs.summary import scenario_from_metadata
    from cavlc.outputs.tracefile import TraceFileError, check_trace_values, read_trace

    with _bad_input():
        columns, meta = read_trace(trace)
        check_trace_values(trace, columns, meta)  # a NaN position would hide an overlap: exit 2, not "safe"
        missing = [c for c in STATE_COLUMNS if c not in columns]  # traces before the safety measures too
        if missing:
            raise TraceFileError(f"{trace}: expected the trace columns {', '.join(missing)}, found none of that name")
        try:
            geometry = scenario_from_metadata(meta)
        except KeyError as exc:
            raise TraceFileError(f"{trace}: expected trace metadata {exc.args[0]}, found it missing") from None
    report = check_trace(columns, geometry)
    if as_json:
        doc = {
            "trace": str(trace),
            "ok": report.ok,
            "summary": report.summary(),
            "violations": [
                {"step": v.step, "t_s": v.t, "kind": v.kind, "vehicles": list(v.vehicles), "value_m": v.value,
                 "limit_m": v.limit}
                for v in report.violations
            ],
        }  # fmt: skip
        typer.echo(_json_text(doc))
    else:
        typer.echo(f"{trace}: {report.summary()}")
        for v in report.violations[:50]:
            typer.echo(
                f"  step {v.step} (t = {v.t:.2f} s): {v.kind} {v.vehicles[0]} / {v.vehicles[1]}: "
                f"{v.value:.3f} m against {v.limit:.3f} m"
            )
        if len(report.violations) > 50:
            typer.echo(f"  ... and {len(report.violations) - 50} more")
    if not report.ok:
        raise typer.Exit(EXIT_FINDING)


@app.command(cls=_PlainCommand)
def export(
    trace: Annotated[Path, typer.Argument(metavar="TRACE", help="A trace written by 'cavlc run --trace'.")],
    out: Annotated[Path, typer.Argument(metavar="OUT", help="The file to write (.xml); replaced if it exists.")],
    to: Annotated[
        str,
        typer.Option("--to", help="The format: sumo-fcd or commonroad (see above).", metavar="FORMAT"),
    ],
) -> None:
    """Export a trace for outside tools to read and check: SUMO floating car data or a CommonRoad scenario.

    sumo-fcd: SUMO's --fcd-output XML, one timestep per step, per vehicle id, x, y of the front bumper's
    centre (cavlc's x, y are the vehicle's centre), angle in degrees clockwise from north (90 along the
    road), type (the role), speed (v / cos(heading)), pos (from the road's start), lane (road_K, the lane
    nearest the vehicle's centre), slope 0. Leaves out: the network (no .net.xml: the road, edge 'road', runs
    along x, lane K centred at y = K * lane width, as in the trace), accelerations, the CHDVs' controls.

    commonroad: a CommonRoad scenario (2020a XML, written by commonroad-io: pip install "cavlc[commonroad]"):
    straight lanelets of the road's lane width covering the run, each vehicle a dynamic obstacle (a rectangle
    at its centre, heading, speed, acceleration; ids printed), the TCAV's task as the planning problem.
    Leaves out: the controls, phases and QP statuses; vehicles that enter after step 0 make a file
    commonroad-io reads but CommonRoad's XSD rejects. docs/export.md has the details.

    Exit code 0 when written, 2 for bad input (an unknown format, a file that is not a trace, an output
    that cannot be written, commonroad without its extra), 3 when the machine fails (a full disk); nothing
    is written then.
    """
    from cavlc.outputs.export import export_trace

    with _bad_input():
        lines = export_trace(trace, to, out)
    for line in lines:
        typer.echo(line)


def _load_sweep(sweep_file: Path, sets: list[str] | None = None, preset: str | None = None) -> Scenario:
    """A sweep file's scenario (or a shipped one's, by name) with the ``--set`` overrides and the preset;
    exit 2 on bad input or a file without a sweep section."""
    from cavlc.experiments.plan import plan_sweep
    from cavlc.scenario.shipped import resolve

    sweep_file = resolve(sweep_file)
    with _sweep_errors(where=sweep_file):
        scenario = _load(sweep_file, sets, preset=preset)
        _runnable(scenario, sweep_file)
        plan_sweep(scenario)
    return scenario


def _runnable(scenario: Scenario, path: Path) -> None:
    """A valid scenario that this machine cannot run (its QP backend is not installed) is bad input."""
    from cavlc.scenario import environment_problems
    from cavlc.scenario.yamlsource import read_source

    problems = environment_problems(scenario, read_source(path))
    if problems:
        raise ScenarioError(problems)


WorkersOption = Annotated[
    int | None, typer.Option("--workers", "-j", help="Local worker processes (default: the CPUs; 1: in process).")
]
SchedulerOption = Annotated[
    str | None,
    typer.Option(
        "--scheduler", help="Run on an existing Dask cluster at this address (tcp://host:8786).", metavar="ADDRESS"
    ),
]
ResumeOption = Annotated[bool, typer.Option("--resume", help="Skip the samples already in the output directory.")]


@app.command(cls=_PlainCommand)
def sweep(
    sweep_file: Annotated[
        Path,
        typer.Argument(
            metavar="SWEEP", help="A sweep file (YAML with a 'sweep' section), or the name of a shipped one."
        ),
    ],
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Results directory (default: results/NAME).", metavar="DIR")
    ] = None,
    resume: ResumeOption = False,
    preset: PresetOption = None,
    sets: SetOption = None,
) -> None:
    """Run a Monte Carlo sweep: results.parquet, summary.json, figures and report.md in DIR.

    Exit code 0 when done, 2 for bad input (also: DIR holds another sweep), 130 when interrupted
    (the finished parts are kept; --resume completes them).
    """
    from cavlc import api

    scenario = _load_sweep(sweep_file, sets, preset)
    out = out or Path("results") / scenario.name
    with _sweep_errors(out):
        api.sweep(scenario, out, workers=workers, scheduler=scheduler, resume=resume, echo=typer.echo)


@contextmanager
def _sweep_errors(out: Path | None = None, where: Path | None = None) -> Iterator[None]:
    """Bad input of a sweep exits 2 (every diagnostic printed; ``where`` prefixes a sweep error);
    Ctrl-C exits 130, keeping the finished parts in ``out``."""
    from cavlc.experiments.plan import SweepError

    try:
        with _bad_input():  # the scenario's diagnostics, and any other user error
            try:
                yield
            except SweepError as exc:
                typer.echo(f"{where}: error: {exc}" if where else f"error: {exc}", err=True)
                raise typer.Exit(exc.exit_code) from None
    except (KeyboardInterrupt, Terminated) as exc:  # Ctrl-C (130), or SIGTERM (143)
        if out is None:
            raise
        typer.echo(f"interrupted: the finished parts are kept in {out}; run again with --resume", err=True)
        raise typer.Exit(getattr(exc, "exit_code", EXIT_INTERRUPTED)) from None


@app.command(cls=_PlainCommand)
def reproduce(
    quick: Annotated[bool, typer.Option("--quick", help="A reduced grid and sample count (under a minute).")] = False,
    out: Annotated[Path, typer.Option("--out", help="Output directory.", metavar="DIR")] = Path("results/reproduce"),
    workers: WorkersOption = None,
    scheduler: SchedulerOption = None,
    resume: ResumeOption = False,
    scenarios: Annotated[
        Path | None,
        typer.Option("--scenarios", help="Where the three sweep files are (default: the shipped ones).", metavar="DIR"),
    ] = None,
    preset: Annotated[
        str | None,
        typer.Option("--preset", help="Answer every reading as this preset does (cavlc readings lists them)."),
    ] = None,
    reading: Annotated[
        list[str] | None,
        typer.Option("--reading", help="NAME=CHOICE: answer one reading so (over --preset); repeatable."),
    ] = None,
    sensitivity: Annotated[
        bool,
        typer.Option("--sensitivity", help="Move one reading at a time away from the baseline; report each number."),
    ] = False,
    vary: Annotated[
        list[str] | None,
        typer.Option("--vary", help="With --sensitivity: only these readings (repeatable; default: every one)."),
    ] = None,
) -> None:
    """Run the paper's three sweeps (Figures 7, 9, 10) and report our numbers beside the paper's."""
    from cavlc.experiments.readings import parse_readings
    from cavlc.experiments.readings import preset as find_preset
    from cavlc.experiments.readings import reading as find_reading
    from cavlc.experiments.session import Execution
    from cavlc.experiments.session import reproduce as run_reproduction
    from cavlc.experiments.session import sensitivity as run_sensitivity
    from cavlc.scenario.shipped import shipped_dir

    where = scenarios or shipped_dir()
    with _sweep_errors(out):
        chosen = dict(find_preset(preset).choices) if preset else {}
        chosen.update(parse_readings(reading or []))
        for name in vary or []:
            find_reading(name)
        run = Execution(workers, scheduler, resume, typer.echo)
        if sensitivity:
            run_sensitivity(out, where, run, quick_run=quick, chosen=chosen, preset_name=preset, readings=vary or ())
        else:
            run_reproduction(out, where, run, quick_run=quick, chosen=chosen, preset_name=preset)


@app.command(cls=_PlainCommand)
def readings() -> None:
    """List the readings of the paper a reproduction depends on, their choices, and the presets."""
    from cavlc.experiments.readings import DEFAULT_PRESET, PRESETS, READINGS

    for r in READINGS:
        typer.echo(f"{r.name}: {r.question}")
        typer.echo(f"  sweeps: {', '.join(r.sweeps)}; shipped: {r.choices[0].name!r} ({r.why})")
        for c in r.choices:
            typer.echo(f"  - {c.name}")
    for p in PRESETS:
        default = " (the defaults)" if p.name == DEFAULT_PRESET else ""
        typer.echo(f"preset {p.name}{default}: {p.description}")
        for name, choice in p.choices:
            typer.echo(f"  {name} = {choice}")


@app.command(cls=_PlainCommand)
def calibrate(
    sweep_file: Annotated[
        Path | None,
        typer.Argument(metavar="SWEEP", help="The feasibility sweep (default: the shipped fig7_feasibility.yaml)."),
    ] = None,
    samples: Annotated[int, typer.Option("--samples", help="Samples per grid cell and evaluation.")] = 10,
    quick: Annotated[bool, typer.Option("--quick", help="A coarse grid and 3 samples per cell.")] = False,
    workers: WorkersOption = None,
    as_json: Annotated[
        Path | None, typer.Option("--json", help="Also write every evaluation here.", metavar="PATH")
    ] = None,
) -> None:
    """Calibrate the headway time gap and the inactive input range to the paper's 100% and 0% feasibility."""
    import dataclasses

    from cavlc.experiments.calibration import TARGET_0, TARGET_100
    from cavlc.experiments.calibration import calibrate as run_calibration
    from cavlc.outputs.tracefile import atomic_write_bytes

    if samples < 1:
        typer.echo(f"error: expected --samples >= 1, found {samples}", err=True)
        raise typer.Exit(EXIT_BAD_INPUT)
    if as_json is not None:  # a path that cannot be written is bad input now, not after the calibration
        from cavlc.outputs.tracefile import in_the_way

        blocked = in_the_way(as_json)
        if blocked:
            typer.echo(f"{as_json}: error: cannot write there: {blocked}", err=True)
            raise typer.Exit(EXIT_BAD_INPUT)
    scenario = _load_sweep(sweep_file or Path("fig7_feasibility.yaml"))
    if quick:
        result = run_calibration(
            scenario,
            samples=3,
            time_gaps_s=(0.5, 0.8, 1.2),
            inactive_ranges_mps2=(0.25, 0.5, 1.0),
            refine_iterations=2,
            workers=workers,
            progress=typer.echo,
        )
    else:
        result = run_calibration(scenario, samples=samples, workers=workers, progress=typer.echo)
    t, r = result.time_gap_s, result.inactive_range_mps2
    if as_json is not None:
        doc = {**dataclasses.asdict(result), "bracketed": result.bracketed, "misses": list(result.misses())}
        atomic_write_bytes(as_json, _json_text(doc).encode())
    rates = (
        f"F100 = {result.f100_rate:.3f} (paper {TARGET_100}), F0 = {result.f0_rate:.3f} (paper {TARGET_0}); "
        f"{result.samples} samples x {result.cells} cells per evaluation"
    )
    if not result.bracketed:
        typer.echo(f"not calibrated: the closest grid point is T = {t:.4g} s, r = {r:.4g} m/s^2; {rates}", err=True)
        for miss in result.misses():
            typer.echo(f"  {miss}", err=True)
        raise typer.Exit(1)
    typer.echo(f"calibrated: time_gap T = {t:.4g} s, inactive range r = {r:.4g} m/s^2; {rates}")
    typer.echo(
        f"as YAML:\ntraffic:\n  headway: {{time_gap: {t:.4g} s}}\ncooperation:\n"
        f"  inactive: {{a_max: {r:.4g} m/s^2, d_max: {-r:.4g} m/s^2}}"
    )


@app.command("scenarios", cls=_PlainCommand)
def list_scenarios(
    copy: Annotated[
        Path | None,
        typer.Option(
            "--copy",
            help="Copy them into DIR, with the schema beside them (their modelines point at it).",
            metavar="DIR",
        ),
    ] = None,
) -> None:
    """List the shipped scenarios (any command takes one by name, e.g. 'cavlc run bilane'), or copy them."""
    from cavlc.scenario.schema import schema_text
    from cavlc.scenario.shipped import copy_to, shipped

    if copy is not None:
        try:
            copied = copy_to(copy, schema_text())
        except CavlcError as exc:
            typer.echo(str(exc), err=True)
            raise typer.Exit(EXIT_BAD_INPUT) from None
        for path in copied:
            typer.echo(f"copied {path}")
        typer.echo(f"copied {copy / 'scenario.schema.json'} (the schema the copies' modelines name)")
        return
    for path in shipped():
        typer.echo(f"{path.stem}: {_summary(str(path)).split(': ok: ', 1)[1]}")
    typer.echo(f"(in {shipped()[0].parent if shipped() else '?'})")


@app.command(cls=_PlainCommand)
def schema() -> None:
    """Print the scenario JSON Schema (draft 2020-12)."""
    from cavlc.scenario.schema import schema_text

    sys.stdout.write(schema_text())


def main() -> None:
    """Entry point of the console script: SIGTERM unwinds as Ctrl-C does (outputs written only when
    complete, temporary files removed, workers stopped), exit 143 (Ctrl-C: 130)."""
    from cavlc.errors import terminate_as_interrupt

    terminate_as_interrupt()
    try:
        app()
    except CavlcError as exc:
        typer.echo(str(exc), err=True)
        raise SystemExit(exc.exit_code) from None
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        raise SystemExit(EXIT_INTERRUPTED) from None
