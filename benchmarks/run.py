"""The benchmark suite (issue 6): ratios measured in one run, never bare absolute claims.

Plain script (no timing assertion anywhere in the tests)::

    python benchmarks/run.py [--smoke | --quick] [--json PATH] [--only NAMES] [--baseline DIR]

Each figure is a function; every ratio's baseline is measured in the same
run, on the same machine. The closed loop is one engine, batched over runs
(:func:`cavlc.core.loop.run_batch`, up to ``DEFAULT_WIDTH`` runs of a batch
stepped together; a single run is a batch of one), and its QPs reach a
backend in groups of one structure (:class:`cavlc.core.qp.QPGroup`, checked
by :func:`cavlc.core.qp.solve_group`).

- :func:`overhead_ratio`: closed-loop runs (``bilane`` and samples of the
  quick fig7 sweep) on the native PIQP path, PIQP's own timings on
  (``compute_timings``): ``overhead_ratio`` = wall time of
  ``run_batch(cases, events=False)`` (as sweeps run) over PIQP's own
  ``info.solve_time`` of the same solves (best of 3 passes; with
  ``--quick`` that is one batch of 64 runs and ``bilane`` alone, so the
  full run's figure is the one to quote). ``overhead_ratio_single_run``: the
  same runs one by one through ``run_scenario`` (what ``cavlc run`` pays per
  QP). Target <= 1.5 (reported, not asserted). Beside it, two floors:
  :func:`overhead_engine_floor` (``overhead_engine_floor_ratio``: the
  engine's own PIQP calls, its per-run solvers' set-ups, updates and solves
  in its order, replayed through bare ``piqp`` calls: what that call pattern
  costs before cavlc does anything) and :func:`overhead_boundary`
  (``overhead_boundary_ratio``: the QP groups as the engine made them,
  replayed in order through ``solve_group`` and a fresh ``NativePiqp``: the
  solver boundary, its checks and the backend's loop, over PIQP). The
  engine's own array work (problems, casts, planner, bookkeeping) is
  ``overhead_ratio`` less ``overhead_boundary_ratio``.
- :func:`solvers`: the same QP groups replayed, in order and with the same
  owners (runs released where the engine released them), through every
  backend: ``NativePiqp`` (the default), ``NativePiqp`` at the reference
  settings, ``NativeDaqp``, and ``Qpsolvers(name)`` for every installed
  qpsolvers backend. Time per QP = a backend's total time over its QPs
  (also the median of the groups' times per QP); the largest deviation of
  ``x`` per QP from a reference (native PIQP, tight tolerances, polished on
  its active set: PIQP alone was off by up to ~1e-3 on these QPs) and the
  QPs ``missed`` (solved by the reference, not by the backend). A backend is
  marked when it is accurate (deviation < ``ACCURATE``, nothing missed) and
  fast (no slower than the default). ``--quick``: every 4th group; a backend
  over 5x slower than the default on the first 50 QPs on every 4th of those.
- :func:`cvxpy_speedup`: the near-CHDV QP written in cvxpy with Parameters
  (``benchmarks/cvxpy_near.py``, one row of the engine's batched problems at
  a time) against cavlc's engine path on the same closed-loop problems
  (``ChdvMpc.cast`` + ``solve_group`` on native PIQP, the groups as the
  engine made them; also one QP at a time, a group of one per QP), per QP,
  steady state after cvxpy's compile; its solution checked against cavlc's.
  Target >= 20.
- :func:`startup`: ``cavlc --help``, ``cavlc validate scenarios/single.yaml``
  (the console script and ``python -m cavlc``) and ``python -c "import
  cavlc.cli"``, each in fresh processes, against ``python -c pass`` in the
  same rounds (alternated, after a warm-up round; medians of 11, ``--quick``
  7); where ``cavlc validate``'s imports go (``-X importtime``, by the
  package that started them) and typer's version in the details.
- :func:`throughput`: lane changes per second per core on the quick fig7
  sweep in process, ``worker_scaling_2`` = time(1 worker) / time(2 workers)
  on the same sweep, and ``throughput_daqp_over_piqp`` = time(piqp) /
  time(daqp) of the same sweep on 1 worker with ``solver.backend: daqp``
  (``run_sweep`` into temporary directories; alternated, best of 2, each
  2-worker sweep starting its workers from scratch; ``--quick``: 5 samples
  per cell instead of 10). Target >= 1.8. With ``--baseline DIR`` (a
  checkout of another commit, e.g. a git worktree), also that checkout's own
  ``python -m cavlc sweep SWEEP.yaml -j 1`` (and ``-j 2``) against this
  checkout's same command, alternated, wall times from outside the process:
  ``throughput_baseline_ratio_1_worker`` / ``_2_workers`` = time(baseline)
  / time(this) (>= 1: this checkout is no slower).
- :func:`dask_scaling`: the same sweep through a Dask ``LocalCluster`` of 2
  worker processes (``dask_scaling_2``; the cluster's start-up apart).
- :func:`memory`: peak RSS of a 10x larger sweep against a smaller one, each
  in a fresh interpreter (``memory_ratio_10k_over_1k``; target: flat).
- :func:`scaling`: time per closed-loop step against ``Np`` (5, 10, 20, 40;
  ratios to ``Np = 10``) and time per lane change against the number of
  lane changes in a sequence (1, 2, 4, 6; ratios to 1).
- :func:`recording_ratio`: ``benchmarks/recording.py``'s runs, worst ratio
  (target <= 1.5), the long run's (``recording_six_ratio``, six lane changes:
  target <= 1.3), and the fixed cost of a recording in milliseconds
  (``recording_fixed_ms``: a recorder that saw no step, as ``cavlc run``
  writes it; of it ``recording_blueprint_ms`` and ``recording_write_ms``, the file's write with its
  fsyncs and rename).
- :func:`fig7_full_seconds`: the full fig7 sweep, batched, with the default
  solver and with the fastest accurate backend (daqp:
  ``fig7_full_seconds_daqp``, how far that backend takes the full Figure 7
  sweep); with ``--quick`` extrapolated from every k-th sample of its plan
  run in process (and divided by ``worker_scaling_2`` for the default 2
  workers).

``--smoke``: every section on a tiny workload (about 20 s here, 2 cores), for
``tests/test_benchmarks.py``: the figures are there and consistent, their
values say little. ``--quick``: fewer runs and repeats, still representative.

``--json PATH`` writes every figure by name (flat ``{name: number}`` under
``"figures"``, the details under ``"details"``, with each section's wall
time and the load average before and after). ``--only`` runs a subset
(e.g. ``--only throughput,dask``). First of all cavlc's modules are compiled
to bytecode (:func:`compile_bytecode`), as a usual machine's first import does.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import importlib.metadata
import importlib.util
import json
import math
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from cavlc.core.arrays import FloatArray, IntArray
from cavlc.core.config import CooperationProfile, LaneChange, Scenario, SolverConfig
from cavlc.core.loop import DEFAULT_WIDTH, batch_key, run_batch, run_scenario
from cavlc.core.mpc import ChdvMpc, Problems
from cavlc.core.qp import (
    Attempts,
    NativeDaqp,
    NativePiqp,
    QPBackend,
    QPGroup,
    Qpsolvers,
    SolveStats,
    make_backend,
    max_violation,
    solve_group,
)
from cavlc.experiments.executors import run_sweep
from cavlc.experiments.plan import SweepPlan, plan_sweep, sample_scenario, with_reduced_grid
from cavlc.experiments.report import quick as quick_grid
from cavlc.experiments.worker import run_batch as run_sample_batch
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
#: A backend over 5x slower than the default path (on the first QPs) is timed on every k-th QP group only.
SLOW_STRIDE = 4
#: Largest deviation of cvxpy's x (tight PIQP settings) from the exact optimum of cavlc's QP for the two to
#: count as the same problem [m/s^2, m/s]: PIQP's own precision at those settings is ~3e-5 on these QPs
#: (the native path's deviation, reported beside it), a different formulation would be off by far more.
CVXPY_AGREEMENT = 1e-4

Figures = dict[str, float]


@dataclass(frozen=True)
class Size:
    """How much of each benchmark a mode runs (:data:`SIZES`)."""

    name: str
    case_stride: int  # closed_loop_cases: every k-th sample of the quick fig7 sweep (640 samples)
    solver_stride: int  # solvers: every k-th QP group of those runs
    cvxpy_stride: int  # cvxpy: every k-th sample of the quick fig7 sweep
    cvxpy_keep: int  # cvxpy: about this many near-CHDV QPs, evenly spread over the sequence
    startup_repeats: int
    throughput_samples: int  # samples per cell of the quick fig7 grid (10: as it has them)
    throughput_means: int  # the first so many speed means of the quick fig7 grid (4: all of them)
    throughput_rounds: int  # alternated rounds, the best kept
    dask_runs: int
    memory_samples: tuple[int, int]  # samples per cell, small and large sweep
    memory_values: int  # values per grid axis
    memory_workers: int
    memory_max_time_s: float | None  # None: the scenario's own
    scaling_first: str  # the shipped scenario the horizon runs start with (bilane; smoke: single)
    scaling_samples: int  # fig7 samples beside it
    scaling_rounds: int
    scaling_seeds: int
    recording_repeats: int
    recording_runs: int  # the first so many of RECORDING_RUNS (single, six, bilane, dense)
    fig7_stride: int | None  # every k-th sample in process, extrapolated; None: the full sweep measured
    baseline_rounds: int  # --baseline: A B A B rounds per worker count


#: benchmarks/recording.py's runs, the long one second (a size runs the first ``recording_runs``).
RECORDING_RUNS = ("single", "six", "bilane", "dense")
SIZES = {
    "smoke": Size("smoke", 160, 8, 320, 40, 2, 1, 2, 1, 1, (1, 10), 3, 1, 0.2, "single", 0, 1, 1, 1, 2, 240, 1),
    "quick": Size("quick", 10, 4, 40, 600, 7, 5, 4, 2, 2, (2, 20), 5, 2, 0.2, "bilane", 3, 1, 2, 3, 4, 48, 2),
    "full": Size("full", 1, 1, 10, 6000, 11, 10, 4, 2, 2, (10, 100), 5, 2, None, "bilane", 12, 3, 6, 15, 4, None, 2),
}


def closed_loop_cases(size: Size) -> list[Scenario]:
    """``bilane`` plus every k-th sample of the quick fig7 sweep (all of them in full mode)."""
    plan = plan_sweep(quick_grid(load_scenario(SCENARIOS / "fig7_feasibility.yaml")))
    samples = [sample_scenario(plan, plan.spec(i)) for i in range(0, plan.n_samples, size.case_stride)]
    return [load_scenario(SCENARIOS / "bilane.yaml"), *samples]


def with_piqp_timings(s: Scenario) -> Scenario:
    """``s`` with PIQP's own timings on (``compute_timings``), so that its ``info.solve_time`` is measured."""
    options = dict(s.solver.options)
    options["compute_timings"] = True
    return dataclasses.replace(s, solver=SolverConfig(s.solver.backend, tuple(sorted(options.items()))))


