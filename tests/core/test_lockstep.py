"""The lockstep engine: the same runs as the single-run loop, whatever the batch.

The two engines round differently (products written as ``einsum`` against
BLAS matrix-vector products), and PIQP turns a last-bit difference in its
data into one of its own precision (~1e-7 in an input), which the motion
carries on: traces agree to ``TRACE_ATOL`` (``jerk``, a difference of
inputs over the step, to ``2 TRACE_ATOL / tau``), outcomes and events exactly
(their numbers to ``REL``). Within the lockstep engine a run is the same bit
for bit whatever its batch.
"""

from __future__ import annotations

import math
import random
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from core_helpers import lane_change, scenario
from hypothesis import example, given, settings
from hypothesis import strategies as st
from test_loop import squeeze, tight_gap

from cavlc.core.config import ROLES, CavStart, Controller, Scenario, SolverConfig, Timing, Traffic
from cavlc.core.lockstep import SolveStats, run_lockstep
from cavlc.core.loop import RunResult, run_scenario
from cavlc.core.qp import QP, QPResult, QPSolver
from cavlc.experiments.plan import plan_sweep, sample_scenario
from cavlc.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
TRACE_ATOL = 1e-5  # [m, m/s, m/s^2, ...]
REL = 1e-6


class Counting:
    """The scenario's own solver, counting QPs."""

    def __init__(self, sc: Scenario) -> None:
        self.inner = QPSolver(sc.solver.backend, sc.solver.options_dict())
        self.n = 0

    def solve(self, qp: QP) -> QPResult:
        self.n += 1
        return self.inner.solve(qp)


def sweep_samples(name: str, every: int) -> list[Scenario]:
    plan = plan_sweep(load_scenario(SCENARIOS / name))
    return [sample_scenario(plan, plan.spec(i)) for i in range(0, plan.n_samples, every)]


def mixed() -> list[Scenario]:
    """Waiting and at once, single and sequences, every cooperation pattern, and one given up mid-manoeuvre."""
    return [
        tight_gap("active"),
        tight_gap("inactive"),
        load_scenario(SCENARIOS / "bilane.yaml"),
        squeeze(-9.0, 13.0),
        scenario(3, ["inactive", "active", "inactive", "active"], seed=4),
        *sweep_samples("fig7_feasibility.yaml", 97),
        *sweep_samples("fig9_bilane.yaml", 331),
    ]


def same_outcomes(a: RunResult, b: RunResult, rel: float) -> None:
    assert len(a.outcomes) == len(b.outcomes)
    for x, y in zip(a.outcomes, b.outcomes, strict=True):
        dx, dy = x.as_dict(), y.as_dict()
        for k, vx in dx.items():
            vy = dy[k]
            if isinstance(vx, float):
                assert (math.isnan(vx) and math.isnan(vy)) or vx == pytest.approx(vy, rel=rel, abs=rel), (k, vx, vy)
            elif isinstance(vx, dict):
                assert vx.keys() == vy.keys() and all(vx[r] == pytest.approx(vy[r], rel=rel) for r in vx), k
            else:
                assert vx == vy, (k, vx, vy)


def events(r: RunResult) -> list[tuple[Any, ...]]:
    return [(e.kind, e.step, e.t, e.level, e.message, e.lane_change, e.vehicle) for e in r.events]


def same_trace(a: RunResult, b: RunResult, atol: float) -> None:
    """Every column within ``atol``; ``jerk``, a difference of two inputs over the step, within 2 atol / tau."""
    ca, cb = a.trace_columns(), b.trace_columns()
    assert ca.keys() == cb.keys()
    steps = np.diff(np.unique(ca["t"]))
    tau = float(steps.min()) if steps.size else 1.0
    for c in ca:
        assert ca[c].dtype == cb[c].dtype and ca[c].shape == cb[c].shape, c
        if ca[c].dtype.kind == "f":
            tol = 2.0 * atol / tau if c == "jerk" else atol
            np.testing.assert_allclose(ca[c], cb[c], rtol=0.0, atol=tol, err_msg=c)
        else:
            assert list(ca[c]) == list(cb[c]), c


def identical(a: RunResult, b: RunResult) -> None:
    same_outcomes(a, b, 0.0)
    assert events(a) == events(b)
    same_trace(a, b, 0.0)
    assert (a.steps, a.end_t_s) == (b.steps, b.end_t_s)


def test_lockstep_gives_the_single_run_loops_results() -> None:
    runs = mixed()
    stats = SolveStats()
    got = run_lockstep(runs, stats=stats)
    qps = 0
    for sc, g in zip(runs, got, strict=True):
        counting = Counting(sc)
        ref = run_scenario(sc, solver=counting)
        qps += counting.n
        same_outcomes(ref, g, REL)
        assert events(ref) == events(g), sc.name
        same_trace(ref, g, TRACE_ATOL)
        assert (ref.steps, ref.end_t_s, ref.scenario_name) == (g.steps, g.end_t_s, g.scenario_name)
        assert len(g.trace) == len(ref.trace)
    assert stats.rerun == 1 and stats.lockstep_runs == len(runs) - 1  # the squeezed run was given up
    assert stats.qps > qps, "the given-up run's QPs in lockstep are spent too"
    kept = [sc for sc in runs if sc.name != "squeeze"]
    exact = SolveStats()
    run_lockstep(kept, stats=exact)
    squeezed = Counting(squeeze(-9.0, 13.0))
    run_scenario(squeeze(-9.0, 13.0), solver=squeezed)
    assert exact.qps == qps - squeezed.n, "the same QPs, no more, no fewer"
    assert any(o.status == "failed" for r in got for o in r.outcomes)
    assert any(o.waited_s > 0 for r in got for o in r.outcomes)


