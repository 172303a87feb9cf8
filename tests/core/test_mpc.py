"""The CHDV MPCs (eqs. 9-19) and the relaxation ladder, batched over runs: constraints, slacks, tracking,
the jerk term, the fallback, the cast into groups, and a run's QPs independent of its batch."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest
from core_helpers import scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from cavlc.core.arrays import FloatArray
from cavlc.core.config import CooperationProfile, Weights
from cavlc.core.ladder import Solutions, fallback_inputs, score, solve_ladder
from cavlc.core.mpc import (
    FOLLOWER,
    LEADER,
    ChdvMpc,
    Problems,
    Rows,
    circle_separation,
    required_gap_m,
)
from cavlc.core.qp import GroupSolution, NativePiqp, QPGroup, QPStatus, make_backend, max_violation, solve_group

SC = scenario()
MPC = ChdvMpc(SC)
NP, NC, TAU = MPC.Np, MPC.Nc, MPC.tau
PROFILES = [SC.profile("active"), SC.profile("inactive")]
ACTIVE, INACTIVE = 0, 1  # indices into PROFILES
LANE_Y = 3.7  # the CHDVs' lane centre [m]; the TCAV comes from y = 0
FAR = 200.0  # [m] a far or other CHDV this far away leaves the same-lane and secondary rows slack
SIDE = {"FHDV1": FOLLOWER, "PHDV1": LEADER, "FHDV2": FOLLOWER, "PHDV2": LEADER}


#: the same MPC without the w_jerk (u_1 - u_prev)^2 term
PLAIN = ChdvMpc(replace(SC, controller=replace(SC.controller, jerk_from_applied_input=False)))


Tcav = tuple[FloatArray, FloatArray, FloatArray]


def tcav_prediction(v: float = 30.0, a: float = 3.024, lateral: bool = True, k: int = 1) -> Tcav:
    """The TCAV's predicted ``(x, v, y)``, ``(k, Np)``: from x = 0 at ``v``, ``a``; on its way to the CHDVs'
    lane (``lateral``) or still in its own."""
    t = MPC.k_t
    x = v * t + 0.5 * a * t**2
    y = np.linspace(0.5, 2.5, NP) if lateral else np.zeros(NP)
    return np.tile(x, (k, 1)), np.tile(v + a * t, (k, 1)), np.tile(y, (k, 1))


def near(
    role: str,
    x0: list[float] | np.ndarray,
    tcav: Tcav | None = None,
    *,
    profile: int | list[int] = ACTIVE,
    far0: np.ndarray | None = None,
    other0: np.ndarray | None = None,
    u_prev: float | np.ndarray = 0.0,
    mpc: ChdvMpc = MPC,
) -> Problems:
    """Near problems of ``role`` for the rows of ``x0`` ((k, 2) or one [x, v]); unless given, the far
    CHDV and the other near one are ``FAR`` away at the same speed."""
    x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
    k = len(x0)
    side = SIDE[role]
    tcav = tcav if tcav is not None else tcav_prediction(k=k)
    far0 = x0 + np.array([-side * FAR, 0.0]) if far0 is None else np.atleast_2d(far0)
    other0 = x0 + np.array([side * FAR, 0.0]) if other0 is None else np.atleast_2d(other0)
    codes = np.broadcast_to(np.asarray(profile, dtype=np.int64), (k,)).copy()
    lo = np.array([PROFILES[c].d_max_mps2 for c in codes])
    hi = np.array([PROFILES[c].a_max_mps2 for c in codes])
    u = np.broadcast_to(np.asarray(u_prev, dtype=np.float64), (k,)).copy()
    response = np.full(k, SC.limits.d_max_mps2 if side == FOLLOWER else SC.limits.a_max_mps2)  # far_rows: physical
    far = (far0, response, None, None)
    return mpc.near_problems(role, side, np.arange(k), codes, x0, np.full(k, LANE_Y), tcav, far, other0, (lo, hi), u)


def cast_one(pb: Problems, level: int = 0, mpc: ChdvMpc = MPC) -> QPGroup:
    """The single group of ``pb``'s rows (one profile) at ``level``."""
    groups = mpc.cast(pb, np.arange(len(pb.runs)), level, PROFILES)
    assert len(groups) == 1
    return groups[0][1]


