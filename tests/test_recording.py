"""Rerun recordings of a run: content read back against the trace, validity, determinism, atomicity, CLI."""

from __future__ import annotations

import itertools
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from cavlc.cli import app
from cavlc.core.config import Scenario
from cavlc.core.loop import run_scenario
from cavlc.core.qp import Attempts, NativePiqp, QPGroup, QPStatus
from cavlc.core.records import RunResult, StepRecord
from cavlc.outputs.recording import (
    CHAR_PX,
    KEY_EVENTS,
    LABEL_PAD_PX,
    LABEL_PX,
    LEGEND,
    MARGIN_SERIES,
    NO_VALUE,
    PLOTS,
    RELATIVE,
    RUN_DOCUMENT,
    SAFETY_SERIES,
    SERIES,
    SERIES_GROUPS,
    STEP_EVENTS,
    TCAV_COLOUR,
    TIMING_SERIES,
    WORLD,
    ZERO,
    Recorder,
    RecordingError,
    event_text,
    is_key_event,
    legend_entries,
    road_layout,
    threshold_entity,
    vehicle_colours,
)
from cavlc.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
BILANE = ROOT / "scenarios" / "bilane.yaml"
SINGLE = ROOT / "scenarios" / "single.yaml"
FOUR_LANE = ROOT / "scenarios" / "four_lane.yaml"

rrd = pytest.importorskip("rerun.chunk")


def rerun_binary() -> str:
    beside = Path(sys.executable).parent / "rerun"
    found = str(beside) if beside.is_file() else shutil.which("rerun")
    if found is None:
        pytest.skip("the rerun binary is not installed")
    return found


def rerun_cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "CI": "1"}  # CI: the binary writes no analytics settings
    env.pop("RERUN", None)
    return subprocess.run([rerun_binary(), *args], capture_output=True, text=True, timeout=60, env=env)


def verify(path: Path) -> None:
    out = rerun_cli("rrd", "verify", str(path))
    assert out.returncode == 0, out.stderr


def record(scenario: Scenario, path: Path, *, timings: bool = False) -> RunResult:
    recorder = Recorder(scenario, path, timings=timings)
    result = run_scenario(scenario, recorder)
    assert recorder.finish(result) == path
    verify(path)
    return result


class Keeping:
    """An observer that keeps the loop's step records and forwards everything to a recorder."""

    def __init__(self, recorder: Recorder) -> None:
        self.recorder, self.steps = recorder, list[StepRecord]()

    def on_step(self, record: StepRecord) -> None:
        self.steps.append(record)
        self.recorder.on_step(record)

    def on_event(self, event: Any) -> None:
        self.recorder.on_event(event)


def temporal(path: Path, entity: str) -> dict[str, list[Any]]:
    """The temporal rows of one entity, every chunk concatenated, sorted by step."""
    chunks = rrd.RrdReader(path).stream().filter(content=entity, is_static=False).to_chunks()
    rows: dict[str, list[Any]] = {}
    for chunk in chunks:
        for name, values in chunk.to_record_batch().to_pydict().items():
            rows.setdefault(name, []).extend(values)
    order = np.argsort(rows["step"], kind="stable")
    return {name: [values[i] for i in order] for name, values in rows.items()}


def event_log(path: Path) -> dict[str, list[Any]]:
    """Both event logs, the key events' and the per-step ones, in the order of the run (by step; at a
    step, the loop gives the key events of a lane change's start after its waiting and solver events,
    and a completion before the next lane change's events: see ``in_log_order``)."""
    key, rest = (temporal(path, e) if e in entities(path) else {} for e in (KEY_EVENTS, STEP_EVENTS))
    return {name: key.get(name, []) + rest.get(name, []) for name in ("step", "TextLog:text", "TextLog:level")}


def in_log_order(events: Sequence[Any]) -> list[Any]:
    """The events as ``event_log`` reads them back: the key events, then the others."""
    return [e for e in events if is_key_event(e)] + [e for e in events if not is_key_event(e)]


def entities(path: Path) -> set[str]:
    return set(rrd.RrdReader(path).store().schema().entity_paths())


def series(path: Path, kind: str, vehicle: str) -> dict[str, list[Any]]:
    """One vehicle's series of ``/plots/<kind>``: its instance, found by the series' names (on every
    row), at the steps where it has a value (``NO_VALUE``: none)."""
    rows = temporal(path, f"{PLOTS}/{kind}")
    names = rows["SeriesLines:names"][0]
    assert all(n == names for n in rows["SeriesLines:names"])
    assert all(len(v) == len(names) for v in rows["Scalars:scalars"])
    j = next(i for i, n in enumerate(names) if n == vehicle or n.startswith(f"{vehicle} ("))
    keep = [k for k, v in enumerate(rows["Scalars:scalars"]) if v[j] != NO_VALUE]
    return {"step": [rows["step"][k] for k in keep], "Scalars:scalars": [[rows["Scalars:scalars"][k][j]] for k in keep]}


def blueprint_parts(path: Path) -> dict[str, dict[str, Any]]:
    """The embedded blueprint's parts: blueprint entity path -> its components (first row each)."""
    reader = rrd.RrdReader(path)
    (store,) = reader.blueprints()
    parts: dict[str, dict[str, Any]] = {}
    for chunk in reader.stream(store=store).to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name:  # components (not the row ids, the blueprint and log_time timelines)
                parts.setdefault(chunk.entity_path, {})[name] = batch.column(name).to_pylist()[0]
    return parts


