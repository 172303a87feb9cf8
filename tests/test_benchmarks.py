"""Smoke test of the benchmark suite: ``benchmarks/run.py --smoke`` runs every section on a tiny workload.

It checks that every expected figure is there and finite, and that the figures are consistent: bounds
that a working build meets whatever the machine and its load, each with the reason it holds. None of them
is a speed target (no test here asserts a timing): the loose bounds on time ratios below only say that a
ratio is not absurd (a wall time below the solver's own, two workers more than twice as fast as one).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: Figures every smoke run computes (a few per benchmark section).
EXPECTED = (
    # overhead
    "overhead_ratio",
    "overhead_engine_us_per_qp",
    "overhead_engine_qps",
    "overhead_engine_qps_spread",
    "overhead_engine_setups",
    "overhead_ratio_single_run",
    "overhead_single_run_qps",
    "overhead_engine_floor_ratio",
    "overhead_engine_floor_qps",
    "overhead_engine_floor_setups",
    "overhead_boundary_ratio",
    "overhead_boundary_qps",
    "overhead_boundary_setups",
    # solvers
    "solver_qps",
    "solver_reference_qps",
    "solver_piqp_native_us_per_qp",
    "solver_piqp_native_max_deviation",
    "solver_piqp_native_tight_max_deviation",
    "solver_daqp_native_us_per_qp",
    "solver_daqp_native_ratio_to_piqp_native",
    "solver_daqp_native_max_deviation",
    "solver_daqp_native_missed",
    "solver_qpsolvers_piqp_us_per_qp",
    "solver_qpsolvers_daqp_us_per_qp",
    "solver_qpsolvers_daqp_max_deviation",
    # cvxpy
    "cvxpy_speedup",
    "cvxpy_speedup_one_qp",
    "cvxpy_cavlc_us_per_qp",
    "cvxpy_cavlc_one_qp_us",
    "cvxpy_piqp_us_per_qp",
    "cvxpy_max_deviation_tight",
    "cvxpy_cavlc_max_deviation_tight",
    "cvxpy_tight_reference_qps",
    "cvxpy_piqp_max_deviation_default",
    # startup
    "startup_help_ratio",
    "startup_validate_ratio",
    # throughput
    "lane_changes_per_s_per_core",
    "throughput_samples",
    "throughput_lane_changes",
    "worker_scaling_2",
    "worker_scaling_2_warm_server",
    "throughput_daqp_over_piqp",
    "throughput_feasible_share_piqp",
    "throughput_feasible_share_daqp",
    # dask
    "dask_scaling_2",
    "dask_cluster_startup_s",
    # memory
    "memory_ratio_10k_over_1k",
    "memory_tree_ratio_10k_over_1k",
    "memory_small_samples",
    "memory_large_samples",
    # scaling
    "step_time_np5_over_np10",
    "step_time_np20_over_np10",
    "step_time_np40_over_np10",
    "lane_change_time_2_over_1",
    "lane_change_time_4_over_1",
    "lane_change_time_6_over_1",
    # recording
    "recording_ratio",
    "recording_six_ratio",
    "recording_fixed_ms",
    "recording_blueprint_ms",
    "recording_write_ms",
    # fig7
    "fig7_full_seconds",
    "fig7_full_seconds_1_core",
    "fig7_full_seconds_daqp",
    "fig7_feasible_share_piqp",
    "fig7_feasible_share_daqp",
    "benchmark_wall_s",
)

#: Backends that solve these QPs to the exact optimum: PIQP at the reference's tight settings (the polish
#: moves its x by ~1e-6) and DAQP, an active-set method that ends on the exact optimum of its active set
#: (measured ~1e-11). 1e-4 is far above both and far below a wrong answer (inputs of order 1 m/s^2).
ACCURATE_BACKENDS = ("piqp_native_tight", "daqp_native", "qpsolvers_daqp")


@pytest.fixture(scope="module")
def smoke(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "run.py"), "--smoke", "--json", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,  # a hang guard, not a timing assertion
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    doc: dict[str, Any] = json.loads(out.read_text())
    return doc


def test_every_figure_is_there_and_finite(smoke: dict[str, Any]) -> None:
    assert smoke["mode"] == "smoke"
    figures = smoke["figures"]
    missing = [k for k in EXPECTED if k not in figures]
    assert not missing, missing
    bad = {k: v for k, v in figures.items() if not (isinstance(v, (int, float)) and math.isfinite(v))}
    assert not bad, bad


def test_overhead_figures_are_consistent(smoke: dict[str, Any]) -> None:
    f = smoke["figures"]
    # PIQP's own solve_time is measured inside each solve call, so any wall time around those calls is
    # at least as long: every overhead ratio is >= 1.
    for name in ("overhead_ratio", "overhead_ratio_single_run", "overhead_engine_floor_ratio"):
        assert f[name] >= 1.0, (name, f[name])
    assert f["overhead_boundary_ratio"] >= 1.0
    # The engine makes the same PIQP calls as the bare replay and the same solve_group calls as the
    # boundary replay, plus all its own array work (problems, casts, planner, bookkeeping): several times
    # the floors' overhead over PIQP on these runs, far more than their noise.
    assert f["overhead_ratio"] >= f["overhead_engine_floor_ratio"]
    assert f["overhead_ratio"] >= f["overhead_boundary_ratio"]
    # The runs are deterministic and a run's numbers do not depend on its batch: the three engine
    # passes, the runs one by one, and both replays see the same QPs, and the replays the same set-ups
    # (a solver per run and structure).
    assert f["overhead_engine_qps_spread"] == 0
    assert f["overhead_engine_qps"] > 0
    for name in ("overhead_single_run_qps", "overhead_engine_floor_qps", "overhead_boundary_qps"):
        assert f[name] == f["overhead_engine_qps"], (name, f[name], f["overhead_engine_qps"])
    for name in ("overhead_engine_floor_setups", "overhead_boundary_setups"):
        assert f[name] == f["overhead_engine_setups"], (name, f[name], f["overhead_engine_setups"])


def test_solver_figures_are_consistent(smoke: dict[str, Any]) -> None:
    f = smoke["figures"]
    # some QPs were replayed and some of them have an exact optimum to compare with
    assert f["solver_qps"] > 0
    assert 0 < f["solver_reference_qps"] <= f["solver_qps"]
    for name in ACCURATE_BACKENDS:
        assert f[f"solver_{name}_max_deviation"] < 1e-4, (name, f[f"solver_{name}_max_deviation"])
        # every QP the tight reference solved, an exact method solves too
        assert f[f"solver_{name}_missed"] == 0, name
    # PIQP at its default tolerances stops on its relative duality gap: off by up to ~1e-3 on these QPs
    # (measured), never by 1e-2; it solves what its tight self solves.
    assert f["solver_piqp_native_max_deviation"] < 1e-2
    assert f["solver_piqp_native_missed"] == 0
    # the same solver behind qpsolvers, at the same default settings
    assert f["solver_qpsolvers_piqp_max_deviation"] < 1e-2
    for key, value in f.items():  # time per QP is positive for every backend
        if key.startswith("solver_") and key.endswith("_us_per_qp"):
            assert value > 0, key


def test_cvxpy_solves_the_same_problem(smoke: dict[str, Any]) -> None:
    f = smoke["figures"]
    assert f["cvxpy_tight_reference_qps"] > 0  # the formulation check compared something
    # The formulation check: cvxpy at tight PIQP settings lands on the exact optimum of cavlc's QP to
    # PIQP's own precision (~1e-5; a different formulation would be off by far more): the benchmark's
    # CVXPY_AGREEMENT.
    assert f["cvxpy_max_deviation_tight"] < 1e-4
    assert f["cvxpy_cavlc_max_deviation_tight"] < 1e-4
    # at default settings both stop on PIQP's duality gap, on equivalent formulations: ~1e-3 at most
    assert f["cvxpy_piqp_max_deviation_default"] < 1e-1
    for name in ("cvxpy_speedup", "cvxpy_speedup_one_qp", "cvxpy_cavlc_us_per_qp", "cvxpy_cavlc_one_qp_us"):
        assert f[name] > 0, name


def test_sweep_figures_are_consistent(smoke: dict[str, Any]) -> None:
    f = smoke["figures"]
    for name in (
        "throughput_feasible_share_piqp",
        "throughput_feasible_share_daqp",
        "fig7_feasible_share_piqp",
        "fig7_feasible_share_daqp",
    ):
        assert 0.0 <= f[name] <= 1.0, (name, f[name])
    # PIQP and DAQP solve the same QPs to ~1e-6 (the solver figures), so a sample's feasibility differs
    # only where a margin is that close: at most one sample of the smoke sweeps (32 samples each).
    assert abs(f["throughput_feasible_share_piqp"] - f["throughput_feasible_share_daqp"]) <= 0.05
    assert abs(f["fig7_feasible_share_piqp"] - f["fig7_feasible_share_daqp"]) <= 0.05
    # a fig7 sample is one lane change: attempted by every sample, completed by some
    assert 0 < f["throughput_lane_changes"] <= f["throughput_samples"]
    assert f["lane_changes_per_s_per_core"] > 0
    # Two workers do the same work as one, at best in half the time (2.5: that plus noise); on the
    # smoke sweep the pool's start (a fork server importing cavlc, about a second under load) is most
    # of the 2-worker time, which keeps the ratio above ~0.3 on a loaded machine, 0.15 with a margin.
    for name in ("worker_scaling_2", "worker_scaling_2_warm_server", "dask_scaling_2"):
        assert 0.15 < f[name] < 2.5, (name, f[name])
    # the same sweep with another solver: QP solves are part of a sample's time, not all of it
    assert 0.2 < f["throughput_daqp_over_piqp"] < 5.0
    assert f["fig7_full_seconds"] > 0 and f["fig7_full_seconds_daqp"] > 0


def test_process_figures_are_consistent(smoke: dict[str, Any]) -> None:
    f = smoke["figures"]
    # cavlc --help and cavlc validate start the same interpreter and then import cavlc
    assert f["startup_help_ratio"] >= 1.0
    assert f["startup_validate_ratio"] >= 1.0
    # Results stream to disk: a 10x larger sweep's driver holds about what the small one's held (both
    # ~100 MB of interpreter, numpy, pyarrow), nowhere near 10x; the process tree likewise.
    assert f["memory_large_samples"] == 10 * f["memory_small_samples"]
    for name in ("memory_ratio_10k_over_1k", "memory_tree_ratio_10k_over_1k"):
        assert 0 < f[name] < 10, (name, f[name])
    # A recorded run does the run and then writes the recording: it cannot take much less than the run
    # alone (0.5: the noise of single runs of a few tens of milliseconds).
    assert f["recording_ratio"] >= 0.5 and f["recording_six_ratio"] >= 0.5
    # the fixed cost is a cost, and its parts are parts of it (medians of alternated runs: a little noise)
    assert f["recording_fixed_ms"] > 0
    assert f["recording_blueprint_ms"] < f["recording_fixed_ms"] and f["recording_write_ms"] < f["recording_fixed_ms"]
    # time per step and per lane change are positive; a sequence of n lane changes (one seed in the smoke
    # run) attempts 1..n of them (a failed one ends it)
    for n in (5, 20, 40):
        assert f[f"step_time_np{n}_over_np10"] > 0
    for n in (1, 2, 4, 6):
        assert 1 <= f[f"lane_change_attempted_{n}"] <= n
        assert f[f"lane_change_completed_{n}"] <= f[f"lane_change_attempted_{n}"]
        assert f[f"lane_change_time_{n}_over_1"] > 0