def engine_batches(cases: Sequence[Scenario], width: int = DEFAULT_WIDTH) -> list[list[Scenario]]:
    """The batches :func:`run_batch` runs ``cases`` in: by :func:`batch_key`, in order, ``width`` runs at most.

    Each batch has its own backend in the engine; a replay must too (a backend keeps its set-ups per
    structure key, and equal keys of two batches need not have equal matrices).
    """
    groups: dict[Any, list[Scenario]] = {}
    for sc in cases:
        groups.setdefault(batch_key(sc), []).append(sc)
    return [members[i : i + width] for members in groups.values() for i in range(0, len(members), width)]


@dataclass
class Recorded:
    """What one engine batch handed its backend, in order: each QP group (arrays copied, with the rows the
    backend was asked to solve) and each run released (its owner index)."""

    backend: str
    options: dict[str, Any]
    ops: list[tuple[QPGroup, tuple[int, ...]] | int] = field(default_factory=list)

    @property
    def groups(self) -> list[QPGroup]:
        return [op[0] for op in self.ops if not isinstance(op, int)]


def _kept(a: FloatArray) -> FloatArray:
    """``a`` itself if it is read-only and owns its data (the MPC's shared bounds: they never change, and
    the solver boundary keeps their verdict by identity, so a copy would make the replay check each group's
    bounds again where the engine did not), else a read-only copy."""
    if a.flags.owndata and not a.flags.writeable:
        return a
    out = np.array(a, copy=True)
    out.flags.writeable = False
    return out


class Collecting:
    """A backend that passes everything to ``inner`` and keeps a copy of each group (benchmark instrumentation)."""

    def __init__(self, inner: QPBackend, record: Recorded) -> None:
        self.inner, self.record = inner, record
        self.name = inner.name
        self.stats = inner.stats  # the same object: the engine reads its deltas

    def solve(self, group: QPGroup, rows: Sequence[int], effort: bool) -> Attempts:
        copy = QPGroup(
            group.structure, group.q.copy(), group.h.copy(), _kept(group.lb), _kept(group.ub), list(group.owners)
        )
        self.record.ops.append((copy, tuple(int(r) for r in rows)))
        return self.inner.solve(group, rows, effort)

    def release(self, owner: int) -> None:
        self.record.ops.append(int(owner))
        self.inner.release(owner)


def collect_groups(cases: Sequence[Scenario]) -> list[Recorded]:
    """The QP groups the engine makes for ``cases``, batch by batch (each batch with its scenarios' own
    backend, wrapped by :class:`Collecting`); runs without events, as sweeps run them."""
    out: list[Recorded] = []
    for chunk in engine_batches(cases):
        sc = chunk[0]
        rec = Recorded(sc.solver.backend, sc.solver.options_dict())
        run_batch(chunk, backend=Collecting(make_backend(rec.backend, rec.options), rec), events=False)
        out.append(rec)
    return out


@dataclass
class Replay:
    """What a backend made of recorded groups: wall time of the whole replay, each group's time and solution."""

    wall_s: float
    qps: int
    stats: SolveStats
    seconds: dict[tuple[int, int], float]  # (batch, op index) -> solve_group's wall time [s]
    x: dict[tuple[int, int], FloatArray]  # (batch, op index) -> x (k, n), NaN where not solved
    solved: dict[tuple[int, int], Any]  # (batch, op index) -> solved (k,) bool


def replay(
    batches: Sequence[Recorded],
    make: Callable[[Recorded], QPBackend],
    *,
    every: int = 1,
    keep: bool = False,
    limit: int | None = None,
) -> Replay:
    """``solve_group`` on each recorded group, in order, on a fresh backend per batch (``make``), releasing
    runs where the engine released them. ``every``: every k-th group only (releases all kept);
    ``limit``: stop after that many QPs; ``keep``: keep the solutions."""
    stats = SolveStats()
    seconds: dict[tuple[int, int], float] = {}
    xs: dict[tuple[int, int], FloatArray] = {}
    solved: dict[tuple[int, int], Any] = {}
    qps = 0
    clock = time.perf_counter
    t_start = clock()
    for b, rec in enumerate(batches):
        backend = make(rec)
        n_group = -1
        for k, op in enumerate(rec.ops):
            if isinstance(op, int):
                backend.release(op)
                continue
            n_group += 1
            if n_group % every:
                continue
            group = op[0]
            t0 = clock()
            sol = solve_group(backend, group)
            seconds[b, k] = clock() - t0
            qps += len(group.owners)
            if keep:
                xs[b, k], solved[b, k] = sol.x, sol.solved
            if limit is not None and qps >= limit:
                break
        stats.add(backend.stats)
        if limit is not None and qps >= limit:
            break
    return Replay(clock() - t_start, qps, stats, seconds, xs, solved)


def overhead_ratio(cases: list[Scenario]) -> tuple[Figures, list[Recorded], PiqpCalls]:
    """Wall time per QP over PIQP's own solve time per QP, for the same runs batched and one by one.

    ``overhead_ratio``: the best of 3 passes of ``run_batch(cases, events=False)`` as a sweep runs them
    (up to ``DEFAULT_WIDTH`` runs stepped together), PIQP's ``compute_timings`` on.
    ``overhead_ratio_single_run``: one run after the other through :func:`run_scenario`, as ``cavlc run``
    does (a batch of one, its own backend). Also returns the QP groups of the batched runs, as the engine
    made them, and the engine's PIQP calls (for the floors and the solver comparison).
    """
    timed_cases = [with_piqp_timings(s) for s in cases]
    run_batch(timed_cases[:2], events=False)  # warm-up: imports, first set-ups (bilane and a fig7 sample)
    passes: list[tuple[float, SolveStats]] = []
    for _ in range(3):  # best of 3, as the floors below
        pass_stats = SolveStats()
        t0 = time.perf_counter()
        run_batch(timed_cases, events=False, stats=pass_stats)  # as sweeps run (their rows hold no events)
        passes.append((time.perf_counter() - t0, pass_stats))
    engine_s, stats = min(passes, key=lambda p: p[0] / p[1].solve_time_s)
    for s in timed_cases[:2]:  # warm-up
        run_scenario(s, solver=NativePiqp(s.solver.options_dict()))
    total = 0.0
    single = SolveStats()
    for s in timed_cases:
        t0 = time.perf_counter()
        backend = NativePiqp(s.solver.options_dict())  # made inside the timing, as run_scenario would
        run_scenario(s, solver=backend)
        total += time.perf_counter() - t0
        single.add(backend.stats)
    with recording_piqp_calls() as calls:  # a separate pass, so copying is not in the timings above
        recorded = collect_groups(timed_cases)
    n_groups = sum(len(r.groups) for r in recorded)
    qps = [p[1].qps for p in passes]
    fig = {
        "overhead_ratio": engine_s / stats.solve_time_s,
        "overhead_engine_us_per_qp": engine_s / stats.qps * 1e6,
        "overhead_engine_piqp_solve_us_per_qp": stats.solve_time_s / stats.qps * 1e6,
        "overhead_engine_qps": float(stats.qps),
        # every pass solves the same QPs: the runs are deterministic
        "overhead_engine_qps_spread": float(max(qps) - min(qps)),
        "overhead_engine_setups": float(stats.setups),
        "overhead_engine_width": float(DEFAULT_WIDTH),
        "overhead_engine_batches": float(len(recorded)),
        "overhead_engine_groups": float(n_groups),
        "overhead_engine_qps_per_group": stats.qps / max(n_groups, 1),
        "overhead_ratio_single_run": total / single.solve_time_s,
        "overhead_single_run_us_per_qp": total / single.qps * 1e6,
        "overhead_single_run_piqp_solve_us_per_qp": single.solve_time_s / single.qps * 1e6,
        "overhead_single_run_qps": float(single.qps),
        "overhead_runs": float(len(cases)),
    }
    print(
        f"overhead: {len(cases)} closed-loop runs. Batched (sweeps, width {DEFAULT_WIDTH}, {len(recorded)} "
        f"batch(es), without events): {stats.qps} QPs in {n_groups} groups, "
        f"{fig['overhead_engine_us_per_qp']:.1f} us per QP against PIQP's own solve_time "
        f"{fig['overhead_engine_piqp_solve_us_per_qp']:.1f} us: ratio {fig['overhead_ratio']:.2f}x (target <= 1.5x; "
        f"best of 3; {stats.setups} PIQP set-ups). One run at a time (cavlc run): {single.qps} QPs, "
        f"{fig['overhead_single_run_us_per_qp']:.0f} us per QP against "
        f"{fig['overhead_single_run_piqp_solve_us_per_qp']:.1f} us: {fig['overhead_ratio_single_run']:.2f}x"
    )
    return fig, recorded, calls