def blueprint_views(path: Path) -> dict[str, str]:
    """The embedded blueprint's views: origin -> view class."""
    return {
        c["ViewBlueprint:space_origin"][0]: c["ViewBlueprint:class_identifier"][0]
        for c in blueprint_parts(path).values()
        if "ViewBlueprint:space_origin" in c
    }


def expected_rows(result: RunResult) -> dict[int, list[tuple[str, float, float]]]:
    """Per step, the vehicles the recording draws: the step's rows, and the run's final rows at its last step."""
    cols = result.trace_columns()
    out: dict[int, list[tuple[str, float, float]]] = {}
    steps = sorted(set(cols["step"].tolist()))
    for s in steps:
        idx = np.flatnonzero(cols["step"] == s)
        live = [i for i in idx if cols["phase"][i] not in ("released", "final")]
        use = live or list(idx)
        out[s] = sorted((str(cols["vehicle"][i]), float(cols["x"][i]), float(cols["y"][i])) for i in use)
    return out


@pytest.fixture(scope="module")
def bilane(tmp_path_factory: pytest.TempPathFactory) -> tuple[Scenario, RunResult, Path]:
    scenario = load_scenario(BILANE)
    path = tmp_path_factory.mktemp("rec") / "bilane.rrd"
    return scenario, record(scenario, path), path


def recorded_with_steps(scenario: Scenario, path: Path, *, timings: bool) -> list[StepRecord]:
    """Record a run (verified) and return the loop's step records."""
    keeping = Keeping(Recorder(scenario, path, timings=timings))
    keeping.recorder.finish(run_scenario(scenario, keeping))
    verify(path)
    return keeping.steps


def effort_of(steps: list[StepRecord], scenario: Scenario, vehicle: str) -> dict[int, tuple[int, int, float]]:
    """Per step, the QP effort of one CHDV (by id) from the step records: (QPs, iterations, ms)."""
    where = {c.id: (j, c.role) for j, lc in enumerate(scenario.lane_changes) for c in lc.chdvs}
    j, role = where[vehicle]
    return {
        r.step: (e.qps, e.iterations, e.solve_time_s * 1e3)
        for r in steps
        if r.lane_change == j and (e := r.qp_effort.get(role)) is not None
    }


def test_vehicle_positions_per_step_match_the_trace(bilane: tuple[Scenario, RunResult, Path]) -> None:
    _, result, path = bilane
    expected = expected_rows(result)
    world = temporal(path, f"{WORLD}/vehicles")
    assert world["step"] == sorted(expected)  # one row per step, the final state included
    rel = temporal(path, f"{RELATIVE}/vehicles")
    assert rel["step"] == world["step"]
    frame = temporal(path, RELATIVE)  # the TCAV's frame: translated by x_TCAV at each step
    assert frame["step"] == world["step"]
    for k, step in enumerate(world["step"]):
        got = sorted(
            (label, c[0], -c[1])
            for label, c in zip(world["Boxes2D:labels"][k], world["Boxes2D:centers"][k], strict=True)
        )
        want = expected[step]
        assert [g[0] for g in got] == [w[0] for w in want]
        np.testing.assert_allclose([g[1:] for g in got], [w[1:] for w in want], rtol=1e-6, atol=1e-3)
        # the TCAV's frame: the same positions less the TCAV's x, the TCAV at 0
        tcav_x = next(w[1] for w in want if w[0] == "TCAV")
        np.testing.assert_allclose(frame["Transform3D:translation"][k], [[tcav_x, 0.0, 0.0]], atol=1e-3)
        rel_x = dict(zip(rel["Boxes2D:labels"][k], (c[0] for c in rel["Boxes2D:centers"][k]), strict=True))
        assert rel_x["TCAV"] == pytest.approx(0.0, abs=1e-3)
        for label, x, _ in want:
            assert rel_x[label] == pytest.approx(x - tcav_x, abs=1e-3)