def solve(pb: Problems, level: int = 0, mpc: ChdvMpc = MPC) -> tuple[QPGroup, GroupSolution]:
    group = cast_one(pb, level, mpc)
    return group, solve_group(NativePiqp(), group)


def block(group: QPGroup, family: Rows) -> slice:
    """The rows of ``family`` in the group's ``G`` and ``h``."""
    b = group.structure.key.rows.index(family)  # type: ignore[attr-defined]
    return slice(b * NP, (b + 1) * NP)


# ---- the rows --------------------------------------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(
    cases=st.lists(st.tuples(st.floats(6.0, 30.0), st.floats(-4.0, 4.0)), min_size=1, max_size=6),
    role=st.sampled_from(["FHDV1", "PHDV1"]),
)
def test_inactive_velocity_violations_stay_within_the_slack(cases: list[tuple[float, float]], role: str) -> None:
    s = SIDE[role]
    x0 = np.array([[-s * gap, 30.0 + dv] for gap, dv in [(20.0, 0.0), *cases]])  # an easy one first
    pb = near(role, x0, profile=INACTIVE)
    group, sol = solve(pb)
    assert group.structure.key.velocity_slacks == NC  # type: ignore[attr-defined]  # soft over 1..Nc
    assert sol.solved[0]
    prof = PROFILES[INACTIVE]
    for r in np.flatnonzero(sol.solved):
        z = sol.x[r]
        U, delta = z[:NC], z[NC:]
        assert np.all(delta >= -1e-8)
        _, v = MPC.predict(x0[r : r + 1], U[None, :])
        violation = s * (v[0] - pb.bounds[Rows.VELOCITY][r])  # FHDV faster / PHDV slower than its reference
        assert np.all(violation[:NC] <= delta + 1e-6)
        assert violation[-1] <= 1e-6  # hard at Np
        assert np.all(prof.d_max_mps2 - 1e-8 <= U) and np.all(prof.a_max_mps2 + 1e-8 >= U)


def test_active_rows_are_hard_and_full_range() -> None:
    xT, vT, yT = tcav_prediction()
    pb = near("PHDV1", [15.0, 31.0], (xT, vT, yT))
    group, sol = solve(pb)
    key = group.structure.key
    assert (key.velocity_slacks, key.position_slacks) == (0, 0)  # type: ignore[attr-defined]
    np.testing.assert_array_equal(group.lb, np.full(NC, SC.limits.d_max_mps2))
    np.testing.assert_array_equal(group.ub, np.full(NC, SC.limits.a_max_mps2))
    assert sol.solved[0]
    x, v = MPC.predict(pb.x0, sol.x[:, :NC])
    np.testing.assert_array_equal(pb.bounds[Rows.VELOCITY], vT)  # reachable from 31 m/s: the TCAV's speed
    assert np.all(v >= vT - 1e-6)
    assert np.all(x >= pb.bounds[Rows.POSITION] - 1e-6)


def test_buffer_circle_rows_keep_circles_apart() -> None:
    xT, vT, yT = tcav_prediction()
    pb = near("FHDV1", [-9.0, 30.0], (xT, vT, yT))
    _, sol = solve(pb)
    assert sol.solved[0]
    x, _ = MPC.predict(pb.x0, sol.x[:, :NC])
    dist = np.hypot(xT - x, yT - LANE_Y)
    assert np.all(dist > 2 * SC.vehicle.buffer_radius_m)  # neither intersect nor touch
    assert np.all(xT - x >= SC.safety.l1_m - 1e-9)


