"""The closed loop: behaviour, waiting-adjusting, sequences, determinism, and safety on every trace."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import get_args

import numpy as np
import pytest
import qpsolvers
from core_helpers import BENIGN_HEADWAY, first_release, lane_change, scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from cavlc.core.config import (
    CavStart,
    Controller,
    CooperationProfile,
    Headway,
    Scenario,
    SolverConfig,
    Timing,
    Traffic,
    builtin_profiles,
)
from cavlc.core.loop import run_scenario
from cavlc.core.qp import Attempts, NativePiqp, QPGroup, QPStatus, make_backend
from cavlc.core.records import TRACE_COLUMNS, Event, EventKind, StepRecord
from cavlc.core.safety import check_trace

#: the event kinds a run may tell (the runtime values must stay within the declared ones)
KINDS = set(get_args(EventKind))


def run_checked(sc: Scenario):  # type: ignore[no-untyped-def]
    res = run_scenario(sc)
    cols = res.trace_columns()
    report = check_trace(cols, sc)
    return res, cols, report


def tight_gap(cooperation: str, v: float = 30.0) -> Scenario:
    """FHDV1 5.5 m behind and PHDV1 8 m ahead of the TCAV, all at the same speed: not feasible at once."""
    over = {
        "FHDV1": {"position_m": -5.5, "speed_mps": v},
        "PHDV1": {"position_m": 8.0, "speed_mps": v},
        "FHDV2": {"position_m": -22.0, "speed_mps": v},
        "PHDV2": {"position_m": 25.0, "speed_mps": v},
    }
    lc = lane_change(0, 1, cooperation, **over)
    return first_release(Scenario(name="tight", lane_changes=(lc,), cav=CavStart(speed_mps=v)))


def series(cols: dict, vehicle: str, name: str) -> np.ndarray:  # type: ignore[type-arg]
    m = (cols["vehicle"] == vehicle) & (cols["phase"] != "released") & (cols["phase"] != "final")
    return np.asarray(cols[name][m])


def test_cooperating_chdvs_open_the_gap_and_waiting_makes_it_feasible() -> None:
    res, cols, report = run_checked(tight_gap("active"))
    assert report.ok, report.summary()
    out = res.outcomes[0]
    assert not out.feasible_first_try
    assert out.became_feasible and out.status == "completed"
    assert 0.0 < out.waited_s <= 2.0
    # FHDV1 falls back, PHDV1 pulls ahead, while the TCAV keeps its speed
    n_wait = round(out.waited_s / 0.2)
    xT, xF, xP = (series(cols, v, "x")[: n_wait + 1] for v in ("TCAV", "lc0.FHDV1", "lc0.PHDV1"))
    assert np.all(np.diff(xT - xF) > 0.0)  # falls back (slowly: the window does not need more)
    assert (xP - xT)[-1] > (xP - xT)[0] + 0.5
    assert series(cols, "lc0.FHDV1", "a")[0] < 0.0 < series(cols, "lc0.PHDV1", "a")[0]
    np.testing.assert_allclose(series(cols, "TCAV", "v")[: n_wait + 1], 30.0)
    kinds = [e.kind for e in res.events]
    assert kinds.index("infeasible_start") < kinds.index("feasible") < kinds.index("lane_change_started")


def test_never_feasible_is_a_reported_failure() -> None:
    over = {"PHDV1": {"position_m": 6.0, "speed_mps": 27.0}, "FHDV1": {"position_m": -8.0, "speed_mps": 33.0}}
    sc = Scenario(
        name="hopeless",
        lane_changes=(lane_change(0, 1, "inactive", **over), lane_change(1, 2)),
        cav=CavStart(speed_mps=30.0),
        timing=Timing(max_wait_s=2.0),
        traffic=Traffic(headway=BENIGN_HEADWAY),
    )
    res, _, report = run_checked(sc)
    out = res.outcomes[0]
    assert out.status == "failed" and "not feasible within 2 s" in out.reason
    assert math.isclose(out.waited_s, 2.0)
    assert res.outcomes[1].status == "not_attempted"
    assert any(e.kind == "infeasible_start" and e.level == "error" for e in res.events)
    assert report.ok, report.summary()


def test_bi_lane_sequence_completes_in_a_benign_case() -> None:
    sc = scenario(2, "active", seed=0)
    res, cols, report = run_checked(sc)
    assert report.ok, report.summary()
    assert [o.status for o in res.outcomes] == ["completed", "completed"]
    assert res.completed
    tcav = cols["role"] == "TCAV"
    assert math.isclose(cols["y"][tcav][-1], 2 * sc.road.lane_width_m)
    for o in res.outcomes:
        assert 0.5 < o.duration_s < 8.0
        assert all(d > 2 * sc.vehicle.buffer_radius_m for d in o.min_center_distance_m.values())
        assert o.qp_solved > 0


def test_same_seed_same_result_bit_for_bit() -> None:
    sc = scenario(2, ("inactive", "active", "inactive", "active"), seed=11, speed_std_mps=3.0)
    a, b = run_scenario(sc), run_scenario(sc)
    ca, cb = a.trace_columns(), b.trace_columns()
    assert check_trace(ca, sc).of_kind("overlap") == ()
    assert list(ca) == list(TRACE_COLUMNS)
    for k in TRACE_COLUMNS:
        assert ca[k].tobytes() == cb[k].tobytes() if ca[k].dtype != object else list(ca[k]) == list(cb[k])
    assert a.events == b.events
    assert repr(a.outcomes) == repr(b.outcomes)
    c = run_scenario(replace(sc, traffic=replace(sc.traffic, seed=12)))
    assert not np.array_equal(c.trace_columns()["x"][:20], ca["x"][:20])


def test_observer_sees_every_step_and_event() -> None:
    class Recorder:
        def __init__(self) -> None:
            self.steps: list[StepRecord] = []
            self.events: list[Event] = []

        def on_step(self, record: StepRecord) -> None:
            self.steps.append(record)

        def on_event(self, event: Event) -> None:
            self.events.append(event)

    rec = Recorder()
    sc = scenario(1, "active", seed=3)
    res = run_scenario(sc, rec)
    assert [s.step for s in rec.steps] == list(range(res.steps))
    assert tuple(rec.events) == res.events
    assert all(len(s.rows) == 5 for s in rec.steps)
    assert check_trace(res.trace_columns(), sc).ok


class FailingSolver(NativePiqp):
    """PIQP, except that while ``armed`` every QP 'fails' with ``status`` (a test double of a backend)."""

    def __init__(self, status: QPStatus) -> None:
        super().__init__()
        self.status = status
        self.armed = False
        self.failed = 0

    def solve(self, group: QPGroup, rows: Sequence[int], effort: bool) -> Attempts:
        if self.armed:
            self.failed += len(rows)
            return Attempts([None] * len(rows), [self.status] * len(rows))
        return super().solve(group, rows, effort)


class ArmAfterStart:
    """Observer that makes the solver fail for ``n`` steps once the lane change has started."""

    def __init__(self, solver: FailingSolver, n: int) -> None:
        self.solver, self.n, self.left = solver, n, -1

    def on_event(self, event: Event) -> None:
        if event.kind == "lane_change_started":
            self.solver.armed, self.left = True, self.n

    def on_step(self, record: StepRecord) -> None:
        if self.left > 0:
            self.left -= 1
            if self.left == 0:
                self.solver.armed = False


@pytest.mark.parametrize("status", [QPStatus.INFEASIBLE, QPStatus.MAX_ITER, QPStatus.NUMERICAL])
@pytest.mark.parametrize("abort", [True, False])
def test_qp_failure_mid_manoeuvre_is_an_event_with_a_safe_fallback(status: QPStatus, abort: bool) -> None:
    sc = scenario(1, "active", seed=0, controller=Controller(abort_on_infeasible=abort))
    solver = FailingSolver(status)
    res = run_scenario(sc, ArmAfterStart(solver, 3), solver=solver)
    assert solver.failed > 0
    out = res.outcomes[0]
    assert out.status in ("completed", "aborted")
    assert out.fallbacks >= 3 and out.qp_failed >= solver.failed
    kinds = [e.kind for e in res.events]
    assert "solver_failure" in kinds and "fallback" in kinds
    tcav_fallbacks = [e for e in res.events if e.kind == "fallback" and e.vehicle == "TCAV"]
    assert len(tcav_fallbacks) == 2  # armed during step 0 (after its near QPs), then steps 1 and 2
    if not abort:
        assert all("abort" not in e.message for e in tcav_fallbacks)
    report = check_trace(res.trace_columns(), sc)
    assert report.ok, report.summary()


def squeeze(f_pos: float, p_pos: float, abort: bool = True) -> Scenario:
    """Adversarial drivers (not in the paper): FHDV1 can only accelerate (>= 2 m/s^2), PHDV1 only
    brake (<= -3 m/s^2), so a lane change that starts feasibly becomes infeasible mid-manoeuvre (the first
    release's drivers, who apply the advice at once: a comfort jerk would slow the squeeze)."""
    profs = (
        *builtin_profiles(),
        CooperationProfile("brakes", "soft", -5.08, -3.0),
        CooperationProfile("pushes", "soft", 2.0, 5.08),
    )
    over = {
        "FHDV1": {"position_m": f_pos, "speed_mps": 30.0},
        "PHDV1": {"position_m": p_pos, "speed_mps": 30.0},
        "FHDV2": {"position_m": f_pos - 20, "speed_mps": 30.0},
        "PHDV2": {"position_m": p_pos + 20, "speed_mps": 30.0},
    }
    lc = lane_change(0, 1, ["active", "pushes", "brakes", "active"], **over)
    return first_release(
        Scenario(
            name="squeeze",
            lane_changes=(lc, lane_change(1, 2)),
            cav=CavStart(speed_mps=30.0),
            cooperation=profs,
            controller=Controller(abort_on_infeasible=abort),
        )
    )


def test_squeezed_tcav_aborts_back_to_its_lane_centre() -> None:
    sc = squeeze(-14.0, 16.0)
    res, cols, report = run_checked(sc)
    assert report.ok, report.summary()
    out = res.outcomes[0]
    assert out.status == "aborted" and out.became_feasible and out.fallbacks > 0
    assert res.outcomes[1].status == "not_attempted"
    assert math.isclose(cols["y"][cols["role"] == "TCAV"][-1], 0.0, abs_tol=1e-9)
    assert any(e.kind == "aborted" for e in res.events)
    assert any(e.kind == "solver_failure" for e in res.events)
    statuses = set(cols["status"][cols["role"] == "TCAV"])
    assert any(s.startswith("fallback_abort") for s in statuses)


def test_squeeze_without_abort_brakes_instead() -> None:
    res, cols, report = run_checked(squeeze(-14.0, 16.0, abort=False))
    assert res.outcomes[0].status in ("completed", "failed")
    statuses = set(cols["status"][cols["role"] == "TCAV"])
    assert not any("abort" in s for s in statuses)
    assert any(s.startswith("fallback_brake") for s in statuses)
    assert report.of_kind("overlap") == (), report.summary()


def test_adversarial_squeeze_never_overlaps_and_reports_contact() -> None:
    # a PHDV1 that keeps braking at >= 3 m/s^2: buffer contact may happen and is reported, overlap never
    res, _, report = run_checked(squeeze(-12.0, 13.0))
    assert report.of_kind("overlap") == ()
    assert res.outcomes[0].fallbacks > 0
    for v in report.violations:
        assert v.kind in ("buffer_contact", "gap_l1") and v.value > 4.0


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(1, 2),
    coops=st.lists(st.sampled_from(["active", "inactive"]), min_size=8, max_size=8),
    mean=st.floats(18.0, 36.0),
    std=st.floats(0.3, 4.5),
    time_gap=st.floats(0.2, 1.5),
    offset=st.floats(-10.0, 10.0),
    seed=st.integers(0, 10_000),
    abort=st.booleans(),
)
def test_every_run_ends_with_an_outcome_and_a_safety_report(
    n: int, coops: list[str], mean: float, std: float, time_gap: float, offset: float, seed: int, abort: bool
) -> None:
    lcs = tuple(lane_change(i, i + 1, coops[4 * i : 4 * i + 4]) for i in range(n))
    sc = Scenario(
        name="p",
        lane_changes=lcs,
        traffic=Traffic(speed_mean_mps=mean, speed_std_mps=std, seed=seed, headway=Headway(time_gap_s=time_gap)),
        cav=CavStart(offset_m=offset),
        controller=Controller(abort_on_infeasible=abort),
    )
    res, cols, report = run_checked(sc)
    assert len(res.outcomes) == n
    assert res.outcomes[0].status in ("completed", "failed", "aborted")
    for prev, o in zip(res.outcomes, res.outcomes[1:], strict=False):
        assert o.status == "not_attempted" or prev.status == "completed"
    assert {e.kind for e in res.events} <= KINDS
    assert all(e.level in ("info", "warn", "error") for e in res.events)
    # buffer contact between the TCAV and its near CHDVs while changing lanes is either absent or reported
    tcav = cols["role"] == "TCAV"
    for near in ("FHDV1", "PHDV1"):
        for j in range(n):
            m = (cols["role"] == near) & (cols["lane_change"] == j) & (cols["phase"] == "changing")
            steps = cols["step"][m]
            if steps.size == 0:
                continue
            t_idx = np.searchsorted(cols["step"][tcav], steps)
            d = np.hypot(cols["x"][m] - cols["x"][tcav][t_idx], cols["y"][m] - cols["y"][tcav][t_idx])
            touching = d <= 2 * sc.vehicle.buffer_radius_m
            if np.any(touching):
                assert report.of_kind("buffer_contact"), "contact not reported"
    assert len(cols["step"]) == len(res.trace)


