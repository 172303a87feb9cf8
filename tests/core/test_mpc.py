"""The CHDV MPCs (eqs. 9-19) one QP at a time: constraints, slacks, tracking."""

from __future__ import annotations

import numpy as np
import pytest
from core_helpers import scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from cavlc.core.mpc import ChdvMpc, circle_separation, secondary_collision_bounds
from cavlc.core.qp import QP, QPSolver, constraint_residual

SC = scenario()
MPC = ChdvMpc(SC)
SOLVER = QPSolver("piqp")


def tcav_prediction(v: float = 30.0, a: float = 3.024, lateral: bool = True) -> tuple[np.ndarray, ...]:
    t = MPC.k_t
    x = v * t + 0.5 * a * t**2
    y = np.linspace(0.5, 2.5, 5) if lateral else np.zeros(5)
    return x, v + a * t, y


@settings(max_examples=40, deadline=None)
@given(gap=st.floats(6.0, 30.0), dv=st.floats(-4.0, 4.0), role=st.sampled_from(["FHDV1", "PHDV1"]))
def test_inactive_velocity_violations_stay_within_the_slack(gap: float, dv: float, role: str) -> None:
    prof = SC.profile("inactive")
    xT, vT, yT = tcav_prediction()
    s = 1 if role == "FHDV1" else -1
    x0 = np.array([-s * gap, 30.0 + dv])
    pb = MPC.near_problem(role, prof, x0, xT, vT, yT, 3.7)
    qp, nv, _ = MPC.to_qp(pb, 0)
    assert nv == MPC.Nc  # soft over 1..Nc, hard at Np
    r = SOLVER.solve(qp)
    if r.x is None:
        return
    assert constraint_residual(qp, r.x) <= 1e-6
    U, delta = r.x[: MPC.Nc], r.x[MPC.Nc :]
    assert np.all(delta >= -1e-8)
    _, v = MPC.predict(x0, U)
    violation = s * (v - pb.vel_bound_mps)  # FHDV faster / PHDV slower than its (reachable) reference
    assert np.all(violation[: MPC.Nc] <= delta + 1e-6)
    assert violation[-1] <= 1e-6
    assert np.all(prof.d_max_mps2 - 1e-8 <= U) and np.all(prof.a_max_mps2 + 1e-8 >= U)


def test_active_rows_are_hard_and_full_range() -> None:
    prof = SC.profile("active")
    xT, vT, yT = tcav_prediction()
    pb = MPC.near_problem("PHDV1", prof, np.array([15.0, 31.0]), xT, vT, yT, 3.7)
    qp, nv, npos = MPC.to_qp(pb, 0)
    assert (nv, npos) == (0, 0)
    r = SOLVER.solve(qp)
    assert r.x is not None
    x, v = MPC.predict(pb.x0, r.x)
    assert np.all(v >= vT - 1e-6)
    assert np.all(x >= pb.pos_bound_m - 1e-6)


def test_buffer_circle_rows_keep_circles_apart() -> None:
    prof = SC.profile("active")
    xT, vT, yT = tcav_prediction()
    pb = MPC.near_problem("FHDV1", prof, np.array([-9.0, 30.0]), xT, vT, yT, 3.7)
    r = SOLVER.solve(MPC.to_qp(pb, 0)[0])
    assert r.x is not None
    x, _ = MPC.predict(pb.x0, r.x)
    dist = np.hypot(xT - x, yT - 3.7)
    assert np.all(dist > 2 * SC.vehicle.buffer_radius_m)  # neither intersect nor touch
    assert np.all(xT - x >= SC.safety.l1_m - 1e-9)


def test_circle_separation() -> None:
    sep = circle_separation(np.array([0.0, 3.7, 6.0, 7.0]), 3.0, 0.05)
    np.testing.assert_allclose(sep, [6.05, np.sqrt(36 - 3.7**2) + 0.05, 0.0, 0.0])