def test_circle_separation() -> None:
    sep = circle_separation(np.array([0.0, 3.7, -3.7, 6.0, 7.0]), 3.0, 0.05)
    np.testing.assert_allclose(sep, [6.05, np.sqrt(36 - 3.7**2) + 0.05, np.sqrt(36 - 3.7**2) + 0.05, 0.0, 0.0])
    assert required_gap_m(5.0, 3.0, 0.05) == 6.05  # two circles apart, more than l1
    assert required_gap_m(10.0, 3.0, 0.05) == 10.0  # l2


@settings(max_examples=30, deadline=None)
@given(gap=st.floats(5.0, 40.0), dv=st.floats(-6.0, 6.0), v=st.floats(10.0, 35.0))
def test_secondary_rows_at_the_first_step_are_eqs_13_4_and_14_4(gap: float, dv: float, v: float) -> None:
    """The SECONDARY row at k = 1 bounds the first input exactly as the paper's eqs. 13-4 / 14-4 do."""
    l2, d_max, a_max = SC.safety.l2_m, SC.limits.d_max_mps2, SC.limits.a_max_mps2
    for role, far0 in (("FHDV1", [-gap, v - dv]), ("PHDV1", [gap, v - dv])):
        group = cast_one(near(role, [0.0, v], far0=np.array(far0)))
        row = block(group, Rows.SECONDARY).start  # k = 1: G[row] z <= h[row] bounds u_1 alone
        g = group.structure.G[row]
        assert np.all(g[1:] == 0.0) and abs(g[0]) == pytest.approx(TAU**2 / 2, rel=1e-12)
        bound = group.h[0, row] / g[0]
        if role == "FHDV1":  # FHDV2 behind: u >= 2 (l2 - p) / tau^2 + d_max, p = dx + dv tau
            assert g[0] < 0.0
            p = (0.0 - far0[0]) + (v - far0[1]) * TAU
            assert bound == pytest.approx(2 * (l2 - p) / TAU**2 + d_max, rel=1e-9, abs=1e-9)
        else:  # PHDV2 ahead: u <= a_max + 2 (p - l2) / tau^2
            assert g[0] > 0.0
            p = (far0[0] - 0.0) + (far0[1] - v) * TAU
            assert bound == pytest.approx(a_max + 2 * (p - l2) / TAU**2, rel=1e-9, abs=1e-9)


def test_secondary_rows_stop_at_the_far_chdvs_standstill() -> None:
    """A braking FHDV2 stops; it does not reverse (rows 2..Np are its standstill plus l2)."""
    e = MPC.secondary_collision_rows(FOLLOWER, np.array([[-20.0, 2.0]]), np.array([SC.limits.d_max_mps2]))
    t_stop = 2.0 / -SC.limits.d_max_mps2
    np.testing.assert_allclose(e[0, 1:], -20.0 + 2.0 * t_stop / 2 + SC.safety.l2_m)


def test_secondary_rows_follow_the_far_chdvs_response_and_plan() -> None:
    """The far CHDV's best response at its own limit (an inactive FHDV2 brakes less: the row is nearer to
    FHDV1's position), and where it plans to be, where that is known."""
    far0 = np.array([[-20.0, 30.0], [-20.0, 30.0]])
    e = MPC.secondary_collision_rows(FOLLOWER, far0, np.array([-5.08, -1.16]))
    assert np.all(e[1] > e[0])  # braking less, FHDV2 is further ahead: FHDV1 must stay further ahead too
    np.testing.assert_allclose(e[1], -20.0 + 30.0 * MPC.k_t - 0.5 * 1.16 * MPC.k_t**2 + SC.safety.l2_m)
    plan = np.vstack([np.full(MPC.Np, np.nan), -25.0 + 28.0 * MPC.k_t])
    got = MPC.secondary_collision_rows(FOLLOWER, far0, np.array([-5.08, -1.16]), plan)
    np.testing.assert_array_equal(got[0], e[0])  # no plan known: the best response
    np.testing.assert_allclose(got[1], plan[1] + SC.safety.l2_m)
    leader = MPC.secondary_collision_rows(-1, np.array([[20.0, 30.0]]), np.array([1.16]))
    np.testing.assert_allclose(leader[0], 20.0 + 30.0 * MPC.k_t + 0.5 * 1.16 * MPC.k_t**2 - SC.safety.l2_m)


