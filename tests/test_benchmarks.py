"""Smoke test of the benchmark suite: ``benchmarks/run.py --quick`` runs and writes finite figures.

No timing assertion: the figures are the script's output, not a test's verdict.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: Figures every quick run computes (one or more per benchmark function).
EXPECTED = (
    "overhead_ratio",
    "overhead_ratio_single_run",
    "overhead_lockstep_us_per_qp",
    "overhead_ratio_vs_piqp_run_time",
    "overhead_ratio_vs_native_solve_wall",
    "overhead_floor_ratio",
    "overhead_lockstep_floor_ratio",
    "overhead_wrapper_ratio",
    "solver_piqp_native_median_us",
    "solver_piqp_native_max_deviation",
    "solver_qpsolvers_piqp_median_us",
    "solver_qpsolvers_daqp_median_us",
    "solver_qpsolvers_daqp_max_deviation",
    "startup_help_ratio",
    "startup_validate_ratio",
    "lane_changes_per_s_per_core",
    "worker_scaling_2",
    "worker_scaling_2_warm_server",
    "recording_ratio",
    "fig7_full_seconds",
    "fig7_full_seconds_1_core",
    "fig7_full_seconds_daqp",
    "fig7_feasible_share_piqp",
    "fig7_feasible_share_daqp",
    "cvxpy_speedup",
    "cvxpy_cavlc_us_per_step",
    "cvxpy_max_deviation_tight",
    "cvxpy_piqp_max_deviation_default",
    "step_time_np5_over_np10",
    "step_time_np20_over_np10",
    "step_time_np40_over_np10",
    "lane_change_time_2_over_1",
    "lane_change_time_4_over_1",
    "lane_change_time_6_over_1",
    "dask_scaling_2",
    "dask_cluster_startup_s",
    "memory_ratio_10k_over_1k",
    "memory_tree_ratio_10k_over_1k",
    "memory_small_samples",
    "memory_large_samples",
)


def test_quick_benchmark_writes_finite_figures(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "run.py"), "--quick", "--json", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    doc = json.loads(out.read_text())
    assert doc["quick"] is True
    figures = doc["figures"]
    missing = [k for k in EXPECTED if k not in figures]
    assert not missing, missing
    bad = {k: v for k, v in figures.items() if not (isinstance(v, (int, float)) and math.isfinite(v))}
    assert not bad, bad
