"""The Python API, for notebooks and scripts (``docs/api.md``); the ``cavlc`` command line is built on it.

>>> import cavlc
>>> scenario = cavlc.load_scenario("single")  # a file, a shipped scenario's name, or YAML text
>>> run = cavlc.run(scenario)
>>> run.completed, run.safety.ok
(True, True)

Everything here is re-exported by the package (``cavlc.run`` is :func:`run`); the names load on first
use, so that ``import cavlc`` stays light.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cavlc.errors import CavlcError

if TYPE_CHECKING:
    import pyarrow as pa

    from cavlc.core.config import Scenario
    from cavlc.core.records import Event, LaneChangeOutcome, RunResult
    from cavlc.core.safety import SafetyReport


def load_scenario(
    source: str | Path,
    *,
    overrides: Mapping[str, Any] | Sequence[tuple[str, Any]] = (),
    preset: str | None = None,
    sample: str | None = None,
) -> Scenario:
    """A checked scenario (frozen dataclasses, SI units) from ``source``.

    ``source``: a path to a YAML file; the name of a shipped scenario (``"bilane"``; ``cavlc scenarios``
    lists them); or YAML text (a string with a newline or a colon that names no file). ``overrides``:
    fields to change before the checks, by YAML path, as ``cavlc run --set PATH=VALUE`` does
    (``{"traffic.speed_mean": "75 mph", "lane_changes[0].target_lane": 2}``): a value is checked as the
    file's would be (units, schema, rules) and a problem with it names the override. ``preset``: answer
    the model's readings as that preset does (``cavlc readings``); an override wins over the preset where
    both set a field. ``sample``: one sample of a sweep file by its ID (``"c3-5.v1.s07"``), the scenario
    of that run.

    Raises :class:`cavlc.ScenarioError` (its ``diagnostics`` name file, line, field, what was expected
    and what was found) for bad input, and :class:`cavlc.CavlcError` for an unknown preset or sample.
    """
    from cavlc.scenario.loader import load_overridden
    from cavlc.scenario.shipped import resolve
    from cavlc.scenario.yamlsource import parse_source, read_source

    pairs = list(overrides.items()) if isinstance(overrides, Mapping) else [tuple(p) for p in overrides]
    if isinstance(source, str) and ("\n" in source or (":" in source and not _is_file(source))):
        raw = parse_source(source.encode("utf-8"), "<text>")
    else:
        raw = read_source(resolve(Path(source)))
    scenario = load_overridden(raw, pairs)
    if preset is not None:
        scenario = _keep_overrides(with_preset(scenario, preset), scenario, [str(p) for p, _ in pairs])
    if sample is not None:
        scenario = sample_of(scenario, sample)
    return scenario


def _keep_overrides(target: Scenario, loaded: Scenario, paths: Sequence[str]) -> Scenario:
    """``target`` with each field an override set taken back from ``loaded`` (where it was checked): an
    override wins over a preset."""
    from cavlc.scenario.fields import get_path, set_path
    from cavlc.scenario.loader import override_field_path

    for path in paths:
        field = override_field_path(path)
        values = get_path(loaded, field) if field is not None else []
        if len(values) == 1:
            target, _ = set_path(target, field, values[0])  # type: ignore[arg-type]
    return target


def _is_file(name: str) -> bool:
    try:
        return Path(name).is_file()
    except OSError:  # not a possible file name (too long, ...)
        return False


def with_preset(scenario: Scenario, preset: str) -> Scenario:
    """``scenario`` with every reading answered as ``preset`` does (``"plausible"``, ``"paper-literal"``)."""
    from cavlc.experiments.plan import SweepError
    from cavlc.experiments.readings import apply_readings
    from cavlc.experiments.readings import preset as find_preset

    try:
        return apply_readings(scenario, None, dict(find_preset(preset).choices))
    except SweepError as exc:
        raise CavlcError(f"preset: {exc}") from None


def sample_of(scenario: Scenario, sample_id: str) -> Scenario:
    """The scenario of one sample of a sweep, by its ID (as in results.parquet's ``id`` column)."""
    from cavlc.experiments.plan import SweepError, plan_sweep, sample_scenario

    try:
        plan = plan_sweep(scenario)
        return sample_scenario(plan, plan.spec_by_id(sample_id))
    except SweepError as exc:
        raise CavlcError(f"sample {sample_id!r}: {exc}") from None


@dataclass(frozen=True, eq=False)
class Run:
    """One closed-loop run: its outcome per lane change, its events, its trace and the safety check of it.

    ``trace``: one row per vehicle and step (the columns of ``cavlc run --trace``), a ``pyarrow.Table``
    (``run.trace.to_pandas()`` where pandas is installed). ``safety``: the independent check of the trace
    (``safety.ok``, ``safety.violations``).
    """

    scenario: Scenario
    result: RunResult
    safety: SafetyReport
    recording: Path | None

    @property
    def outcomes(self) -> tuple[LaneChangeOutcome, ...]:
        """One per lane change of the sequence, typed (``status``, ``feasible_first_try``, ``waited_s``, ...)."""
        return self.result.outcomes

    @property
    def events(self) -> tuple[Event, ...]:
        return self.result.events

    @property
    def completed(self) -> bool:
        """Every lane change completed."""
        return self.result.completed

    @property
    def trace(self) -> pa.Table:
        import pyarrow as pa

        columns = self.result.trace_columns()
        return pa.table({name: pa.array(values.tolist()) for name, values in columns.items()})

    def summary(self) -> dict[str, Any]:
        """The summary ``cavlc run --json`` prints."""
        from cavlc.outputs.summary import summary_dict

        return summary_dict(self.scenario, self.result, self.safety)


def run(
    scenario: Scenario,
    *,
    record: str | Path | None = None,
    timings: bool = False,
) -> Run:
    """Run ``scenario``'s lane-change sequence in closed loop and check the trace.

    ``record``: also write the Rerun recording to this ``.rrd`` path (``timings``: with the QPs' solve
    times, which makes it differ from run to run). A failed lane change is a result (``run.outcomes``),
    not an error.
    """
    from cavlc.core.loop import run_scenario
    from cavlc.core.safety import check_trace

    recorder = None
    if record is not None:
        if Path(record).suffix.lower() != ".rrd":
            raise CavlcError(f"record: expected a file name ending in .rrd, found {Path(record).name!r}")
        from cavlc.outputs.recording import Recorder

        recorder = Recorder(scenario, record, timings=timings)
    result = run_scenario(scenario, recorder)
    recorded = recorder.finish(result) if recorder is not None else None
    return Run(scenario, result, check_trace(result.trace_columns(), scenario), recorded)


def sweep(
    scenario: Scenario,
    out: str | Path,
    *,
    workers: int | None = 1,
    scheduler: str | None = None,
    resume: bool = False,
    figures: bool = True,
    echo: Callable[[str], Any] | None = None,
) -> pa.Table:
    """Run the Monte Carlo sweep of ``scenario`` (a scenario with a ``sweep`` section) into the directory
    ``out`` (results.parquet, summary.json, report.md, figures) and return its results table, one row per
    sample (:func:`read_results`).

    ``workers``: local processes (1, the default here: in this process; ``None``: one per CPU);
    ``scheduler``: a Dask scheduler's address instead (``pip install "cavlc[cluster]"``); ``resume``:
    keep the samples already in ``out``; ``echo``: where progress lines go (default: nowhere).
    """
    from cavlc.experiments.plan import SweepError, plan_sweep
    from cavlc.experiments.session import sweep_and_report

    directory = Path(out)
    try:
        plan = plan_sweep(scenario)
        sweep_and_report(
            plan,
            directory,
            workers=workers,
            scheduler=scheduler,
            resume=resume,
            echo=echo or (lambda _line: None),
            figures=figures,
        )
    except SweepError as exc:
        error = CavlcError(f"{scenario.name}: {exc}")
        error.exit_code = exc.exit_code  # 3 for a cluster that failed
        raise error from None
    return read_results(directory)


def read_results(directory: str | Path) -> pa.Table:
    """The results table of a sweep directory (its ``results.parquet``), one row per sample; the sweep's
    axis fields are in the table's schema metadata (``cavlc.axes``)."""
    from cavlc.experiments.results import read_results as read_table

    path = Path(directory)
    path = path / "results.parquet" if path.is_dir() else path
    if not path.is_file():
        raise CavlcError(f"{directory}: error: expected a sweep directory with a results.parquet, found none")
    table, _axes = read_table(path)
    return table


def readings() -> Mapping[str, tuple[str, ...]]:
    """The model's readings a reproduction depends on, and their choices (the shipped one first)."""
    from cavlc.experiments.readings import READINGS

    return {r.name: tuple(c.name for c in r.choices) for r in READINGS}