def test_secondary_collision_bounds_match_eqs_13_4_and_14_4() -> None:
    # FHDV1 10.5 m ahead of FHDV2, same speed: it may brake only so much that FHDV2 can keep l2 = 10 m
    lo, hi = secondary_collision_bounds(1, np.array([0.0, 30.0]), np.array([-10.5, 30.0]), 10.0, 0.2, -5.08, 5.08)
    assert np.isclose(lo, 2 * (10.0 - 10.5) / 0.04 - 5.08) and hi == np.inf
    lo, hi = secondary_collision_bounds(-1, np.array([0.0, 30.0]), np.array([10.5, 30.0]), 10.0, 0.2, -5.08, 5.08)
    assert np.isclose(hi, 5.08 + 2 * (10.5 - 10.0) / 0.04) and lo == -np.inf


def test_tracking_never_closes_a_larger_gap() -> None:
    prof = SC.profile("active")
    xT, vT, yT = tcav_prediction(a=0.0, lateral=False)
    # PHDV1 far ahead at the TCAV's speed: it must not brake back toward the TCAV
    pb = MPC.near_problem("PHDV1", prof, np.array([40.0, 30.0]), xT, vT, yT, 3.7)
    r = SOLVER.solve(MPC.to_qp(pb, 0)[0])
    assert r.x is not None and np.all(r.x >= -1e-6)
    # FHDV1 far behind: it must not speed up to close the gap
    pb = MPC.near_problem("FHDV1", prof, np.array([-40.0, 30.0]), xT, vT, yT, 3.7)
    r = SOLVER.solve(MPC.to_qp(pb, 0)[0])
    assert r.x is not None and np.all(r.x <= 1e-6)


def test_relaxation_ladder_is_always_solvable_at_level_2() -> None:
    prof = SC.profile("active")
    xT, vT, yT = tcav_prediction()
    pb = MPC.near_problem("PHDV1", prof, np.array([2.0, 20.0]), xT, vT, yT, 3.7)  # hopeless
    sol = MPC.solve(pb, SOLVER)
    assert sol.level == 2
    assert [lvl for lvl, _ in sol.attempts] == [0, 1, 2]
    assert MPC.clearance(pb, sol.x_m) < 0.0


@settings(max_examples=30, deadline=None)
@given(u_prev=st.floats(-5.0, 5.0), gap=st.floats(8.0, 30.0))
def test_applied_input_term_is_w_jerk_times_first_step_squared(u_prev: float, gap: float) -> None:
    """With the previous input, the cost gains exactly w_jerk (u_1 - u_prev)^2 (up to a constant)."""
    from dataclasses import replace

    xT, vT, yT = tcav_prediction()
    base = MPC.near_problem("FHDV1", SC.profile("active"), np.array([-gap, 30.0]), xT, vT, yT, 3.7)
    qp0, _, _ = MPC.to_qp(base, 0)
    qp1, _, _ = MPC.to_qp(replace(base, u_prev_mps2=u_prev), 0)
    w = SC.weights.jerk
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.normal(size=qp0.q.shape)

        def cost(qp: QP, x: np.ndarray = x) -> float:
            return float(0.5 * x @ qp.P @ x + qp.q @ x)

        assert cost(qp1) - cost(qp0) == pytest.approx(w * (x[0] - u_prev) ** 2 - w * u_prev**2, abs=1e-9)


def test_applied_input_pulls_the_first_input_towards_it() -> None:
    from dataclasses import replace

    xT, vT, yT = tcav_prediction()
    pb = MPC.near_problem("FHDV1", SC.profile("active"), np.array([-20.0, 30.0]), xT, vT, yT, 3.7)
    free = SOLVER.solve(MPC.to_qp(pb, 0)[0]).x
    assert free is not None
    u_prev = float(free[0]) - 3.0
    held = SOLVER.solve(MPC.to_qp(replace(pb, u_prev_mps2=u_prev), 0)[0]).x
    assert held is not None
    assert abs(held[0] - u_prev) < abs(free[0] - u_prev)
