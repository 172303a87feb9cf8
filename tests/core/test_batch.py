"""The one engine: runs stepped together in a batch, each the same as alone, whatever the batch.

A run's numbers must not depend on the other runs of its batch (products
per row, a solver per run), so a sweep's row is the run ``cavlc run`` gives.
The TCAV fallback and the abort run in the batch like everything else.
"""

from __future__ import annotations

import dataclasses
import random
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import qpsolvers
from core_helpers import lane_change, scenario
from hypothesis import given, settings
from hypothesis import strategies as st
from test_loop import squeeze, tight_gap

from cavlc.core import loop
from cavlc.core.config import ROLES, CavStart, Controller, Scenario, SolverConfig, Timing, Traffic
from cavlc.core.loop import PER_RUN_FIELDS, batch_key, run_batch, run_scenario
from cavlc.core.qp import NativePiqp, SolveStats
from cavlc.core.records import RunResult
from cavlc.experiments.plan import plan_sweep, sample_scenario
from cavlc.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def sweep_samples(name: str, every: int) -> list[Scenario]:
    plan = plan_sweep(load_scenario(SCENARIOS / name))
    return [sample_scenario(plan, plan.spec(i)) for i in range(0, plan.n_samples, every)]


def mixed() -> list[Scenario]:
    """Waiting and at once, single and sequences, every cooperation pattern, TCAV fallbacks and an abort."""
    return [
        tight_gap("active"),
        tight_gap("inactive"),
        load_scenario(SCENARIOS / "bilane.yaml"),
        squeeze(-14.0, 16.0),  # TCAV fallbacks, then it aborts back to its lane
        squeeze(-14.0, 16.0, abort=False),  # TCAV fallbacks, braking instead
        scenario(3, ["inactive", "active", "inactive", "active"], seed=4),
        *sweep_samples("fig7_feasibility.yaml", 197),
        *sweep_samples("fig9_bilane.yaml", 661),
        *sweep_samples("fig10_location.yaml", 499),
    ]


def events(r: RunResult) -> list[tuple[Any, ...]]:
    return [(e.kind, e.step, e.t, e.level, e.message, e.lane_change, e.vehicle) for e in r.events]


def identical(a: RunResult, b: RunResult, with_events: bool = True) -> None:
    """Outcomes, events, step counts and every trace column equal, bit for bit."""
    assert repr([o.as_dict() for o in a.outcomes]) == repr([o.as_dict() for o in b.outcomes])
    if with_events:
        assert events(a) == events(b)
    assert (a.steps, a.end_t_s, a.scenario_name) == (b.steps, b.end_t_s, b.scenario_name)
    ca, cb = a.trace_columns(), b.trace_columns()
    assert list(ca) == list(cb)
    for c in ca:
        assert ca[c].dtype == cb[c].dtype and np.array_equal(ca[c], cb[c], equal_nan=ca[c].dtype.kind == "f"), c


def tcav_fallbacks(r: RunResult) -> int:
    return sum(1 for e in r.events if e.kind == "fallback" and e.vehicle == "TCAV")


def test_a_run_does_not_depend_on_its_batch() -> None:
    runs = mixed()
    together = run_batch(runs)
    alone = [run_scenario(sc) for sc in runs]
    order = list(range(len(runs)))
    random.Random(1).shuffle(order)
    shuffled = run_batch([runs[i] for i in order], width=3)
    for i in range(len(runs)):
        identical(together[i], alone[i])
        identical(together[i], shuffled[order.index(i)])
    assert any(o.status == "failed" for r in together for o in r.outcomes)
    assert any(o.waited_s > 0 for r in together for o in r.outcomes)


