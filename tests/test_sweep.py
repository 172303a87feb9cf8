"""The sweep engine: expansion and seeds, executors that agree bit for bit, resume, error rows, the CLI."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from cavlc.cli import app
from cavlc.core.config import Scenario
from cavlc.experiments import worker
from cavlc.experiments.executors import run_sweep
from cavlc.experiments.plan import SweepError, plan_sweep, sample_scenario, sample_seed
from cavlc.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent

TINY = """\
name: tiny_sweep
timing: {max_wait: 1 s, max_time: 8 s}
lane_changes:
  - target_lane: 1
sweep:
  samples: SAMPLES
  seed: 11
  grid:
    traffic.speed_mean: [55 mph, 75 mph]
    traffic.speed_std: [6 mph]
  variants:
    - name: "0%"
      set: {lane_changes.*.chdvs.*.cooperation: inactive}
    - name: "100%"
      set: {lane_changes.*.chdvs.*.cooperation: active}
"""


def write_sweep(directory: Path, samples: int = 20, name: str = "tiny.yaml", seed: int = 11) -> Path:
    path = directory / name
    path.write_text(TINY.replace("SAMPLES", str(samples)).replace("seed: 11", f"seed: {seed}"))
    return path


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_sweep(tmp_path_factory.mktemp("sweep"))


@pytest.fixture(scope="module")
def reference(sweep_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted in-process run (80 samples)."""
    out = tmp_path_factory.mktemp("ref")
    run_sweep(plan_sweep(load_scenario(sweep_file)), out, workers=1)
    return out


def table(out: Path) -> object:
    return pq.read_table(out / "results.parquet")


# --------------------------------------------------------------------------- expansion and seeds


def test_expansion_ids_and_seeds(sweep_file: Path) -> None:
    plan = plan_sweep(load_scenario(sweep_file))
    specs = list(plan.specs())
    assert len(specs) == plan.n_samples == 2 * 1 * 2 * 20
    assert [s.index for s in specs] == list(range(plan.n_samples))
    assert len({s.id for s in specs}) == len(specs)
    # paired variants (the default): a cell's variants share each sample's seed, nothing else does
    by_variant = {(s.cell, s.sample): set() for s in specs}
    for s in specs:
        by_variant[(s.cell, s.sample)].add(s.seed)
    assert all(len(seeds) == 1 for seeds in by_variant.values())
    assert len({s.seed for s in specs}) == len(specs) // 2
    assert specs[0].id == "c0-0.v0.s00" and specs[-1].id == "c1-0.v1.s19"
    for s in specs[::7]:
        assert plan.spec(s.index) == s == plan.spec_by_id(s.id)
    # stable: the documented derivation, independent of the code under test
    ss = np.random.SeedSequence(entropy=11, spawn_key=(1, 0, 3))
    assert plan.spec_by_id("c1-0.v1.s03").seed == int(ss.generate_state(1, np.uint64)[0]) >> 1
    assert sample_seed(11, (1, 0), None, 3) == plan.spec_by_id("c1-0.v1.s03").seed
    # the sample's scenario: axis values, overrides and seed applied
    sc = sample_scenario(plan, plan.spec_by_id("c1-0.v1.s03"))
    assert sc.sweep is None and sc.traffic.seed == plan.spec_by_id("c1-0.v1.s03").seed
    assert sc.traffic.speed_mean_mps == pytest.approx(75 * 0.44704)
    assert {c.cooperation for c in sc.lane_changes[0].chdvs} == {"active"}
    with pytest.raises(SweepError, match="expected a sample ID of this sweep"):
        plan.spec_by_id("c2-0.v0.s00")
    with pytest.raises(SweepError, match="expected a sample ID like"):
        plan.spec_by_id("nonsense")


def test_results_have_one_row_per_sample_in_order(reference: Path) -> None:
    t = pq.read_table(reference / "results.parquet")
    assert t.column("index").to_pylist() == list(range(80))
    row = t.slice(0, 1).to_pylist()[0]
    assert row["traffic.speed_mean"] == pytest.approx(55 * 0.44704) and row["cell"] == [0, 0]
    assert row["variant"] == "0%" and row["error"] is None
    assert row["status"] in ("completed", "failed", "aborted")
    assert isinstance(row["lc_duration_s"], list) and row["safety_violations"] >= 0
    assert json.loads((reference / "sweep.json").read_text())["samples"] == 80


# --------------------------------------------------------------------------- executors agree


def test_two_processes_equal_in_process(sweep_file: Path, reference: Path, tmp_path: Path) -> None:
    run_sweep(plan_sweep(load_scenario(sweep_file)), tmp_path, workers=2)
    assert table(tmp_path).equals(table(reference))
    assert (tmp_path / "results.parquet").read_bytes() == (reference / "results.parquet").read_bytes()


def test_dask_local_cluster_equals_in_process(sweep_file: Path, reference: Path, tmp_path: Path) -> None:
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        run_sweep(plan_sweep(load_scenario(sweep_file)), tmp_path, scheduler=cluster.scheduler_address)
    assert table(tmp_path).equals(table(reference))