#: ``DenseSolver.update``'s positional order in piqp 0.7.
PIQP_UPDATE_ORDER = ("P", "c", "A", "b", "G", "h_l", "h_u", "x_l", "x_u")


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

    def update(self, *args: Any, **kw: Any) -> Any:
        """Recorded by keyword (positional calls use piqp 0.7's order), replayed by keyword."""
        named = dict(zip(PIQP_UPDATE_ORDER, args, strict=False)) | kw
        self.calls.append((self.id, "update", {k: np.array(v) for k, v in named.items() if v is not None}))
        return self.inner.update(*args, **kw)

    def solve(self) -> Any:
        self.calls.append((self.id, "solve", None))
        return self.inner.solve()

    @property
    def result(self) -> Any:
        return self.inner.result


@dataclass
class PiqpCalls:
    """Every call the engine made to its PIQP solvers, in order: ``(solver id, what, arguments)``, and each
    solver's settings."""

    calls: list[tuple[int, str, dict[str, Any] | None]] = field(default_factory=list)
    options: dict[int, dict[str, Any]] = field(default_factory=dict)


@contextlib.contextmanager
def recording_piqp_calls() -> Iterator[PiqpCalls]:
    """While open, every solver :meth:`NativePiqp.new_solver` makes records its calls (:class:`_RecordedSolver`)."""
    got = PiqpCalls()
    original = NativePiqp.new_solver

    def new_solver(self: NativePiqp) -> Any:
        solver = _RecordedSolver(original(self), got.calls)
        got.options[solver.id] = dict(self.options)
        return solver

    NativePiqp.new_solver = new_solver  # type: ignore[method-assign]
    try:
        yield got
    finally:
        NativePiqp.new_solver = original  # type: ignore[method-assign]


def overhead_engine_floor(recorded: PiqpCalls) -> Figures:
    """``overhead_engine_floor_ratio``: the engine's own PIQP calls (its per-run solvers' set-ups, updates and
    solves, in its order, recorded by wrapping :meth:`NativePiqp.new_solver` while :func:`overhead_ratio`
    collected the groups) replayed through a bare Python loop, over PIQP's solve time: what that call
    pattern costs before cavlc does anything."""
    import piqp

    calls, options = recorded.calls, recorded.options

    def replay_calls() -> tuple[float, float]:
        solvers: dict[int, Any] = {}
        solve_s = 0.0
        t0 = time.perf_counter()
        for sid, what, kw in calls:
            if what == "setup":
                d = piqp.DenseSolver()
                for k, v in {**options[sid], "compute_timings": True}.items():
                    setattr(d.settings, k, v)
                d.setup(**(kw or {}))
                solvers[sid] = d
            elif what == "update":  # in piqp 0.7's positional order, as the engine calls it
                solvers[sid].update(*((kw or {}).get(k) for k in PIQP_UPDATE_ORDER))
            else:
                d = solvers[sid]
                d.solve()
                res = d.result
                res.x  # noqa: B018 - reading x is part of any caller's cost
                solve_s += res.info.solve_time
        return time.perf_counter() - t0, solve_s

    replay_calls()  # warm-up
    floor = min(w / sv for w, sv in (replay_calls(), replay_calls(), replay_calls()))
    setups = sum(1 for _, what, _ in calls if what == "setup")
    solves = sum(1 for _, what, _ in calls if what == "solve")
    print(
        f"overhead floor, the engine's PIQP calls: its {solves} solves, {setups} set-ups (a solver per run and "
        f"structure) and updates replayed through bare calls: {floor:.2f}x PIQP's solve_time (best of 3)"
    )
    return {
        "overhead_engine_floor_ratio": floor,
        "overhead_engine_floor_setups": float(setups),
        "overhead_engine_floor_qps": float(solves),
    }


def overhead_boundary(recorded: list[Recorded], engine_ratio: float) -> Figures:
    """``overhead_boundary_ratio``: the QP groups as the engine made them, replayed in order (same owners,
    the same releases) through :func:`solve_group` and a fresh :class:`NativePiqp` per batch, over PIQP's
    solve time: what the solver boundary (the checks, the backend's loop over a group) costs over PIQP.
    ``overhead_ratio`` less this is the engine's own work (problems, casts, planner, bookkeeping)."""

    def make(rec: Recorded) -> QPBackend:
        return NativePiqp({**rec.options, "compute_timings": True})

    replay(recorded, make)  # warm-up
    runs = [replay(recorded, make) for _ in range(3)]
    best = min(runs, key=lambda r: r.wall_s / r.stats.solve_time_s)
    ratio = best.wall_s / best.stats.solve_time_s
    n_groups = sum(len(r.groups) for r in recorded)
    fig = {
        "overhead_boundary_ratio": ratio,
        "overhead_boundary_us_per_qp": best.wall_s / best.qps * 1e6,
        "overhead_boundary_qps": float(best.qps),
        "overhead_boundary_setups": float(best.stats.setups),
    }
    print(
        f"overhead floor, the solver boundary: the engine's {n_groups} QP groups ({best.qps} QPs) replayed "
        f"through solve_group + NativePiqp: {ratio:.2f}x PIQP's solve_time (best of 3); the engine's own work "
        f"is the rest of overhead_ratio, {engine_ratio - ratio:+.2f}"
    )
    return fig


def polish(
    P: FloatArray, G: FloatArray, q: FloatArray, h: FloatArray, lb: FloatArray, ub: FloatArray, x: FloatArray
) -> FloatArray | None:
    """The exact solution of one QP on the active set of ``x`` (KKT system solved directly), or ``None``.

    Accepted only if it is feasible (residual <= 1e-9), its multipliers are
    >= -1e-9 and the KKT system is met: then it is the QP's optimum (``P`` is
    positive definite here, so the optimum is unique).
    """
    tol = 1e-7
    n = len(x)
    eye = np.eye(n)
    act_g = G @ x >= h - tol
    act_lb = x <= lb + tol
    act_ub = x >= ub - tol
    A = np.vstack([G[act_g], -eye[act_lb], eye[act_ub]])
    b = np.concatenate([h[act_g], -lb[act_lb], ub[act_ub]])
    m = A.shape[0]
    K = np.block([[P, A.T], [A, np.zeros((m, m))]])
    target = np.concatenate([-q, b])
    sol = np.linalg.lstsq(K, target, rcond=None)[0]
    xp, lam = sol[:n], sol[n:]
    ok = (
        max_violation(G, h, lb, ub, xp) <= 1e-9
        and bool(np.all(lam >= -1e-9))
        and np.allclose(K @ sol, target, atol=1e-8)
    )
    return np.asarray(xp, dtype=np.float64) if ok else None


def polish_group(group: QPGroup, x: FloatArray, solved: Any) -> list[FloatArray | None]:
    """:func:`polish` for each QP of a group (``None`` where not solved or not accepted)."""
    st = group.structure
    return [
        polish(st.P, st.G, group.q[j], group.h[j], group.lb, group.ub, x[j]) if solved[j] else None
        for j in range(len(group.owners))
    ]


def solver_backends() -> dict[str, Callable[[], QPBackend]]:
    """Every backend compared by :func:`solvers`, by figure name."""
    import qpsolvers

    backends: dict[str, Callable[[], QPBackend]] = {
        "piqp_native": lambda: NativePiqp(),
        "piqp_native_tight": lambda: NativePiqp(REFERENCE_OPTIONS),
        "daqp_native": lambda: NativeDaqp(),
    }
    for name in sorted(qpsolvers.available_solvers):
        backends[f"qpsolvers_{name}"] = functools.partial(Qpsolvers, name)
    return backends


