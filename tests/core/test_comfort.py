"""The drivers' comfort jerk in the CHDVs' MPCs (docs/model.md 3.19): the envelope of the inputs a driver
can be advised, the rows that keep the advice in it, the velocity rows and the far CHDV's best response
reached at that jerk, and in the closed loop a human-like jerk without a violation."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from core_helpers import advice_only, scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from cavlc.core.config import CooperationProfile, Scenario
from cavlc.core.drivers import DriverTable, apply
from cavlc.core.loop import run_scenario
from cavlc.core.mpc import FOLLOWER, LEADER, ChdvMpc, Problems, Rows
from cavlc.core.qp import NativePiqp, solve_group
from cavlc.core.safety import check_trace

SC = scenario()
MPC = ChdvMpc(SC)
NP, NC, TAU = MPC.Np, MPC.Nc, MPC.tau
LO, HI = -5.08, 5.08


def profiles(jerk: float | None) -> list[CooperationProfile]:
    """The first release's drivers, the active one with comfort jerk ``jerk``."""
    return [replace(advice_only(SC.profile("active")), comfort_jerk_mps3=jerk), advice_only(SC.profile("inactive"))]


@settings(max_examples=60, deadline=None)
@given(
    u_prev=st.floats(LO, HI),
    jerk=st.floats(0.5, 20.0),
    steps=st.lists(st.floats(-1.0, 1.0), min_size=NC, max_size=NC),
)
def test_every_input_sequence_within_the_comfort_jerk_lies_in_the_envelope(
    u_prev: float, jerk: float, steps: list[float]
) -> None:
    """Inputs that change by at most J tau a step (and stay in the range) are inside [w-, w+] at every
    predicted step; the envelope stays inside the range and widens by J tau a step until Nc."""
    down, up = MPC.comfort_envelope(np.array([u_prev]), np.array([LO]), np.array([HI]), np.array([jerk]))
    u, seq = u_prev, []
    for s in steps:
        u = float(np.clip(u + s * jerk * TAU, LO, HI))
        seq.append(u)
    held = np.array(seq)[np.minimum(np.arange(NP), NC - 1)]
    assert np.all(down[0] <= held + 1e-12) and np.all(held <= up[0] + 1e-12)
    assert np.all(down >= LO) and np.all(up <= HI) and np.all(down <= up)
    np.testing.assert_allclose(up[0, 0], min(HI, u_prev + jerk * TAU))
    np.testing.assert_array_equal(up[0, NC - 1 :], up[0, NC - 1])  # inputs after Nc are held


def test_without_a_comfort_jerk_the_envelope_is_the_range() -> None:
    down, up = MPC.comfort_envelope(np.array([1.0]), np.array([LO]), np.array([HI]), np.array([np.inf]))
    assert np.all(down == LO) and np.all(up == HI)


def near_problem(jerk: float | list[float] | None, role: str = "FHDV1", tcav_a: float | None = None) -> Problems:
    """FHDV1 (PHDV1) 10 m from a TCAV that cuts in braking (accelerating) at ``tcav_a`` (default 4 m/s^2): the
    QP wants a hard brake (acceleration). ``jerk``: per run (a list: one run each), ``None``: no comfort."""
    side = FOLLOWER if role == "FHDV1" else LEADER
    k = len(jerk) if isinstance(jerk, list) else 1
    x0 = np.tile([-10.0 * side, 30.0], (k, 1))
    t, a = MPC.k_t, -4.0 * side if tcav_a is None else tcav_a
    tcav = (
        np.tile(30.0 * t + 0.5 * a * t**2, (k, 1)),
        np.tile(30.0 + a * t, (k, 1)),
        np.tile(np.linspace(1, 3, NP), (k, 1)),
    )
    far = (x0 + np.array([-side * 200.0, 0.0]), np.full(k, LO if side == FOLLOWER else HI), None, None)
    comfort = None if jerk is None else np.array(jerk if isinstance(jerk, list) else [jerk], dtype=np.float64)
    return MPC.near_problems(
        role, side, np.arange(k), np.arange(k, dtype=np.int64) if k > 1 else np.zeros(1, dtype=np.int64), x0,
        np.full(k, 3.7), tcav, far, x0 + np.array([side * 200.0, 0.0]), (np.full(k, LO), np.full(k, HI)),
        np.zeros(k), comfort,
    )  # fmt: skip


@pytest.mark.parametrize("role", ["FHDV1", "PHDV1"])
def test_the_advice_stays_within_the_comfort_jerk(role: str) -> None:
    """Without comfort the QP jumps from 0 toward the range's end; with 2.5 m/s^3 its first input is at most
    0.5 m/s^2 from the applied one and every input within its envelope."""
    free = near_problem(None, role)
    ((_, group),) = MPC.cast(free, np.arange(1), 0, profiles(None))
    assert Rows.DRIVER_UP not in group.structure.key.rows  # type: ignore[attr-defined]
    jump = solve_group(NativePiqp(), group)
    assert abs(jump.x[0, 0]) > 1.0
    pb = near_problem(2.5, role)
    ((_, group),) = MPC.cast(pb, np.arange(1), 0, profiles(2.5))
    rows = group.structure.key.rows  # type: ignore[attr-defined]
    assert rows[-2:] == (Rows.DRIVER_UP, Rows.DRIVER_DOWN)
    sol = solve_group(NativePiqp(), group)
    U = sol.x[0, :NC]
    assert abs(U[0]) <= 2.5 * TAU + 1e-6
    assert np.all(np.abs(np.diff(np.concatenate([[0.0], U]))) <= 2.5 * TAU * np.arange(1, NC + 1) + 1e-6)