APART = 2 * SC.vehicle.buffer_radius_m + SC.controller.circle_margin_m


def test_same_lane_rows_keep_the_near_chdvs_apart() -> None:
    """FHDV1 8 m behind PHDV1 at the same speed: each keeps to its side of their midpoint by half of
    2R + margin."""
    x_f, x_p = np.array([[0.0, 30.0]]), np.array([[8.0, 30.0]])
    f = near("FHDV1", x_f, other0=x_p).bounds[Rows.SAME_LANE]
    p = near("PHDV1", x_p, other0=x_f).bounds[Rows.SAME_LANE]
    np.testing.assert_allclose(p - f, APART)
    np.testing.assert_allclose(0.5 * (f + p)[0], 4.0 + 30.0 * MPC.k_t)


def test_fhdv1_keeps_out_of_the_buffer_of_phdv1_holding_its_speed() -> None:
    """A faster FHDV1 does not count on PHDV1 keeping its half: once their constant-speed paths come
    within 2R + m, FHDV1's row is 2R + m behind PHDV1's path; PHDV1's row stays the midpoint's."""
    x_f, x_p = np.array([[0.0, 35.0]]), np.array([[8.0, 30.0]])
    f = near("FHDV1", x_f, other0=x_p).bounds[Rows.SAME_LANE][0]
    p = near("PHDV1", x_p, other0=x_f).bounds[Rows.SAME_LANE][0]
    leader = 8.0 + 30.0 * MPC.k_t
    mid = 0.5 * (8.0 + 65.0 * MPC.k_t)
    np.testing.assert_allclose(f, np.minimum(mid - APART / 2, leader - APART))
    closing = 8.0 - 5.0 * MPC.k_t < APART  # where the paths come within 2R + m
    assert closing.any() and not closing.all()
    np.testing.assert_allclose(f[closing], leader[closing] - APART)
    np.testing.assert_allclose(p, mid + APART / 2)
    assert np.all(f <= leader - APART + 1e-12)


def test_tracking_never_closes_a_larger_gap() -> None:
    tcav = tcav_prediction(a=0.0, lateral=False)
    # PHDV1 far ahead at the TCAV's speed: it must not brake back toward the TCAV
    pb = near("PHDV1", [40.0, 30.0], tcav)
    np.testing.assert_allclose(pb.x_track, 40.0 + 30.0 * MPC.k_t[None, :])  # it tracks cruising
    _, sol = solve(pb)
    assert sol.solved[0] and np.all(sol.x[0, :NC] >= -1e-6)
    # FHDV1 far behind: it must not speed up to close the gap
    pb = near("FHDV1", [-40.0, 30.0], tcav)
    _, sol = solve(pb)
    assert sol.solved[0] and np.all(sol.x[0, :NC] <= 1e-6)
    # but a near CHDV too close tracks the gap it needs
    pb = near("FHDV1", [-3.0, 30.0], tcav)
    gap = required_gap_m(SC.safety.l1_m, SC.vehicle.buffer_radius_m, SC.controller.circle_margin_m)
    np.testing.assert_allclose(pb.x_track, tcav[0] - gap - SC.controller.tracking_extra_gap_m)