def test_series_match_the_trace_and_the_margin_definitions(bilane: tuple[Scenario, RunResult, Path]) -> None:
    scenario, result, path = bilane
    cols = result.trace_columns()
    live = np.isin(cols["phase"], ["released", "final"], invert=True)

    def trace_of(vehicle: str, column: str, final: bool = False) -> tuple[list[int], np.ndarray]:
        # final: x and v are recorded at the run's final state too (not at a mid-run release)
        m = (live | (final & (cols["step"] == result.steps))) & (cols["vehicle"] == vehicle)
        return cols["step"][m].tolist(), np.asarray(cols[column][m], dtype=float)

    for vehicle in ("TCAV", "lc0.FHDV1", "lc1.PHDV2"):
        for kind in ("x", "v", "a", "jerk"):
            got = series(path, kind, vehicle)
            steps, values = trace_of(vehicle, kind, final=kind in ("x", "v"))
            assert got["step"] == steps
            np.testing.assert_allclose([s[0] for s in got["Scalars:scalars"]], values, rtol=1e-9, atol=1e-9)
    # gap margin of FHDV1 = x_TCAV - x_FHDV1 - l1; of PHDV2 = x_PHDV2 - x_PHDV1 - l2
    steps, x_f1 = trace_of("lc0.FHDV1", "x")
    _, x_t = trace_of("TCAV", "x")
    x_t = x_t[: len(steps)]
    got = series(path, "gap_margin", "lc0.FHDV1")
    np.testing.assert_allclose([s[0] for s in got["Scalars:scalars"]], x_t - x_f1 - scenario.safety.l1_m)
    steps, x_p2 = trace_of("lc1.PHDV2", "x")
    _, x_p1 = trace_of("lc1.PHDV1", "x")
    got = series(path, "gap_margin", "lc1.PHDV2")
    np.testing.assert_allclose([s[0] for s in got["Scalars:scalars"]], x_p2 - x_p1 - scenario.safety.l2_m)
    # a safe run has non-negative circle margins for the controlled pairs, i.e. once the TCAV has left
    # its lane centre in that CHDV's lane change (side by side while waiting, 3 m circles on 3.7 m lanes
    # overlap and are not controlled)
    tcav = cols["vehicle"] == "TCAV"
    left = {
        (int(st), int(lc))
        for st, lc, y, lane in zip(
            cols["step"][tcav], cols["lane_change"][tcav], cols["y"][tcav], cols["lane"][tcav], strict=True
        )
        if abs(y - lane * scenario.road.lane_width_m) > 0.01
    }
    checked = 0
    for vehicle in ("lc0.FHDV1", "lc0.PHDV1", "lc1.FHDV1", "lc1.PHDV1"):
        got = series(path, "circle_margin", vehicle)
        lc = int(vehicle[2])
        margins = [m[0] for st, m in zip(got["step"], got["Scalars:scalars"], strict=True) if (st, lc) in left]
        checked += len(margins)
        assert margins and min(margins) > 0.0
    assert checked >= 4


def test_qp_effort_per_chdv_and_step_matches_the_step_records(tmp_path: Path) -> None:
    """QPs and iterations per step are always recorded (deterministic); solve times only with timings."""
    scenario = load_scenario(BILANE)
    path = tmp_path / "effort.rrd"
    steps = recorded_with_steps(scenario, path, timings=False)
    entities = set(rrd.RrdReader(path).store().schema().entity_paths())
    assert f"{PLOTS}/qps" in entities and f"{PLOTS}/iterations" in entities
    assert not {f"{PLOTS}/{kind}" for kind in TIMING_SERIES} & entities  # a default recording stays deterministic
    checked = 0
    for lc in scenario.lane_changes:
        for c in lc.chdvs:
            want = effort_of(steps, scenario, c.id)
            assert want and all(qps >= 1 for qps, _, _ in want.values())
            for kind, k in (("qps", 0), ("iterations", 1)):
                got = series(path, kind, c.id)
                assert got["step"] == sorted(want)
                assert [v[0] for v in got["Scalars:scalars"]] == [float(want[s][k]) for s in got["step"]]
                checked += len(got["step"])
    assert checked > 0
    assert "TCAV" not in temporal(path, f"{PLOTS}/qps")["SeriesLines:names"][0]  # its planner solves no QP


def test_timings_record_the_solve_times_of_the_step_records(tmp_path: Path) -> None:
    scenario = load_scenario(BILANE)
    path = tmp_path / "timed.rrd"
    steps = recorded_with_steps(scenario, path, timings=True)  # verified by rerun rrd verify
    for lc in scenario.lane_changes:
        for c in lc.chdvs:
            want = effort_of(steps, scenario, c.id)
            got = series(path, "solve_time", c.id)
            assert got["step"] == sorted(want)
            ms = np.array([v[0] for v in got["Scalars:scalars"]])
            assert np.all(np.isfinite(ms)) and np.all(ms > 0.0)
            np.testing.assert_allclose(ms, [want[s][2] for s in got["step"]], rtol=1e-12)
    assert blueprint_views(path)[f"{PLOTS}/solve_time"] == "TimeSeries"  # in the solver tab
    # the rest is as without timings
    other = tmp_path / "untimed.rrd"
    recorded_with_steps(scenario, other, timings=False)
    for kind in ("qps", "iterations", "x"):
        timed, untimed = temporal(path, f"{PLOTS}/{kind}"), temporal(other, f"{PLOTS}/{kind}")
        assert timed["step"] == untimed["step"] and timed["Scalars:scalars"] == untimed["Scalars:scalars"]


def test_events_are_a_text_log_with_levels(bilane: tuple[Scenario, RunResult, Path]) -> None:
    _, result, path = bilane
    log = event_log(path)
    assert len(log["step"]) == len(result.events) > 0
    assert [t[0] for t in log["TextLog:text"]] == [event_text(e) for e in in_log_order(result.events)]
    assert [level[0] for level in log["TextLog:level"]] == [e.level.upper() for e in in_log_order(result.events)]


def test_the_key_events_have_a_log_of_their_own(bilane: tuple[Scenario, RunResult, Path]) -> None:
    """Feasible, started, completed (aborted, failed) in KEY_EVENTS, in order; waiting, solver and
    fallback events per step apart, in STEP_EVENTS."""
    _, result, path = bilane
    key = [t[0] for t in temporal(path, KEY_EVENTS)["TextLog:text"]]
    want = [e for e in result.events if e.kind in ("feasible", "lane_change_started", "completed", "aborted")]
    assert key == [event_text(e) for e in want]
    assert [t.split(":")[0] for t in key] == ["feasible", "lane_change_started", "completed"] * 2
    rest = [t[0] for t in temporal(path, STEP_EVENTS)["TextLog:text"]]
    assert rest == [event_text(e) for e in result.events if e not in want]
    assert rest and not any(t.startswith(("feasible", "lane_change_started", "completed")) for t in rest)
    views = blueprint_views(path)
    assert views[KEY_EVENTS] == "TextLog" and views[STEP_EVENTS] == "TextLog"


