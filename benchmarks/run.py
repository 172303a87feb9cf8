"""The benchmark suite (issue 6): ratios measured in one run, never bare absolute claims.

Plain script (no timing assertion anywhere in the tests)::

    python benchmarks/run.py [--quick] [--json PATH] [--only NAMES]

Each figure is a function; every ratio's baseline is measured in the same
run, on the same machine:

- :func:`overhead_ratio`: closed-loop runs (``bilane`` and samples of the
  quick fig7 sweep) on the native PIQP path: wall time per QP divided by
  PIQP's own time per QP (``info.solve_time``, reported with
  ``compute_timings``). ``overhead_ratio`` runs them as sweeps do, in
  lockstep (:func:`cavlc.core.lockstep.run_lockstep`); with ``--quick`` that
  is one batch of 64 and ``bilane`` alone, so the full run's figure is the
  one to quote. ``overhead_ratio_single_run``: one run after the other
  through ``run_scenario`` (``cavlc run``), through a recorder passed as
  ``solver=``, also against ``info.run_time`` and the Python wall time of
  :meth:`NativePiqp.solve`. Target <= 1.5 (reported, not asserted).
- :func:`overhead_floor`: the QPs of those runs replayed through bare PIQP
  calls (``overhead_floor_ratio``: what any Python caller solving one QP at a
  time pays) and through :meth:`NativePiqp.solve` (``overhead_wrapper_ratio``);
  :func:`overhead_lockstep_floor`: the lockstep engine's own PIQP calls
  (its per-run solvers' set-ups, updates and solves) replayed the same way
  (``overhead_lockstep_floor_ratio``).
- :func:`solvers`: the QPs of those runs, collected once, solved by the
  native PIQP path and every installed qpsolvers backend: median time per
  solve, and the largest deviation of ``x`` from a reference (native PIQP,
  tight tolerances, polished on its active set: PIQP alone was off by up to
  ~1e-3 on these QPs). A backend is marked when it is accurate (deviation
  < 1e-6, every QP the reference solved solved) and fast (median no slower
  than the native PIQP path, the default). ``--quick``: every 4th QP; a
  backend over 5x slower than the default on the first 50 runs on every 4th.
- :func:`cvxpy_speedup`: the near-CHDV QP written in cvxpy with Parameters
  (``benchmarks/cvxpy_near.py``) against cavlc's ``to_qp`` + native PIQP on
  the same closed-loop problems, steady state after cvxpy's compile; its
  solution checked against cavlc's. Target >= 20.
- :func:`startup`: ``cavlc --help`` and ``cavlc validate scenarios/single.yaml``
  against ``python -c pass`` (medians of 5).
- :func:`throughput`: lane changes per second per core on the quick fig7
  sweep in process, and ``worker_scaling_2`` = time(1 worker) / time(2 workers)
  on the same sweep (``run_sweep`` into temporary directories; alternated,
  best of 2, each 2-worker sweep starting its workers from scratch;
  ``--quick``: 5 samples per cell instead of 10). Target >= 1.8.
- :func:`dask_scaling`: the same sweep through a Dask ``LocalCluster`` of 2
  worker processes (``dask_scaling_2``; the cluster's start-up apart).
- :func:`memory`: peak RSS of a 10x larger sweep against a smaller one, each
  in a fresh interpreter (``memory_ratio_10k_over_1k``; target: flat).
- :func:`scaling`: time per closed-loop step against ``Np`` (5, 10, 20, 40;
  ratios to ``Np = 10``) and time per lane change against the number of
  lane changes in a sequence (1, 2, 4, 6; ratios to 1).
- :func:`recording_ratio`: ``benchmarks/recording.py``'s runs, worst ratio.
- :func:`fig7_full_seconds`: the full fig7 sweep, with the default solver and
  with the fastest accurate backend (daqp); with ``--quick`` extrapolated
  from every k-th sample of its plan run in process (and divided by
  ``worker_scaling_2`` for the default 2 workers).

``--json PATH`` writes every figure by name (flat ``{name: number}`` under
``"figures"``, the details under ``"details"``, with each section's wall
time and the load average before and after). ``--only`` runs a subset
(e.g. ``--only throughput,dask``). First of all cavlc's modules are compiled
to bytecode (:func:`compile_bytecode`), as a usual machine's first import does.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from cavlc.core.config import LaneChange, Scenario, SolverConfig
from cavlc.core.lockstep import DEFAULT_WIDTH, SolveStats, run_lockstep
from cavlc.core.loop import run_scenario
from cavlc.core.mpc import ChdvMpc, ChdvProblem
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
#: A backend over 5x slower than the default path (on the first QPs) is timed on every k-th QP only.
SLOW_STRIDE = 4
#: Largest deviation of cvxpy's x (tight PIQP settings) from the exact optimum of cavlc's QP for the two to
#: count as the same problem [m/s^2, m/s]: PIQP's own precision at those settings is ~3e-5 on these QPs
#: (the native path's deviation, reported beside it), a different formulation would be off by far more.
CVXPY_AGREEMENT = 1e-4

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


def with_piqp_timings(s: Scenario) -> Scenario:
    """``s`` with PIQP's own timings on (``compute_timings``), so that its ``info.solve_time`` is measured."""
    options = dict(s.solver.options)
    options["compute_timings"] = True
    return dataclasses.replace(s, solver=SolverConfig(s.solver.backend, tuple(sorted(options.items()))))


