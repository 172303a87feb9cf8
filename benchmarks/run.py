"""The benchmark suite (issue 6, first part): ratios measured in one run, never bare absolute claims.

Plain script (no timing assertion anywhere in the tests)::

    python benchmarks/run.py [--quick] [--json PATH]

Each figure is a function; every ratio's baseline is measured in the same
run, on the same machine:

- :func:`overhead_ratio`: closed-loop runs (``bilane`` and samples of the
  quick fig7 sweep) on the native PIQP path, through a recorder passed as
  ``solver=``: the loop's wall time per QP divided by PIQP's own time per QP
  (``info.solve_time``, reported with ``compute_timings``; also against
  ``info.run_time``, which adds set-up/update, and against the Python wall
  time of :meth:`NativePiqp.solve`). Target <= 1.5 (reported, not asserted).
- :func:`solvers`: the QPs of those runs, collected once, solved by the
  native PIQP path and every installed qpsolvers backend: median time per
  solve, and the largest deviation of ``x`` from a reference (native PIQP,
  tight tolerances, polished on its active set: PIQP alone was off by up to
  ~1e-3 on these QPs). A backend is marked when it is accurate (deviation
  < 1e-6, every QP the reference solved solved) and fast (median no slower
  than the native PIQP path, the default).
- :func:`startup`: ``cavlc --help`` and ``cavlc validate scenarios/single.yaml``
  against ``python -c pass`` (medians of 5).
- :func:`throughput`: lane changes per second per core on the quick fig7
  sweep in process, and ``worker_scaling_2`` = time(1 worker) / time(2 workers)
  on the same sweep (``run_sweep`` into temporary directories; alternated,
  best of 2; ``--quick``: 5 samples per cell instead of 10).
- :func:`recording_ratio`: ``benchmarks/recording.py``'s runs, worst ratio.
- :func:`fig7_full_seconds`: the full fig7 sweep; with ``--quick``
  extrapolated from every k-th sample of its plan run in process.

``--json PATH`` writes every figure by name (flat ``{name: number}`` under
``"figures"``, the details under ``"details"``).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from cavlc.config import Scenario
from cavlc.core.loop import run_scenario
from cavlc.core.qp import QP, FloatArray, NativePiqp, QPResult, constraint_residual, solve_with_qpsolvers
from cavlc.experiments.executors import run_sweep
from cavlc.experiments.plan import SweepPlan, plan_sweep, sample_scenario, with_reduced_grid
from cavlc.experiments.report import quick as quick_grid
from cavlc.experiments.worker import run_batch
from cavlc.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"

#: Settings of the reference solution (native PIQP, tight tolerances). The duality-gap ones matter: with
#: only eps_abs/eps_rel tightened PIQP stopped after the same 12 iterations, on its relative duality gap
#: (1e-9 of objectives ~1e5 here), with x off by ~4e-4.
REFERENCE_OPTIONS: dict[str, Any] = {
    "eps_abs": 1e-10,
    "eps_rel": 1e-10,
    "eps_duality_gap_abs": 1e-12,
    "eps_duality_gap_rel": 1e-12,
    "max_iter": 500,
}
#: Largest deviation of x from the reference still called accurate.
ACCURATE = 1e-6

Figures = dict[str, float]


class TimedPiqp:
    """The native PIQP path with PIQP's own timings summed (``compute_timings``), for ``solver=``."""

    def __init__(self, options: dict[str, Any]) -> None:
        self.native = NativePiqp({**options, "compute_timings": True})
        self.count = 0
        self.wall_s = 0.0  # QPResult.solve_time_s: NativePiqp.solve's own wall time
        self.piqp_solve_s = 0.0  # info.solve_time
        self.piqp_run_s = 0.0  # info.run_time (set-up or update + solve)

    def solve(self, qp: QP) -> QPResult:
        result = self.native.solve(qp)
        self.count += 1
        self.wall_s += result.solve_time_s
        current = getattr(self.native, "_current", None)  # the DenseSolver that ran (no public accessor)
        # solve_time_s == 0: refused before PIQP ran (bad shapes, lb > ub); _current is then the previous solver
        if current is not None and result.iterations is not None and result.solve_time_s > 0.0:
            self.piqp_solve_s += float(current.result.info.solve_time)
            self.piqp_run_s += float(current.result.info.run_time)
        return result