def test_a_failed_lane_change_is_a_key_event(tmp_path: Path) -> None:
    """A lane change that is never feasible fails with an error-level infeasible_start: a key event."""
    from dataclasses import replace

    scenario = load_scenario(SINGLE)
    scenario = replace(scenario, timing=replace(scenario.timing, max_wait_s=0.0))
    path = tmp_path / "failed.rrd"
    result = record(scenario, path)
    failed = [e for e in result.events if e.kind == "infeasible_start" and e.level == "error"]
    if not failed:
        pytest.skip("this sample starts at once: nothing fails")
    key = [t[0] for t in temporal(path, KEY_EVENTS)["TextLog:text"]]
    assert event_text(failed[0]) in key


def test_a_lane_change_sequence_records_every_manoeuvre(bilane: tuple[Scenario, RunResult, Path]) -> None:
    scenario, result, path = bilane
    assert [o.status for o in result.outcomes] == ["completed", "completed"]
    texts = [t[0] for t in temporal(path, KEY_EVENTS)["TextLog:text"]]
    for j in (0, 1):
        assert sum(t.startswith("lane_change_started") and f"[lane change {j}]" in t for t in texts) == 1
        assert sum(t.startswith("completed") and f"[lane change {j}]" in t for t in texts) == 1
    world = temporal(path, f"{WORLD}/vehicles")
    labels = {label for step in world["Boxes2D:labels"] for label in step}
    assert {c.id for lc in scenario.lane_changes for c in lc.chdvs} <= labels
    tcav_y = [-c[0][1] for c in world["Boxes2D:centers"] if c]  # the TCAV is drawn first
    w = scenario.road.lane_width_m
    assert tcav_y[0] == pytest.approx(0.0) and tcav_y[-1] == pytest.approx(2 * w, abs=0.06)
    assert any(abs(y - w) < 0.06 for y in tcav_y)  # it passed through lane 1
    plan = temporal(path, f"{WORLD}/tcav_plan")
    assert [len(s) for s in plan["LineStrips2D:strips"]] == [1] * result.steps + [0]  # none at the final state
    pred = temporal(path, f"{WORLD}/chdv_predictions")
    Np = scenario.timing.prediction_horizon
    assert all(len(s) == 4 and all(len(strip) == Np + 1 for strip in s) for s in pred["LineStrips2D:strips"][:-1])


class FailingAfterStart(NativePiqp):
    """PIQP, except that every QP 'fails' (numerically) for the 3 steps after the lane change starts
    (a test double of a backend); also the observer that arms it, forwarding everything to a recorder."""

    def __init__(self, recorder: Recorder) -> None:
        super().__init__()
        self.recorder, self.left = recorder, 0

    def solve(self, group: QPGroup, rows: Sequence[int], effort: bool) -> Attempts:
        if self.left > 0:
            return Attempts([None] * len(rows), [QPStatus.NUMERICAL] * len(rows))
        return super().solve(group, rows, effort)

    def on_event(self, event: Any) -> None:
        if event.kind == "lane_change_started":
            self.left = 3
        self.recorder.on_event(event)

    def on_step(self, record: Any) -> None:
        self.left = max(self.left - 1, 0)
        self.recorder.on_step(record)


def test_solver_failures_and_fallbacks_are_recorded_with_their_levels(tmp_path: Path) -> None:
    scenario = load_scenario(SINGLE)
    path = tmp_path / "fallback.rrd"
    recorder = Recorder(scenario, path)
    double = FailingAfterStart(recorder)
    result = run_scenario(scenario, double, solver=double)
    recorder.finish(result)
    verify(path)
    log = event_log(path)
    kinds = [e.kind for e in result.events]
    assert "solver_failure" in kinds and "fallback" in kinds
    assert [t[0] for t in log["TextLog:text"]] == [event_text(e) for e in in_log_order(result.events)]
    steps_log = [t[0] for t in temporal(path, STEP_EVENTS)["TextLog:text"]]
    assert any(t.startswith("solver_failure") for t in steps_log) and any(t.startswith("fallback") for t in steps_log)
    levels = {level[0] for level in log["TextLog:level"]}
    assert {"INFO", "WARN"} <= levels
    assert set(log["step"]) == {e.step for e in result.events}
    status = series(path, "status", "TCAV")
    codes = [s[0] for s in status["Scalars:scalars"]]
    assert 3.0 in codes  # a TCAV fallback action
    fallback_steps = {e.step for e in result.events if e.kind == "fallback" and e.vehicle == "TCAV"}
    assert {status["step"][i] for i, c in enumerate(codes) if c == 3.0} == fallback_steps


