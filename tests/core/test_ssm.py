"""Surrogate safety measures (SUMO's definitions) against cases worked by hand."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import cavlc
from cavlc.core.config import SafetyMeasures, Scenario
from cavlc.core.records import SSM_COLUMNS, STATE_COLUMNS, TRACE_COLUMNS
from cavlc.core.ssm import per_step, pet, run_measures
from cavlc.errors import ScenarioError

SC = Scenario(name="t", lane_changes=())  # l_v = 4 m, l_w = 3.7 m, tau = 0.2 s
L, W, TAU = SC.vehicle.length_m, SC.road.lane_width_m, SC.timing.step_s


def car(step: int, vid: str, x: float, v: float, lane: int = 1, **kw: Any) -> dict[str, Any]:
    """A trace row: by default a CHDV of lane change 0 on the centre of ``lane``."""
    row = {
        "step": step,
        "t": step * TAU,
        "vehicle": vid,
        "role": "PHDV2",
        "lane_change": 0,
        "lane": lane,
        "phase": "changing",
        "x": x,
        "y": lane * W,
        "v": v,
        "a": 0.0,
        "jerk": 0.0,
        "heading": 0.0,
        "slack": 0.0,
        "status": "solved",
    }
    row.update(kw)
    return row


def columns(rows: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    return {c: np.array([r[c] for r in rows]) for c in STATE_COLUMNS}


def measures(rows: list[dict[str, Any]]) -> dict[str, list[float]]:
    got = per_step(columns(rows), SC)
    return {c: got[c].tolist() for c in SSM_COLUMNS}


def pair(gap: float, v_follower: float, v_leader: float) -> dict[str, list[float]]:
    """A follower at x = 0 and its leader ``gap`` (bumper to bumper) ahead, in one lane."""
    return measures([car(0, "f", 0.0, v_follower), car(0, "l", gap + L, v_leader)])


def nan(x: float) -> bool:
    return math.isnan(x)


def test_equal_constant_speeds_do_not_close() -> None:
    m = pair(20.0, 25.0, 25.0)
    assert m["thw_s"][0] == pytest.approx(20.0 / 25.0)
    assert nan(m["ttc_s"][0])  # SUMO: TTC only for a faster follower
    assert m["drac_mps2"][0] == 0.0  # SUMO's computeDRAC: no need to brake
    assert all(nan(m[c][1]) for c in SSM_COLUMNS)  # the leader has no leader


def test_a_closing_pair() -> None:
    m = pair(20.0, 30.0, 20.0)
    assert m["ttc_s"][0] == pytest.approx(20.0 / 10.0)
    assert m["drac_mps2"][0] == pytest.approx(10.0**2 / (2 * 20.0))
    assert m["thw_s"][0] == pytest.approx(20.0 / 30.0)


def test_a_pair_opening_up_has_no_ttc() -> None:
    m = pair(20.0, 20.0, 30.0)
    assert nan(m["ttc_s"][0]) and m["drac_mps2"][0] == 0.0
    assert m["thw_s"][0] == pytest.approx(1.0)


def test_a_standing_leader() -> None:
    m = pair(25.0, 10.0, 0.0)
    assert m["ttc_s"][0] == pytest.approx(2.5) and m["drac_mps2"][0] == pytest.approx(2.0)
    assert m["thw_s"][0] == pytest.approx(2.5)


def test_a_standing_follower_has_no_headway() -> None:
    m = pair(25.0, 0.0, 0.0)
    assert nan(m["thw_s"][0]) and nan(m["ttc_s"][0]) and m["drac_mps2"][0] == 0.0


def test_overlapping_rectangles_are_a_collision() -> None:
    m = pair(-1.0, 30.0, 20.0)  # centres 3 m apart: the cars overlap
    assert m["ttc_s"][0] == 0.0 and m["thw_s"][0] == 0.0 and nan(m["drac_mps2"][0])


def test_only_the_nearest_vehicle_ahead_in_the_same_lane_counts() -> None:
    rows = [
        car(0, "a", 0.0, 30.0),
        car(0, "b", 14.0, 30.0),  # a's leader: gap 10 m
        car(0, "c", 24.0, 10.0),  # b's leader, closing; a does not see it
        car(0, "d", 8.0, 30.0, lane=2),  # another lane: nobody's leader
        car(1, "a", 6.0, 30.0),  # next step: a alone
    ]
    m = measures(rows)
    assert m["thw_s"][0] == pytest.approx(10.0 / 30.0) and nan(m["ttc_s"][0])
    assert m["ttc_s"][1] == pytest.approx(6.0 / 20.0)
    assert all(nan(m[c][i]) for c in SSM_COLUMNS for i in (2, 3, 4))


def merging(phase: str, y: float) -> list[dict[str, Any]]:
    """The TCAV of lane change 0 (lane 0 -> 1) between FHDV1 and PHDV1 on lane 1, a slow car ahead on lane 0."""
    return [
        car(0, "TCAV", 0.0, 30.0, lane=0, role="TCAV", phase=phase, y=y),
        car(0, "F", -12.0, 32.0, role="FHDV1"),  # gap 8 m to the TCAV, closing at 2 m/s
        car(0, "P", 24.0, 30.0, role="PHDV1"),  # gap 20 m ahead of the TCAV and of F
        car(0, "slow", 14.0, 25.0, lane=0, lane_change=5),  # gap 10 m ahead of the TCAV in its lane, 5 m/s slower
    ]


def test_a_tcav_changing_lanes_is_in_both_lanes() -> None:
    m = measures(merging("changing", 0.4))
    # the TCAV: the worst of its two leaders (slow on lane 0: THW 1/3 s, TTC 2 s; P on lane 1: THW 2/3 s)
    assert m["thw_s"][0] == pytest.approx(10.0 / 30.0)
    assert m["ttc_s"][0] == pytest.approx(10.0 / 5.0)
    assert m["drac_mps2"][0] == pytest.approx(25.0 / 20.0)
    # FHDV1 follows the TCAV, not PHDV1
    assert m["thw_s"][1] == pytest.approx(8.0 / 32.0) and m["ttc_s"][1] == pytest.approx(4.0)
    assert m["drac_mps2"][1] == pytest.approx(4.0 / 16.0)


def test_a_waiting_tcav_is_in_its_own_lane_only() -> None:
    m = measures(merging("waiting", 0.0))
    assert m["thw_s"][0] == pytest.approx(10.0 / 30.0)  # the slow car only
    # FHDV1 follows PHDV1 (gap 32 m), closing at 2 m/s
    assert m["thw_s"][1] == pytest.approx(32.0 / 32.0) and m["ttc_s"][1] == pytest.approx(16.0)


def test_a_tcav_past_its_lane_change_is_in_the_lane_of_its_y() -> None:
    m = measures([car(0, "TCAV", 0.0, 30.0, lane=0, role="TCAV", phase="final", y=W), *merging("final", W)[1:3]])
    assert m["thw_s"][0] == pytest.approx(20.0 / 30.0)  # leader P on lane 1, where its y is
    assert m["thw_s"][1] == pytest.approx(8.0 / 32.0)


SPEEDS = st.one_of(st.just(0.0), st.floats(1e-3, 60.0))  # [m/s], standing or moving


@given(gap=st.floats(0.01, 200.0), v_f=SPEEDS, v_l=SPEEDS)
def test_ttc_times_closing_speed_is_the_gap(gap: float, v_f: float, v_l: float) -> None:
    m = pair(gap, v_f, v_l)
    g = (gap + L) - L  # the gap as the code sees it, rounded as it is
    closing = v_f - v_l
    if closing > 0:
        assert m["ttc_s"][0] * closing == pytest.approx(g, rel=1e-9)
        assert m["drac_mps2"][0] == pytest.approx(closing**2 / (2 * g), rel=1e-9)
    else:
        assert nan(m["ttc_s"][0]) and m["drac_mps2"][0] == 0.0
    if v_f > 0:
        assert m["thw_s"][0] * v_f == pytest.approx(g, rel=1e-9)


def merge_trace(fhdv1_speed: float = 20.0, phdv1_ahead_m: float = 14.0) -> list[dict[str, Any]]:
    """The TCAV at 20 m/s, y rising 0.37 m a step from lane 0 to lane 1: its centre crosses the boundary
    (1.85 m) at step 5, t_m = 1 s, x_m = 20 m. PHDV1 at 20 m/s ``phdv1_ahead_m`` ahead (centres); FHDV1
    10 m behind at t = 0."""
    rows = []
    for k in range(11):
        t = k * TAU
        rows.append(car(k, "TCAV", 20.0 * t, 20.0, lane=0, role="TCAV", y=0.37 * k))
        rows.append(car(k, "P", 20.0 * t + phdv1_ahead_m, 20.0, role="PHDV1"))
        rows.append(car(k, "F", fhdv1_speed * t - 10.0, fhdv1_speed, role="FHDV1"))
    return rows


def test_pet_of_a_merge_by_hand() -> None:
    (m,) = pet(columns(merge_trace()), SC)
    assert m.lane_change == 0
    assert m.t_merge_s == pytest.approx(1.0) and m.x_merge_m == pytest.approx(20.0)
    # PHDV1's rear (20 t + 12) passed the TCAV's front at the merge (22 m) at t = 0.5 s
    assert m.phdv1_s == pytest.approx(0.5)
    # FHDV1's front (20 t - 8) reaches the TCAV's rear at the merge (18 m) at t = 1.3 s
    assert m.fhdv1_s == pytest.approx(0.3)
    assert m.pet_s == pytest.approx(0.3)
    # at equal speeds the PET is the bumper gap over the speed: FHDV1's gap at the merge is 6 m
    (faster,) = pet(columns(merge_trace(fhdv1_speed=25.0)), SC)
    assert faster.fhdv1_s == pytest.approx((18.0 + 8.0) / 25.0 - 1.0)  # front 25 t - 8 reaches 18 m


def test_pet_before_the_trace_is_extrapolated_and_no_merge_is_nan() -> None:
    (m,) = pet(columns(merge_trace(phdv1_ahead_m=50.0)), SC)
    assert m.phdv1_s == pytest.approx((48.0 - 22.0) / 20.0 + 1.0)  # its rear passed 22 m at t = -1.3 s
    stays = [r for r in merge_trace() if r["vehicle"] != "TCAV" or r["y"] < 1.8]
    (never,) = pet(columns(stays), SC)
    assert nan(never.t_merge_s) and nan(never.pet_s)


def test_run_measures_count_the_time_past_each_threshold() -> None:
    # a closing pair: TTC 4, 2.5, 2 s; THW 40/30, 25/30, 20/30 s; DRAC 1.25, 2, 2.5 m/s^2
    rows = [r for k, g in enumerate((40.0, 25.0, 20.0)) for r in (car(k, "f", 0.0, 30.0), car(k, "l", g + L, 20.0))]
    sc = Scenario(name="t", lane_changes=(), safety_measures=SafetyMeasures(thw_s=0.8, drac_mps2=1.5))
    m = run_measures(columns(rows), sc)
    assert m.min_ttc_s == pytest.approx(2.0) and m.min_thw_s == pytest.approx(20.0 / 30.0)
    assert m.max_drac_mps2 == pytest.approx(2.5)
    assert m.ttc_below_s == pytest.approx(2 * TAU)  # 2.5 and 2 s are below 3 s
    assert m.thw_below_s == pytest.approx(1 * TAU)  # 0.667 s is below 0.8 s
    assert m.drac_above_s == pytest.approx(2 * TAU)
    assert nan(m.min_pet_s) and m.pet_below == 0  # no TCAV, no merge


def test_run_measures_of_a_merge_and_of_traces_without_the_columns() -> None:
    cols = columns(merge_trace())
    m = run_measures(cols, SC)
    assert m.min_pet_s == pytest.approx(0.3) and m.pet_below == 1
    assert repr(m) == repr(run_measures({**cols, **per_step(cols, SC)}, SC))  # NaN where TTC is undefined


def test_nothing_closing_gives_nan_minima_and_no_time_below() -> None:
    m = run_measures(columns([car(0, "a", 0.0, 20.0), car(0, "b", 100.0, 20.0)]), SC)
    assert nan(m.min_ttc_s) and m.max_drac_mps2 == 0.0 and m.min_thw_s == pytest.approx(96.0 / 20.0)
    assert (m.ttc_below_s, m.thw_below_s, m.drac_above_s, m.pet_below) == (0.0, 0.0, 0.0, 0)


def test_a_shipped_run_has_its_measures_in_the_trace_and_the_summary() -> None:
    run = cavlc.run(cavlc.load_scenario("bilane"))
    cols = run.result.trace_columns()
    assert list(cols) == list(TRACE_COLUMNS)
    m = run_measures(cols, run.scenario)
    assert math.isfinite(m.min_thw_s) and m.min_thw_s > 0
    block = run.summary()["safety_measures"]
    assert block["min_thw_s"] == pytest.approx(m.min_thw_s)
    assert block["thresholds"] == {"ttc_s": 3.0, "thw_s": 0.5, "drac_mps2": 3.0, "pet_s": 2.0}
    assert [p["lane_change"] for p in block["merges"]] == [0, 1]
    assert all(p["pet_s"] is not None and p["pet_s"] > 0 for p in block["merges"])
    from cavlc.outputs.summary import summary_table

    line = summary_table(run.summary()).splitlines()[-1]
    assert line.startswith("safety measures: min TTC ") and "(threshold 0.5 s, " in line


def test_thresholds_load_from_yaml_with_units_and_must_be_positive() -> None:
    from cavlc.scenario.schema import schema

    text = (
        "name: t\nsafety_measures: {ttc: 1500 ms, thw: 1 s, drac: 0.5 g, pet: 1}\nlane_changes:\n  - target_lane: 1\n"
    )
    assert cavlc.load_scenario(text).safety_measures == SafetyMeasures(1.5, 1.0, 0.5 * 9.80665, 1.0)
    props = schema()["properties"]["safety_measures"]["properties"]
    assert {k: p["default"] for k, p in props.items()} == {"ttc": 3.0, "thw": 0.5, "drac": 3.0, "pet": 2.0}
    assert SafetyMeasures() == SafetyMeasures(3.0, 0.5, 3.0, 2.0)
    with pytest.raises(ScenarioError, match=r"safety_measures\.pet: expected a positive value"):
        cavlc.load_scenario(text.replace("pet: 1", "pet: 0 s"))