def test_a_profile_without_comfort_gets_the_qp_it_had() -> None:
    """Problems that carry input rows (some run's driver has a comfort jerk) cast a profile without one to
    the very QP of problems without them: the rows are dropped, not left slack."""
    plain = near_problem(None)
    mixed = near_problem([np.inf, 2.5])  # run 0: profile 0, no comfort; run 1: profile 1, 2.5 m/s^3
    assert Rows.DRIVER_UP in mixed.bounds
    ((_, a),) = MPC.cast(plain, np.arange(1), 0, profiles(None))
    both = [profiles(None)[0], profiles(2.5)[0]]
    (sel_b, b), (sel_c, c) = sorted(MPC.cast(mixed, np.arange(2), 0, both), key=lambda part: int(part[0][0]))
    assert sel_b.tolist() == [0] and sel_c.tolist() == [1]
    assert a.structure is b.structure and Rows.DRIVER_UP not in b.structure.key.rows  # type: ignore[attr-defined]
    np.testing.assert_array_equal(a.h, b.h)
    np.testing.assert_array_equal(a.q, b.q)
    assert Rows.DRIVER_UP in c.structure.key.rows  # type: ignore[attr-defined]


def test_velocity_rows_ask_only_for_what_the_comfort_jerk_reaches() -> None:
    """FHDV1 behind a TCAV that brakes at 20 m/s^2 (its reference falls far below what FHDV1 reaches): without
    comfort the row is full braking from the first step; with 2.5 m/s^3 from a = 0 it is the ramp
    v0 + tau sum w-."""
    free = near_problem(None, tcav_a=-20.0)
    ramped = near_problem(2.5, tcav_a=-20.0)
    np.testing.assert_allclose(free.bounds[Rows.VELOCITY][0], 30.0 + LO * MPC.k_t + 1e-4)
    down = ramped.bounds[Rows.DRIVER_DOWN][0]
    want = np.maximum(30.0 - 20.0 * MPC.k_t, 30.0 + TAU * np.cumsum(down) + 1e-4)
    np.testing.assert_allclose(ramped.bounds[Rows.VELOCITY][0], want)
    assert np.all(ramped.bounds[Rows.VELOCITY][0] >= free.bounds[Rows.VELOCITY][0])


def test_the_far_chdvs_best_response_at_its_comfort_jerk() -> None:
    """A braking FHDV2 reaches d_max at 2.5 m/s^3 from a = 0: step by step the double integrator with the
    ramped input; with an infinite jerk, the closed form; a ramped one is always behind an instant one."""
    far0 = np.array([[-20.0, 30.0]])
    instant = MPC.secondary_collision_rows(FOLLOWER, far0, np.array([LO]))
    ramped = MPC.secondary_collision_rows(FOLLOWER, far0, np.array([LO]), ramp=(np.zeros(1), np.array([2.5])))
    x, v, want = -20.0, 30.0, []
    for k in range(NP):
        u = max(LO, -2.5 * TAU * (k + 1))
        x, v = x + v * TAU + 0.5 * u * TAU**2, v + u * TAU
        want.append(x)
    np.testing.assert_allclose(ramped[0], np.array(want) + SC.safety.l2_m)
    assert np.all(ramped[0] > instant[0])  # braking later, FHDV2 is further ahead: FHDV1 must stay ahead of it
    same = MPC.secondary_collision_rows(FOLLOWER, far0, np.array([LO]), ramp=(np.zeros(1), np.array([np.inf])))
    np.testing.assert_array_equal(same, instant)
    stopping = MPC.ramped_response(np.array([[0.0, 0.5]]), np.array([LO]), np.array([LO]), np.array([2.5]))
    np.testing.assert_allclose(stopping[0], 0.5**2 / (2 * 5.08))  # stops within the first step and stays


def test_an_emergency_input_is_not_limited_by_comfort() -> None:
    """The ladder's fallback input (level 3) is followed past the driver's comfort; other advice is not."""
    t = DriverTable.empty(1)
    t.set(0, 0, replace(CooperationProfile("p"), comfort_jerk_mps3=2.5))
    z = np.zeros((1, 4))
    normal = apply(z - 5.08, None, z, t, np.array([0]), None, None, (LO, HI), TAU)
    urgent = apply(z - 5.08, None, z, t, np.array([0]), None, None, (LO, HI), TAU, z.astype(bool) | True)
    assert normal.u[0, 0] == pytest.approx(-0.5) and normal.comfort[0, 0]
    assert urgent.u[0, 0] == -5.08 and not urgent.comfort[0, 0]


def comfortable(sc: Scenario, jerk: float) -> Scenario:
    return replace(
        sc,
        traffic=replace(sc.traffic, generator="safe_following"),
        cooperation=tuple(replace(p, comfort_jerk_mps3=jerk, keeps_safe=True) for p in sc.cooperation),
    )


def test_a_bilane_change_with_comfortable_drivers_has_human_jerk_and_no_violation() -> None:
    """The shipped bi-lane scenario, safe traffic, every driver at 2.5 m/s^3 (ISO 15622's ACC jerk): both lane
    changes complete, no fallback input, every CHDV's |jerk| within 2.5 m/s^3, the independent check clean."""
    from pathlib import Path

    from cavlc.scenario import load_scenario

    sc = comfortable(load_scenario(Path(__file__).resolve().parents[2] / "scenarios" / "bilane.yaml"), 2.5)
    r = run_scenario(sc)
    assert r.completed
    assert all(o.fallbacks == 0 for o in r.outcomes)
    assert max(o.max_abs_jerk_mps3 for o in r.outcomes) <= 2.5 + 1e-9
    assert check_trace(r.trace_columns(), sc).ok