def test_far_chdv_keeps_l2_from_its_near_chdv() -> None:
    """FHDV2 behind a braking FHDV1: its position rows are FHDV1's predicted positions less the l2 gap."""
    t = MPC.k_t[None, :]
    near_x, near_v = 10.0 + 30.0 * t - 2.0 * t**2, 30.0 - 4.0 * t
    x0 = np.array([[-5.0, 30.0]])
    pb = MPC.far_problems(
        "FHDV2", FOLLOWER, np.arange(1), np.array([ACTIVE]), x0, (near_x, near_v),
        (np.array([SC.limits.d_max_mps2]), np.array([SC.limits.a_max_mps2])), np.zeros(1),
    )  # fmt: skip
    assert pb.rows == (Rows.POSITION, Rows.VELOCITY)
    np.testing.assert_allclose(pb.bounds[Rows.POSITION], near_x - SC.safety.l2_m)
    sol = solve_ladder(MPC, NativePiqp(), pb, PROFILES, 0, 1, True)
    assert sol.level[0] == 0
    assert np.all(sol.x <= near_x - SC.safety.l2_m + 1e-6)
    assert np.all(sol.v <= near_v + 1e-6)  # not faster than the one ahead


# ---- the ladder ------------------------------------------------------------------------------------------


def test_relaxation_ladder_is_always_solvable_at_level_2() -> None:
    pb = near("PHDV1", [2.0, 20.0])  # 2 m ahead of a TCAV 10 m/s faster: hopeless
    sol = solve_ladder(MPC, NativePiqp(), pb, PROFILES, 0, 2, fallback=False)
    assert sol.level[0] == 2
    assert (sol.failed[0], sol.solved[0]) == (2, 1)  # levels 0 and 1 failed
    assert sol.last_status[0] is QPStatus.SOLVED
    assert MPC.clearance(pb, sol.x)[0] < 0.0  # the gap is predicted violated, softly
    assert score(MPC, [pb], [sol])[0] < 0.0
    assert MPC.lane_clearance(pb, sol.x)[0] >= -1e-6  # the hard rows still hold


def test_without_fallback_an_unsolved_row_is_level_minus_1() -> None:
    pb = near("PHDV1", [2.0, 20.0])
    sol = solve_ladder(MPC, NativePiqp(), pb, PROFILES, 0, 1, fallback=False)
    assert sol.level[0] == -1 and np.isnan(sol.U).all() and np.isnan(sol.x).all() and np.isnan(sol.slack0[0])
    assert sol.last_status[0] is QPStatus.INFEASIBLE and sol.notes == {}  # infeasible: a result, no note
    with_fallback = solve_ladder(MPC, NativePiqp(), pb, PROFILES, 0, 1, fallback=True)
    assert with_fallback.level[0] == 3 and with_fallback.slack0[0] == 0.0
    np.testing.assert_array_equal(with_fallback.U, fallback_inputs(MPC, pb, np.arange(1))[:, None].repeat(NC, 1))