def overhead_ratio(cases: list[Scenario]) -> tuple[Figures, list[QP]]:
    """Wall time per QP over PIQP's own solve time per QP, for the same runs in both engines.

    ``overhead_ratio``: the best of 3 passes of the runs as a sweep runs them (:func:`run_lockstep`,
    up to ``DEFAULT_WIDTH`` runs in lockstep; runs given up there are run
    again by the single-run loop, and both attempts count, in wall time and
    in PIQP's time). ``overhead_ratio_single_run``: one run after the other
    through :func:`run_scenario`, as ``cavlc run`` does. Also returns the QPs
    of the runs (for the floor and the solver comparison).
    """
    timed_cases = [with_piqp_timings(s) for s in cases]
    run_lockstep(timed_cases[:8])  # warm-up: imports, first set-ups
    passes: list[tuple[float, SolveStats]] = []
    for _ in range(3):  # best of 3, as the floors below
        pass_stats = SolveStats()
        t0 = time.perf_counter()
        run_lockstep(timed_cases, stats=pass_stats, events=False)  # as sweeps run (their rows hold no events)
        passes.append((time.perf_counter() - t0, pass_stats))
    lockstep_s, stats = min(passes, key=lambda p: p[0] / p[1].piqp_solve_s)
    for s in cases[:2]:  # warm-up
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
        "overhead_ratio": lockstep_s / stats.piqp_solve_s,
        "overhead_lockstep_us_per_qp": lockstep_s / stats.qps * 1e6,
        "overhead_lockstep_piqp_solve_us_per_qp": stats.piqp_solve_s / stats.qps * 1e6,
        "overhead_lockstep_qps": float(stats.qps),
        "overhead_lockstep_reruns": float(stats.rerun),
        "overhead_lockstep_width": float(DEFAULT_WIDTH),
        "overhead_ratio_single_run": total / piqp_solve,
        "overhead_ratio_vs_piqp_run_time": total / piqp_run,
        "overhead_ratio_vs_native_solve_wall": total / wall,
        "overhead_loop_us_per_qp": total / count * 1e6,
        "overhead_piqp_solve_us_per_qp": piqp_solve / count * 1e6,
        "overhead_qps": float(count),
        "overhead_runs": float(len(cases)),
    }
    print(
        f"overhead: {len(cases)} closed-loop runs. In lockstep (sweeps, width {DEFAULT_WIDTH}): {stats.qps} QPs, "
        f"{fig['overhead_lockstep_us_per_qp']:.1f} us per QP against PIQP's own solve_time "
        f"{fig['overhead_lockstep_piqp_solve_us_per_qp']:.1f} us: ratio {fig['overhead_ratio']:.2f}x (target <= 1.5x; "
        f"{stats.rerun} run(s) given up and run again; {stats.setups} PIQP set-ups). "
        f"One run at a time (cavlc run): {count} QPs, "
        f"{fig['overhead_loop_us_per_qp']:.0f} us per QP against {fig['overhead_piqp_solve_us_per_qp']:.1f} us: "
        f"{fig['overhead_ratio_single_run']:.1f}x (vs PIQP run_time {fig['overhead_ratio_vs_piqp_run_time']:.1f}x, "
        f"vs NativePiqp.solve wall {fig['overhead_ratio_vs_native_solve_wall']:.1f}x)"
    )
    return fig, qps


class _RecordedSolver:
    """A PIQP solver that records every call made to it (benchmark instrumentation only)."""

    count = 0

    def __init__(self, inner: Any, calls: list[tuple[int, str, dict[str, Any] | None]]) -> None:
        self.inner, self.calls = inner, calls
        self.id = _RecordedSolver.count
        _RecordedSolver.count += 1

    def setup(self, **kw: Any) -> Any:
        self.calls.append((self.id, "setup", {k: np.array(v, order="F") for k, v in kw.items()}))
        return self.inner.setup(**kw)

    def update(self, **kw: Any) -> Any:
        self.calls.append((self.id, "update", {k: np.array(v) for k, v in kw.items()}))
        return self.inner.update(**kw)

    def solve(self) -> Any:
        self.calls.append((self.id, "solve", None))
        return self.inner.solve()

    @property
    def result(self) -> Any:
        return self.inner.result


def overhead_lockstep_floor(cases: list[Scenario]) -> Figures:
    """``overhead_lockstep_floor_ratio``: lockstep's own PIQP calls (its per-run solvers' set-ups, updates and
    solves, in its order) replayed through a bare Python loop, over PIQP's solve time: what that call pattern
    costs before cavlc does anything (the rest of ``overhead_ratio`` is cavlc's own work)."""
    import piqp

    calls: list[tuple[int, str, dict[str, Any] | None]] = []
    original = NativePiqp.new_solver
    NativePiqp.new_solver = lambda self: _RecordedSolver(original(self), calls)  # type: ignore[method-assign]
    try:
        run_lockstep([with_piqp_timings(s) for s in cases])
    finally:
        NativePiqp.new_solver = original  # type: ignore[method-assign]

    def replay() -> tuple[float, float]:
        solvers: dict[int, Any] = {}
        solve_s = 0.0
        t0 = time.perf_counter()
        for sid, what, kw in calls:
            if what == "setup":
                d = piqp.DenseSolver()
                d.settings.compute_timings = True
                d.setup(**(kw or {}))
                solvers[sid] = d
            elif what == "update":
                solvers[sid].update(**(kw or {}))
            else:
                d = solvers[sid]
                d.solve()
                res = d.result
                res.x  # noqa: B018 - reading x is part of any caller's cost
                solve_s += res.info.solve_time
        return time.perf_counter() - t0, solve_s

    replay()  # warm-up
    floor = min(w / sv for w, sv in (replay(), replay(), replay()))
    setups = sum(1 for _, what, _ in calls if what == "setup")
    solves = sum(1 for _, what, _ in calls if what == "solve")
    print(
        f"overhead floor in lockstep: its {solves} PIQP solves, {setups} set-ups (a solver per run and structure) "
        f"and updates replayed through bare calls: {floor:.2f}x PIQP's solve_time (best of 3)"
    )
    return {"overhead_lockstep_floor_ratio": floor, "overhead_lockstep_setups": float(setups)}