class Collecting:
    """Solves with the scenario's own solver and keeps a copy of every QP it is given."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.qps: list[QP] = []

    def solve(self, qp: QP) -> QPResult:
        def cp(a: Any) -> Any:
            return None if a is None else np.array(a, dtype=np.float64, copy=True)

        self.qps.append(QP(cp(qp.P), cp(qp.q), cp(qp.G), cp(qp.h), cp(qp.lb), cp(qp.ub), qp.structure_key))
        result: QPResult = self.inner.solve(qp)
        return result


def closed_loop_cases(quick: bool) -> list[Scenario]:
    """``bilane`` plus every k-th sample of the quick fig7 sweep (all of them without ``--quick``)."""
    plan = plan_sweep(quick_grid(load_scenario(SCENARIOS / "fig7_feasibility.yaml")))
    stride = 10 if quick else 1
    samples = [sample_scenario(plan, plan.spec(i)) for i in range(0, plan.n_samples, stride)]
    return [load_scenario(SCENARIOS / "bilane.yaml"), *samples]


def overhead_ratio(cases: list[Scenario]) -> tuple[Figures, list[QP]]:
    """Loop wall time per QP over PIQP's own time per QP; also returns the QPs of the runs."""
    for s in cases[:2]:  # warm-up: imports, first set-ups
        run_scenario(s, solver=TimedPiqp(s.solver.options_dict()))
    total = 0.0
    count = 0
    wall = piqp_solve = piqp_run = 0.0
    for s in cases:
        timed = TimedPiqp(s.solver.options_dict())
        t0 = time.perf_counter()
        run_scenario(s, solver=timed)
        total += time.perf_counter() - t0
        count += timed.count
        wall += timed.wall_s
        piqp_solve += timed.piqp_solve_s
        piqp_run += timed.piqp_run_s
    qps: list[QP] = []
    for s in cases:  # a separate pass, so copying the QPs is not in the timing above
        collecting = Collecting(NativePiqp(s.solver.options_dict()))
        run_scenario(s, solver=collecting)
        qps.extend(collecting.qps)
    fig = {
        "overhead_ratio": total / piqp_solve,
        "overhead_ratio_vs_piqp_run_time": total / piqp_run,
        "overhead_ratio_vs_native_solve_wall": total / wall,
        "overhead_loop_us_per_qp": total / count * 1e6,
        "overhead_piqp_solve_us_per_qp": piqp_solve / count * 1e6,
        "overhead_qps": float(count),
        "overhead_runs": float(len(cases)),
    }
    print(
        f"overhead: {len(cases)} closed-loop runs, {count} QPs; loop {fig['overhead_loop_us_per_qp']:.0f} us per QP, "
        f"PIQP's own solve_time {fig['overhead_piqp_solve_us_per_qp']:.1f} us per QP: ratio "
        f"{fig['overhead_ratio']:.1f}x (target <= 1.5x; vs PIQP run_time "
        f"{fig['overhead_ratio_vs_piqp_run_time']:.1f}x, vs NativePiqp.solve wall "
        f"{fig['overhead_ratio_vs_native_solve_wall']:.1f}x)"
    )
    return fig, qps


def _solve_all(solve: Any, qps: list[QP]) -> tuple[list[float], list[QPResult]]:
    times: list[float] = []
    results: list[QPResult] = []
    for qp in qps:
        t0 = time.perf_counter()
        r = solve(qp)
        times.append(time.perf_counter() - t0)
        results.append(r)
    return times, results