#: OSQP (ADMM) stops at 1e-3 by default, above the solver boundary's residual check (1e-6): every QP of the
#: drivers' envelopes would count as failed. A user who picks it sets its tolerances.
TIGHT = {"osqp": (("eps_abs", 1e-9), ("eps_rel", 1e-9), ("max_iter", 20000))}


@pytest.mark.parametrize("backend", sorted(set(qpsolvers.available_solvers) - {"piqp"}))
def test_other_backends_run_the_same_loop(backend: str) -> None:
    base = scenario(2, "active", seed=4)
    other = replace(base, solver=SolverConfig(backend=backend, options=TIGHT.get(backend, ())))
    a, b = run_scenario(base), run_scenario(other)
    assert [o.status for o in a.outcomes] == [o.status for o in b.outcomes]
    assert check_trace(b.trace_columns(), other).ok
    xa, xb = a.trace_columns()["x"], b.trace_columns()["x"]
    if xa.shape == xb.shape:
        np.testing.assert_allclose(xa, xb, atol=1e-3)


class _Recording:
    """The scenario's own backend, keeping the structure of every QP it is given."""

    def __init__(self, sc: Scenario) -> None:
        self.inner = make_backend(sc.solver.backend, sc.solver.options_dict())
        self.name, self.stats = self.inner.name, self.inner.stats
        self.P: list[np.ndarray] = []

    def solve(self, group: QPGroup, rows: Sequence[int], effort: bool) -> Attempts:
        self.P.extend(group.structure.P for _ in rows)
        return self.inner.solve(group, rows, effort)

    def release(self, owner: int) -> None:
        self.inner.release(owner)