def test_fallback_and_abort_run_in_a_batch_beside_runs_that_need_neither() -> None:
    """The squeezed run falls back and aborts inside the batch, as it does alone; the others are untouched."""
    runs = [tight_gap("active"), squeeze(-14.0, 16.0), load_scenario(SCENARIOS / "bilane.yaml"), squeeze(-13.0, 16.0)]
    got = run_batch(runs)
    for sc, g in zip(runs, got, strict=True):
        identical(g, run_scenario(sc))
    squeezed = got[1]
    assert squeezed.outcomes[0].status == "aborted" and squeezed.outcomes[1].status == "not_attempted"
    assert tcav_fallbacks(squeezed) > 0 and any(e.kind == "aborted" for e in squeezed.events)
    statuses = set(squeezed.trace_columns()["status"][squeezed.trace_columns()["role"] == "TCAV"])
    assert any(s.startswith("fallback_abort") for s in statuses)
    assert tcav_fallbacks(got[0]) == 0 and got[0].outcomes[0].status == "completed"
    assert tcav_fallbacks(got[3]) > 0  # a harder squeeze: fallbacks, in the same batch


def test_without_events_the_same_runs() -> None:
    """``events=False`` (sweeps): no events, the same outcomes and traces bit for bit (fallback runs too)."""
    runs = [*mixed()[:6]]
    with_events = run_batch(runs)
    without = run_batch(runs, events=False)
    assert all(r.events for r in with_events) and not any(r.events for r in without)
    for a, b in zip(with_events, without, strict=True):
        identical(a, b, with_events=False)


@pytest.mark.parametrize("backend", ["piqp", *sorted(set(qpsolvers.available_solvers) - {"piqp"})])
def test_every_backend_runs_batched(backend: str) -> None:
    """Each installed backend goes through the same batch path: a batch equals its runs alone."""
    runs = [replace(tight_gap(c), solver=SolverConfig(backend)) for c in ("active", "inactive")]
    runs.append(replace(scenario(1, "active", seed=2), solver=SolverConfig(backend)))
    stats = SolveStats()
    together = run_batch(runs, stats=stats)
    for sc, r in zip(runs, together, strict=True):
        identical(r, run_scenario(sc))
    assert stats.qps > 0
    if backend in ("piqp", "daqp", "clarabel", "highs"):  # the accurate ones complete these runs
        assert all(r.outcomes[0].status == "completed" for r in together), backend


def test_what_may_differ_within_a_batch_is_an_explicit_list() -> None:
    """Runs that differ outside :data:`PER_RUN_FIELDS` go to different batches, and each keeps its own value."""
    short = replace(tight_gap("inactive"), timing=Timing(max_wait_s=0.4))
    long = tight_gap("inactive")
    assert batch_key(short) != batch_key(long)
    got = run_batch([short, long])
    assert got[0].outcomes[0].status == "failed" and "not feasible within 0.4 s" in got[0].outcomes[0].reason
    assert got[1].outcomes[0].status == "completed" and got[1].outcomes[0].waited_s > 0.4
    identical(got[0], run_scenario(short))
    identical(got[1], run_scenario(long))
    # per-run fields do not split a batch
    other_traffic = replace(long, traffic=Traffic(seed=5), cav=CavStart(speed_mps=29.0), name="x")
    assert batch_key(other_traffic) == batch_key(long)


def test_a_new_scenario_section_splits_batches_by_itself() -> None:
    """A field added to the scenario tomorrow is, by default, not per run: it splits the batch."""
    extended = dataclasses.make_dataclass(
        "Extended", [("extra", int, dataclasses.field(default=0))], bases=(Scenario,), frozen=True
    )
    base = tight_gap("active")
    a = extended(**{f.name: getattr(base, f.name) for f in dataclasses.fields(Scenario)}, extra=1)
    b = extended(**{f.name: getattr(base, f.name) for f in dataclasses.fields(Scenario)}, extra=2)
    assert batch_key(a) != batch_key(b)
    assert set(PER_RUN_FIELDS) <= {f.name for f in dataclasses.fields(Scenario)}