def polish(qp: QP, x: FloatArray, tol: float = 1e-7) -> FloatArray | None:
    """The exact solution on the active set of ``x`` (KKT system solved directly), or ``None``.

    Accepted only if it is feasible (residual <= 1e-9), its multipliers are
    >= -1e-9 and the KKT system is met: then it is the QP's optimum (``P`` is
    positive definite here, so the optimum is unique).
    """
    n = qp.n
    eye = np.eye(n)
    rows: list[FloatArray] = []
    rhs: list[FloatArray] = []
    if qp.G is not None and qp.h is not None:
        active = qp.G @ x >= qp.h - tol
        rows.append(qp.G[active])
        rhs.append(qp.h[active])
    if qp.lb is not None:
        active = x <= qp.lb + tol
        rows.append(-eye[active])
        rhs.append(-qp.lb[active])
    if qp.ub is not None:
        active = x >= qp.ub - tol
        rows.append(eye[active])
        rhs.append(qp.ub[active])
    A = np.vstack(rows) if rows else np.zeros((0, n))
    b = np.concatenate(rhs) if rhs else np.zeros(0)
    m = A.shape[0]
    K = np.block([[qp.P, A.T], [A, np.zeros((m, m))]])
    target = np.concatenate([-qp.q, b])
    sol = np.linalg.lstsq(K, target, rcond=None)[0]
    xp, lam = sol[:n], sol[n:]
    ok = constraint_residual(qp, xp) <= 1e-9 and bool(np.all(lam >= -1e-9)) and np.allclose(K @ sol, target, atol=1e-8)
    return np.asarray(xp, dtype=np.float64) if ok else None


def solvers(qps: list[QP]) -> tuple[Figures, dict[str, Any]]:
    """Every backend on the same QPs: median time per solve and largest deviation from the reference.

    Reference: native PIQP with tight tolerances, then polished on its active
    set (:func:`polish`); deviations are taken over the QPs whose polish was
    accepted. PIQP at its default duality-gap tolerance was off by up to ~1e-3
    (daqp's x had a lower objective, feasible to 1e-13), hence the polish.
    """
    import qpsolvers

    _, tight = _solve_all(NativePiqp(REFERENCE_OPTIONS).solve, qps)
    reference = [None if r.x is None else polish(qp, r.x) for qp, r in zip(qps, tight, strict=True)]
    backends: dict[str, Any] = {
        "piqp_native": NativePiqp().solve,
        "piqp_native_tight": NativePiqp(REFERENCE_OPTIONS).solve,
    }
    for name in sorted(qpsolvers.available_solvers):
        backends[f"qpsolvers_{name}"] = lambda qp, name=name: solve_with_qpsolvers(qp, name)
    rows: dict[str, dict[str, float]] = {}
    for name, solve in backends.items():
        _solve_all(solve, qps[: min(len(qps), 50)])  # warm-up
        times, results = _solve_all(solve, qps)
        deviation = 0.0
        missed = 0  # solved by the tight reference, not by this backend
        for ref, r, t in zip(reference, results, tight, strict=True):
            if t.x is not None and r.x is None:
                missed += 1
            if ref is not None and r.x is not None:
                deviation = max(deviation, float(np.max(np.abs(r.x - ref))))
        rows[name] = {"median_us": statistics.median(times) * 1e6, "max_deviation": deviation, "missed": float(missed)}
    base = rows["piqp_native"]["median_us"]
    n_tight = sum(r.x is not None for r in tight)
    n_ref = sum(r is not None for r in reference)
    print(
        f"solvers: {len(qps)} closed-loop QPs, {n_tight} solved by native PIQP at tight tolerances "
        f"(eps {REFERENCE_OPTIONS['eps_abs']:g}, duality gap {REFERENCE_OPTIONS['eps_duality_gap_rel']:g}),"
        f" {n_ref} of them polished to the exact optimum (the reference)"
    )
    print(f"  {'backend':<20} {'median us':>10} {'x native':>9} {'max |x - ref|':>14} {'missed':>7}  accurate+fast")
    fig: Figures = {"solver_qps": float(len(qps)), "solver_reference_qps": float(n_ref)}
    for name, row in rows.items():
        ratio = row["median_us"] / base
        accurate = row["max_deviation"] < ACCURATE and row["missed"] == 0
        mark = "*" if accurate and ratio <= 1.0 else ""
        print(
            f"  {name:<20} {row['median_us']:>10.1f} {ratio:>9.2f} {row['max_deviation']:>14.2e} "
            f"{int(row['missed']):>7}  {mark}"
        )
        row["ratio_to_piqp_native"] = ratio
        fig[f"solver_{name}_median_us"] = row["median_us"]
        fig[f"solver_{name}_ratio_to_piqp_native"] = ratio
        fig[f"solver_{name}_max_deviation"] = row["max_deviation"]
        fig[f"solver_{name}_missed"] = row["missed"]
    print(f"  * accurate (deviation < {ACCURATE:g}, nothing missed) and no slower than piqp_native")
    return fig, rows