def test_a_run_does_not_depend_on_its_batch() -> None:
    runs = mixed()
    together = run_lockstep(runs)
    alone = [run_lockstep([sc])[0] for sc in runs]
    order = list(range(len(runs)))
    random.Random(1).shuffle(order)
    shuffled = run_lockstep([runs[i] for i in order], width=3)
    for i in range(len(runs)):
        identical(together[i], alone[i])
        identical(together[i], shuffled[order.index(i)])


def test_without_events_the_same_runs() -> None:
    """``events=False`` (sweeps): no events, the same outcomes and traces bit for bit (a given-up run too)."""
    runs = [*mixed()[:5], squeeze(-9.0, 13.0)]
    with_events = run_lockstep(runs)
    without = run_lockstep(runs, events=False)
    assert all(r.events for r in with_events) and not any(r.events for r in without)
    for a, b in zip(with_events, without, strict=True):
        assert [o.as_dict() for o in a.outcomes] == [o.as_dict() for o in b.outcomes]
        ca, cb = a.trace_columns(), b.trace_columns()
        assert ca.keys() == cb.keys() and all(np.array_equal(ca[k], cb[k]) for k in ca)


def test_a_given_up_run_is_the_single_run_loops_exactly() -> None:
    sc = squeeze(-9.0, 13.0)
    stats = SolveStats()
    got = run_lockstep([tight_gap("active"), sc], stats=stats)[1]
    identical(got, run_scenario(sc))
    assert stats.rerun == 1 and got.outcomes[0].status == "aborted"


def test_other_backends_go_to_the_single_run_loop() -> None:
    sc = replace(tight_gap("active"), solver=SolverConfig("daqp"))
    pytest.importorskip("daqp")
    stats = SolveStats()
    got = run_lockstep([sc, tight_gap("active")], stats=stats)
    identical(got[0], run_scenario(sc))
    assert stats.single == 1 and stats.lockstep_runs == 1


def test_width_must_be_positive() -> None:
    with pytest.raises(ValueError, match="width"):
        run_lockstep([tight_gap("active")], width=0)


@settings(max_examples=8, deadline=None)
@given(
    seeds=st.lists(st.integers(0, 10_000), min_size=2, max_size=4),
    coop=st.lists(st.sampled_from(["active", "inactive"]), min_size=4, max_size=4),
    std=st.floats(0.0, 4.0),
    n_lc=st.integers(1, 2),
)
# found by this test: a CHDV input 1e-6 apart between the engines (solver precision), so its jerk 1e-5 apart
@example(seeds=[0, 1003], coop=["inactive", "inactive", "inactive", "active"], std=0.9421380052669088, n_lc=2)
def test_lockstep_matches_the_single_run_loop_for_any_traffic(
    seeds: list[int], coop: list[str], std: float, n_lc: int
) -> None:
    base = Scenario(name="p", lane_changes=tuple(lane_change(i, i + 1, coop) for i in range(n_lc)))
    runs = [replace(base, traffic=Traffic(seed=s, speed_std_mps=std)) for s in seeds]
    for sc, got in zip(runs, run_lockstep(runs), strict=True):
        ref = run_scenario(sc)
        same_outcomes(ref, got, REL)
        assert events(ref) == events(got)
        same_trace(ref, got, TRACE_ATOL)
        assert set(got.trace_columns()["role"]) == {"TCAV", *ROLES}


def test_finished_runs_free_their_solvers() -> None:
    from cavlc.core.lockstep import _Lockstep

    batch = _Lockstep([tight_gap("active"), tight_gap("inactive"), squeeze(-9.0, 13.0)], None)
    results = batch.run()
    assert results[2] is None and all(r is not None for r in results[:2])  # the squeezed run was given up
    assert all(d is None for runs in batch.solvers for d in runs) and all(sids == [] for sids in batch.run_sids)
    assert len(batch.structure_ids) >= 4  # the near and far structures were set up


CONTROLLERS = {
    "fixed TCAV acceleration": Controller(tcav_accel_mps2=1.0),
    "paper's velocity rows": Controller(reachable_velocity_rows=False),
    "jerk as printed": Controller(jerk_from_applied_input=False),
    "later lanes at traffic speed": Controller(later_lane_speeds="traffic"),
    "no abort": Controller(abort_on_infeasible=False),
}


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_lockstep_follows_every_controller_setting(name: str) -> None:
    runs = [
        replace(scenario(2, coop, seed=s), controller=CONTROLLERS[name])
        for s, coop in ((1, "active"), (2, "inactive"), (3, ["active", "inactive", "inactive", "active"]))
    ]
    runs.append(replace(tight_gap("inactive"), controller=CONTROLLERS[name]))
    for sc, got in zip(runs, run_lockstep(runs), strict=True):
        ref = run_scenario(sc)
        same_outcomes(ref, got, REL)
        assert events(ref) == events(got), name
        same_trace(ref, got, TRACE_ATOL)


def test_lockstep_time_limit_and_a_standing_tcav() -> None:
    short = replace(tight_gap("inactive"), timing=Timing(max_time_s=1.0))  # stops while waiting
    mid = replace(scenario(2, "active", seed=5), timing=Timing(max_time_s=4.0))  # stops in the second lane change
    standing = replace(tight_gap("active"), cav=CavStart(speed_mps=0.0))
    runs = [short, mid, standing]
    got = run_lockstep(runs)
    for sc, g in zip(runs, got, strict=True):
        ref = run_scenario(sc)
        same_outcomes(ref, g, REL)
        assert events(ref) == events(g)
        same_trace(ref, g, TRACE_ATOL)
    reasons = [o.reason for r in got[:2] for o in r.outcomes]
    assert any("time limit" in why for why in reasons)