def solvers(recorded: list[Recorded], stride: int) -> tuple[Figures, dict[str, Any]]:
    """Every backend on the engine's QP groups (every ``stride``-th), replayed in order with the same owners.

    Time per QP: a backend's total ``solve_group`` time over its QPs (and the median over groups of a
    group's time over its size). Reference: native PIQP with tight tolerances, then polished on its active
    set (:func:`polish`); deviations (per QP, the largest ``|x - x_ref|``) are taken over the QPs whose
    polish was accepted. PIQP at its default duality-gap tolerance was off by up to ~1e-3 (daqp's x had a
    lower objective, feasible to 1e-13), hence the polish.
    """
    tight = replay(recorded, lambda rec: NativePiqp(REFERENCE_OPTIONS), every=stride, keep=True)
    reference: dict[tuple[int, int], list[FloatArray | None]] = {}
    for (b, k), x in tight.x.items():
        op = recorded[b].ops[k]
        assert not isinstance(op, int)
        reference[b, k] = polish_group(op[0], x, tight.solved[b, k])
    rows: dict[str, dict[str, float]] = {}
    base_us = math.nan
    for name, new in solver_backends().items():

        def make(rec: Recorded, new: Callable[[], QPBackend] = new) -> QPBackend:
            return new()

        with warnings.catch_warnings():  # qpsolvers warns on sparse conversions and failed solves
            warnings.simplefilter("ignore")
            warm = replay(recorded, make, every=stride, limit=50)  # warm-up
            warm_us = sum(warm.seconds.values()) / max(warm.qps, 1) * 1e6
            if name == "piqp_native":
                base_us = warm_us
            # a backend 5x slower than the default path on the warm-up runs on every 4th group only
            every = stride * (SLOW_STRIDE if warm_us > 5.0 * base_us else 1)
            got = replay(recorded, make, every=every, keep=True)
        deviation, missed, compared = 0.0, 0, 0
        per_qp: list[float] = []
        for key, x in got.x.items():
            ref, ok_tight = reference[key], tight.solved[key]
            size = len(ref)
            per_qp.append(got.seconds[key] / size)
            for j in range(size):
                if ok_tight[j] and not got.solved[key][j]:
                    missed += 1
                if ref[j] is not None and got.solved[key][j]:
                    deviation = max(deviation, float(np.max(np.abs(x[j] - ref[j]))))
                    compared += 1
        rows[name] = {
            "us_per_qp": sum(got.seconds.values()) / got.qps * 1e6,
            "median_us_per_qp": statistics.median(per_qp) * 1e6,
            "max_deviation": deviation,
            "missed": float(missed),
            "qps": float(got.qps),
            "compared": float(compared),
            "every": float(every),
        }
    base = rows["piqp_native"]["us_per_qp"]
    n_groups = sum(len(r.groups) for r in recorded)
    n_ref = sum(x is not None for ref in reference.values() for x in ref)
    n_tight = int(sum(int(np.sum(s)) for s in tight.solved.values()))
    print(
        f"solvers: the engine's QP groups, every {stride}th of {n_groups} ({tight.qps} QPs), replayed in order; "
        f"{n_tight} solved by native PIQP at tight tolerances (eps {REFERENCE_OPTIONS['eps_abs']:g}, duality gap "
        f"{REFERENCE_OPTIONS['eps_duality_gap_rel']:g}), {n_ref} of them polished to the exact optimum (the reference)"
    )
    print(
        f"  {'backend':<20} {'us/QP':>8} {'median':>8} {'x native':>9} {'max |x - ref|':>14} {'missed':>7} "
        f"{'QPs':>7}  accurate+fast"
    )
    fig: Figures = {
        "solver_qps": float(tight.qps),
        "solver_groups": float(len(tight.x)),
        "solver_reference_qps": float(n_ref),
        "solver_tight_solved_qps": float(n_tight),
    }
    for name, row in rows.items():
        ratio = row["us_per_qp"] / base
        accurate = row["max_deviation"] < ACCURATE and row["missed"] == 0
        row["accurate"] = float(accurate)
        row["fast"] = float(ratio <= 1.0)
        mark = "*" if accurate and ratio <= 1.0 else ""
        print(
            f"  {name:<20} {row['us_per_qp']:>8.1f} {row['median_us_per_qp']:>8.1f} {ratio:>9.2f} "
            f"{row['max_deviation']:>14.2e} {int(row['missed']):>7} {int(row['qps']):>7}  {mark}"
        )
        row["ratio_to_piqp_native"] = ratio
        for what in ("us_per_qp", "median_us_per_qp", "ratio_to_piqp_native", "max_deviation", "missed", "qps"):
            fig[f"solver_{name}_{what}"] = row[what]
        fig[f"solver_{name}_accurate"] = row["accurate"]
    print(
        f"  * accurate (deviation < {ACCURATE:g}, nothing missed) and no slower than piqp_native; backends over 5x"
        f" piqp_native on the first 50 QPs ran every {SLOW_STRIDE}th of those groups"
    )
    return fig, rows


NEAR_ROLES = ("FHDV1", "PHDV1")


@dataclass
class NearCast:
    """One call of :meth:`ChdvMpc.cast` for a near CHDV, as the engine made it (problems copied)."""

    batch: int  # the engine batch (its own mpc and backend)
    mpc: ChdvMpc
    problems: Problems
    rows: IntArray
    level: int
    profiles: tuple[CooperationProfile, ...]
    scenario: Scenario  # the batch's first scenario (its timing, weights and controller are the batch's)

    @property
    def qps(self) -> int:
        return len(self.rows)


def _copy_problems(pb: Problems) -> Problems:
    def cp(a: Any) -> Any:
        return None if a is None else np.array(a, copy=True)

    return Problems(
        pb.role,
        pb.side,
        cp(pb.runs),
        cp(pb.profile),
        cp(pb.x0),
        {k: cp(v) for k, v in pb.bounds.items()},
        cp(pb.x_track),
        cp(pb.v_track),
        cp(pb.u_prev),
        cp(pb.q_u),
        cp(pb.h),
    )


def collect_near_problems(cases: list[Scenario]) -> list[NearCast]:
    """Every near-CHDV cast the closed loop makes, in order (:class:`NearCast`).

    The runs are batched as the engine batches them (:func:`engine_batches`), with their scenarios' own
    solver; ``ChdvMpc.cast`` is wrapped for the duration, so the problems are exactly those the engine
    solved (every level of the relaxation ladder it tried, feasibility checks and fallbacks included).
    """
    from unittest import mock

    seen: list[NearCast] = []
    real = ChdvMpc.cast
    current: list[tuple[int, Scenario]] = []

    def cast(
        self: ChdvMpc, pb: Problems, rows: IntArray, level: int, profiles: Sequence[CooperationProfile]
    ) -> list[tuple[IntArray, QPGroup]]:
        if pb.role in NEAR_ROLES:
            b, sc = current[-1]
            seen.append(NearCast(b, self, _copy_problems(pb), np.array(rows, copy=True), level, tuple(profiles), sc))
        return real(self, pb, rows, level, profiles)

    with mock.patch.object(ChdvMpc, "cast", cast):
        for b, chunk in enumerate(engine_batches(cases)):
            current.append((b, chunk[0]))
            run_batch(chunk, events=False)
    return seen