def test_fallback_picks_the_candidate_with_the_largest_clearance() -> None:
    """Hand-made rows (TCAV cruising at 30 m/s from x = 0 in its own lane, waiting), one batch:

    0. FHDV1 3 m behind at 35 m/s, nothing behind it: brake;
    1. the same, and FHDV2 10.5 m behind it 3 m/s faster (l2 = 10 m): braking and holding would take
       FHDV1 within l2 of a fully braking FHDV2, a collision course that outranks the gap the TCAV will
       need: accelerate;
    2. the same, FHDV2 1 m/s faster: only braking would; of what is left, holding keeps the TCAV's gap best.

    With the TCAV already in the CHDVs' lane, its gap is a vehicle there too: the worst of the two
    clearances comes first, and FHDV1 does not escape FHDV2 into the TCAV (it brakes in all three).
    """
    tcav = tcav_prediction(a=0.0, lateral=False, k=3)
    waiting = (tcav[0], tcav[1], np.full_like(tcav[2], LANE_Y - SC.road.lane_width_m))
    x0 = np.array([[-3.0, 35.0]] * 3)
    far0 = np.array([[-3.0 - FAR, 35.0], [-13.5, 38.0], [-13.5, 36.0]])
    pb = near("FHDV1", x0, waiting, far0=far0)
    assert pb.tcav_in_lane is not None and not pb.tcav_in_lane.any()
    u = fallback_inputs(MPC, pb, np.arange(3))
    np.testing.assert_array_equal(u, [SC.limits.d_max_mps2, SC.limits.a_max_mps2, 0.0])
    tcav = (tcav[0], tcav[1], np.full_like(tcav[2], LANE_Y))
    in_lane = near("FHDV1", x0, tcav, far0=far0)
    assert in_lane.tcav_in_lane is not None and in_lane.tcav_in_lane.all()
    np.testing.assert_array_equal(fallback_inputs(MPC, in_lane, np.arange(3)), [SC.limits.d_max_mps2] * 3)
    # alone, row by row, the same
    for r in range(3):
        np.testing.assert_array_equal(fallback_inputs(MPC, pb, np.array([r])), u[r : r + 1])
    # PHDV1 3 m ahead at 25 m/s, nothing ahead: accelerate
    pb = near("PHDV1", [3.0, 25.0], (tcav[0][:1], tcav[1][:1], tcav[2][:1]))
    np.testing.assert_array_equal(fallback_inputs(MPC, pb, np.arange(1)), [SC.limits.a_max_mps2])


# ---- the jerk term ---------------------------------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(u_prev=st.floats(-5.0, 5.0), gap=st.floats(8.0, 30.0), level=st.sampled_from([0, 1, 2]))
def test_applied_input_term_adds_w_jerk_times_first_step_squared(u_prev: float, gap: float, level: int) -> None:
    """With the previous input, the cost gains exactly w_jerk (u_1 - u_prev)^2 (less its constant)."""
    plain = cast_one(near("FHDV1", [-gap, 30.0], mpc=PLAIN), level, PLAIN)
    jerk = cast_one(near("FHDV1", [-gap, 30.0], u_prev=u_prev), level)
    w = SC.weights.jerk
    dP = jerk.structure.P - plain.structure.P
    expected = np.zeros_like(dP)
    expected[0, 0] = 2 * w
    np.testing.assert_allclose(dP, expected, atol=1e-12)
    dq = jerk.q[0] - plain.q[0]
    np.testing.assert_allclose(dq, np.eye(len(dq))[0] * (-2 * w * u_prev), atol=1e-9)
    rng = np.random.default_rng(0)
    for _ in range(5):
        z = rng.normal(size=plain.structure.n)

        def cost(g: QPGroup, z: np.ndarray = z) -> float:
            return float(0.5 * z @ g.structure.P @ z + g.q[0] @ z)

        assert cost(jerk) - cost(plain) == pytest.approx(w * (z[0] - u_prev) ** 2 - w * u_prev**2, abs=1e-8)


def test_applied_input_term_needs_the_switch_and_a_weight() -> None:
    assert near("FHDV1", [-20.0, 30.0], u_prev=1.0).u_prev is not None
    assert near("FHDV1", [-20.0, 30.0], u_prev=1.0, mpc=PLAIN).u_prev is None
    weightless = ChdvMpc(replace(SC, weights=Weights(jerk=0.0)))
    assert near("FHDV1", [-20.0, 30.0], u_prev=1.0, mpc=weightless).u_prev is None


def test_applied_input_pulls_the_first_input_towards_it() -> None:
    _, free = solve(near("FHDV1", [-20.0, 30.0], mpc=PLAIN), mpc=PLAIN)
    assert free.solved[0]
    u_prev = float(free.x[0, 0]) - 3.0
    _, held = solve(near("FHDV1", [-20.0, 30.0], u_prev=u_prev))
    assert held.solved[0]
    assert abs(held.x[0, 0] - u_prev) < abs(free.x[0, 0] - u_prev)