def test_jerk_is_counted_from_cruising_before_a_lane_change() -> None:
    """Every vehicle cruises (a = 0) before its lane change: its first row's jerk is a / tau, then the steps."""
    sc = scenario(2, "active", seed=4)  # a sequence: the second lane change's CHDVs start anew
    cols = run_scenario(sc).trace_columns()
    tau = sc.timing.step_s
    vehicles = set(cols["vehicle"].tolist())
    assert len(vehicles) == 9  # the TCAV and 4 CHDVs per lane change
    for vehicle in vehicles:
        a, jerk = series(cols, vehicle, "a"), series(cols, vehicle, "jerk")
        assert len(a) > 1 and a[0] != 0.0
        np.testing.assert_allclose(jerk, np.diff(a, prepend=0.0) / tau, rtol=0.0, atol=1e-9, err_msg=vehicle)


@pytest.mark.parametrize("from_applied", [True, False])
def test_every_chdv_qp_has_the_jerk_term_from_the_last_input(from_applied: bool) -> None:
    """``jerk_from_applied_input``: every CHDV QP, the first step's too (from 0), holds ``w_jerk (u_1 - u_prev)^2``."""
    from cavlc.core.mpc import ChdvMpc

    sc = replace(tight_gap("active"), controller=Controller(jerk_from_applied_input=from_applied))
    solver = _Recording(sc)
    run_scenario(sc, solver=solver)
    mpc = ChdvMpc(sc)
    expected = mpc.Huu[0, 0] + (2.0 * mpc.w_jerk if from_applied else 0.0)
    assert solver.P and mpc.w_jerk > 0.0
    assert all(P[0, 0] == expected for P in solver.P)