def test_static_documents_and_entities(bilane: tuple[Scenario, RunResult, Path]) -> None:
    scenario, _, path = bilane
    reader = rrd.RrdReader(path)
    entities = set(reader.store().schema().entity_paths())
    for e in (
        RUN_DOCUMENT,  # the scenario and the versions
        KEY_EVENTS,
        STEP_EVENTS,
        LEGEND,
        ZERO,
        f"{WORLD}/markings",
        f"{WORLD}/vehicles",
        f"{WORLD}/buffer_circles",
        f"{WORLD}/tcav_plan",
        f"{WORLD}/chdv_predictions",
        RELATIVE,
        f"{RELATIVE}/vehicles",
        *(f"{PLOTS}/{kind}" for kind in SERIES if kind not in TIMING_SERIES),
    ):
        assert e in entities, e
    assert len(reader.blueprints()) == 1  # the embedded blueprint
    docs = reader.stream().filter(content="/docs/**", is_static=True).to_chunks()
    text = " ".join(str(v) for c in docs for v in c.to_record_batch().to_pydict().get("TextDocument:text", []))
    assert f"name: {scenario.name}" in text
    for package in ("cavlc", "python", "numpy", "rerun-sdk", "piqp", "qpsolvers"):
        assert f"| {package} |" in text
    (rec,) = reader.recordings()
    assert rec.application_id == "cavlc" and len(rec.recording_id) == 36  # a uuid4


def test_the_blueprint_shows_the_road_every_series_the_events_and_the_document(
    bilane: tuple[Scenario, RunResult, Path],
) -> None:
    _, _, path = bilane
    views = blueprint_views(path)
    assert views.pop(RELATIVE) == "2D"  # the road, in the TCAV's frame
    assert views.pop(LEGEND) == "2D"  # the vehicles' colours
    assert views.pop(KEY_EVENTS) == "TextLog"
    assert views.pop(STEP_EVENTS) == "TextLog"
    assert views.pop(RUN_DOCUMENT) == "TextDocument"
    assert views == {f"{PLOTS}/{kind}": "TimeSeries" for kind in SERIES if kind not in TIMING_SERIES}
    parts = blueprint_parts(path)
    view_of = {c["ViewBlueprint:space_origin"][0]: e for e, c in parts.items() if "ViewBlueprint:space_origin" in c}
    for kind in views:
        # no plot has a legend of its own (the legend view has them all); the margins draw the zero line
        assert parts[f"{view_of[kind]}/PlotLegend"]["PlotLegend:visible"] == [False]
        query = parts[f"{view_of[kind]}/ViewContents"]["ViewContents:query"]
        assert (ZERO in query) == (kind.removeprefix(f"{PLOTS}/") in MARGIN_SERIES)
    # the road view is framed on its road, the lanes' labels and the metre scale
    bounds = parts[f"{view_of[RELATIVE]}/VisualBounds2D"]["VisualBounds2D:range"][0]
    lanes, w = load_scenario(BILANE).road.lanes, load_scenario(BILANE).road.lane_width_m
    assert bounds["y_range"][0] < -(lanes - 0.5) * w - 1.0 and bounds["y_range"][1] > 0.5 * w + 3.0
    assert parts["/time_panel"]["TimePanelBlueprint:timeline"] == ["sim_time"]
    # the plots in tabs, one grid of plots per group of SERIES_GROUPS
    import rerun.blueprint as rrb

    path_of = {  # origin -> the view's blueprint path, as containers name their contents
        c["ViewBlueprint:space_origin"][0]: e.removeprefix("/")
        for e, c in parts.items()
        if "ViewBlueprint:space_origin" in c
    }
    kind_of = {e: c["ContainerBlueprint:container_kind"][0] for e, c in parts.items() if e.startswith("/container/")}
    grids = {
        tuple(parts[e]["ContainerBlueprint:contents"])
        for e, k in kind_of.items()
        if k == rrb.components.ContainerKind.Grid.value
    }
    assert grids == {
        tuple(path_of[f"{PLOTS}/{k}"] for k in kinds if k not in TIMING_SERIES) for _, kinds in SERIES_GROUPS
    }
    tabs = {
        tuple(parts[e]["ContainerBlueprint:contents"])
        for e, k in kind_of.items()
        if k == rrb.components.ContainerKind.Tabs.value
    }
    grid_of = {
        tuple(parts[e]["ContainerBlueprint:contents"]): e.removeprefix("/")
        for e, k in kind_of.items()
        if k == rrb.components.ContainerKind.Grid.value
    }
    plot_tabs = tuple(
        grid_of[tuple(path_of[f"{PLOTS}/{k}"] for k in kinds if k not in TIMING_SERIES)] for _, kinds in SERIES_GROUPS
    )
    # the plots' tabs, a grid a group; beside them the per-step events and the document in tabs
    assert tabs == {plot_tabs, (path_of[STEP_EVENTS], path_of[RUN_DOCUMENT])}


@pytest.fixture(scope="module")
def four_lane(tmp_path_factory: pytest.TempPathFactory) -> tuple[Scenario, RunResult, Path, Recorder]:
    """The shipped four-lane scenario (three lane changes, 12 CHDVs), recorded; with its recorder."""
    scenario = load_scenario(FOUR_LANE)
    path = tmp_path_factory.mktemp("rec") / "four_lane.rrd"
    recorder = Recorder(scenario, path)
    result = run_scenario(scenario, recorder)
    recorder.finish(result)
    verify(path)
    return scenario, result, path, recorder