# ---- the cast --------------------------------------------------------------------------------------------


def test_rows_of_two_profiles_become_two_groups_with_their_bounds() -> None:
    codes = [ACTIVE, INACTIVE, ACTIVE, INACTIVE]
    x0 = np.array([[-10.0, 30.0], [-12.0, 31.0], [-14.0, 29.0], [-16.0, 30.5]])
    pb = near("FHDV1", x0, tcav_prediction(k=4), profile=codes)
    act, ina = PROFILES
    for level in (0, 1, 2):
        groups = MPC.cast(pb, np.arange(4), level, PROFILES)
        assert len(groups) == 2
        (sel_a, ga), (sel_i, gi) = sorted(groups, key=lambda g: int(g[0][0]))
        np.testing.assert_array_equal(sel_a, [0, 2])
        np.testing.assert_array_equal(sel_i, [1, 3])
        assert list(ga.owners) == [0, 2] and list(gi.owners) == [1, 3]
        nv_a, nv_i = (NP, NP) if level >= 1 else (0, NC)
        npos = NP if level == 2 else 0
        for g, prof, nv in ((ga, act, nv_a), (gi, ina, nv_i)):
            key = g.structure.key
            assert (key.velocity_slacks, key.position_slacks) == (nv, npos)  # type: ignore[attr-defined]
            np.testing.assert_array_equal(g.lb, [prof.d_max_mps2] * NC + [0.0] * (nv + npos))
            np.testing.assert_array_equal(g.ub, [prof.a_max_mps2] * NC + [np.inf] * (nv + npos))
            assert g.q.shape == (2, NC + nv + npos) and g.h.shape == (2, 4 * NP)
    # a subset of the rows: the positions are within that subset
    groups = MPC.cast(pb, np.array([3, 1]), 0, PROFILES)
    assert len(groups) == 1
    np.testing.assert_array_equal(groups[0][0], [0, 1])
    assert list(groups[0][1].owners) == [3, 1]


def test_level_2_clips_an_empty_input_range() -> None:
    odd = CooperationProfile("odd", "hard", d_max_mps2=1.0, a_max_mps2=0.5)  # lo > hi
    key = cast_one(near("FHDV1", [-10.0, 30.0]), 2).structure.key
    lb, ub = MPC.input_bounds(key, odd, clip=True)  # type: ignore[arg-type]
    assert np.all(lb <= ub)
    np.testing.assert_array_equal(lb[:NC], 0.5)
    lb, ub = MPC.input_bounds(key, odd, clip=False)  # type: ignore[arg-type]
    np.testing.assert_array_equal(lb[:NC], 1.0)


def test_equal_structure_keys_share_the_structure() -> None:
    a = cast_one(near("FHDV1", [-10.0, 30.0]), 1)
    b = cast_one(near("FHDV1", [-20.0, 25.0]), 1)
    assert a.structure is b.structure
    assert not a.structure.P.flags.writeable and not a.structure.G.flags.writeable


# ---- batches ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NearRow:
    """One run's near CHDV (``side``), its TCAV (speed, acceleration, on its way or not), far and other CHDVs."""

    side: int
    x0: tuple[float, float]
    tcav: tuple[float, float, bool]
    far0: tuple[float, float]
    other0: tuple[float, float]
    profile: int
    u_prev: float


@st.composite
def near_rows(draw: st.DrawFn) -> NearRow:
    """Anything from easy to hopeless."""
    s = draw(st.sampled_from([FOLLOWER, LEADER]))
    v = draw(st.floats(15.0, 35.0))
    return NearRow(
        side=s,
        x0=(-s * draw(st.floats(1.0, 30.0)), v + draw(st.floats(-5.0, 5.0))),
        tcav=(draw(st.floats(15.0, 35.0)), draw(st.sampled_from([0.0, 3.024])), draw(st.booleans())),
        far0=(-s * draw(st.floats(12.0, 60.0)), v + draw(st.floats(-5.0, 5.0))),
        other0=(s * draw(st.floats(5.0, 40.0)), v + draw(st.floats(-5.0, 5.0))),
        profile=draw(st.sampled_from([ACTIVE, INACTIVE])),
        u_prev=draw(st.floats(-5.0, 5.0)),
    )


