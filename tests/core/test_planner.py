"""The TCAV planner (eqs. 1-3), batched over runs: boundary conditions, rollover bound, no receding end
point, the window, and a run's plan independent of the batch it is planned in."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest
from core_helpers import scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from cavlc.core.loop import run_scenario
from cavlc.core.planner import (
    PlannerParams,
    Plans,
    Window,
    advance,
    cubic_coefficients,
    distance_travelled,
    follow_path,
    hold_lane,
    peak_lateral_acceleration,
    plan_lane_change,
    rollover_free_length,
    time_to_travel,
)
from cavlc.core.safety import check_trace

A_LAT = 6.958  # a_s^r [m/s^2]
A_LC = 3.024  # a_max^L [m/s^2]
LANE_W = 3.7  # [m]
TAU = 0.2  # [s]
PARAMS = PlannerParams(tau_s=TAU, Np=5, a_lat_max_mps2=A_LAT, end_gap_m=6.05)


def arr(*v: float) -> np.ndarray:
    return np.array(v, dtype=np.float64)


def plan_one(
    v: float,
    accel: float,
    heading: float = 0.0,
    x: float = 0.0,
    y: float = 0.0,
    y_target: float = LANE_W,
    window: Window | None = None,
    prev_end: float = math.nan,
) -> Plans:
    """One run's plan (a batch of one)."""
    return plan_lane_change(
        arr(x), arr(y), arr(v), arr(heading), arr(y_target), arr(accel), PARAMS, window, arr(prev_end)
    )


def window_one(fhdv1_x: float, fhdv1_v: float, phdv1_x: float, phdv1_v: float) -> Window:
    return Window(arr(fhdv1_x), arr(fhdv1_v), arr(phdv1_x), arr(phdv1_v))