def cvxpy_speedup(size: Size) -> tuple[Figures, dict[str, Any]]:
    """The near-CHDV QP in cvxpy with Parameters (``benchmarks/cvxpy_near.py``) against cavlc's path.

    Same sequence of closed-loop near-CHDV problems for both (``bilane`` and fig7 samples, collected by
    :func:`collect_near_problems`; every k-th cast, about ``size.cvxpy_keep`` QPs). cavlc's path per
    cast: ``ChdvMpc.cast`` + ``solve_group`` on native PIQP, the groups as the engine made them (a
    backend per engine batch, the owners the engine's); ``cvxpy_cavlc_one_qp_us``: the same QPs one at a
    time (a cast of one row, a group of one). cvxpy's step, per QP: set the parameters from one row of the
    problems (:class:`NearRow`) + ``problem.solve()``, each problem built once per structure; its first
    solve (the compile) is excluded: one untimed pass over the whole sequence first, for every path.
    cvxpy is timed with PIQP (the same solver: sparse backend, as cvxpy calls it by default, and dense,
    as cavlc does) and with cvxpy's own default choice; ``cvxpy_speedup`` is the fastest of these per QP
    over cavlc's engine path per QP (``cvxpy_speedup_one_qp``: over one QP at a time). Two timed passes of
    each, alternated, the faster kept; every time per QP is a pass's total over its QPs.

    Agreement: at default settings, the largest ``|x_cvxpy - x_cavlc|``; at tight PIQP settings on both
    sides (the formulation check), the largest deviation of cvxpy's x from the exact optimum of cavlc's
    QP (the :func:`polish`-ed tight solution).
    """
    import cvxpy as cp

    near = _benchmark_module("cvxpy_near")
    plan = plan_sweep(quick_grid(load_scenario(SCENARIOS / "fig7_feasibility.yaml")))
    cases = [load_scenario(SCENARIOS / "bilane.yaml")]
    cases += [sample_scenario(plan, plan.spec(i)) for i in range(0, plan.n_samples, size.cvxpy_stride)]
    collected = collect_near_problems(cases)
    if not collected:
        raise RuntimeError("no near-CHDV problem went through ChdvMpc.cast: the engine casts its QPs another way")
    total = sum(c.qps for c in collected)
    items = collected[:: max(1, total // size.cvxpy_keep)]  # evenly spread over the sequence
    n_qps = sum(c.qps for c in items)
    views = [[near.NearRow.of(c.problems, int(r), c.profiles) for r in c.rows] for c in items]

    def models(options: dict[str, Any]) -> tuple[Callable[[Scenario], Any], dict[Any, Any]]:
        cache: dict[Any, Any] = {}

        def model_for(s: Scenario) -> Any:
            key = (s.timing, s.weights, s.controller.gap_slack_weight)
            if key not in cache:
                cache[key] = near.CvxpyNearMpc(s, **options)
            return cache[key]

        return model_for, cache

    def solutions(casts: list[tuple[IntArray, QPGroup]], sols: list[Any], n: int) -> list[FloatArray | None]:
        out: list[FloatArray | None] = [None] * n
        for (sel, _), sol in zip(casts, sols, strict=True):
            for j, pos in enumerate(sel.tolist()):
                out[pos] = sol.x[j].copy() if sol.solved[j] else None
        return out

    def cavlc_pass(natives: dict[int, NativePiqp]) -> tuple[float, list[FloatArray | None]]:
        """The engine's path: one cast per problem, its groups through solve_group."""
        seconds = 0.0
        xs: list[FloatArray | None] = []
        for c in items:
            native = natives.setdefault(c.batch, NativePiqp())
            t0 = time.perf_counter()
            casts = c.mpc.cast(c.problems, c.rows, c.level, c.profiles)
            sols = [solve_group(native, g) for _, g in casts]
            seconds += time.perf_counter() - t0
            xs.extend(solutions(casts, sols, c.qps))
        return seconds / n_qps, xs

    def cavlc_one_pass(natives: dict[int, NativePiqp]) -> tuple[float, list[FloatArray | None]]:
        """One QP at a time: a cast of one row, a group of one."""
        seconds = 0.0
        xs: list[FloatArray | None] = []
        for c in items:
            native = natives.setdefault(c.batch, NativePiqp())
            for r in range(c.qps):
                t0 = time.perf_counter()
                casts = c.mpc.cast(c.problems, c.rows[r : r + 1], c.level, c.profiles)
                sols = [solve_group(native, g) for _, g in casts]
                seconds += time.perf_counter() - t0
                xs.extend(solutions(casts, sols, 1))
        return seconds / n_qps, xs

    def cvxpy_pass(model_for: Callable[[Scenario], Any]) -> tuple[float, list[FloatArray | None]]:
        seconds = 0.0
        xs: list[FloatArray | None] = []
        for c, rows in zip(items, views, strict=True):
            model = model_for(c.scenario)
            for row in rows:
                t0 = time.perf_counter()
                x = model.solve(row, c.level)
                seconds += time.perf_counter() - t0
                xs.append(x)
        return seconds / n_qps, xs

    variants: dict[str, dict[str, Any]] = {
        "cvxpy_piqp": {"solver": cp.PIQP},
        "cvxpy_piqp_dense": {"solver": cp.PIQP, "backend": "dense"},
        "cvxpy_default": {},
    }
    engine_natives: dict[int, NativePiqp] = {}
    one_natives: dict[int, NativePiqp] = {}
    _, cavlc_x = cavlc_pass(engine_natives)  # warm-up: structures cached, solvers set up
    cavlc_one_pass(one_natives)
    runs: dict[str, list[float]] = {"cavlc": [], "cavlc_one_qp": []}
    results: dict[str, list[FloatArray | None]] = {"cavlc": cavlc_x}
    compile_s: dict[str, float] = {}
    structures = 0
    chosen: dict[str, str] = {}
    makers = {name: models(opts) for name, opts in variants.items()}
    for name, (model_for, cache) in makers.items():
        _, results[name] = cvxpy_pass(model_for)  # first pass: compiles each structure (not timed)
        compile_s[name] = sum(m.compile_s for m in cache.values())
        structures = max(structures, sum(m.n_structures for m in cache.values()))
        chosen[name] = ",".join(sorted({m.last_solver for m in cache.values() if m.last_solver}))
        runs[name] = []
    for _ in range(2):  # alternated: a burst of load elsewhere hits every path alike
        runs["cavlc"].append(cavlc_pass(engine_natives)[0] * 1e6)
        runs["cavlc_one_qp"].append(cavlc_one_pass(one_natives)[0] * 1e6)
        for name, (model_for, _) in makers.items():
            runs[name].append(cvxpy_pass(model_for)[0] * 1e6)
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
    tight_natives: dict[int, NativePiqp] = {}
    exact: list[FloatArray | None] = []
    tight_x: list[FloatArray | None] = []
    for c in items:
        native = tight_natives.setdefault(c.batch, NativePiqp(REFERENCE_OPTIONS))
        casts = c.mpc.cast(c.problems, c.rows, c.level, c.profiles)
        sols = [solve_group(native, g) for _, g in casts]
        here_exact: list[FloatArray | None] = [None] * c.qps
        for (sel, g), sol in zip(casts, sols, strict=True):
            for j, x in zip(sel.tolist(), polish_group(g, sol.x, sol.solved), strict=True):
                here_exact[j] = x
        exact.extend(here_exact)
        tight_x.extend(solutions(casts, sols, c.qps))
    tight_for, _ = models({"solver": cp.PIQP, **REFERENCE_OPTIONS})
    _, tight_cvxpy = cvxpy_pass(tight_for)
    tight_dev, _, _ = deviation(exact, tight_cvxpy)
    native_tight_dev, _, _ = deviation(exact, tight_x)  # cavlc's own precision at the same settings, for scale
    n_exact = sum(x is not None for x in exact)

    fig: Figures = {
        "cvxpy_qps": float(n_qps),
        "cvxpy_casts": float(len(items)),
        "cvxpy_structures": float(structures),
        "cvxpy_cavlc_us_per_qp": us["cavlc"],
        "cvxpy_cavlc_one_qp_us": us["cavlc_one_qp"],
    }
    print(
        f"cvxpy: {n_qps} closed-loop near-CHDV QPs in {len(items)} casts ({len(cases)} runs, {structures} "
        f"structures); time per QP (a pass's total over its QPs), best of 2 alternated passes after an untimed "
        f"(compiling) pass"
    )
    print(f"  cavlc (cast + solve_group, the engine's groups)   {us['cavlc']:8.1f} us")
    print(f"  cavlc one QP at a time (a group of one)           {us['cavlc_one_qp']:8.1f} us")
    fastest = min(variants, key=lambda k: us[k])
    for name in variants:
        dev, only_cavlc, only_cvxpy = deviation(results["cavlc"], results[name])
        ratio = us[name] / us["cavlc"]
        fig[f"{name}_us_per_qp"] = us[name]
        fig[f"{name}_ratio_to_cavlc"] = ratio
        fig[f"{name}_compile_s"] = compile_s[name]
        fig[f"{name}_max_deviation_default"] = dev
        fig[f"{name}_solved_only_by_cavlc"] = float(only_cavlc)
        fig[f"{name}_solved_only_by_cvxpy"] = float(only_cvxpy)
        print(
            f"  {name:<48} {us[name]:8.1f} us ({ratio:5.1f}x cavlc; solver {chosen[name]}; first solves "
            f"{compile_s[name]:.2f} s); max |x - x_cavlc| {dev:.1e} at default settings; solved only by cavlc "
            f"{only_cavlc}, only by cvxpy {only_cvxpy}"
        )
    fig["cvxpy_speedup"] = us[fastest] / us["cavlc"]
    fig["cvxpy_speedup_one_qp"] = us[fastest] / us["cavlc_one_qp"]
    fig["cvxpy_max_deviation_tight"] = tight_dev
    fig["cvxpy_cavlc_max_deviation_tight"] = native_tight_dev
    fig["cvxpy_tight_reference_qps"] = float(n_exact)
    print(
        f"  cvxpy_speedup {fig['cvxpy_speedup']:.1f}x (the fastest, {fastest}, against the engine's path; target "
        f">= 20x), one QP at a time {fig['cvxpy_speedup_one_qp']:.1f}x; formulation check at tight PIQP settings, "
        f"over the {n_exact} QPs with an exact optimum: max |x_cvxpy - x_exact| {tight_dev:.1e} (tolerance "
        f"{CVXPY_AGREEMENT:g}; cavlc's own at those settings {native_tight_dev:.1e})"
    )
    if tight_dev > CVXPY_AGREEMENT:
        print(f"  WARNING: cvxpy's solution differs from cavlc's by more than {CVXPY_AGREEMENT:g}")
    return fig, {"us_per_qp": us, "passes_us": runs, "solver": chosen}


def _median_runs(commands: dict[str, list[str]], repeats: int) -> dict[str, list[float]]:
    """Wall times of each command in a fresh process, ``repeats`` rounds after a warm-up round (not kept:
    the first start after a build reads the files from disk), the commands alternated in every round so
    that a change of the machine's load falls on all of them alike."""
    times: dict[str, list[float]] = {name: [] for name in commands}
    for round_ in range(repeats + 1):
        for name, cmd in commands.items():
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
            if round_:
                times[name].append(time.perf_counter() - t0)
    return times


def import_time_by_package(cmd: list[str], top: int = 8) -> dict[str, float]:
    """Where a command's imports go: ``python -X importtime``'s cumulative times [ms] of the imports made at
    the top (not inside another import), summed by the package they start with (an import a package makes
    when it runs, pydantic's under a typer call, counts for that package). The ``top`` largest, then the rest
    and the total."""
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", *cmd], check=True, capture_output=True, text=True, cwd=ROOT
    )
    by_package: dict[str, float] = {}
    for line in proc.stderr.splitlines():
        fields = line.removeprefix("import time:").split("|")
        if not line.startswith("import time:") or len(fields) != 3 or not fields[1].strip().isdigit():
            continue  # the header line, or not importtime's
        name = fields[2].rstrip()
        if name.startswith("  "):  # imported by another import: in that one's cumulative time
            continue
        package = name.strip().split(".")[0]
        by_package[package] = by_package.get(package, 0.0) + int(fields[1]) / 1e3
    ranked = sorted(by_package.items(), key=lambda kv: -kv[1])
    out = dict(ranked[:top])
    out["(other)"] = sum(v for _, v in ranked[top:])
    out["(total)"] = sum(by_package.values())
    return out


def startup(repeats: int) -> tuple[Figures, dict[str, Any]]:
    """The command line's start-up against a bare interpreter, measured in the same rounds (subprocess
    medians of ``repeats``): ``cavlc --help``, ``cavlc validate`` (the console script and ``python -m
    cavlc``) and the CLI module's import alone."""
    script = Path(sys.executable).parent / "cavlc"
    module = [sys.executable, "-m", "cavlc"]
    cavlc = [str(script)] if script.exists() else module
    single = str(SCENARIOS / "single.yaml")
    commands = {
        "python": [sys.executable, "-c", "pass"],
        "import_cli": [sys.executable, "-c", "import cavlc.cli"],
        "help": [*cavlc, "--help"],
        "validate": [*cavlc, "validate", single],
        "module_validate": [*module, "validate", single],
    }
    times = _median_runs(commands, repeats)
    median = {name: statistics.median(t) for name, t in times.items()}
    bare = median["python"]
    fig: Figures = {f"startup_{name}_ms": t * 1e3 for name, t in median.items()}
    fig.update({f"startup_{name}_ratio": median[name] / bare for name in commands if name != "python"})
    fig["startup_repeats"] = float(repeats)
    imports = import_time_by_package(["-m", "cavlc", "validate", single])
    try:
        typer_version = importlib.metadata.version("typer")
    except importlib.metadata.PackageNotFoundError:
        typer_version = "not installed"
    print(
        f"startup (medians of {repeats}, alternated): python -c pass {bare * 1e3:.0f} ms; "
        + "; ".join(
            f"{label} {median[name] * 1e3:.0f} ms ({fig[f'startup_{name}_ratio']:.1f}x)"
            for name, label in (
                ("import_cli", "import cavlc.cli"),
                ("help", "cavlc --help"),
                ("validate", "cavlc validate single.yaml"),
                ("module_validate", "python -m cavlc validate"),
            )
        )
        + f"; typer {typer_version}"
    )
    print(
        "  python -m cavlc validate, imports by package [ms]: " + ", ".join(f"{k} {v:.0f}" for k, v in imports.items())
    )
    return fig, {
        "times_s": times,
        "typer": typer_version,
        "validate_import_ms_by_package": imports,
    }


def _lane_changes(run: Any) -> int:
    return int(sum(v or 0 for v in run.results.column("lane_changes").to_pylist()))


def _run_feasible_share(run: Any) -> float:
    return float(np.mean(run.results.column("feasible_within_wait").to_numpy(zero_copy_only=False)))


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


def _throughput_scenario(size: Size, backend: str | None = None) -> Scenario:
    """The sweep of :func:`throughput`: the quick fig7 grid, ``size.throughput_samples`` samples per cell
    (full 10, as the quick grid has them; ``--quick`` 5; ``--smoke`` 1, and only its first 2 speed means),
    with ``backend`` if given (default options)."""
    grid = quick_grid(load_scenario(SCENARIOS / "fig7_feasibility.yaml"))
    assert grid.sweep is not None
    means = next(a.values for a in grid.sweep.axes if a.field == "traffic.speed_mean")
    base = with_reduced_grid(
        grid, values={"traffic.speed_mean": means[: size.throughput_means]}, samples=size.throughput_samples
    )
    if backend is not None:
        base = dataclasses.replace(base, solver=dataclasses.replace(base.solver, backend=backend, options=()))
    return base


def _throughput_plan(size: Size, backend: str | None = None) -> SweepPlan:
    return plan_sweep(_throughput_scenario(size, backend))


def throughput(size: Size, baseline: Path | None) -> tuple[Figures, dict[str, Any]]:
    """Lane changes per second per core on the quick fig7 sweep, 1 worker vs 2 workers, piqp vs daqp.

    Per round: 1 worker, 2 workers, and 1 worker with ``solver.backend: daqp`` (rounds alternated, the
    fastest of each kept), so that a burst of load from elsewhere (the machine may be shared) does not
    decide a ratio. Each 2-worker sweep starts its worker processes from scratch, as a ``cavlc sweep``
    would (:func:`stop_fork_server`); a last sweep, on 2 workers forked from the server the previous one
    left running (what a process's later sweeps get, e.g. in ``cavlc calibrate``), is reported apart.
    ``throughput_daqp_over_piqp`` = time(piqp) / time(daqp) on 1 worker (>= 1: the daqp sweep is no
    slower). With ``baseline``: :func:`throughput_baseline` too.
    """
    plan, daqp_plan = _throughput_plan(size), _throughput_plan(size, "daqp")
    times: dict[str, list[float]] = {"1": [], "2": [], "daqp": []}
    shares: dict[str, float] = {}
    n = n_daqp = 0
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(size.throughput_rounds):
            for what in ("1", "2", "daqp"):
                if what == "2":
                    stop_fork_server()
                run = run_sweep(
                    daqp_plan if what == "daqp" else plan, Path(tmp) / f"w{what}.{k}", workers=2 if what == "2" else 1
                )
                times[what].append(run.wall_time_s)
                if what == "daqp":
                    n_daqp, shares["daqp"] = _lane_changes(run), _run_feasible_share(run)
                else:
                    n, shares["piqp"] = _lane_changes(run), _run_feasible_share(run)
        warm = run_sweep(plan, Path(tmp) / "w2.warm", workers=2).wall_time_s
    one, two, daqp = min(times["1"]), min(times["2"]), min(times["daqp"])
    fig = {
        "throughput_samples": float(plan.n_samples),
        "throughput_lane_changes": float(n),
        "throughput_1_worker_s": one,
        "throughput_2_workers_s": two,
        "throughput_2_workers_warm_server_s": warm,
        "throughput_daqp_1_worker_s": daqp,
        "lane_changes_per_s_per_core": n / one,
        "lane_changes_per_s_per_core_2_workers": n / two / 2,
        "lane_changes_per_s_per_core_daqp": n_daqp / daqp,
        "worker_scaling_2": one / two,
        "worker_scaling_2_warm_server": one / warm,
        "throughput_daqp_over_piqp": one / daqp,
        "throughput_feasible_share_piqp": shares["piqp"],
        "throughput_feasible_share_daqp": shares["daqp"],
    }
    print(
        f"throughput: quick fig7 sweep, {plan.n_samples} samples, {n} lane changes (best of "
        f"{size.throughput_rounds}, alternated): 1 worker {one:.1f} s ({fig['lane_changes_per_s_per_core']:.0f} lane "
        f"changes/s/core), 2 workers {two:.1f} s ({fig['lane_changes_per_s_per_core_2_workers']:.0f}/s/core); "
        f"worker_scaling_2 {fig['worker_scaling_2']:.2f}x (ideal 2, {os.cpu_count()} CPUs); a later sweep in the "
        f"same process (fork server up) {warm:.1f} s, {fig['worker_scaling_2_warm_server']:.2f}x; daqp on 1 worker "
        f"{daqp:.1f} s: throughput_daqp_over_piqp {fig['throughput_daqp_over_piqp']:.2f}x (feasible shares piqp "
        f"{shares['piqp']:.3f}, daqp {shares['daqp']:.3f})"
    )
    details: dict[str, Any] = {"sweep_s": times, "warm_server_s": warm}
    if baseline is not None:
        base_fig, details["baseline"] = throughput_baseline(size, baseline)
        fig.update(base_fig)
    return fig, details


#: What ``cavlc sweep`` prints when done (this checkout's and older ones'): its own wall time of the sweep.
_RAN = re.compile(r"ran (\d+) sample\(s\) in ([0-9.]+) s")


def throughput_baseline(size: Size, checkout: Path) -> tuple[Figures, dict[str, Any]]:
    """:func:`throughput`'s sweep through ``python -m cavlc sweep SWEEP.yaml --out OUT -j N`` in a new process,
    this checkout against ``checkout`` (another commit of cavlc), each with ``PYTHONPATH`` set to its
    checkout (same interpreter, a neutral working directory), alternated A B A B per worker count; wall times
    from outside the process. ``throughput_baseline_ratio_1_worker`` (``_2_workers``) = time(baseline) /
    time(this) (>= 1: this checkout is no slower). SWEEP.yaml is the sweep's scenario as YAML
    (:func:`cavlc.scenario.to_document`); both checkouts must accept it (``cavlc validate`` first), and each
    must import its own cavlc (checked). The baseline's modules are compiled to bytecode first, as this
    checkout's are (:func:`compile_bytecode`). Also ``cavlc sweep``'s own report of its time (``ran N
    sample(s) in X s``: the sweep without the interpreter's start and the report), and both checkouts'
    feasible shares (the same sweep, so the same up to model changes between the commits).
    """
    import compileall

    import pyarrow.parquet as pq

    from cavlc.scenario import to_document
    from cavlc.scenario.yamlsource import dump_yaml

    checkout = checkout.resolve()
    if not (checkout / "cavlc" / "__init__.py").is_file():
        raise RuntimeError(f"--baseline {checkout}: not a checkout of cavlc (no cavlc/__init__.py)")
    compileall.compile_dir(str(checkout / "cavlc"), quiet=1)
    scenario = _throughput_scenario(size)
    sides = {"this": ROOT, "baseline": checkout}
    envs = {side: {**os.environ, "PYTHONPATH": str(path)} for side, path in sides.items()}
    walls: dict[tuple[str, int], list[float]] = {}
    ran: dict[tuple[str, int], list[float]] = {}
    shares: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        sweep = tmp / "sweep.yaml"
        sweep.write_text(dump_yaml(to_document(scenario)))
        if load_scenario(sweep) != scenario:
            raise RuntimeError("the throughput sweep does not survive its YAML")
        for side, path in sides.items():
            found = subprocess.run(
                [sys.executable, "-c", "import cavlc; print(cavlc.__file__)"],
                env=envs[side],
                cwd=tmp,
                capture_output=True,
                text=True,
                check=True,
            ).stdout.strip()
            if not Path(found).resolve().is_relative_to(path):
                raise RuntimeError(f"{side}: PYTHONPATH={path} imports cavlc from {found}")
            check = subprocess.run(
                [sys.executable, "-m", "cavlc", "validate", str(sweep)],
                env=envs[side],
                cwd=tmp,
                capture_output=True,
                text=True,
            )
            if check.returncode != 0:
                raise RuntimeError(f"{side} ({path}) does not accept the sweep's YAML:\n{check.stdout}{check.stderr}")
        for workers in (1, 2):
            for k in range(size.baseline_rounds):
                for side in sides:  # A B A B
                    out = tmp / f"{side}.j{workers}.{k}"
                    cmd = [sys.executable, "-m", "cavlc", "sweep", str(sweep), "--out", str(out), "-j", str(workers)]
                    t0 = time.perf_counter()
                    proc = subprocess.run(cmd, env=envs[side], cwd=tmp, capture_output=True, text=True)
                    wall = time.perf_counter() - t0
                    if proc.returncode != 0:
                        raise RuntimeError(
                            f"{side}: {' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}"
                        )
                    walls.setdefault((side, workers), []).append(wall)
                    said = _RAN.search(proc.stdout + proc.stderr)
                    if said is not None:
                        ran.setdefault((side, workers), []).append(float(said.group(2)))
                    table = pq.read_table(out / "results.parquet", columns=["feasible_within_wait"])
                    shares[side] = float(np.mean(table.column(0).to_numpy(zero_copy_only=False)))
    best = {key: min(v) for key, v in walls.items()}
    fig: Figures = {
        "throughput_baseline_feasible_share": shares["baseline"],
        "throughput_this_feasible_share": shares["this"],
    }
    texts = []
    for workers, label in ((1, "1_worker"), (2, "2_workers")):
        a, b = best["this", workers], best["baseline", workers]
        fig[f"throughput_this_cli_{label}_s"] = a
        fig[f"throughput_baseline_cli_{label}_s"] = b
        fig[f"throughput_baseline_ratio_{label}"] = b / a
        text = f"{workers} worker(s): this {a:.2f} s, baseline {b:.2f} s, ratio {b / a:.2f}x"
        if ran.get(("this", workers)) and ran.get(("baseline", workers)):
            ra, rb = min(ran["this", workers]), min(ran["baseline", workers])
            fig[f"throughput_baseline_sweep_ratio_{label}"] = rb / ra
            text += f" (the sweep alone, as cavlc sweep reports it: {ra:.2f} s vs {rb:.2f} s, {rb / ra:.2f}x)"
        texts.append(text)
    print(
        f"throughput against the baseline {checkout} (python -m cavlc sweep, {size.throughput_samples} samples a "
        f"cell, best of {size.baseline_rounds} alternated, wall from outside): "
        + "; ".join(texts)
        + f"; feasible shares this {shares['this']:.3f}, baseline {shares['baseline']:.3f}"
    )
    details = {
        "checkout": str(checkout),
        "wall_s": {f"{side}_j{w}": v for (side, w), v in walls.items()},
        "sweep_s": {f"{side}_j{w}": v for (side, w), v in ran.items()},
    }
    return fig, details


def dask_scaling(size: Size, one_worker_s: float) -> Figures:
    """:func:`throughput`'s sweep through a Dask ``LocalCluster`` (2 worker processes, 1 thread each).

    ``run_sweep(..., scheduler=address)``, the project's Dask executor, best of
    ``size.dask_runs`` runs; ``dask_scaling_2`` = :func:`throughput`'s in-process time (same
    run, same sweep) over the Dask time. The cluster's start-up (scheduler,
    nannies, workers, and each worker importing cavlc's worker module) is
    timed apart and not counted.
    """
    from distributed import Client, LocalCluster

    plan = _throughput_plan(size)
    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None)
    try:
        with Client(cluster) as client:
            client.run(importlib.import_module, "cavlc.experiments.worker")  # what the first task would import
        startup_s = time.perf_counter() - t0
        times = []
        with tempfile.TemporaryDirectory() as tmp:
            for k in range(size.dask_runs):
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
        f"{plan.n_samples} samples in {best:.1f} s (best of {len(times)}; first {times[0]:.1f} s): dask_scaling_2 "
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
    # no wait either: a run cut before its wait ends is one the loader refuses (max_time > max_wait)
    timing = dataclasses.replace(base.timing, max_time_s=args["max_time_s"], max_wait_s=0.0)
    base = dataclasses.replace(base, timing=timing)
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