def problems_of(rows: list[NearRow], role: str) -> Problems:
    tc = [tcav_prediction(*r.tcav) for r in rows]
    tx, tv, ty = (np.concatenate([t[i] for t in tc]) for i in range(3))
    return near(
        role,
        np.array([r.x0 for r in rows]),
        (tx, tv, ty),
        profile=[r.profile for r in rows],
        far0=np.array([r.far0 for r in rows]),
        other0=np.array([r.other0 for r in rows]),
        u_prev=np.array([r.u_prev for r in rows]),
    )


def assert_same_solution(batch: Solutions, i: int, alone: Solutions) -> None:
    for name in ("U", "x", "v", "slack0", "level", "last_status", "solved", "failed"):
        a, b = getattr(batch, name)[i], getattr(alone, name)[0]
        assert np.array_equal(a, b, equal_nan=name not in ("level", "last_status", "solved", "failed")), name
    assert batch.notes.get(i, []) == alone.notes.get(0, [])


@pytest.mark.parametrize("backend", ["piqp", "daqp"])
@settings(max_examples=12, deadline=None)
@given(rows=st.lists(near_rows(), min_size=2, max_size=6))
def test_a_runs_solution_is_the_same_bit_for_bit_in_any_batch(backend: str, rows: list[NearRow]) -> None:
    for role, side in (("FHDV1", FOLLOWER), ("PHDV1", LEADER)):
        mine = [r for r in rows if r.side == side]
        if not mine:
            continue
        pb = problems_of(mine, role)
        batch = solve_ladder(MPC, make_backend(backend), pb, PROFILES, 0, 2, True)
        for i, r in enumerate(mine):
            alone = solve_ladder(MPC, make_backend(backend), problems_of([r], role), PROFILES, 0, 2, True)
            assert_same_solution(batch, i, alone)
        # and the QPs themselves: each row's q and h as when cast alone
        for level in (0, 2):
            for _, g in MPC.cast(pb, np.arange(len(mine)), level, PROFILES):
                for j, run in enumerate(g.owners):  # row j of the group: that run's
                    one = cast_one(problems_of([mine[run]], role), level)
                    assert one.structure is g.structure
                    assert np.array_equal(g.q[j], one.q[0]) and np.array_equal(g.h[j], one.h[0])


def test_solutions_meet_their_rows() -> None:
    """Whatever level a row needed, its inputs meet the QP it was solved at (checked here again)."""
    rng = np.random.default_rng(7)
    k = 12
    x0 = np.stack([rng.uniform(-25.0, -4.0, k), rng.uniform(25.0, 35.0, k)], axis=1)
    pb = near("FHDV1", x0, tcav_prediction(k=k), profile=list(rng.integers(0, 2, k)))
    sol = solve_ladder(MPC, NativePiqp(), pb, PROFILES, 0, 2, True)
    assert {0, 2} <= set(sol.level.tolist()) <= {0, 1, 2}  # easy rows and hopeless ones, all solved
    for lv in np.unique(sol.level).tolist():
        rows = np.flatnonzero(sol.level == lv)
        backend = NativePiqp()
        for sel, g in MPC.cast(pb, rows, lv, PROFILES):
            again = solve_group(backend, g)
            for j, pos in enumerate(sel.tolist()):  # row j of the group: rows[pos]
                np.testing.assert_array_equal(again.x[j, :NC], sol.U[rows[pos]])  # a fresh solver, the same bits
                assert max_violation(g.structure.G, g.h[j], g.lb, g.ub, again.x[j]) <= 1e-6