def _median_run(cmd: list[str], repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def startup() -> Figures:
    """``cavlc --help`` and ``cavlc validate`` against a bare interpreter (subprocess medians of 5)."""
    script = Path(sys.executable).parent / "cavlc"
    cavlc = [str(script)] if script.exists() else [sys.executable, "-m", "cavlc"]
    bare = _median_run([sys.executable, "-c", "pass"])
    help_ = _median_run([*cavlc, "--help"])
    validate = _median_run([*cavlc, "validate", str(SCENARIOS / "single.yaml")])
    fig = {
        "startup_python_ms": bare * 1e3,
        "startup_help_ms": help_ * 1e3,
        "startup_validate_ms": validate * 1e3,
        "startup_help_ratio": help_ / bare,
        "startup_validate_ratio": validate / bare,
    }
    print(
        f"startup (medians of 5): python -c pass {bare * 1e3:.0f} ms; cavlc --help {help_ * 1e3:.0f} ms "
        f"({fig['startup_help_ratio']:.1f}x); cavlc validate single.yaml {validate * 1e3:.0f} ms "
        f"({fig['startup_validate_ratio']:.1f}x)"
    )
    return fig


def _lane_changes(run: Any) -> int:
    return int(sum(v or 0 for v in run.results.column("lane_changes").to_pylist()))


def throughput(quick: bool) -> Figures:
    """Lane changes per second per core on the quick fig7 sweep, 1 worker vs 2 workers.

    The two are alternated (1, 2, 1, 2) and the faster of each kept, so that
    a burst of load from elsewhere (the machine may be shared) does not
    decide the ratio. ``--quick``: the quick grid with 5 samples per cell.
    """
    base = quick_grid(load_scenario(SCENARIOS / "fig7_feasibility.yaml"))
    if quick:
        base = with_reduced_grid(base, values={}, samples=5)
    plan = plan_sweep(base)
    times: dict[int, list[float]] = {1: [], 2: []}
    n = 0
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(2):
            for workers in (1, 2):
                run = run_sweep(plan, Path(tmp) / f"w{workers}.{k}", workers=workers)
                times[workers].append(run.wall_time_s)
                n = _lane_changes(run)
    one, two = min(times[1]), min(times[2])
    fig = {
        "throughput_samples": float(plan.n_samples),
        "throughput_lane_changes": float(n),
        "throughput_1_worker_s": one,
        "throughput_2_workers_s": two,
        "lane_changes_per_s_per_core": n / one,
        "lane_changes_per_s_per_core_2_workers": n / two / 2,
        "worker_scaling_2": one / two,
    }
    print(
        f"throughput: quick fig7 sweep, {plan.n_samples} samples, {n} lane changes (best of 2, alternated): "
        f"1 worker {one:.1f} s ({fig['lane_changes_per_s_per_core']:.0f} lane changes/s/core), 2 workers {two:.1f} s "
        f"({fig['lane_changes_per_s_per_core_2_workers']:.0f}/s/core); worker_scaling_2 "
        f"{fig['worker_scaling_2']:.2f}x (ideal 2, {os.cpu_count()} CPUs)"
    )
    return fig


def _recording_module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("cavlc_benchmark_recording", ROOT / "benchmarks" / "recording.py")
    if spec is None or spec.loader is None:
        raise RuntimeError("cannot load benchmarks/recording.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def recording_ratio(repeats: int) -> tuple[Figures, dict[str, Any]]:
    """``benchmarks/recording.py``'s four runs: the worst with/without ratio."""
    rec = _recording_module()
    cases = [
        load_scenario(SCENARIOS / "single.yaml"),
        load_scenario(SCENARIOS / "bilane.yaml"),
        rec.six_lane_changes(),
        rec.dense(),
    ]
    runs: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        rec.recorded(cases[0], Path(tmp) / "warmup.rrd")  # imports rerun
        for s in cases:
            runs[s.name] = rec.measure(s, Path(tmp), repeats)
    worst_name = max(runs, key=lambda k: runs[k]["ratio"])
    fig = {"recording_ratio": float(runs[worst_name]["ratio"]), "recording_repeats": float(repeats)}
    for name, m in runs.items():
        fig[f"recording_{name}_ratio"] = float(m["ratio"])
    print(
        f"recording (medians of {repeats}): "
        + ", ".join(f"{k} {m['ratio']:.2f}x" for k, m in runs.items())
        + f"; worst {fig['recording_ratio']:.2f}x ({worst_name}; target <= 1.5x)"
    )
    return fig, runs


def fig7_full_seconds(quick: bool, scaling_2: float | None) -> Figures:
    """The full fig7 sweep: measured (default workers), or with ``--quick`` extrapolated from every k-th sample."""
    plan: SweepPlan = plan_sweep(load_scenario(SCENARIOS / "fig7_feasibility.yaml"))
    fig: Figures = {"fig7_samples": float(plan.n_samples)}
    if quick:
        stride = 48
        specs = [plan.spec(i) for i in range(0, plan.n_samples, stride)]
        t0 = time.perf_counter()
        run_batch(plan, specs)
        part = time.perf_counter() - t0
        one = part * plan.n_samples / len(specs)
        fig["fig7_full_seconds"] = one
        fig["fig7_full_measured_samples"] = float(len(specs))
        text = f"extrapolated from {len(specs)} samples (every {stride}th) in process: {one:.0f} s on 1 core"
        if scaling_2 is not None:
            fig["fig7_full_seconds_2_workers"] = one / scaling_2
            text += f", {one / scaling_2:.0f} s on 2 workers (by worker_scaling_2)"
    else:
        with tempfile.TemporaryDirectory() as tmp:
            run = run_sweep(plan, Path(tmp) / "fig7")
        fig["fig7_full_seconds"] = run.wall_time_s
        text = f"measured, {run.executor}: {run.wall_time_s:.0f} s"
    print(f"fig7 full sweep ({plan.n_samples} samples): {text}")
    return fig


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer runs and repeats; fig7 full extrapolated")
    parser.add_argument("--json", type=Path, default=None, metavar="PATH", help="write the figures as JSON")
    args = parser.parse_args()
    t0 = time.perf_counter()
    load_before = os.getloadavg()[0]
    figures: Figures = {}
    details: dict[str, Any] = {}

    cases = closed_loop_cases(args.quick)
    fig, qps = overhead_ratio(cases)
    figures.update(fig)
    fig, details["solvers"] = solvers(qps)
    figures.update(fig)
    figures.update(startup())
    figures.update(throughput(args.quick))
    fig, details["recording"] = recording_ratio(3 if args.quick else 15)
    figures.update(fig)
    figures.update(fig7_full_seconds(args.quick, figures.get("worker_scaling_2")))

    figures["benchmark_wall_s"] = time.perf_counter() - t0
    print(f"benchmark wall time {figures['benchmark_wall_s']:.0f} s ({'quick' if args.quick else 'full'})")
    bad = sorted(k for k, v in figures.items() if not math.isfinite(v))
    if bad:
        print(f"not finite: {bad}")
    if args.json is not None:
        doc = {
            "quick": args.quick,
            "cpus": os.cpu_count(),
            "load_average_1min": {"before": load_before, "after": os.getloadavg()[0]},
            "figures": figures,
            "details": details,
        }
        args.json.write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()
