"""A sample is its row: ``cavlc run SWEEP --sample ID`` gives, bit for bit, the outcome columns of its row
in a sweep, and the trace the sweep computed, for each shipped sweep (samples that need the TCAV fallback
among them)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from cavlc.cli import app
from cavlc.core.loop import run_batch as run_closed_loop
from cavlc.experiments import worker
from cavlc.experiments.plan import plan_sweep, sample_scenario
from cavlc.outputs.tracefile import read_trace
from cavlc.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent

#: (sweep, the sample to check, whether it needs the TCAV fallback): found by running the full plans
CASES = [
    ("fig7_feasibility.yaml", "c0-1.v0.s15", True),
    ("fig7_feasibility.yaml", "c3-1.v2.s12", False),
    ("fig9_bilane.yaml", "c0-1.v0.s22", True),
    ("fig9_bilane.yaml", "c6-3.v2.s00", False),
    ("fig10_location.yaml", "c0-0.v0.s02", True),
    ("fig10_location.yaml", "c4-6.v0.s01", False),
]


def same(a: Any, b: Any) -> bool:
    """Equal, bit for bit (NaN and None equal themselves)."""
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    return bool(a == b)


@pytest.mark.parametrize(("sweep", "sample_id", "fallback"), CASES, ids=[c[1] for c in CASES])
def test_a_sample_run_alone_is_its_row_and_its_trace(
    sweep: str, sample_id: str, fallback: bool, tmp_path: Path
) -> None:
    path = ROOT / "scenarios" / sweep
    plan = plan_sweep(load_scenario(path))
    index = plan.spec_by_id(sample_id).index
    # a batch as a sweep's worker runs it: the sample among its neighbours
    specs = [plan.spec(i) for i in range(max(0, index - 5), min(plan.n_samples, index + 6))]
    rows = worker.run_batch(plan, specs)
    row = next(r for r in rows if r["id"] == sample_id)
    results = run_closed_loop([sample_scenario(plan, s) for s in specs], events=False)
    swept = results[[s.id for s in specs].index(sample_id)]

    trace = tmp_path / "t.parquet"
    cli = CliRunner().invoke(
        app, ["run", str(path), "--sample", sample_id, "--json", "--trace", str(trace), "--no-record"]
    )
    assert cli.exit_code == 0, cli.output
    alone = json.loads(cli.stdout)
    lcs = alone["lane_changes"]
    assert (sum(lc["fallbacks"] for lc in lcs) > 0) == (row["fallbacks"] > 0)
    assert any(e["kind"] == "fallback" and e["vehicle"] == "TCAV" for e in alone["events"]) == fallback
    distances = [d for lc in lcs for d in lc["min_center_distance_m"].values() if d is not None]
    checks = {
        "lc_status": [lc["status"] for lc in lcs],
        "lc_waited_s": [lc["waited_s"] for lc in lcs],
        "lc_duration_s": [lc["duration_s"] for lc in lcs],
        "lc_feasible_first_try": [lc["feasible_first_try"] for lc in lcs],
        "min_center_distance_m": min(distances),
        "max_abs_jerk_mps3": max(lc["max_abs_jerk_mps3"] for lc in lcs),
        "tcav_max_abs_jerk_mps3": max(lc["tcav_max_abs_jerk_mps3"] for lc in lcs),
        "max_abs_accel_mps2": max(lc["max_abs_accel_mps2"] for lc in lcs),
        "qp_solved": sum(lc["qp_solved"] for lc in lcs),
        "solver_failures": sum(lc["qp_failed"] for lc in lcs),
        "relaxations": sum(lc["relaxations"] for lc in lcs),
        "fallbacks": sum(lc["fallbacks"] for lc in lcs),
        "steps": alone["steps"],
        "sim_time_s": alone["end_t_s"],
        "completed": alone["completed"],
    }
    for column, value in checks.items():
        got = row[column]
        if isinstance(value, list):
            assert len(got) == len(value) and all(same(a, b) for a, b in zip(got, value, strict=True)), column
        else:
            assert same(got, value), (column, got, value)

    columns, _ = read_trace(trace)
    for name, values in swept.trace_columns().items():
        read = np.asarray(columns[name])
        if values.dtype.kind == "f":  # floats compared exactly, NaN (a safety measure's "none") equal to NaN
            assert np.array_equal(read.astype(np.float64), values, equal_nan=True), name
        else:
            assert read.tolist() == values.tolist(), name