def overhead_floor(qps: list[QP], loop_us_per_qp: float) -> Figures:
    """Where the loop's time per QP goes: the same QPs replayed, in order, through bare PIQP and cavlc's wrapper.

    - ``overhead_floor_ratio``: a plain Python loop that only calls
      ``DenseSolver.update`` + ``solve`` (``setup`` at a new structure) and
      copies ``x``, over PIQP's own ``solve_time`` for the same calls: what
      any Python caller of PIQP, one QP at a time, pays at least.
    - ``overhead_wrapper_ratio``: :meth:`NativePiqp.solve` over the same
      (checks, status, residual), over PIQP's ``solve_time``.

    The rest of ``overhead_ratio`` is building the problems and the QPs,
    the planner and the loop's bookkeeping.
    """
    import piqp

    def bare() -> tuple[float, float]:
        solvers: dict[Any, Any] = {}
        solve_s = 0.0
        t0 = time.perf_counter()
        for qp in qps:
            key = (qp.structure_key, qp.n, qp.m)
            d = solvers.get(key)
            if d is None or qp.structure_key is None:
                d = piqp.DenseSolver()
                d.settings.compute_timings = True
                G = None if qp.G is None else np.asfortranarray(qp.G)
                d.setup(P=np.asfortranarray(qp.P), c=qp.q, G=G, h_u=qp.h, x_l=qp.lb, x_u=qp.ub)
                solvers[key] = d
            else:
                d.update(c=qp.q, h_u=qp.h, x_l=qp.lb, x_u=qp.ub)
            d.solve()
            np.array(d.result.x, copy=True)
            solve_s += d.result.info.solve_time
        return time.perf_counter() - t0, solve_s

    def wrapped() -> tuple[float, float]:
        timed = TimedPiqp({})
        t0 = time.perf_counter()
        for qp in qps:
            timed.solve(qp)
        return time.perf_counter() - t0, timed.piqp_solve_s

    bare()  # warm-up
    floor = min((w / sv for w, sv in (bare(), bare(), bare())), default=math.nan)
    wrapper = min((w / sv for w, sv in (wrapped(), wrapped(), wrapped())), default=math.nan)
    w, sv = bare()
    fig = {
        "overhead_floor_ratio": floor,
        "overhead_wrapper_ratio": wrapper,
        "overhead_floor_us_per_qp": w / len(qps) * 1e6,
        "overhead_floor_piqp_solve_us_per_qp": sv / len(qps) * 1e6,
    }
    print(
        f"overhead floor: the same {len(qps)} QPs replayed through bare PIQP calls {floor:.2f}x PIQP's solve_time "
        f"(best of 3), through NativePiqp.solve {wrapper:.2f}x; the loop {loop_us_per_qp:.0f} us per QP against "
        f"{fig['overhead_floor_us_per_qp']:.0f} us for the bare calls"
    )
    return fig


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
    warmup_us: dict[str, float] = {}
    for name, solve in backends.items():
        with warnings.catch_warnings():  # qpsolvers warns on every sparse conversion and failed solve
            warnings.simplefilter("ignore")
            warm, _ = _solve_all(solve, qps[: min(len(qps), 50)])  # warm-up
            warmup_us[name] = statistics.median(warm) * 1e6
            # a backend 5x slower than the default path on the warm-up runs on every 4th QP only
            stride = SLOW_STRIDE if warmup_us[name] > 5.0 * warmup_us["piqp_native"] else 1
            times, results = _solve_all(solve, qps[::stride])
        deviation = 0.0
        missed = 0  # solved by the tight reference, not by this backend
        for ref, r, t in zip(reference[::stride], results, tight[::stride], strict=True):
            if t.x is not None and r.x is None:
                missed += 1
            if ref is not None and r.x is not None:
                deviation = max(deviation, float(np.max(np.abs(r.x - ref))))
        rows[name] = {
            "median_us": statistics.median(times) * 1e6,
            "max_deviation": deviation,
            "missed": float(missed),
            "qps": float(len(results)),
        }
    base = rows["piqp_native"]["median_us"]
    n_tight = sum(r.x is not None for r in tight)
    n_ref = sum(r is not None for r in reference)
    print(
        f"solvers: {len(qps)} closed-loop QPs, {n_tight} solved by native PIQP at tight tolerances "
        f"(eps {REFERENCE_OPTIONS['eps_abs']:g}, duality gap {REFERENCE_OPTIONS['eps_duality_gap_rel']:g}),"
        f" {n_ref} of them polished to the exact optimum (the reference)"
    )
    print(
        f"  {'backend':<20} {'median us':>10} {'x native':>9} {'max |x - ref|':>14} {'missed':>7} {'QPs':>7}"
        "  accurate+fast"
    )
    fig: Figures = {"solver_qps": float(len(qps)), "solver_reference_qps": float(n_ref)}
    for name, row in rows.items():
        ratio = row["median_us"] / base
        accurate = row["max_deviation"] < ACCURATE and row["missed"] == 0
        mark = "*" if accurate and ratio <= 1.0 else ""
        print(
            f"  {name:<20} {row['median_us']:>10.1f} {ratio:>9.2f} {row['max_deviation']:>14.2e} "
            f"{int(row['missed']):>7} {int(row['qps']):>7}  {mark}"
        )
        row["ratio_to_piqp_native"] = ratio
        fig[f"solver_{name}_median_us"] = row["median_us"]
        fig[f"solver_{name}_ratio_to_piqp_native"] = ratio
        fig[f"solver_{name}_max_deviation"] = row["max_deviation"]
        fig[f"solver_{name}_missed"] = row["missed"]
        fig[f"solver_{name}_qps"] = row["qps"]
    print(
        f"  * accurate (deviation < {ACCURATE:g}, nothing missed) and no slower than piqp_native; backends over 5x"
        f" piqp_native on the first 50 QPs ran every {SLOW_STRIDE}th QP"
    )
    return fig, rows


NEAR_ROLES = ("FHDV1", "PHDV1")


def collect_near_problems(cases: list[Scenario]) -> list[tuple[ChdvMpc, ChdvProblem, int, Scenario]]:
    """Every near-CHDV problem the closed loop casts to a QP, in order: ``(mpc, problem, level, scenario)``.

    The runs use their scenario's own solver; ``ChdvMpc.to_qp`` is wrapped for
    the duration, so the problems are exactly those the loop solved (every
    level of the relaxation ladder it tried, feasibility checks included).
    """
    from unittest import mock

    seen: list[tuple[ChdvMpc, ChdvProblem, int, Scenario]] = []
    real = ChdvMpc.to_qp
    current: list[Scenario] = []

    def to_qp(self: ChdvMpc, pb: ChdvProblem, level: int) -> tuple[QP, int, int]:
        if pb.role in NEAR_ROLES:
            seen.append((self, pb, level, current[-1]))
        return real(self, pb, level)

    with mock.patch.object(ChdvMpc, "to_qp", to_qp):
        for s in cases:
            current.append(s)
            run_scenario(s)
    return seen


def _median_us(times: list[float]) -> float:
    return statistics.median(times) * 1e6