def rgb(packed: int) -> tuple[int, int, int]:
    """A colour as Rerun stores it (0xRRGGBBAA), without its alpha."""
    return ((packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255)


def test_every_vehicle_has_one_colour_of_its_own_in_every_view(
    four_lane: tuple[Scenario, RunResult, Path, Recorder],
) -> None:
    """Box, label, prediction (strip and dots), the legend and every plot: one colour per vehicle,
    a different one for each (the four of a lane change as much as CHDVs of different lane changes)."""
    scenario, _, path, _ = four_lane
    want = vehicle_colours(scenario)
    ids = [scenario.cav.id] + [c.id for lc in scenario.lane_changes for c in lc.chdvs]
    assert set(want) == set(ids) and len(set(want.values())) == len(ids) == 13
    assert want[scenario.cav.id] == TCAV_COLOUR
    rel = temporal(path, f"{RELATIVE}/vehicles")
    seen: dict[str, set[tuple[int, int, int]]] = {}
    for labels, boxes, dots in zip(rel["Boxes2D:labels"], rel["Boxes2D:colors"], rel["Points2D:colors"], strict=True):
        assert boxes == dots  # each label in its box's colour
        for vid, c in zip(labels, boxes, strict=True):
            seen.setdefault(vid, set()).add(rgb(c))
    assert seen == {v: {want[v]} for v in ids}
    # predictions: each strip starts at its CHDV's position; its dots follow it, in its colour
    world = temporal(path, f"{WORLD}/vehicles")
    pred = temporal(path, f"{WORLD}/chdv_predictions")
    checked = 0
    for k, (strips, colours, dots) in enumerate(
        zip(pred["LineStrips2D:strips"], pred["LineStrips2D:colors"], pred["Points2D:colors"], strict=True)
    ):
        at = {
            tuple(np.round(c, 3)): v
            for v, c in zip(world["Boxes2D:labels"][k], world["Boxes2D:centers"][k], strict=True)
        }
        owners = [at[tuple(np.round(strip[0], 3))] for strip in strips]
        assert [rgb(c) for c in colours] == [want[v] for v in owners]
        assert [rgb(c) for c in dots] == [want[v] for v, strip in zip(owners, strips, strict=True) for _ in strip[1:]]
        checked += len(strips)
    assert checked > 0
    # every plot: its series' colours by their names
    for kind in SERIES:
        if kind in TIMING_SERIES:
            continue
        rows = temporal(path, f"{PLOTS}/{kind}")
        names, colours = rows["SeriesLines:names"][0], rows["SeriesLines:colors"][0]
        assert {n.split(" (")[0]: rgb(c) for n, c in zip(names, colours, strict=True)} == {
            v: want[v] for v in ids if v != scenario.cav.id or SERIES[kind][1]
        }
    # the legend: every vehicle in its colour
    legend = [c for c in rrd.RrdReader(path).stream().filter(content=LEGEND, is_static=True).to_chunks()]
    recorded = legend[0].to_record_batch().to_pydict()
    entries = legend_entries(scenario)
    assert recorded["Points2D:labels"][0] == [t for _, _, t, _ in entries]
    assert [rgb(c) for c in recorded["Points2D:colors"][0]] == [c for _, _, _, c in entries]
    assert {c for _, _, _, c in entries} >= set(want.values())


def test_the_margins_have_a_zero_line(bilane: tuple[Scenario, RunResult, Path]) -> None:
    """0 is each margin's constraint boundary: an entity of zeros at every step, drawn in every
    margin plot (the blueprint test checks the views' contents)."""
    _, result, path = bilane
    zero = temporal(path, ZERO)
    assert zero["step"] == temporal(path, f"{PLOTS}/gap_margin")["step"]
    assert all(v == [0.0] for v in zero["Scalars:scalars"]) and len(zero["step"]) == result.steps + 1


def test_the_safety_measures_are_plotted_with_their_thresholds(
    four_lane: tuple[Scenario, RunResult, Path, Recorder],
) -> None:
    """The safety tab: each vehicle's THW, TTC and DRAC as the trace has them (none where the trace
    has NaN), and each measure's threshold (``scenario.safety_measures``) a line of its own."""
    scenario, result, path, _ = four_lane
    cols = result.trace_columns()
    views = blueprint_views(path)
    checked = 0
    for kind in SAFETY_SERIES:
        assert views[f"{PLOTS}/{kind}"] == "TimeSeries"
        for vehicle in ("TCAV", "lc0.FHDV1", "lc2.PHDV1"):
            got = series(path, kind, vehicle)
            m = (cols["vehicle"] == vehicle) & np.isfinite(np.asarray(cols[kind], dtype=float))
            # the recording draws the CHDVs of the lane change under way, and the run's final state
            drawn = set(temporal(path, f"{WORLD}/vehicles")["step"])
            want = {int(st): float(v) for st, v in zip(cols["step"][m], cols[kind][m], strict=True) if st in drawn}
            live = {st: want[st] for st in got["step"]}
            assert set(got["step"]) <= set(want)
            np.testing.assert_allclose([v[0] for v in got["Scalars:scalars"]], list(live.values()), rtol=1e-12)
            checked += len(got["step"])
        line = temporal(path, threshold_entity(kind))
        assert all(v == [getattr(scenario.safety_measures, kind)] for v in line["Scalars:scalars"])
    assert checked > 50


def label_boxes(layout: Any, points: Sequence[Sequence[float]], texts: Sequence[str]) -> np.ndarray:
    """The rectangles ``[x0, y0, x1, y1]`` (view coordinates [m]) the viewer draws labels in, at the
    road view's nominal scale: centred under their point, from 1 px below it, ``LABEL_PX`` high."""
    s = layout.px_per_m
    out = []
    for (x, y), t in zip(points, texts, strict=True):
        half = (CHAR_PX * len(t) + LABEL_PAD_PX) / 2.0 / s
        out.append([x - half, y + 1.0 / s, x + half, y + LABEL_PX / s])
    return np.array(out).reshape(-1, 4)


def overlaps(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3])