# ---- the cubic and its lateral acceleration ----------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-0.3, 0.3), st.floats(1.0, 300.0), st.floats(-8.0, 8.0)),
        min_size=1,
        max_size=8,
    )
)
def test_cubic_meets_its_four_boundary_conditions(cases: list[tuple[float, float, float]]) -> None:
    theta, x_e, y_e = (np.array(c) for c in zip(*cases, strict=True))
    tan = np.tan(theta)
    c1, c2, c3 = cubic_coefficients(tan, x_e, y_e)

    def y(x: np.ndarray) -> np.ndarray:
        return np.asarray(c1 * x + c2 * x**2 + c3 * x**3)

    def dy(x: np.ndarray) -> np.ndarray:
        return np.asarray(c1 + 2 * c2 * x + 3 * c3 * x**2)

    zero = np.zeros_like(x_e)
    np.testing.assert_array_equal(y(zero), 0.0)
    np.testing.assert_allclose(dy(zero), tan, atol=1e-12)
    np.testing.assert_allclose(y(x_e), y_e, atol=1e-9 * max(1.0, float(np.max(np.abs(y_e)))))
    np.testing.assert_allclose(dy(x_e), 0.0, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(v=st.floats(1.0, 45.0), y_e=st.floats(0.5, 8.0), sign=st.sampled_from([-1.0, 1.0]))
def test_eq2_is_the_peak_for_a_straight_start_at_constant_speed(v: float, y_e: float, sign: float) -> None:
    ye = arr(sign * y_e)
    xf = rollover_free_length(arr(v), ye, A_LAT)
    np.testing.assert_allclose(xf, v * math.sqrt(6 * y_e / A_LAT), rtol=1e-12)
    peak = peak_lateral_acceleration(arr(0.0), xf, ye, arr(v), arr(0.0))
    np.testing.assert_allclose(peak, A_LAT, rtol=1e-9)


@settings(max_examples=120, deadline=None)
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
    tan = math.tan(theta)
    # broadcast: one run's candidates (1, n) against its scalars (1, 1)
    got = peak_lateral_acceleration(arr(tan)[:, None], xe[None, :], arr(y_e)[:, None], arr(v)[:, None], arr(a)[:, None])
    assert got.shape == (1, len(xe))
    for k, x_end in enumerate(xe):
        c1, c2, c3 = (float(c[0]) for c in cubic_coefficients(arr(tan), arr(x_end), arr(y_e)))
        x_stop = math.inf if a >= 0 else v * v / (-2 * a)
        x = np.linspace(0.0, min(float(x_end), x_stop), 20001)
        ydd = (2 * c2 + 6 * c3 * x) * np.maximum(v * v + 2 * a * x, 0.0) + (c1 + 2 * c2 * x + 3 * c3 * x * x) * a
        brute = float(np.max(np.abs(ydd)))
        # the grid may miss the exact peak by a little; the method may not miss it at all
        assert got[0, k] >= brute * (1 - 1e-12) - 1e-12
        assert got[0, k] <= brute * (1 + 1e-3) + 1e-9


#: accelerations [m/s^2]: none, or one not vanishingly small (time_to_travel's closed form
#: (sqrt(v0^2 + 2 a d) - v0) / a loses digits as a -> 0: 4e-4 s in 5 s at a = 1e-12 m/s^2)
ACCELS = st.one_of(st.just(0.0), st.floats(1e-3, A_LC), st.floats(-5.0, -1e-3))


def test_distance_travelled_stops_a_braking_vehicle() -> None:
    v0, a, t = arr(30.0, 30.0, 10.0, 0.0), arr(2.0, 0.0, -5.0, 1.0), arr(3.0, 3.0, 3.0, 3.0)
    np.testing.assert_allclose(distance_travelled(v0, a, t), [99.0, 90.0, 10.0, 4.5])  # the third stops at 2 s
    assert time_to_travel(arr(10.0), arr(-5.0), arr(10.5))[0] == math.inf  # it stops short of 10.5 m
    assert time_to_travel(arr(0.0), arr(0.0), arr(1.0))[0] == math.inf  # standing


@settings(max_examples=60, deadline=None)
@given(v0=st.floats(0.5, 40.0), a=ACCELS, t=st.floats(0.1, 15.0))
def test_time_to_travel_inverts_distance_travelled(v0: float, a: float, t: float) -> None:
    if a < 0:
        t = min(t, 0.999 * v0 / -a)  # before it stops
    d = distance_travelled(arr(v0), arr(a), arr(t))
    np.testing.assert_allclose(time_to_travel(arr(v0), arr(a), d), t, rtol=1e-9)


def test_time_to_travel_at_a_vanishing_acceleration() -> None:
    d = distance_travelled(arr(10.0), arr(1e-12), arr(5.0))  # 50 m
    np.testing.assert_allclose(time_to_travel(arr(10.0), arr(1e-12), d), 5.0, rtol=1e-9)  # got 5.00044 s


# ---- plans ---------------------------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(v=st.floats(10.0, 40.0), a=ACCELS.filter(lambda a: a >= -2.0), theta=st.floats(0.0, 0.1))
def test_plan_respects_the_lateral_bound_along_its_speed_profile(v: float, a: float, theta: float) -> None:
    plan = plan_one(v, a, heading=theta)
    assert plan.has_path[0]
    assert plan.window_ok[0]  # no window: a rollover-free end point exists
    end_time = float(time_to_travel(arr(v), arr(a), plan.length)[0])
    assert math.isfinite(end_time)
    # brute force on a fine time grid along the speed profile the TCAV will have
    t = np.linspace(0.0, end_time, 4001)
    x = distance_travelled(np.full_like(t, v), np.full_like(t, a), t)
    y = plan.y_at(x[None, :])[0]
    assert abs(y[-1] - LANE_W) < 1e-9  # at the lane centre when the time is up
    ydd = np.gradient(np.gradient(y, t), t)
    assert np.max(np.abs(ydd[5:-5])) <= A_LAT * 1.01


@settings(max_examples=20, deadline=None)
@given(v=st.floats(10.0, 40.0), a=st.floats(0.5, A_LC))
def test_accelerating_plan_is_longer_than_eq2_at_the_starting_speed(v: float, a: float) -> None:
    plan = plan_one(v, a)
    assert plan.length[0] > rollover_free_length(arr(v), arr(LANE_W), A_LAT)[0]


@settings(max_examples=20, deadline=None)
@given(v=st.floats(5.0, 40.0), a=ACCELS.filter(lambda a: a >= -1.0), theta=st.floats(-0.05, 0.1))
def test_end_point_does_not_recede_when_replanning(v: float, a: float, theta: float) -> None:
    x, y, vv, heading = arr(0.0), arr(0.0), arr(v), arr(theta)
    plan = plan_one(v, a, heading=theta)
    assert plan.has_path[0]
    end = float(plan.end_x[0])
    for _ in range(200):
        x, y, vv, heading = advance(x, y, vv, plan, np.array([True]), TAU)
        if abs(y[0] - LANE_W) < 1e-9:
            break
        plan = plan_lane_change(x, y, vv, heading, arr(LANE_W), arr(a), PARAMS, None, arr(end))
        assert plan.has_path[0]
        assert plan.end_x[0] <= end + 1e-9
        end = float(plan.end_x[0])
    assert abs(y[0] - LANE_W) < 1e-9  # it got there, straight
    assert abs(heading[0]) < 1e-9


def test_window_empty_when_phdv1_too_close() -> None:
    too_close = plan_one(30.0, A_LC, window=window_one(-20.0, 30.0, 3.0, 30.0))
    assert too_close.has_path[0] and not too_close.window_ok[0]  # a path, but not one that fits
    fine = plan_one(30.0, A_LC, window=window_one(-20.0, 30.0, 20.0, 30.0))
    assert fine.has_path[0] and fine.window_ok[0]
    T = time_to_travel(arr(30.0), arr(A_LC), fine.length)[0]  # the end point is inside the window then
    assert -20.0 + 30.0 * T + PARAMS.end_gap_m <= fine.end_x[0] <= 20.0 + 30.0 * T - PARAMS.end_gap_m


def test_a_kept_end_point_is_kept_while_admissible_and_replaced_when_not() -> None:
    window = window_one(-20.0, 30.0, 20.0, 30.0)
    fresh = plan_one(30.0, A_LC, window=window)
    later = float(fresh.end_x[0]) + 5.0  # a little further: still rollover-free and in the window
    kept = plan_one(30.0, A_LC, window=window, prev_end=later)
    assert kept.window_ok[0] and kept.end_x[0] == later
    for gone in (500.0, -1.0):  # far beyond PHDV1's end position; behind the TCAV
        replaced = plan_one(30.0, A_LC, window=window, prev_end=gone)
        assert replaced.window_ok[0] and replaced.end_x[0] == fresh.end_x[0]


def test_standing_tcav_gets_no_path() -> None:
    for accel in (0.0, -2.0):  # waiting, or braking while standing
        plan = plan_one(0.0, accel, x=10.0)
        assert not plan.has_path[0]
        np.testing.assert_array_equal(plan.x, 10.0)  # predicted standing, in its lane
        np.testing.assert_array_equal(plan.v, 0.0)
        np.testing.assert_array_equal(plan.y, 0.0)
        x, y, v, heading = advance(arr(10.0), arr(0.0), arr(0.0), plan, np.array([False]), TAU)
        assert (x[0], y[0], v[0], heading[0]) == (10.0, 0.0, 0.0, 0.0)  # it does not reverse


def test_standing_tcav_next_to_a_standing_chdv_plans_without_warnings() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plan = plan_one(0.0, 0.0, window=window_one(-20.0, 0.0, 20.0, 0.0))
    assert not plan.has_path[0]


def test_tcav_already_at_the_target_holds_its_lane() -> None:
    plan = plan_one(30.0, 1.0, y=LANE_W, y_target=LANE_W, window=window_one(-5.0, 30.0, 5.0, 30.0))
    assert not plan.has_path[0]
    assert plan.window_ok[0]  # nothing to fit
    np.testing.assert_array_equal(plan.y, LANE_W)
    t = PARAMS.horizon_s
    np.testing.assert_allclose(plan.x[0], 30.0 * t + 0.5 * t**2)  # at its acceleration
    np.testing.assert_allclose(plan.v[0], 30.0 + t)


def test_hold_lane_and_follow_path() -> None:
    x, y, v = arr(0.0, 50.0), arr(0.0, 3.7), arr(30.0, 20.0)
    held = hold_lane(x, y, v, arr(0.0, -1.0), PARAMS)
    assert not held.has_path.any() and held.window_ok.all()
    np.testing.assert_allclose(
        held.x, [30.0 * PARAMS.horizon_s, 50.0 + 20.0 * PARAMS.horizon_s - 0.5 * PARAMS.horizon_s**2]
    )
    np.testing.assert_array_equal(held.y, [[0.0] * 5, [3.7] * 5])
    path = plan_one(30.0, A_LC)
    braking = follow_path(arr(0.0), arr(30.0), path, arr(-2.0), PARAMS)
    assert braking.has_path[0] and braking.length[0] == path.length[0]  # the same cubic
    np.testing.assert_allclose(braking.v[0], 30.0 - 2.0 * PARAMS.horizon_s)
    np.testing.assert_array_equal(braking.y, path.y_at(braking.x))  # on it, at the new speeds


# ---- batching ------------------------------------------------------------------------------------------------

WIDE = 1e6  # [m] a window this wide is no window


@st.composite
def runs(draw: st.DrawFn) -> dict[str, float]:
    """One run's TCAV pose and near CHDVs: moving or standing, on its lane or on the way, with or without
    a window (a very wide one) and a kept end point."""
    lane = draw(st.sampled_from([0.0, LANE_W]))
    target = draw(st.sampled_from([0.0, LANE_W, 2 * LANE_W]))
    at_target = draw(st.booleans())
    x = draw(st.floats(-100.0, 100.0))
    y = target if at_target else draw(st.one_of(st.just(lane), st.floats(-0.5, 2 * LANE_W + 0.5)))
    heading = 0.0 if at_target else draw(st.one_of(st.just(0.0), st.floats(-0.1, 0.1)))
    v = draw(st.one_of(st.just(0.0), st.floats(0.01, 40.0)))
    accel = draw(st.one_of(st.just(A_LC), ACCELS))
    if draw(st.booleans()):
        f_x, f_v = x - draw(st.floats(0.0, 40.0)), draw(st.floats(0.0, 40.0))
        p_x, p_v = x + draw(st.floats(0.0, 40.0)), draw(st.floats(0.0, 40.0))
    else:
        f_x, f_v, p_x, p_v = -WIDE, 0.0, WIDE, 0.0  # no window
    prev = draw(st.one_of(st.just(math.nan), st.floats(x - 5.0, x + 300.0)))
    return {
        "x": x, "y": y, "v": v, "heading": heading, "y_target": target, "accel": accel,
        "f_x": f_x, "f_v": f_v, "p_x": p_x, "p_v": p_v, "prev": prev,
    }  # fmt: skip


def plan_batch(rows: list[dict[str, float]], with_window: bool = True) -> Plans:
    c = {k: np.array([r[k] for r in rows], dtype=np.float64) for k in rows[0]}
    window = Window(c["f_x"], c["f_v"], c["p_x"], c["p_v"]) if with_window else None
    return plan_lane_change(c["x"], c["y"], c["v"], c["heading"], c["y_target"], c["accel"], PARAMS, window, c["prev"])


def assert_same_row(batch: Plans, i: int, alone: Plans, j: int = 0) -> None:
    for f in dataclasses.fields(Plans):
        a, b = getattr(batch, f.name)[i], getattr(alone, f.name)[j]
        assert np.array_equal(a, b, equal_nan=True), (f.name, a, b)


@pytest.mark.filterwarnings("error::RuntimeWarning")  # no numpy warning escapes the planner either
@settings(max_examples=100, deadline=None)
@given(st.lists(runs(), min_size=2, max_size=7))
def test_a_runs_plan_is_the_same_bit_for_bit_in_any_batch(rows: list[dict[str, float]]) -> None:
    for with_window in (True, False):
        batch = plan_batch(rows, with_window)
        for i, r in enumerate(rows):
            assert_same_row(batch, i, plan_batch([r], with_window))
    # a run in a batch without its own window (a wide one), no kept end point: as with no window at all
    batch, no_window = plan_batch(rows), plan_batch(rows, with_window=False)
    for i, r in enumerate(rows):
        if r["f_x"] == -WIDE and math.isnan(r["prev"]):
            assert_same_row(batch, i, no_window, i)
    # and it moves the same one step on
    x, y, v = (np.array([r[k] for r in rows]) for k in ("x", "y", "v"))
    moved = advance(x, y, v, batch, batch.has_path, TAU)
    for i, r in enumerate(rows):
        alone = advance(arr(r["x"]), arr(r["y"]), arr(r["v"]), plan_batch([r]), batch.has_path[i : i + 1], TAU)
        for a, b in zip(moved, alone, strict=True):
            assert np.array_equal(a[i : i + 1], b)


# ---- closed loop ---------------------------------------------------------------------------------------------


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