def cvxpy_speedup(quick: bool) -> tuple[Figures, dict[str, Any]]:
    """The near-CHDV QP in cvxpy with Parameters (``benchmarks/cvxpy_near.py``) against cavlc's path.

    Same sequence of closed-loop near-CHDV problems for both (``bilane`` and
    fig7 samples, collected by :func:`collect_near_problems`). cavlc's step:
    ``ChdvMpc.to_qp`` + :meth:`NativePiqp.solve`. cvxpy's step: set the
    parameters + ``problem.solve()``, each problem built once per structure;
    its first solve (the compile) is excluded: one untimed pass over the
    whole sequence first, for both paths. cvxpy is timed with PIQP (the same
    solver: sparse backend, as cvxpy calls it by default, and dense, as
    cavlc does) and with cvxpy's own default choice; ``cvxpy_speedup`` is
    against the fastest of these. The two timed passes of each are alternated
    and the lower median kept.

    Agreement: at default settings, the largest ``|x_cvxpy - x_cavlc|``;
    at tight PIQP settings on both sides (the formulation check), the largest
    deviation of cvxpy's x from the exact optimum of cavlc's QP (the
    :func:`polish`-ed tight solution).
    """
    import cvxpy as cp

    near = _benchmark_module("cvxpy_near")
    plan = plan_sweep(quick_grid(load_scenario(SCENARIOS / "fig7_feasibility.yaml")))
    stride = 40 if quick else 10
    cases = [load_scenario(SCENARIOS / "bilane.yaml")]
    cases += [sample_scenario(plan, plan.spec(i)) for i in range(0, plan.n_samples, stride)]
    collected = collect_near_problems(cases)
    if not collected:
        raise RuntimeError("no near-CHDV problem went through ChdvMpc.to_qp: the loop builds its QPs another way now")
    keep = 600 if quick else 6000  # evenly spread over the sequence: every k-th problem
    items = collected[:: max(1, len(collected) // keep)]

    def models(options: dict[str, Any]) -> Any:
        cache: dict[Any, Any] = {}

        def model_for(s: Scenario) -> Any:
            key = (s.timing, s.weights, s.controller.gap_slack_weight)
            if key not in cache:
                cache[key] = near.CvxpyNearMpc(s, **options)
            return cache[key]

        return model_for, cache

    native = NativePiqp()

    def cavlc_pass() -> tuple[list[float], list[FloatArray | None]]:
        times: list[float] = []
        xs: list[FloatArray | None] = []
        for mpc, pb, level, _ in items:
            t0 = time.perf_counter()
            qp, _, _ = mpc.to_qp(pb, level)
            r = native.solve(qp)
            times.append(time.perf_counter() - t0)
            xs.append(r.x)
        return times, xs

    def cvxpy_pass(model_for: Any) -> tuple[list[float], list[FloatArray | None]]:
        times: list[float] = []
        xs: list[FloatArray | None] = []
        for _, pb, level, s in items:
            model = model_for(s)
            t0 = time.perf_counter()
            x = model.solve(pb, level)
            times.append(time.perf_counter() - t0)
            xs.append(x)
        return times, xs

    variants: dict[str, dict[str, Any]] = {
        "cvxpy_piqp": {"solver": cp.PIQP},
        "cvxpy_piqp_dense": {"solver": cp.PIQP, "backend": "dense"},
        "cvxpy_default": {},
    }
    _, cavlc_x = cavlc_pass()  # warm-up: structures cached, solvers set up
    runs: dict[str, list[float]] = {"cavlc": []}
    results: dict[str, list[FloatArray | None]] = {"cavlc": cavlc_x}
    compile_s: dict[str, float] = {}
    structures = 0
    chosen: dict[str, str] = {}
    makers = {name: models(opts) for name, opts in variants.items()}
    for name, (model_for, cache) in makers.items():
        _, results[name] = cvxpy_pass(model_for)  # first pass: compiles each structure (not timed)
        compile_s[name] = sum(m.compile_s for m in cache.values())
        structures = max(structures, sum(m.n_structures for m in cache.values()))
        solver_names = {m.last_solver for m in cache.values() if m.last_solver}
        chosen[name] = ",".join(sorted(solver_names))
        runs[name] = []
    for _ in range(2):  # alternated: a burst of load elsewhere hits every path alike
        runs["cavlc"].append(_median_us(cavlc_pass()[0]))
        for name, (model_for, _) in makers.items():
            runs[name].append(_median_us(cvxpy_pass(model_for)[0]))
    us = {name: min(v) for name, v in runs.items()}

    def deviation(a: list[FloatArray | None], b: list[FloatArray | None]) -> tuple[float, int, int]:
        worst, only_a, only_b = 0.0, 0, 0
        for x, y in zip(a, b, strict=True):
            if x is not None and y is not None:
                worst = max(worst, float(np.max(np.abs(x - y))))
            only_a += x is not None and y is None
            only_b += x is None and y is not None
        return worst, only_a, only_b

    # the formulation check: both at tight PIQP settings, cvxpy against the exact optimum of cavlc's QP
    tight_native = NativePiqp(REFERENCE_OPTIONS)
    exact: list[FloatArray | None] = []
    for mpc, pb, level, _ in items:
        qp, _, _ = mpc.to_qp(pb, level)
        r = tight_native.solve(qp)
        exact.append(None if r.x is None else polish(qp, r.x))
    tight_for, _ = models({"solver": cp.PIQP, **REFERENCE_OPTIONS})
    _, tight_cvxpy = cvxpy_pass(tight_for)
    tight_dev, _, _ = deviation(exact, tight_cvxpy)
    # cavlc's own precision at the same settings, for scale
    native_tight_dev, _, _ = deviation(
        exact, [tight_native.solve(mpc.to_qp(pb, level)[0]).x for mpc, pb, level, _ in items]
    )
    n_exact = sum(x is not None for x in exact)

    fig: Figures = {"cvxpy_qps": float(len(items)), "cvxpy_structures": float(structures)}
    fig["cvxpy_cavlc_us_per_step"] = us["cavlc"]
    print(
        f"cvxpy: {len(items)} closed-loop near-CHDV problems ({len(cases)} runs, {structures} structures); "
        f"medians per step, best of 2 alternated passes after an untimed (compiling) pass"
    )
    print(f"  cavlc (to_qp + NativePiqp.solve)  {us['cavlc']:8.1f} us")
    fastest = min(variants, key=lambda k: us[k])
    for name in variants:
        dev, only_cavlc, only_cvxpy = deviation(results["cavlc"], results[name])
        ratio = us[name] / us["cavlc"]
        fig[f"{name}_us_per_step"] = us[name]
        fig[f"{name}_ratio_to_cavlc"] = ratio
        fig[f"{name}_compile_s"] = compile_s[name]
        fig[f"{name}_max_deviation_default"] = dev
        fig[f"{name}_solved_only_by_cavlc"] = float(only_cavlc)
        fig[f"{name}_solved_only_by_cvxpy"] = float(only_cvxpy)
        print(
            f"  {name:<32} {us[name]:8.1f} us ({ratio:5.1f}x cavlc; solver {chosen[name]}; first solves "
            f"{compile_s[name]:.2f} s); max |x - x_cavlc| {dev:.1e} at default settings; solved only by cavlc "
            f"{only_cavlc}, only by cvxpy {only_cvxpy}"
        )
    fig["cvxpy_speedup"] = us[fastest] / us["cavlc"]
    fig["cvxpy_max_deviation_tight"] = tight_dev
    fig["cvxpy_cavlc_max_deviation_tight"] = native_tight_dev
    fig["cvxpy_tight_reference_qps"] = float(n_exact)
    print(
        f"  cvxpy_speedup {fig['cvxpy_speedup']:.1f}x (against the fastest, {fastest}; target >= 20x); formulation "
        f"check at tight PIQP settings, over the {n_exact} QPs with an exact optimum: max |x_cvxpy - x_exact| "
        f"{tight_dev:.1e} (tolerance {CVXPY_AGREEMENT:g}; cavlc's own at those settings {native_tight_dev:.1e})"
    )
    if tight_dev > CVXPY_AGREEMENT:
        print(f"  WARNING: cvxpy's solution differs from cavlc's by more than {CVXPY_AGREEMENT:g}")
    return fig, {"us_per_step": us, "passes_us": runs, "solver": chosen}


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


def stop_fork_server() -> None:
    """End this process's multiprocessing fork server (if any): the next pool starts its workers from scratch.

    ``run_sweep`` forks its pool workers from a fork server that stays up for
    the process's later sweeps; a benchmark of *one* sweep must not inherit
    the previous one's. There is no public call for it (CPython's own tests
    use this one).
    """
    from multiprocessing import forkserver

    server: Any = getattr(forkserver, "_forkserver", None)
    if server is not None:
        server._stop()


def throughput(quick: bool) -> Figures:
    """Lane changes per second per core on the quick fig7 sweep, 1 worker vs 2 workers.

    The two are alternated (1, 2, 1, 2) and the faster of each kept, so that
    a burst of load from elsewhere (the machine may be shared) does not
    decide the ratio. Each 2-worker sweep starts its worker processes from
    scratch, as a ``cavlc sweep`` would (:func:`stop_fork_server`); a fifth
    sweep, on 2 workers forked from the server the previous one left running
    (what a process's later sweeps get, e.g. in ``cavlc calibrate``), is
    reported apart. ``--quick``: the quick grid with 5 samples per cell.
    """
    plan = _throughput_plan(quick)
    times: dict[int, list[float]] = {1: [], 2: []}
    n = 0
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(2):
            for workers in (1, 2):
                if workers > 1:
                    stop_fork_server()
                run = run_sweep(plan, Path(tmp) / f"w{workers}.{k}", workers=workers)
                times[workers].append(run.wall_time_s)
                n = _lane_changes(run)
        warm = run_sweep(plan, Path(tmp) / "w2.warm", workers=2).wall_time_s
    one, two = min(times[1]), min(times[2])
    fig = {
        "throughput_samples": float(plan.n_samples),
        "throughput_lane_changes": float(n),
        "throughput_1_worker_s": one,
        "throughput_2_workers_s": two,
        "throughput_2_workers_warm_server_s": warm,
        "lane_changes_per_s_per_core": n / one,
        "lane_changes_per_s_per_core_2_workers": n / two / 2,
        "worker_scaling_2": one / two,
        "worker_scaling_2_warm_server": one / warm,
    }
    print(
        f"throughput: quick fig7 sweep, {plan.n_samples} samples, {n} lane changes (best of 2, alternated): "
        f"1 worker {one:.1f} s ({fig['lane_changes_per_s_per_core']:.0f} lane changes/s/core), 2 workers {two:.1f} s "
        f"({fig['lane_changes_per_s_per_core_2_workers']:.0f}/s/core); worker_scaling_2 "
        f"{fig['worker_scaling_2']:.2f}x (ideal 2, {os.cpu_count()} CPUs); a later sweep in the same process "
        f"(fork server up) {warm:.1f} s, {fig['worker_scaling_2_warm_server']:.2f}x"
    )
    return fig


def _throughput_plan(quick: bool) -> SweepPlan:
    """The sweep of :func:`throughput`: the quick fig7 grid (``--quick``: 5 samples per cell instead of 10)."""
    base = quick_grid(load_scenario(SCENARIOS / "fig7_feasibility.yaml"))
    if quick:
        base = with_reduced_grid(base, values={}, samples=5)
    return plan_sweep(base)


def dask_scaling(quick: bool, one_worker_s: float) -> Figures:
    """:func:`throughput`'s sweep through a Dask ``LocalCluster`` (2 worker processes, 1 thread each).

    ``run_sweep(..., scheduler=address)``, the project's Dask executor, best of
    2 runs; ``dask_scaling_2`` = :func:`throughput`'s in-process time (same
    run, same sweep) over the Dask time. The cluster's start-up (scheduler,
    nannies, workers, and each worker importing cavlc's worker module) is
    timed apart and not counted.
    """
    from distributed import Client, LocalCluster

    plan = _throughput_plan(quick)
    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None)
    try:
        with Client(cluster) as client:
            client.run(importlib.import_module, "cavlc.experiments.worker")  # what the first task would import
        startup_s = time.perf_counter() - t0
        times = []
        with tempfile.TemporaryDirectory() as tmp:
            for k in range(2):
                run = run_sweep(plan, Path(tmp) / f"dask.{k}", scheduler=cluster.scheduler_address)
                times.append(run.wall_time_s)
    finally:
        cluster.close()
    best = min(times)
    fig = {
        "dask_cluster_startup_s": startup_s,
        "dask_2_workers_s": best,
        "dask_2_workers_first_s": times[0],
        "dask_scaling_2": one_worker_s / best,
    }
    print(
        f"dask: LocalCluster (2 processes x 1 thread, 127.0.0.1) started in {startup_s:.1f} s (not counted); "
        f"{plan.n_samples} samples in {best:.1f} s (best of 2; first {times[0]:.1f} s): dask_scaling_2 "
        f"{fig['dask_scaling_2']:.2f}x against 1 worker in process ({one_worker_s:.1f} s)"
    )
    return fig


#: A sweep run alone in a fresh interpreter by :func:`memory`; prints its own peak RSS as JSON.
MEMORY_CHILD = """
import dataclasses, json, sys, time
from pathlib import Path
from cavlc.experiments.executors import run_sweep
from cavlc.experiments.plan import plan_sweep, with_reduced_grid
from cavlc.scenario import load_scenario

args = json.loads(sys.argv[1])
base = load_scenario(Path(args["scenario"]))
if args["max_time_s"] is not None:
    base = dataclasses.replace(base, timing=dataclasses.replace(base.timing, max_time_s=args["max_time_s"]))
values = {a.field: a.values[: args["values_per_axis"]] for a in base.sweep.axes}
plan = plan_sweep(with_reduced_grid(base, values=values, samples=args["samples"]))
t0 = time.perf_counter()
run = run_sweep(plan, Path(args["out"]), workers=args["workers"])
print(json.dumps({
    "samples": plan.n_samples, "rows": run.rows, "wall_s": time.perf_counter() - t0,
    # VmHWM, not ru_maxrss: Linux carries ru_maxrss over fork + exec, so it starts at the benchmark's own size
    "driver_peak_kb": int(next(l for l in open("/proc/self/status") if l.startswith("VmHWM:")).split()[1]),
}))
"""


def _tree_rss_kb(root: int) -> int:
    """Resident memory of ``root`` and all its descendants now [kB] (from /proc; 0 for a process gone)."""
    parents: dict[int, int] = {}
    rss: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            text = Path(f"/proc/{entry}/status").read_text()
        except OSError:
            continue
        fields = dict(line.split(":", 1) for line in text.splitlines() if ":" in line)
        parents[int(entry)] = int(fields.get("PPid", "0").strip() or 0)
        rss[int(entry)] = int(fields.get("VmRSS", "0 kB").split()[0])
    tree, frontier = {root}, [root]
    while frontier:
        p = frontier.pop()
        children = [c for c, pp in parents.items() if pp == p and c not in tree]
        tree.update(children)
        frontier.extend(children)
    return sum(rss.get(p, 0) for p in tree)


def _measure_sweep_memory(args: dict[str, Any]) -> dict[str, float]:
    """Run :data:`MEMORY_CHILD`; its driver's peak RSS (its own ``VmHWM``) and the process tree's, sampled."""
    proc = subprocess.Popen(
        [sys.executable, "-c", MEMORY_CHILD, json.dumps(args)], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    tree_peak = 0
    while proc.poll() is None:
        tree_peak = max(tree_peak, _tree_rss_kb(proc.pid))
        time.sleep(0.1)
    out, _ = proc.communicate()
    if proc.returncode != 0:
        raise RuntimeError(f"the memory sweep failed (exit {proc.returncode})")
    found = json.loads(out.strip().splitlines()[-1])
    found["tree_peak_kb"] = tree_peak
    return {k: float(v) for k, v in found.items()}


def memory(quick: bool) -> Figures:
    """Peak RSS of a sweep of N samples against one of N/10 (each in a fresh interpreter, 2 worker processes).

    The driver's peak (``VmHWM`` of the process that runs ``run_sweep``:
    where results would pile up if they did not stream to disk) gives
    ``memory_ratio_10k_over_1k``; the whole process tree's (driver, fork
    server, workers), sampled every 0.1 s from /proc, is reported beside it.
    Full: the fig7 scenario on 5 x 5 cells, 4 patterns, 10 and 100 samples a
    cell (1,000 and 10,000). ``--quick``: 200 and 2,000 samples of the same
    sweep cut to one simulated step (``timing.max_time`` 0.2 s), so that a
    sample costs little; the rows (what could pile up) have the same columns.
    """
    small, large = (2, 20) if quick else (10, 100)
    runs: dict[int, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for samples in (small, large):
            args = {
                "scenario": str(SCENARIOS / "fig7_feasibility.yaml"),
                "max_time_s": 0.2 if quick else None,
                "values_per_axis": 5,
                "samples": samples,
                "workers": 2,
                "out": str(Path(tmp) / f"m{samples}"),
            }
            runs[samples] = _measure_sweep_memory(args)
    a, b = runs[small], runs[large]
    na, nb = int(a["samples"]), int(b["samples"])
    fig: Figures = {
        "memory_small_samples": float(na),
        "memory_large_samples": float(nb),
        "memory_driver_peak_mb_small": a["driver_peak_kb"] / 1024,
        "memory_driver_peak_mb_large": b["driver_peak_kb"] / 1024,
        "memory_tree_peak_mb_small": a["tree_peak_kb"] / 1024,
        "memory_tree_peak_mb_large": b["tree_peak_kb"] / 1024,
        "memory_ratio_10k_over_1k": b["driver_peak_kb"] / a["driver_peak_kb"],
        "memory_tree_ratio_10k_over_1k": b["tree_peak_kb"] / a["tree_peak_kb"] if a["tree_peak_kb"] else math.nan,
    }
    what = "one-step samples" if quick else "fig7 samples"
    print(
        f"memory: {na} vs {nb} {what} ({'quick: stands for 1k vs 10k' if quick else 'full'}), 2 workers, fresh "
        f"interpreters: driver peak {fig['memory_driver_peak_mb_small']:.0f} -> "
        f"{fig['memory_driver_peak_mb_large']:.0f} MB, memory_ratio_10k_over_1k "
        f"{fig['memory_ratio_10k_over_1k']:.2f}x; "
        f"process tree {fig['memory_tree_peak_mb_small']:.0f} -> {fig['memory_tree_peak_mb_large']:.0f} MB "
        f"({fig['memory_tree_ratio_10k_over_1k']:.2f}x); wall {a['wall_s']:.1f} s and {b['wall_s']:.1f} s"
    )
    return fig


def with_horizon(s: Scenario, Np: int) -> Scenario:
    """``s`` with prediction horizon ``Np`` and control horizon ``Nc = Np - 1`` (the paper's relation)."""
    return dataclasses.replace(s, timing=dataclasses.replace(s.timing, prediction_horizon=Np, control_horizon=Np - 1))


def lane_change_sequence(n: int, seed: int) -> Scenario:
    """``bilane`` stretched to ``n`` lane changes (lanes 0 -> ... -> n), its two target lanes' CHDVs alternating."""
    base = load_scenario(SCENARIOS / "bilane.yaml")
    lcs = tuple(
        LaneChange(j + 1, tuple(dataclasses.replace(c, id=f"lc{j}.{c.role}") for c in base.lane_changes[j % 2].chdvs))
        for j in range(n)
    )
    return dataclasses.replace(
        base,
        name=f"sequence_{n}",
        road=dataclasses.replace(base.road, lanes=n + 1),
        lane_changes=lcs,
        timing=dataclasses.replace(base.timing, max_time_s=20.0 * n),
        traffic=dataclasses.replace(base.traffic, seed=seed),
    )


def _timed_run(s: Scenario) -> tuple[float, Any]:
    t0 = time.perf_counter()
    result = run_scenario(s)
    return time.perf_counter() - t0, result


def scaling(quick: bool) -> tuple[Figures, dict[str, Any]]:
    """Time per closed-loop step against ``Np``, and time per lane change against the sequence's length.

    Horizon: ``bilane`` and fig7 samples (quick: 3, full: 12) with ``Np`` = 5,
    10, 20, 40 and ``Nc = Np - 1``; per ``Np`` the wall time of every run over
    their steps, rounds alternated over ``Np`` (quick 1 round, full 3) and the
    best kept. Sequences: ``bilane`` stretched to 1, 2, 4, 6 lane changes
    (seeds: quick 2, full 6), time over the lane changes attempted (a failed
    lane change ends its sequence). Ratios to ``Np = 10`` and to 1 lane change.
    """
    plan = plan_sweep(quick_grid(load_scenario(SCENARIOS / "fig7_feasibility.yaml")))
    n_samples, rounds, seeds = (3, 1, 2) if quick else (12, 3, 6)
    stride = plan.n_samples // n_samples
    base = [load_scenario(SCENARIOS / "bilane.yaml")]
    base += [sample_scenario(plan, plan.spec(i)) for i in range(stride // 2, plan.n_samples, stride)][:n_samples]
    horizons = (5, 10, 20, 40)
    run_scenario(with_horizon(base[0], 40))  # warm-up
    per_step: dict[int, list[float]] = {n: [] for n in horizons}
    steps: dict[int, int] = {}
    for _ in range(rounds):
        for Np in horizons:
            wall, n_steps = 0.0, 0
            for s in base:
                t, result = _timed_run(with_horizon(s, Np))
                wall += t
                n_steps += result.steps
            per_step[Np].append(wall / n_steps)
            steps[Np] = n_steps
    best = {n: min(v) for n, v in per_step.items()}
    fig: Figures = {"scaling_horizon_runs": float(len(base))}
    for Np in horizons:
        fig[f"step_time_np{Np}_us"] = best[Np] * 1e6
        fig[f"step_time_np{Np}_over_np10"] = best[Np] / best[10]
    print(
        f"scaling, horizon: {len(base)} runs (bilane + {len(base) - 1} fig7 samples), Nc = Np - 1, best of {rounds}: "
        + ", ".join(
            f"Np={n} {best[n] * 1e6:.0f} us/step ({steps[n]} steps, {best[n] / best[10]:.2f}x)" for n in horizons
        )
    )
    lengths = (1, 2, 4, 6)
    per_lc: dict[int, float] = {}
    attempted: dict[int, int] = {}
    completed: dict[int, int] = {}
    run_scenario(lane_change_sequence(2, 0))  # warm-up
    for n in lengths:
        wall, tried, done = 0.0, 0, 0
        for seed in range(seeds):
            t, result = _timed_run(lane_change_sequence(n, seed))
            wall += t
            tried += sum(o.status != "not_attempted" for o in result.outcomes)
            done += sum(o.status == "completed" for o in result.outcomes)
        per_lc[n] = wall / max(tried, 1)
        attempted[n], completed[n] = tried, done
    for n in lengths:
        fig[f"lane_change_time_{n}_ms"] = per_lc[n] * 1e3
        fig[f"lane_change_time_{n}_over_1"] = per_lc[n] / per_lc[1]
        fig[f"lane_change_attempted_{n}"] = float(attempted[n])
        fig[f"lane_change_completed_{n}"] = float(completed[n])
    print(
        f"scaling, sequence length ({seeds} seeds each): "
        + ", ".join(
            f"{n} lane changes {per_lc[n] * 1e3:.0f} ms per lane change ({completed[n]}/{attempted[n]} completed/"
            f"attempted, {per_lc[n] / per_lc[1]:.2f}x)"
            for n in lengths
        )
    )
    return fig, {"horizon_us_per_step": {str(n): v for n, v in per_step.items()}}


def _benchmark_module(name: str) -> ModuleType:
    """``benchmarks/NAME.py`` (a sibling script, not part of the package)."""
    key = f"cavlc_benchmark_{name}"
    if key in sys.modules:
        return sys.modules[key]
    spec = importlib.util.spec_from_file_location(key, ROOT / "benchmarks" / f"{name}.py")
    if spec is None or spec.loader is None:
        raise RuntimeError(f"cannot load benchmarks/{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[key] = module  # dataclasses look their module up while it is executed
    spec.loader.exec_module(module)
    return module


def _recording_module() -> ModuleType:
    return _benchmark_module("recording")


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


#: The fastest backend the solvers benchmark marked accurate (docs/performance.md); timed on the full fig7 sweep too.
FASTEST_ACCURATE = "daqp"


def _fig7_plan(backend: str | None = None) -> SweepPlan:
    base = load_scenario(SCENARIOS / "fig7_feasibility.yaml")
    if backend is not None:
        base = dataclasses.replace(base, solver=dataclasses.replace(base.solver, backend=backend, options=()))
    return plan_sweep(base)


def _feasible_share(rows: list[Any]) -> float:
    return sum(bool(r["feasible_within_wait"]) for r in rows) / max(len(rows), 1)


def fig7_full_seconds(quick: bool, scaling_2: float | None) -> Figures:
    """The full fig7 sweep with the default solver and with :data:`FASTEST_ACCURATE`.

    Full mode: both measured with the default workers, and the default solver's
    sweep also on one worker (``worker_scaling_2_fig7_full``: the 2-worker
    scaling of a study-sized sweep, whose fixed costs are a small share). ``--quick``: every
    48th sample run in process with each backend; the 1-core time
    extrapolated to the whole plan, and divided by ``worker_scaling_2`` for
    the default 2 workers (``fig7_full_seconds``).
    """
    plan = _fig7_plan()
    fig: Figures = {"fig7_samples": float(plan.n_samples)}
    texts = []
    import qpsolvers

    backends: list[str | None] = [None]
    if FASTEST_ACCURATE in qpsolvers.available_solvers:
        backends.append(FASTEST_ACCURATE)
    shares: dict[str, float] = {}
    for backend in backends:
        name = "" if backend is None else f"_{backend}"
        bplan = _fig7_plan(backend)
        if quick:
            stride = 48
            specs = [bplan.spec(i) for i in range(0, bplan.n_samples, stride)]
            t0 = time.perf_counter()
            rows = run_batch(bplan, specs)
            one = (time.perf_counter() - t0) * bplan.n_samples / len(specs)
            fig[f"fig7_full_seconds{name}_1_core"] = one
            fig["fig7_full_measured_samples"] = float(len(specs))
            total = one / scaling_2 if scaling_2 else one
            shares[backend or "piqp"] = _feasible_share(rows)
            how = f"extrapolated from {len(specs)} samples (every {stride}th): {one:.0f} s on 1 core"
            if scaling_2:
                how += f", {total:.0f} s on 2 workers (by worker_scaling_2)"
        else:
            stop_fork_server()  # as a fresh ``cavlc sweep`` would start
            with tempfile.TemporaryDirectory() as tmp:
                run = run_sweep(bplan, Path(tmp) / "fig7")
                # read while the directory exists (SweepRun.results reads the file when asked)
                shares[backend or "piqp"] = float(np.mean(run.results.column("feasible_within_wait").to_numpy()))
            total = run.wall_time_s
            how = f"measured, {run.executor}: {total:.0f} s"
            if backend is None:  # the study-sized sweep on one worker too: scaling where fixed costs are small
                with tempfile.TemporaryDirectory() as tmp:
                    one = run_sweep(bplan, Path(tmp) / "fig7", workers=1).wall_time_s
                fig["fig7_full_seconds_1_worker"] = one
                fig["worker_scaling_2_fig7_full"] = one / total
                how += f"; in process on 1 worker {one:.0f} s ({one / total:.2f}x)"
        fig[f"fig7_full_seconds{name}"] = total
        texts.append(f"{backend or 'piqp (default)'}: {how}")
    for b, share in shares.items():
        fig[f"fig7_feasible_share_{b}"] = share
    print(
        f"fig7 full sweep ({plan.n_samples} samples): "
        + "; ".join(texts)
        + " (feasible shares: "
        + ", ".join(f"{b} {v:.3f}" for b, v in shares.items())
        + ")"
    )
    return fig


#: The benchmarks ``--only`` can pick, in the order they run.
BENCHMARKS = ("overhead", "solvers", "cvxpy", "startup", "throughput", "dask", "memory", "scaling", "recording", "fig7")


def compile_bytecode() -> dict[str, Any]:
    """Compile cavlc's modules to ``__pycache__`` first, as the first import does on a usual machine.

    Every fresh process the benchmarks start (workers' fork server, ``cavlc --help``) imports cavlc.
    Where ``PYTHONDONTWRITEBYTECODE`` is set (this project's machines set it) and cavlc is an editable
    install, nothing ever writes its bytecode, so each such process compiles the sources again (~50 ms
    here). The figures are for the usual case, where that happens once; the JSON says it was done.
    """
    import compileall

    import cavlc

    package = Path(cavlc.__file__).parent
    ok = bool(compileall.compile_dir(str(package), quiet=1))
    env = os.environ.get("PYTHONDONTWRITEBYTECODE", "")
    print(f"bytecode: cavlc's modules compiled to __pycache__ first (PYTHONDONTWRITEBYTECODE={env!r} here)")
    return {"compiled": ok, "PYTHONDONTWRITEBYTECODE": env, "package": str(package)}


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer runs and repeats; fig7 full extrapolated")
    parser.add_argument("--json", type=Path, default=None, metavar="PATH", help="write the figures as JSON")
    parser.add_argument(
        "--only",
        default=",".join(BENCHMARKS),
        metavar="NAMES",
        help="comma-separated subset of: " + ",".join(BENCHMARKS),
    )
    args = parser.parse_args()
    only = [name.strip() for name in args.only.split(",") if name.strip()]
    unknown = sorted(set(only) - set(BENCHMARKS))
    if unknown:
        parser.error(f"--only: expected names among {', '.join(BENCHMARKS)}, found {', '.join(unknown)}")
    t0 = time.perf_counter()
    load_before = os.getloadavg()[0]
    figures: Figures = {}
    details: dict[str, Any] = {}

    sections: dict[str, float] = {}
    details["section_wall_s"] = sections
    details["bytecode"] = compile_bytecode()

    def section(name: str, t_start: float) -> None:
        sections[name] = time.perf_counter() - t_start

    def timed(name: str, work: Callable[[], Figures | tuple[Figures, Any]]) -> None:
        """Run one benchmark: its figures, its details (if it returns some) and its wall time."""
        t = time.perf_counter()
        out = work()
        fig, extra = out if isinstance(out, tuple) else (out, None)
        figures.update(fig)
        if extra is not None:
            details[name] = extra
        section(name, t)

    def dask_against_one_worker() -> Figures:
        one = figures.get("throughput_1_worker_s")
        if one is None:  # without throughput(): its in-process baseline, once
            with tempfile.TemporaryDirectory() as tmp:
                one = run_sweep(_throughput_plan(args.quick), Path(tmp) / "w1", workers=1).wall_time_s
        return dask_scaling(args.quick, one)

    if "overhead" in only or "solvers" in only:
        t = time.perf_counter()
        cases = closed_loop_cases(args.quick)
        fig, qps = overhead_ratio(cases)
        figures.update(fig)
        figures.update(overhead_floor(qps, fig["overhead_loop_us_per_qp"]))
        figures.update(overhead_lockstep_floor(cases))
        section("overhead", t)
        if "solvers" in only:
            timed("solvers", lambda: solvers(qps[::4] if args.quick else qps))
    steps: dict[str, Callable[[], Figures | tuple[Figures, Any]]] = {
        "cvxpy": lambda: cvxpy_speedup(args.quick),
        "startup": startup,
        "throughput": lambda: throughput(args.quick),
        "dask": dask_against_one_worker,
        "memory": lambda: memory(args.quick),
        "scaling": lambda: scaling(args.quick),
        "recording": lambda: recording_ratio(3 if args.quick else 15),
        "fig7": lambda: fig7_full_seconds(args.quick, figures.get("worker_scaling_2")),
    }
    for name, work in steps.items():  # in the order of BENCHMARKS
        if name in only:
            timed(name, work)

    figures["benchmark_wall_s"] = time.perf_counter() - t0
    print(
        f"benchmark wall time {figures['benchmark_wall_s']:.0f} s ({'quick' if args.quick else 'full'}; "
        + ", ".join(f"{k} {v:.0f} s" for k, v in sections.items())
        + f"; load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after)"
    )
    bad = sorted(k for k, v in figures.items() if not math.isfinite(v))
    if bad:
        print(f"not finite: {bad}")
    if args.json is not None:
        doc = {
            "quick": args.quick,
            "only": only,
            "cpus": os.cpu_count(),
            "load_average_1min": {"before": load_before, "after": os.getloadavg()[0]},
            "figures": figures,
            "details": details,
        }
        args.json.write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()