def on_path(path_points: np.ndarray, width: float) -> np.ndarray:
    """The TCAV's path as rectangles ``[x0, y0, x1, y1]`` around its points, every 0.25 m along it."""
    dense = [path_points[:1]]
    for p, q in itertools.pairwise(path_points):
        n = max(int(np.hypot(*(q - p)) / 0.25), 1)
        dense.append(p + (q - p) * np.linspace(0.0, 1.0, n + 1)[1:, None])
    pts = np.concatenate(dense)
    return np.column_stack([pts - width, pts + width])


@pytest.mark.parametrize("which", ["bilane", "four_lane"])
def test_labels_cover_neither_the_tcav_its_path_nor_each_other(
    which: str, tmp_path: Path, four_lane: tuple[Scenario, RunResult, Path, Recorder]
) -> None:
    """At every step, in the road view at its nominal scale: the vehicles' labels, the lanes' and the
    metre scale's overlap no box, no point of the TCAV's planned path (its dots' width), and no
    other label."""
    if which == "four_lane":
        scenario, _, path, recorder = four_lane
    else:
        scenario = load_scenario(BILANE)
        path = tmp_path / "bilane.rrd"
        recorder = Recorder(scenario, path)
        recorder.finish(run_scenario(scenario, recorder))
    layout = road_layout(recorder.bounds(recorder.recorded()))
    rel = temporal(path, f"{RELATIVE}/vehicles")
    frame = temporal(path, RELATIVE)
    plan = temporal(path, f"{WORLD}/tcav_plan")
    assert rel["step"] == frame["step"] == plan["step"]
    checked_path = 0
    for k in range(len(rel["step"])):
        texts = rel["Points2D:labels"][k]
        assert "TCAV" in texts and all(len(t) <= 5 for t in texts)  # short: the role, or the TCAV's id
        labels = label_boxes(layout, rel["Points2D:positions"][k], texts)
        # the lanes' and the scale's labels are in the same view, through the same frame
        fixed = label_boxes(layout, frame["Points2D:positions"][k], frame["Points2D:labels"][k])
        every = np.concatenate([labels, fixed])
        for i, j in itertools.combinations(range(len(every)), 2):
            assert not overlaps(every[i], every[j]), (rel["step"][k], i, j)
        boxes = np.array(
            [
                [x - hx, y - hy, x + hx, y + hy]
                for (x, y), (hx, hy) in zip(rel["Boxes2D:centers"][k], rel["Boxes2D:half_sizes"][k], strict=True)
            ]
        )
        for label in every:
            assert not any(overlaps(label, box) for box in boxes), rel["step"][k]
        for strip in plan["LineStrips2D:strips"][k]:
            tx = frame["Transform3D:translation"][k][0][0]
            points = np.array(strip) - [tx, 0.0]
            for r in on_path(points, 0.3):
                assert not any(overlaps(label, r) for label in labels), (rel["step"][k], points)
            checked_path += 1
    assert checked_path > 10


def test_two_runs_give_equal_recordings_with_their_own_ids(tmp_path: Path) -> None:
    scenario = load_scenario(SINGLE)
    a, b = tmp_path / "a.rrd", tmp_path / "b.rrd"
    record(scenario, a)
    record(scenario, b)
    ids = {rrd.RrdReader(p).recordings()[0].recording_id for p in (a, b)}
    assert len(ids) == 2
    same = rerun_cli("rrd", "compare", str(a), str(b))
    assert same.returncode == 0, same.stderr[-2000:]
    # and compare does see a different run
    other = tmp_path / "c.rrd"
    from dataclasses import replace

    record(replace(scenario, traffic=replace(scenario.traffic, seed=scenario.traffic.seed + 1)), other)
    assert rerun_cli("rrd", "compare", str(a), str(other)).returncode != 0


@pytest.mark.parametrize("final_state", [True, False])
def test_a_recording_without_steps_is_still_valid(tmp_path: Path, final_state: bool) -> None:
    """A recorder that saw no step (it was not the run's observer): the final state only, or nothing."""
    scenario = load_scenario(SINGLE)
    path = tmp_path / "empty.rrd"
    assert Recorder(scenario, path).finish(run_scenario(scenario) if final_state else None) == path
    verify(path)
    world = temporal(path, f"{WORLD}/vehicles") if final_state else {"step": []}
    assert len(world["step"]) == (1 if final_state else 0)


def test_a_failing_write_leaves_no_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import cavlc.outputs.recording as recording

    def boom(*_: object) -> None:
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(recording, "_log_events", boom)
    scenario = load_scenario(SINGLE)
    recorder = Recorder(scenario, tmp_path / "out" / "x.rrd")
    result = run_scenario(scenario, recorder)
    with pytest.raises(RuntimeError, match="disk on fire"):
        recorder.finish(result)
    out = tmp_path / "out"
    assert not out.exists() or list(out.iterdir()) == []  # neither the target nor a temporary file


