"""The TCAV planner (eqs. 1-3): boundary conditions, rollover bound, no receding end point."""

from __future__ import annotations

import math

import numpy as np
from core_helpers import scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from cavlc.core.loop import run_scenario
from cavlc.core.planner import (
    PlannerParams,
    Pose,
    cubic_coefficients,
    peak_lateral_acceleration,
    plan_lane_change,
    rollover_free_length,
)
from cavlc.core.safety import check_trace

A_LAT = 6.958
PARAMS = PlannerParams(tau_s=0.2, Np=5, a_lat_max_mps2=A_LAT, end_gap_m=6.05)


@settings(max_examples=80, deadline=None)
@given(theta=st.floats(-0.3, 0.3), x_e=st.floats(1.0, 300.0), y_e=st.floats(-8.0, 8.0))
def test_cubic_meets_its_four_boundary_conditions(theta: float, x_e: float, y_e: float) -> None:
    c1, c2, c3 = cubic_coefficients(math.tan(theta), x_e, y_e)

    def y(x: float) -> float:
        return c1 * x + c2 * x**2 + c3 * x**3

    def dy(x: float) -> float:
        return c1 + 2 * c2 * x + 3 * c3 * x**2

    assert y(0.0) == 0.0
    assert math.isclose(dy(0.0), math.tan(theta), abs_tol=1e-12)
    assert math.isclose(y(x_e), y_e, abs_tol=1e-9 * max(1.0, abs(y_e)))
    assert math.isclose(dy(x_e), 0.0, abs_tol=1e-9)


def test_eq2_is_the_peak_for_a_straight_start_at_constant_speed() -> None:
    v, ye = 30.0, 3.7
    xf = rollover_free_length(v, ye, A_LAT)
    assert math.isclose(float(peak_lateral_acceleration(0.0, xf, ye, v, 0.0)[0]), A_LAT, rel_tol=1e-9)


@settings(max_examples=150, deadline=None)
@given(
    theta=st.floats(-0.2, 0.2),
    x_e=st.lists(st.floats(1.0, 250.0), min_size=1, max_size=6),
    y_e=st.floats(-7.4, 7.4),
    v=st.floats(0.5, 40.0),
    a=st.floats(-8.0, 3.0),
)
def test_peak_lateral_acceleration_is_the_max_along_the_path(
    theta: float, x_e: list[float], y_e: float, v: float, a: float
) -> None:
    """Against a dense brute-force grid over the part driven (to the end, or to where braking stops)."""
    xe = np.array(x_e)
    got = peak_lateral_acceleration(math.tan(theta), xe, y_e, v, a)
    for k, x_end in enumerate(xe):
        c1, c2, c3 = cubic_coefficients(math.tan(theta), float(x_end), y_e)
        x_stop = math.inf if a >= 0 else v * v / (-2 * a)
        x = np.linspace(0.0, min(float(x_end), x_stop), 20001)
        ydd = (2 * c2 + 6 * c3 * x) * np.maximum(v * v + 2 * a * x, 0.0) + (c1 + 2 * c2 * x + 3 * c3 * x * x) * a
        brute = float(np.max(np.abs(ydd)))
        # the grid may miss the exact peak by a little; the method may not miss it at all
        assert got[k] >= brute * (1 - 1e-12) - 1e-12
        assert got[k] <= brute * (1 + 1e-3) + 1e-9


@settings(max_examples=40, deadline=None)
@given(v=st.floats(10.0, 40.0), a=st.floats(0.0, 3.024), theta=st.floats(0.0, 0.1))
def test_plan_respects_the_lateral_bound_along_its_speed_profile(v: float, a: float, theta: float) -> None:
    plan = plan_lane_change(Pose(0.0, 0.0, v, theta), 3.7, a, PARAMS)
    assert plan.path is not None
    # brute force on a fine time grid along the speed profile the TCAV will have
    t = np.linspace(0.0, plan.end_time_s, 4001)
    x = v * t + 0.5 * a * t**2
    y = plan.path.y_at(x)
    ydd = np.gradient(np.gradient(y, t), t)
    assert np.max(np.abs(ydd[5:-5])) <= A_LAT * 1.01
    # and it is longer than eq. 2 taken at the *starting* speed when accelerating
    if a > 0.5 and theta == 0.0:
        assert plan.path.length_m > rollover_free_length(v, 3.7, A_LAT)


def test_end_point_does_not_recede_when_replanning() -> None:
    from cavlc.core.planner import advance

    pose = Pose(0.0, 0.0, 30.0, 0.0)
    plan = plan_lane_change(pose, 3.7, 3.024, PARAMS)
    assert plan.path is not None
    end = plan.path.end_x_m
    for _ in range(30):
        pose = advance(pose, plan.path, 3.024, 0.2)
        if abs(pose.y_m - 3.7) < 1e-9:
            break
        plan = plan_lane_change(pose, 3.7, 3.024, PARAMS, previous_end_x_m=end)
        assert plan.path is not None
        assert plan.path.end_x_m <= end + 1e-9
        end = plan.path.end_x_m
    assert abs(pose.y_m - 3.7) < 1e-9


def test_window_empty_when_phdv1_too_close() -> None:
    plan = plan_lane_change(Pose(0.0, 0.0, 30.0), 3.7, 3.024, PARAMS, fhdv1=(-20.0, 30.0), phdv1=(3.0, 30.0))
    assert not plan.window_ok
    plan = plan_lane_change(Pose(0.0, 0.0, 30.0), 3.7, 3.024, PARAMS, fhdv1=(-20.0, 30.0), phdv1=(20.0, 30.0))
    assert plan.window_ok


def test_realised_path_respects_the_lateral_bound() -> None:
    for seed in range(4):
        sc = scenario(2, "active", seed=seed)
        res = run_scenario(sc)
        cols = res.trace_columns()
        assert check_trace(cols, sc).ok
        tcav = cols["role"] == "TCAV"
        y = cols["y"][tcav]
        ydd = np.diff(y, 2) / sc.timing.step_s**2
        assert np.max(np.abs(ydd)) <= sc.limits.a_lat_max_mps2 * (1 + 1e-6)