def test_batches_are_cut_by_key_and_width(monkeypatch: pytest.MonkeyPatch) -> None:
    sizes: list[int] = []
    real = loop._Batch.__init__

    def spy(self: Any, scenarios: list[Scenario], *args: Any) -> None:
        sizes.append(len(scenarios))
        real(self, scenarios, *args)

    monkeypatch.setattr(loop._Batch, "__init__", spy)
    same = [replace(tight_gap("active"), traffic=Traffic(seed=s)) for s in range(5)]
    other = [replace(tight_gap("inactive"), timing=Timing(max_wait_s=2.0)) for _ in range(2)]
    run_batch([same[0], *other[:1], *same[1:], other[1]], width=4)
    assert sorted(sizes) == [1, 2, 4]  # 5 runs of one key cut at the width, 2 of another key apart


def test_width_must_be_positive() -> None:
    with pytest.raises(ValueError, match="width"):
        run_batch([tight_gap("active")], width=0)


def test_finished_runs_free_their_solvers() -> None:
    backend = NativePiqp()
    results = run_batch([tight_gap("active"), tight_gap("inactive"), squeeze(-14.0, 16.0)], backend=backend)
    assert results[2].outcomes[0].status == "aborted"
    assert backend.held() == 0
    assert backend.stats.setups >= 4  # near and far structures were set up


CONTROLLERS = {
    "fixed TCAV acceleration": Controller(tcav_accel_mps2=1.0),
    "paper's velocity rows": Controller(reachable_velocity_rows=False),
    "jerk as printed": Controller(jerk_from_applied_input=False),
    "later lanes at traffic speed": Controller(later_lane_speeds="traffic"),
    "no abort": Controller(abort_on_infeasible=False),
}


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_every_controller_setting_runs_batched(name: str) -> None:
    runs = [
        replace(scenario(2, coop, seed=s), controller=CONTROLLERS[name])
        for s, coop in ((1, "active"), (2, "inactive"), (3, ["active", "inactive", "inactive", "active"]))
    ]
    runs.append(replace(tight_gap("inactive"), controller=CONTROLLERS[name]))
    runs.append(replace(squeeze(-14.0, 16.0), controller=replace(CONTROLLERS[name], abort_on_infeasible=True)))
    for sc, got in zip(runs, run_batch(runs), strict=True):
        identical(got, run_scenario(sc))


def test_time_limit_and_a_standing_tcav_in_one_batch() -> None:
    short = replace(tight_gap("inactive"), timing=Timing(max_time_s=1.0))  # stops while waiting
    mid = replace(scenario(2, "active", seed=5), timing=Timing(max_time_s=3.0))  # stops in the second lane change
    standing = replace(tight_gap("active"), cav=CavStart(speed_mps=0.0))
    runs = [short, mid, standing]
    got = run_batch(runs)
    for sc, g in zip(runs, got, strict=True):
        identical(g, run_scenario(sc))
    assert "time limit 1 s reached (waiting)" in got[0].outcomes[0].reason
    assert [o.status for o in got[1].outcomes] == ["completed", "failed"]
    assert got[1].outcomes[1].reason == "time limit 3 s reached (changing)"


@settings(max_examples=6, deadline=None)
@given(
    seeds=st.lists(st.integers(0, 10_000), min_size=2, max_size=4),
    coop=st.lists(st.sampled_from(["active", "inactive"]), min_size=4, max_size=4),
    std=st.floats(0.0, 4.0),
    n_lc=st.integers(1, 2),
)
def test_a_batch_of_any_traffic_equals_its_runs_alone(seeds: list[int], coop: list[str], std: float, n_lc: int) -> None:
    base = Scenario(name="p", lane_changes=tuple(lane_change(i, i + 1, coop) for i in range(n_lc)))
    runs = [replace(base, traffic=Traffic(seed=s, speed_std_mps=std)) for s in seeds]
    for sc, got in zip(runs, run_batch(runs), strict=True):
        identical(got, run_scenario(sc))
        assert set(got.trace_columns()["role"]) == {"TCAV", *ROLES}