def test_an_unwritable_target_is_a_recording_error(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("")
    scenario = load_scenario(SINGLE)
    recorder = Recorder(scenario, tmp_path / "file" / "x.rrd")
    with pytest.raises(RecordingError, match="cannot write"):
        recorder.finish(run_scenario(scenario, recorder))


# The test helper: a run whose recording stalls, either in the middle of writing or just before the
# rename; the delay is injected here only, never in the product code.
KILLED_RUN = textwrap.dedent(
    """
    import os, sys, time
    import rerun as rr
    from cavlc.core.loop import run_scenario
    from cavlc.outputs.recording import Recorder
    from cavlc.scenario import load_scenario

    where, scenario_file, target = sys.argv[1:4]
    if where == "mid_write":
        send = rr.RecordingStream.send_record_batch
        def stalled_send(self, *args, **kwargs):
            send(self, *args, **kwargs)
            self.flush()
            print("WRITING", flush=True)
            time.sleep(120)
        rr.RecordingStream.send_record_batch = stalled_send
    else:
        replace = os.replace
        def stalled_replace(src, dst):
            print("WRITING", flush=True)
            time.sleep(120)
            replace(src, dst)
        os.replace = stalled_replace
    scenario = load_scenario(scenario_file)
    recorder = Recorder(scenario, target)
    recorder.finish(run_scenario(scenario, recorder))
    """
)


@pytest.mark.parametrize("where", ["mid_write", "before_rename"])
def test_a_killed_run_leaves_no_file_at_the_target(tmp_path: Path, where: str) -> None:
    target = tmp_path / "killed.rrd"
    env = {k: v for k, v in os.environ.items() if k != "RERUN"}
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED_RUN, where, str(BILANE), str(target)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.strip() == "WRITING", proc.stderr.read() if proc.stderr else ""
        parts = list(tmp_path.glob(".killed.rrd.*.part"))
        if where == "mid_write":  # the recording is made in memory: nothing is on disk while Rerun encodes
            assert parts == []
        else:  # written whole beside the target, not yet renamed
            assert len(parts) == 1 and parts[0].stat().st_size > 0
            assert rerun_cli("rrd", "verify", str(parts[0])).returncode == 0
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    time.sleep(0.1)
    assert not target.exists()
    scenario = load_scenario(SINGLE)  # the next recording to the same target removes what the kill left
    recorder = Recorder(scenario, target)
    recorder.finish(run_scenario(scenario, recorder))
    assert target.exists() and list(tmp_path.glob(".killed.rrd.*")) == []


# ---- the command line -------------------------------------------------------------------------------
def invoke(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, *args: str) -> Any:
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["run", *args])
    assert result.exit_code == 0, result.output
    return result


def test_run_records_to_recordings_name_by_default(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    result = invoke(tmp_path, monkeypatch, str(SINGLE))
    path = Path("recordings") / "single.rrd"
    assert (tmp_path / path).is_file()
    assert "safety check: ok" in result.stdout
    assert result.stdout.rstrip().splitlines()[-1].startswith(f"recording: {path}")
    assert sorted(p.name for p in (tmp_path / "recordings").iterdir()) == ["single.rrd"]  # no temporary left
    verify(tmp_path / path)


def test_run_out_and_json(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import json

    result = invoke(tmp_path, monkeypatch, str(SINGLE), "--out", "sub/x.rrd", "--json")
    json.loads(result.stdout)  # stdout stays JSON; the recording line is on stderr
    assert "recording: sub/x.rrd" in result.stderr
    verify(tmp_path / "sub" / "x.rrd")
    assert not (tmp_path / "recordings").exists()


def test_run_timings_records_the_solve_times(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    invoke(tmp_path, monkeypatch, str(SINGLE), "--out", "t.rrd", "--timings")
    verify(tmp_path / "t.rrd")
    rows = temporal(tmp_path / "t.rrd", f"{PLOTS}/solve_time")
    values = np.array([v for row in rows["Scalars:scalars"] for v in row])
    finite = values[values != NO_VALUE]
    assert len(finite) > 0 and np.all(np.isfinite(finite)) and np.all(finite > 0.0)


def test_run_no_record_writes_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    result = invoke(tmp_path, monkeypatch, str(SINGLE), "--no-record")
    assert list(tmp_path.iterdir()) == []
    assert "recording" not in result.output


def test_run_no_record_does_not_import_rerun(tmp_path: Path) -> None:
    code = "import sys\nfrom cavlc.cli import main\ntry:\n    main()\nexcept SystemExit:\n    pass\n"
    code += "print('RERUN' if 'rerun' in sys.modules else 'LIGHT')"
    out = subprocess.run(
        [sys.executable, "-c", code, "run", str(SINGLE), "--no-record"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert out.stdout.strip().endswith("LIGHT"), out.stderr


def test_run_spawn_without_a_display_still_writes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    result = invoke(tmp_path, monkeypatch, str(SINGLE), "--spawn")
    assert "no display" in result.stdout
    assert (tmp_path / "recordings" / "single.rrd").is_file()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--no-record", "--out", "x.rrd"], "excludes"),
        (["--no-record", "--spawn"], "excludes"),
        (["--no-record", "--timings"], "excludes"),
        (["--out", "x.csv"], "ending in .rrd"),
    ],
)
def test_run_recording_options_bad_input(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: list[str], message: str
) -> None:
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["run", str(SINGLE), *args])
    assert result.exit_code == 2 and message in result.output
    assert list(tmp_path.iterdir()) == []