def memory(size: Size) -> Figures:
    """Peak RSS of a sweep of N samples against one of N/10 (each in a fresh interpreter, 2 worker processes;
    ``--smoke``: 1, in process).

    The driver's peak (``VmHWM`` of the process that runs ``run_sweep``:
    where results would pile up if they did not stream to disk) gives
    ``memory_ratio_10k_over_1k``; the whole process tree's (driver, fork
    server, workers), sampled every 0.1 s from /proc, is reported beside it.
    Full: the fig7 scenario on 5 x 5 cells, 4 patterns, 10 and 100 samples a
    cell (1,000 and 10,000). ``--quick``: 200 and 2,000 samples of the same
    sweep cut to one simulated step (``timing.max_time`` 0.2 s), so that a
    sample costs little; the rows (what could pile up) have the same columns.
    ``--smoke``: 36 and 360 one-step samples (3 x 3 cells), in process.
    """
    small, large = size.memory_samples
    one_step = size.memory_max_time_s is not None
    runs: dict[int, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for samples in (small, large):
            args = {
                "scenario": str(SCENARIOS / "fig7_feasibility.yaml"),
                "max_time_s": size.memory_max_time_s,
                "values_per_axis": size.memory_values,
                "samples": samples,
                "workers": size.memory_workers,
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
    what = "one-step samples" if one_step else "fig7 samples"
    print(
        f"memory: {na} vs {nb} {what} ({f'{size.name}: stands for 1k vs 10k' if one_step else 'full'}), "
        f"{size.memory_workers} worker(s), "
        f"fresh interpreters: driver peak {fig['memory_driver_peak_mb_small']:.0f} -> "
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


def scaling(size: Size) -> tuple[Figures, dict[str, Any]]:
    """Time per closed-loop step against ``Np``, and time per lane change against the sequence's length.

    Horizon: ``bilane`` (smoke: ``single``) and fig7 samples (smoke: none, quick: 3, full: 12) with ``Np`` = 5,
    10, 20, 40 and ``Nc = Np - 1``; per ``Np`` the wall time of every run over
    their steps, rounds alternated over ``Np`` (smoke and quick 1 round, full 3) and the
    best kept. Sequences: ``bilane`` stretched to 1, 2, 4, 6 lane changes
    (seeds: smoke 1, quick 2, full 6), time over the lane changes attempted (a failed
    lane change ends its sequence). Ratios to ``Np = 10`` and to 1 lane change.
    """
    plan = plan_sweep(quick_grid(load_scenario(SCENARIOS / "fig7_feasibility.yaml")))
    n_samples, rounds, seeds = size.scaling_samples, size.scaling_rounds, size.scaling_seeds
    base = [load_scenario(SCENARIOS / f"{size.scaling_first}.yaml")]
    if n_samples:
        stride = plan.n_samples // n_samples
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
        f"scaling, horizon: {len(base)} runs ({size.scaling_first} + {len(base) - 1} fig7 samples), Nc = Np - 1, "
        f"best of {rounds}: "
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


def recording_ratio(repeats: int, n_runs: int = len(RECORDING_RUNS)) -> tuple[Figures, dict[str, Any]]:
    """``benchmarks/recording.py``'s runs (the first ``n_runs`` of ``RECORDING_RUNS``): the worst with/without
    ratio (``recording_ratio``, target <= 1.5), each run's (``recording_<name>_ratio``; the long run's,
    ``recording_six_ratio``, target <= 1.3), and the fixed cost of a recording [ms] (of the six lane
    changes' recording when it is run: its blueprint is the largest): ``recording_fixed_ms``, of it
    ``recording_blueprint_ms`` and ``recording_write_ms``."""
    rec = _recording_module()
    make = {
        "single": lambda: load_scenario(SCENARIOS / "single.yaml"),
        "bilane": lambda: load_scenario(SCENARIOS / "bilane.yaml"),
        "six": rec.six_lane_changes,
        "dense": rec.dense,
    }
    cases = [make[name]() for name in RECORDING_RUNS[:n_runs]]
    runs: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        rec.recorded(cases[0], Path(tmp) / "warmup.rrd")  # imports rerun
        for s in cases:
            runs[s.name] = rec.measure(s, Path(tmp), repeats)
    worst_name = max(runs, key=lambda k: runs[k]["ratio"])
    fig = {"recording_ratio": float(runs[worst_name]["ratio"]), "recording_repeats": float(repeats)}
    for name, m in runs.items():
        fig[f"recording_{name}_ratio"] = float(m["ratio"])
    cost = runs["six" if "six" in runs else worst_name]
    for k in ("fixed", "blueprint", "write"):
        fig[f"recording_{k}_ms"] = float(cost[f"{k}_ms"])
    six = f"; six lane changes {runs['six']['ratio']:.2f}x (target <= 1.3x)" if "six" in runs else ""
    print(
        f"recording (medians of {repeats}): "
        + ", ".join(f"{k} {m['ratio']:.2f}x" for k, m in runs.items())
        + f"; worst {fig['recording_ratio']:.2f}x ({worst_name}; target <= 1.5x){six}; fixed cost "
        + f"{fig['recording_fixed_ms']:.1f} ms (blueprint {fig['recording_blueprint_ms']:.1f} ms, "
        + f"file write {fig['recording_write_ms']:.1f} ms)"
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


def fig7_full_seconds(stride: int | None, scaling_2: float | None) -> Figures:
    """The full fig7 sweep with the default solver and with :data:`FASTEST_ACCURATE` (both batched, as
    every backend runs: ``fig7_full_seconds_daqp`` is how far the fastest accurate backend takes the full
    Figure 7 sweep).

    Full mode (``stride`` None): both measured with the default workers, and the default solver's
    sweep also on one worker (``worker_scaling_2_fig7_full``: the 2-worker
    scaling of a study-sized sweep, whose fixed costs are a small share). ``--quick`` (``--smoke``): every
    48th (240th) sample run in process with each backend, as one batch of a worker; the 1-core time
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
        if stride is not None:
            specs = [bplan.spec(i) for i in range(0, bplan.n_samples, stride)]
            t0 = time.perf_counter()
            rows = run_sample_batch(bplan, specs)  # batched, as a worker runs a batch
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
                shares[backend or "piqp"] = _run_feasible_share(run)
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
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="fewer runs and repeats; fig7 full extrapolated")
    mode.add_argument(
        "--smoke", action="store_true", help="every section on a tiny workload (the smoke test's; figures say little)"
    )
    parser.add_argument("--json", type=Path, default=None, metavar="PATH", help="write the figures as JSON")
    parser.add_argument(
        "--only",
        default=",".join(BENCHMARKS),
        metavar="NAMES",
        help="comma-separated subset of: " + ",".join(BENCHMARKS),
    )
    parser.add_argument(
        "--baseline",
        type=Path,
        default=None,
        metavar="DIR",
        help="a checkout of another commit of cavlc: throughput also runs its `cavlc sweep` against this one's",
    )
    args = parser.parse_args()
    only = [name.strip() for name in args.only.split(",") if name.strip()]
    unknown = sorted(set(only) - set(BENCHMARKS))
    if unknown:
        parser.error(f"--only: expected names among {', '.join(BENCHMARKS)}, found {', '.join(unknown)}")
    if args.baseline is not None and not args.baseline.is_dir():
        parser.error(f"--baseline: expected a directory, found {args.baseline}")
    size = SIZES["smoke" if args.smoke else "quick" if args.quick else "full"]
    t0 = time.perf_counter()
    load_before = os.getloadavg()[0]
    figures: Figures = {}
    details: dict[str, Any] = {}

    sections: dict[str, float] = {}
    cpu: dict[str, float] = {}
    details["section_wall_s"] = sections
    details["section_cpu_s"] = cpu  # this process's CPU time (its children's not included)
    details["bytecode"] = compile_bytecode()

    def section(name: str, t_start: float, cpu_start: float) -> None:
        sections[name] = time.perf_counter() - t_start
        cpu[name] = time.process_time() - cpu_start

    def timed(name: str, work: Callable[[], Figures | tuple[Figures, Any]]) -> None:
        """Run one benchmark: its figures, its details (if it returns some) and its wall time."""
        t, c = time.perf_counter(), time.process_time()
        out = work()
        fig, extra = out if isinstance(out, tuple) else (out, None)
        figures.update(fig)
        if extra is not None:
            details[name] = extra
        section(name, t, c)

    def dask_against_one_worker() -> Figures:
        one = figures.get("throughput_1_worker_s")
        if one is None:  # without throughput(): its in-process baseline, once
            with tempfile.TemporaryDirectory() as tmp:
                one = run_sweep(_throughput_plan(size), Path(tmp) / "w1", workers=1).wall_time_s
        return dask_scaling(size, one)

    if "overhead" in only or "solvers" in only:
        t, c = time.perf_counter(), time.process_time()
        cases = closed_loop_cases(size)
        fig, recorded, calls = overhead_ratio(cases)
        figures.update(fig)
        figures.update(overhead_engine_floor(calls))
        figures.update(overhead_boundary(recorded, fig["overhead_ratio"]))
        section("overhead", t, c)
        if "solvers" in only:
            timed("solvers", lambda: solvers(recorded, size.solver_stride))
    steps: dict[str, Callable[[], Figures | tuple[Figures, Any]]] = {
        "cvxpy": lambda: cvxpy_speedup(size),
        "startup": lambda: startup(size.startup_repeats),
        "throughput": lambda: throughput(size, args.baseline),
        "dask": dask_against_one_worker,
        "memory": lambda: memory(size),
        "scaling": lambda: scaling(size),
        "recording": lambda: recording_ratio(size.recording_repeats, size.recording_runs),
        "fig7": lambda: fig7_full_seconds(size.fig7_stride, figures.get("worker_scaling_2")),
    }
    for name, work in steps.items():  # in the order of BENCHMARKS
        if name in only:
            timed(name, work)

    figures["benchmark_wall_s"] = time.perf_counter() - t0
    print(
        f"benchmark wall time {figures['benchmark_wall_s']:.0f} s ({size.name}; "
        + ", ".join(f"{k} {v:.1f} s" for k, v in sections.items())
        + f"; load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after)"
    )
    bad = sorted(k for k, v in figures.items() if not math.isfinite(v))
    if bad:
        print(f"not finite: {bad}")
    if args.json is not None:
        doc = {
            "mode": size.name,
            "quick": args.quick,
            "smoke": args.smoke,
            "only": only,
            "baseline": None if args.baseline is None else str(args.baseline.resolve()),
            "cpus": os.cpu_count(),
            "load_average_1min": {"before": load_before, "after": os.getloadavg()[0]},
            "figures": figures,
            "details": details,
        }
        args.json.write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()
