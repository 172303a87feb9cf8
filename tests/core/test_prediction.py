"""The CHDVs' MPCs plan the inputs their drivers will apply (docs/model.md 3.20): a driver who complies in
part is sent the advice that makes him apply the planned input, his QP's inputs lie in what he can be made
to apply, and a driver whose safety layer brakes is predicted to brake."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from core_helpers import scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from cavlc.core.config import CooperationProfile
from cavlc.core.drivers import DriverTable, Prediction, advice_for, apply
from cavlc.core.mpc import FOLLOWER, ChdvMpc, Problems, Rows
from cavlc.core.qp import NativePiqp, solve_group

SC = scenario()
MPC = ChdvMpc(SC)
NP, NC, TAU = MPC.Np, MPC.Nc, MPC.tau
LIMITS = (MPC.d_max, MPC.a_max)
RANGE = (-1.15625, 1.15625)  # the inactive profile's


def one_driver(compliance: float, jerk: float | None = None) -> DriverTable:
    t = DriverTable.empty(1)
    t.set(0, 0, replace(CooperationProfile("p"), compliance=compliance, comfort_jerk_mps3=jerk))
    return t


@settings(max_examples=80, deadline=None)
@given(planned=st.floats(-5.0, 5.0), own=st.floats(-8.0, 3.0), c=st.floats(0.05, 1.0))
def test_the_advice_makes_a_driver_who_complies_in_part_apply_the_planned_input(
    planned: float, own: float, c: float
) -> None:
    """advice_for inverts the driver's step 1: he applies exactly the planned input (no comfort limit)."""
    cols = np.zeros((1, 4))
    advice = advice_for(cols + planned, cols + own, cols + c)
    a = apply(advice, cols + own, cols, one_driver(c), np.array([0]), None, None, LIMITS, TAU)
    assert a.u[0, 0] == pytest.approx(planned, abs=1e-9)
    assert advice_for(cols + planned, cols + own, cols + 1.0)[0, 0] == planned  # full compliance: as planned


@settings(max_examples=60, deadline=None)
@given(
    u_prev=st.floats(-5.0, 5.0),
    own=st.floats(-9.0, 3.0),
    c=st.floats(0.0, 1.0),
    jerk=st.one_of(st.just(np.inf), st.floats(0.5, 20.0)),
    advice=st.lists(st.floats(*RANGE), min_size=NC, max_size=NC),
)
def test_whatever_he_is_advised_a_driver_applies_an_input_in_his_envelope(
    u_prev: float, own: float, c: float, jerk: float, advice: list[float]
) -> None:
    """Any advice in the profile's range, applied step by step by a driver of compliance c and comfort jerk J
    (his own input held), gives inputs inside the compliance envelope; c = 0: his own input, whatever."""
    down, up = MPC.compliance_envelope(np.array([u_prev]), *(np.array([r]) for r in RANGE), np.array([jerk]),
                                       np.array([c]), np.array([own]))  # fmt: skip
    t = one_driver(c, None if np.isinf(jerk) else jerk)
    last, cols = u_prev, np.zeros((1, 4))
    for k, u_a in enumerate(advice):
        a = apply(cols + u_a, cols + own, cols + last, t, np.array([0]), None, None, LIMITS, TAU)
        last = float(a.u[0, 0])
        assert down[0, k] - 1e-9 <= last <= up[0, k] + 1e-9
    assert np.all(down <= up) and np.all(down >= LIMITS[0]) and np.all(up <= LIMITS[1])
    if c == 0.0 and np.isinf(jerk):
        np.testing.assert_allclose(down, np.clip(own, *LIMITS))
        np.testing.assert_allclose(up, np.clip(own, *LIMITS))


def follower(driver: Prediction | None) -> Problems:
    """FHDV1 12 m behind a TCAV cruising at 30 m/s in its lane; FHDV1 at 30 m/s."""
    x0 = np.array([[-12.0, 30.0]])
    t = MPC.k_t
    tcav = (30.0 * t[None, :], np.full((1, NP), 30.0), np.full((1, NP), 3.7))
    far = (x0 + np.array([-200.0, 0.0]), np.array([LIMITS[0]]), None, None)
    return MPC.near_problems(
        "FHDV1", FOLLOWER, np.arange(1), np.zeros(1, dtype=np.int64), x0, np.full(1, 3.7), tcav, far,
        x0 + np.array([200.0, 0.0]), (np.array([RANGE[0]]), np.array([RANGE[1]])), np.zeros(1), None, driver,
    )  # fmt: skip


def prediction(c: float = 1.0, own: float = 0.0, cap: float = np.inf, cap_s: float = 0.0) -> Prediction:
    return Prediction(np.array([c]), np.array([own]), np.array([True]), np.array([cap]), np.array([cap_s]))


def solve(pb: Problems, profile: CooperationProfile) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The QP's inputs, and its box ``(lb, ub)`` over them."""
    ((_, group),) = MPC.cast(pb, np.arange(1), 0, [profile])
    return solve_group(NativePiqp(), group).x[0, :NC], group.lb[:NC], group.ub[:NC]


def test_the_qp_of_a_driver_who_complies_in_part_plans_what_he_will_apply() -> None:
    """His own input brakes at 4 m/s^2 and he follows half the advice: whatever the MPC advises within +-1.16
    he applies between -2.58 and -1.42, so that is his first input's range in the QP (its box is physical)."""
    inactive = replace(SC.profile("inactive"), compliance=0.5, keeps_safe=True)
    pb = follower(prediction(c=0.5, own=-4.0))
    np.testing.assert_allclose(pb.bounds[Rows.DRIVER_DOWN][0], 0.5 * -4.0 + 0.5 * RANGE[0])
    np.testing.assert_allclose(pb.bounds[Rows.DRIVER_UP][0], 0.5 * -4.0 + 0.5 * RANGE[1])
    u, lb, ub = solve(pb, inactive)
    assert 0.5 * -4.0 + 0.5 * RANGE[0] - 1e-6 <= u[0] <= 0.5 * -4.0 + 0.5 * RANGE[1] + 1e-6
    assert u[0] < RANGE[0]  # outside the advice's range: the QP's input is the applied one
    assert np.all(lb == LIMITS[0]) and np.all(ub == LIMITS[1])


def test_a_driver_whose_safety_layer_brakes_is_predicted_to_brake_until_he_has_matched_speeds() -> None:
    """A cap of -3 m/s^2 held for 0.5 s bounds his inputs applied at 0, 0.2 and 0.4 s; later inputs are free."""
    pb = follower(prediction(cap=-3.0, cap_s=0.5))
    up, down = pb.bounds[Rows.DRIVER_UP][0], pb.bounds[Rows.DRIVER_DOWN][0]
    np.testing.assert_array_equal(up[:3], -3.0)
    np.testing.assert_array_equal(down[:3], -3.0)  # below his range: the cap, whatever the advice
    np.testing.assert_array_equal(up[3:], RANGE[1])
    np.testing.assert_array_equal(down[3:], RANGE[0])
    u, _, _ = solve(pb, replace(SC.profile("inactive"), keeps_safe=True))
    np.testing.assert_allclose(u[:3], -3.0, atol=1e-6)
