"""Rerun recordings of a run: content read back against the trace, validity, determinism, atomicity, CLI."""

from __future__ import annotations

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
    NO_VALUE,
    PLOTS,
    RELATIVE,
    RUN_DOCUMENT,
    SERIES,
    SERIES_GROUPS,
    TIMING_SERIES,
    WORLD,
    Recorder,
    RecordingError,
    event_text,
)
from cavlc.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
BILANE = ROOT / "scenarios" / "bilane.yaml"
SINGLE = ROOT / "scenarios" / "single.yaml"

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
    log = temporal(path, "/events")
    assert len(log["step"]) == len(result.events) > 0
    assert [t[0] for t in log["TextLog:text"]] == [event_text(e) for e in result.events]
    assert [level[0] for level in log["TextLog:level"]] == [e.level.upper() for e in result.events]


def test_a_lane_change_sequence_records_every_manoeuvre(bilane: tuple[Scenario, RunResult, Path]) -> None:
    scenario, result, path = bilane
    assert [o.status for o in result.outcomes] == ["completed", "completed"]
    texts = [t[0] for t in temporal(path, "/events")["TextLog:text"]]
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
    log = temporal(path, "/events")
    kinds = [e.kind for e in result.events]
    assert "solver_failure" in kinds and "fallback" in kinds
    assert [t[0] for t in log["TextLog:text"]] == [event_text(e) for e in result.events]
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
        "/events",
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
    assert views.pop("/events") == "TextLog"
    assert views.pop(RUN_DOCUMENT) == "TextDocument"
    assert views == {f"{PLOTS}/{kind}": "TimeSeries" for kind in SERIES if kind not in TIMING_SERIES}
    parts = blueprint_parts(path)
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
    tabs = [e for e, k in kind_of.items() if k == rrb.components.ContainerKind.Tabs.value]
    assert len(tabs) == 1 and len(parts[tabs[0]]["ContainerBlueprint:contents"]) == len(SERIES_GROUPS)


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
    assert list((tmp_path / "out").iterdir()) == []  # neither the target nor the temporary file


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
        assert len(parts) == 1 and parts[0].stat().st_size > 0  # it had started writing
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    time.sleep(0.1)
    assert not target.exists()
    if where == "mid_write":  # what the rename protects from: a file without its footer
        assert rerun_cli("rrd", "verify", str(parts[0])).returncode != 0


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