# --------------------------------------------------------------------------- interruption and resume


#: A sweep on 2 workers whose driver is killed (SIGKILL, with its workers) right after its second part is
#: written: the crash happens at the same point every run, however fast the machine.
KILLED_AFTER_TWO_PARTS = """
import os, signal, sys
from pathlib import Path
from cavlc.experiments.executors import run_sweep
from cavlc.experiments.plan import plan_sweep
from cavlc.scenario import load_scenario

class KillAfterTwoParts:
    def start(self, total, done):
        self.batches = 0
    def advance(self, rows):  # called once a batch's part is written
        self.batches += 1
        if self.batches == 2:
            os.killpg(os.getpgid(0), signal.SIGKILL)
    def close(self):
        pass

run_sweep(plan_sweep(load_scenario(sys.argv[1])), Path(sys.argv[2]), workers=2, progress=KillAfterTwoParts())
"""


def test_resume_after_kill_equals_uninterrupted(sweep_file: Path, reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-c", KILLED_AFTER_TWO_PARTS, str(sweep_file), str(out)],
        cwd=ROOT,
        capture_output=True,
        start_new_session=True,  # its own process group: the kill takes the driver and its workers only
        timeout=120,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()[-2000:]
    assert len(list((out / "parts").glob("part-*.parquet"))) == 2
    assert not (out / "results.parquet").exists(), "killed before the results were compacted"
    plan = plan_sweep(load_scenario(sweep_file))
    with pytest.raises(SweepError, match="pass --resume"):
        run_sweep(plan, out, workers=1)
    run = run_sweep(plan, out, workers=1, resume=True)
    assert 0 < run.skipped < 80 and run.ran == 80 - run.skipped
    assert table(out).equals(table(reference))


def test_resume_into_another_sweep_is_an_error(reference: Path, tmp_path: Path) -> None:
    other = write_sweep(tmp_path, samples=20, name="other.yaml", seed=12)
    result = CliRunner().invoke(app, ["sweep", str(other), "--out", str(reference), "--resume", "-j", "1"])
    assert result.exit_code == 2
    assert "found results of sweep" in result.output and "another --out" in result.output


# --------------------------------------------------------------------------- errors and the CLI


def test_a_failing_sample_becomes_an_error_row(
    sweep_file: Path, reference: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    plan = plan_sweep(load_scenario(sweep_file))
    bad = sample_scenario(plan, plan.spec(5))  # paired variants share seeds: fail this very scenario
    real = worker.run_closed_loop
    calls: list[int] = []

    def flaky(scenarios: list[Scenario], **kwargs: object) -> object:
        calls.append(len(scenarios))
        if bad in scenarios:
            raise FloatingPointError("injected failure")
        return real(scenarios, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(worker, "run_closed_loop", flaky)
    run = run_sweep(plan, tmp_path, workers=1)
    assert run.errors == 1
    rows = pq.read_table(tmp_path / "results.parquet").to_pylist()
    assert rows[5]["error"] == "FloatingPointError: injected failure" and rows[5]["status"] == "error"
    assert rows[5]["completed"] is None and rows[5]["id"] == plan.spec(5).id
    ref = pq.read_table(reference / "results.parquet").to_pylist()
    assert rows[:5] + rows[6:] == ref[:5] + ref[6:], "the sweep goes on after the failing sample"
    assert max(calls) > 1 and 1 in calls, "batches run in lockstep; the failing one again sample by sample"


def test_run_sample_reproduces_its_row(
    sweep_file: Path, reference: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # whatever 'run' writes beside its summary lands here
    rows = pq.read_table(reference / "results.parquet").to_pylist()
    plan = plan_sweep(load_scenario(sweep_file))
    row = next(r for r in rows if r["waiting_time_s"] > 0 or not r["completed"])  # an interesting sample
    assert worker.run_sample(plan, plan.spec_by_id(row["id"])) == row
    result = CliRunner().invoke(app, ["run", str(sweep_file), "--sample", row["id"], "--json", "--no-record"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout[result.stdout.index("{") :])
    lanes = summary["lane_changes"]
    assert [x["status"] for x in lanes] == row["lc_status"]
    assert [x["waited_s"] for x in lanes] == row["lc_waited_s"]
    assert [x["duration_s"] for x in lanes] == row["lc_duration_s"]
    bad = CliRunner().invoke(app, ["run", str(sweep_file), "--sample", "c9-9.v0.s00", "--no-record"])
    assert bad.exit_code == 2 and "expected a sample ID of this sweep" in bad.output


def test_sweep_of_a_single_scenario_is_bad_input(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["sweep", str(ROOT / "scenarios" / "single.yaml"), "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "expected a sweep" in result.output and "found a single scenario" in result.output


# --------------------------------------------------------------------------- summary, figures, reproduce


def test_reproduce_writes_the_paper_comparison(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from cavlc.experiments import report

    monkeypatch.setattr(report, "QUICK_MEANS_MPH", (65.0,))
    monkeypatch.setattr(report, "QUICK_STDS_MPH", (3.0, 6.0))
    monkeypatch.setattr(report, "QUICK_SAMPLES", 2)
    result = CliRunner().invoke(app, ["reproduce", "--quick", "--out", str(tmp_path), "-j", "1"])
    assert result.exit_code == 0, result.output
    doc = json.loads((tmp_path / "summary.json").read_text())
    assert set(doc["feasibility"]) == {"0%", "50% FHDV", "50% PHDV", "100%"}
    assert set(doc["bilane_share_over_10s"]) == {"0/0", "50/50", "50/100", "100/100"}
    assert set(doc["location_share_within_10s"]) == {"near", "far"}
    rates = [*doc["feasibility"].values(), *doc["bilane_share_over_10s"].values()]
    assert all(0.0 <= r <= 1.0 for r in rates) and isinstance(doc["collisions"], int)
    from cavlc.experiments.calibration import CALIBRATED

    assert doc["calibrated"] == [dict(c) for c in CALIBRATED]
    assert "feasibility 50% FHDV" in doc["predicted"] and "feasibility 0%" not in doc["predicted"]
    assert doc["findings"]["checked"] is True and set(doc["findings"]["feasibility"]) == set(doc["feasibility"])
    text = (tmp_path / "report.md").read_text()
    assert "**Calibrated and predicted.**" in text and "| 0.35 |" in text
    assert "feasibility (within the wait), 0% *calibrated*" in text
    assert "feasibility (within the wait), 50% FHDV |" in text  # predicted, not marked
    assert "*Feasibility falls as the spread of initial speeds grows*" in text
    assert "## Where we differ" in text
    assert set(doc["samples_with_violations"]) == {"fig7_feasibility", "fig9_bilane", "fig10_location"}
    assert all(0 <= v["samples"] <= v["of"] for v in doc["samples_with_violations"].values())
    for name in ("fig7", "fig9", "fig10"):
        sweep_doc = json.loads((tmp_path / name / "summary.json").read_text())
        assert sweep_doc["rows"] == sweep_doc["runs"]
        assert (tmp_path / name / "feasibility.png").stat().st_size > 0
        assert (tmp_path / name / "total_time.svg").exists() and (tmp_path / name / "cells.json").exists()
    assert (tmp_path / "fig10" / "comparison.png").exists()
    assert "fig7/feasibility.png" in text
    # CHDV comfort per pattern: each sample's largest |jerk| and |accel|, median <= 95th percentile
    assert set(doc["comfort"]) == {"fig7_feasibility", "fig9_bilane", "fig10_location"}
    fig7 = doc["comfort"]["fig7_feasibility"]
    assert set(fig7["variants"]) == set(doc["feasibility"]) and set(fig7["thresholds"]) >= {"active", "inactive"}
    for v in fig7["variants"].values():
        assert 0.0 <= v["jerk_mps3"]["p50"] <= v["jerk_mps3"]["p95"]
        assert 0.0 < v["accel_mps2"]["p50"] <= v["accel_mps2"]["p95"] <= 5.08 + 1e-9
        assert v["jerk_mps3"]["n"] == 4 and v["comfort_limited"] >= 0 and v["safety_brakes"] >= 0
    # the defaults' drivers accept ISO 15622's 2.5 m/s^3 (what they apply past it is reported, not capped)
    assert {t["comfort_jerk_mps3"] for t in fig7["thresholds"].values()} == {2.5}
    assert "CHDV comfort per pattern" in text and "| fig9_bilane | 50/100 |" in text


def test_the_sweep_files_report_outcomes_are_reported(tmp_path: Path) -> None:
    """``report:`` chooses the outcome table of the sweep's report.md and summary.json: exactly the listed
    outcomes, per variant, computed from results.parquet (checked here against the rows themselves)."""
    import numpy as np

    path = tmp_path / "asks.yaml"
    path.write_text(TINY.replace("SAMPLES", "3") + "  report: [completed, waiting_time, max_abs_jerk]\n")
    from cavlc.experiments.report import summarize_sweep

    out = tmp_path / "out"
    plan = plan_sweep(load_scenario(path))
    run_sweep(plan, out, workers=1)
    summarize_sweep(out, plan, figures=False)
    doc = json.loads((out / "summary.json").read_text())
    assert set(doc["report"]) == {"0%", "100%"}
    rows = table(out).to_pylist()  # type: ignore[attr-defined]
    for variant, shown in doc["report"].items():
        assert list(shown) == ["completed", "waiting_time", "max_abs_jerk"]
        mine = [r for r in rows if r["variant"] == variant]
        assert shown["completed"] == f"{np.mean([r['completed'] for r in mine]):.3f}"
        assert shown["waiting_time"] == f"{np.median([r['waiting_time_s'] for r in mine]):.2f}"
        jerk = [r["max_abs_jerk_mps3"] for r in mine]
        assert shown["max_abs_jerk"] == f"{np.median(jerk):.2f} / {np.percentile(jerk, 95):.2f}"
    text = (out / "report.md").read_text()
    assert "| variant | completed (share) | waiting_time (median) [s] | max_abs_jerk (median / p95) [m/s^3] |" in text
