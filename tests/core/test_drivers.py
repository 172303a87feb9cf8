"""The CHDVs' human drivers: compliance, comfort, noise and the safety layer (cavlc.core.drivers)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from core_helpers import advice_only, first_release, lane_change
from hypothesis import given, settings
from hypothesis import strategies as st

from cavlc.core import dynamics
from cavlc.core.config import CavStart, CooperationProfile, Drivers, Scenario, builtin_profiles
from cavlc.core.drivers import (
    MAX_DESIRED_RATIO,
    DriverTable,
    apply,
    equilibrium_speed,
    idm_acceleration,
    is_human,
    needed_braking,
    safety_cap,
)
from cavlc.core.loop import run_batch, run_scenario
from cavlc.core.records import RunResult
from cavlc.core.safety import check_trace

IDM = Drivers()
LIMITS = (-5.08, 5.08)


def table(**fields: object) -> DriverTable:
    t = DriverTable.empty(1)
    t.set(0, 0, replace(advice_only(CooperationProfile("p")), **fields))  # type: ignore[arg-type]
    return t


def one(advised: float, *, own: float | None = None, last: float = 0.0, brake: float | None = None,
        noise: float | None = None, **fields: object) -> tuple[float, bool, bool]:  # fmt: skip
    t = table(**fields)
    cols = np.zeros((1, 4))
    cap = None if brake is None else safety_cap(cols + brake, t.keeps_safe, IDM.decel_mps2, LIMITS[0])
    a = apply(
        cols + advised, None if own is None else cols + own, cols + last, t, np.array([0]),
        None if noise is None else cols + noise, cap, LIMITS, 0.2,
    )  # fmt: skip
    return float(a.u[0, 0]), bool(a.comfort[0, 0]), bool(a.safety[0, 0])


def test_a_driver_who_only_applies_the_advice_applies_it_bit_for_bit() -> None:
    assert not is_human(advice_only(CooperationProfile("active")))
    assert all(not is_human(advice_only(p)) for p in builtin_profiles())
    for u in (-5.08, -1.0000000000000002, 0.0, 0.3, 5.08):
        assert one(u) == (u, False, False)


def test_the_default_driver_keeps_safe_late_and_takes_a_comfortable_jerk() -> None:
    """The defaults are the plausible preset's driver: safety layer after 1 s, ISO 15622's 2.5 m/s^3."""
    for p in (CooperationProfile("x"), *builtin_profiles()):
        assert is_human(p) and p.keeps_safe and p.reaction_time_s == 1.0 and p.comfort_jerk_mps3 == 2.5
        assert p.compliance == 1.0 and p.execution_noise_mps2 == 0.0


def test_compliance_blends_the_advice_with_the_drivers_own_input() -> None:
    assert one(2.0, own=-1.0, compliance=0.25) == pytest.approx((-0.25, False, False))
    assert one(2.0, own=-1.0, compliance=0.0)[0] == -1.0
    assert one(2.0, own=-1.0, compliance=1.0)[0] == 2.0


def test_comfort_limits_the_advice_and_says_so() -> None:
    assert one(4.0, comfort_accel_mps2=2.5) == (2.5, True, False)
    assert one(-4.0, comfort_accel_mps2=2.5) == (-2.5, True, False)
    # 10 m/s^3 over 0.2 s: at most 2 m/s^2 away from the last input
    assert one(4.0, last=1.0, comfort_jerk_mps3=10.0) == (pytest.approx(3.0), True, False)
    assert one(1.5, last=1.0, comfort_jerk_mps3=10.0) == (1.5, False, False)


def test_the_safety_layer_brakes_whatever_the_advice_and_comfort_say() -> None:
    # keeping out of the buffer needs 3 m/s^2, more than the comfortable 2: he brakes at 3 (comfort does not bind it)
    assert one(2.0, brake=3.0, keeps_safe=True, comfort_accel_mps2=1.0) == (-3.0, True, True)
    assert one(2.0, brake=9.0, keeps_safe=True) == (-5.08, False, True)  # at most d_max
    assert one(2.0, brake=1.5, keeps_safe=True) == (2.0, False, False)  # below his comfortable deceleration
    assert one(-4.0, brake=3.0, keeps_safe=True) == (-4.0, False, False)  # already braking harder
    assert one(2.0, brake=3.0, keeps_safe=False) == (2.0, False, False)


def test_execution_noise_is_added_to_the_input() -> None:
    assert one(1.0, noise=2.0, execution_noise_mps2=0.1) == (pytest.approx(1.2), False, False)


T = np.array([1.5])  # the IDM's published time gap [s]


def test_idm_is_the_published_model() -> None:
    v = np.array([30.0, 20.0, 30.0])
    # free road at the desired speed: no acceleration; below it: the free-road term
    got = idm_acceleration(v, np.array([30.0, 30.0, 30.0]), np.array([np.inf, np.inf, 40.0]), np.zeros(3), IDM, T)
    assert got[0] == 0.0 and got[1] == pytest.approx(IDM.accel_mps2 * (1 - (20 / 30) ** 4))
    # at the desired speed and the desired gap s* = s0 + v T: -a
    s_star = IDM.jam_distance_m + 30.0 * T[0]
    assert idm_acceleration(v[:1], v[:1], np.array([s_star]), np.zeros(1), IDM, T)[0] == pytest.approx(-IDM.accel_mps2)


@settings(max_examples=60, deadline=None)
@given(v=st.floats(5.0, 40.0), t_gap=st.floats(0.3, 2.0), extra=st.floats(0.5, 60.0))
def test_a_driver_starts_in_his_idm_equilibrium(v: float, t_gap: float, extra: float) -> None:
    """At the desired speed equilibrium_speed gives (within its bound), the IDM holds speed at the initial gap."""
    gap = IDM.jam_distance_m + v * t_gap + extra
    vs, gaps, tg = np.array([v]), np.array([gap]), np.array([t_gap])
    v0 = equilibrium_speed(vs, gaps, IDM, tg)
    a = idm_acceleration(vs, v0, gaps, np.zeros(1), IDM, tg)[0]
    if v0[0] < MAX_DESIRED_RATIO * v:
        assert abs(a) < 1e-9
    else:  # no equilibrium within the bound: the gap is too short for any sensible desired speed; he eases off
        assert -IDM.accel_mps2 <= a < 0.0
    assert equilibrium_speed(vs, np.array([np.inf]), IDM, tg)[0] == v  # nobody ahead: his own speed


@settings(max_examples=60, deadline=None)
@given(room=st.floats(0.5, 80.0), dv=st.floats(0.1, 15.0), reaction=st.floats(0.0, 1.0))
def test_needed_braking_matches_the_leaders_speed_within_the_room(room: float, dv: float, reaction: float) -> None:
    b = float(needed_braking(np.array([room]), np.array([dv]), np.array([reaction]))[0])
    if room - dv * reaction <= 0:
        assert b == np.inf
        return
    # closing at dv for the reaction time, then braking at b until the relative speed is 0, in 1000 steps
    # (a constant input is integrated exactly: the step size only matters at the last step)
    gap, rel, x = room - dv * reaction, np.array([dv]), np.array([0.0])
    tau = dv / b / 1000.0
    while rel[0] > 1e-12:
        x, rel = dynamics.advance(x, rel, np.array([-min(b, rel[0] / tau)]), tau)
    assert x[0] == pytest.approx(gap, rel=1e-6, abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    room=st.floats(0.5, 80.0),
    v_lead=st.floats(5.0, 40.0),
    slows=st.floats(0.0, 15.0),
    decel=st.floats(0.5, 8.0),
    extra=st.floats(0.1, 10.0),
    reaction=st.floats(0.0, 1.0),
)
def test_needed_braking_with_brake_lights_keeps_the_room(
    room: float, v_lead: float, slows: float, decel: float, extra: float, reaction: float
) -> None:
    """A leader braking at ``decel`` until it is ``slows`` slower, a follower ``extra`` faster than the
    leader's final speed: holding his speed for the reaction time and then braking at the needed
    deceleration, he uses up the room and no more (integrated in small steps, both vehicles; not the closed
    form). Where it says no braking is enough, braking at 1000 m/s^2 is not either."""
    slows = min(slows, v_lead)
    b = float(needed_braking(np.array([room]), np.array([extra]), np.array([reaction]), slows, decel)[0])
    tau = 1e-4
    least = smallest_gap(room, v_lead, slows, decel, extra, reaction, 1000.0 if b == np.inf else b, tau)
    slack = (v_lead + extra) * tau * 2.0  # one step of either vehicle
    if b == np.inf:
        assert least < slack
    else:
        assert -slack <= least <= slack


def smallest_gap(
    room: float, v_lead: float, slows: float, decel: float, extra: float, reaction: float, b: float, tau: float
) -> float:
    """The smallest gap [m] left of ``room`` when the leader brakes at ``decel`` until ``slows`` slower and the
    follower, ``extra`` faster than that, holds his speed for ``reaction`` and then brakes at ``b`` to it:
    the speeds on a grid of step ``tau``, integrated by the trapezoid rule."""
    v_final = v_lead - slows
    end = reaction + extra / b + slows / decel + 1.0
    t = np.arange(0.0, end + tau, tau)
    v_l = np.maximum(v_lead - decel * t, v_final)
    v_f = np.maximum(v_final + extra - b * np.maximum(t - reaction, 0.0), v_final)
    rel = v_l - v_f
    gap = room + np.concatenate([[0.0], np.cumsum(0.5 * (rel[1:] + rel[:-1]) * tau)])
    return float(gap.min())


def closing_follower(safe: bool) -> Scenario:
    """FHDV2 12 m behind FHDV1 (bumper to bumper) and 8 m/s faster; both drivers take no more than 1 m/s^2
    from the advice, for comfort (no comfort jerk: the first release's drivers otherwise). Their MPCs have
    the active range, so FHDV2's advice is a QP's (harder than 1 m/s^2), not an emergency input, until it
    runs out of room."""
    over = {
        "FHDV2": {"position_m": -40.0, "speed_mps": 33.0, "cooperation": "comfy"},
        "FHDV1": {"position_m": -24.0, "speed_mps": 25.0, "cooperation": "comfy"},
        "PHDV1": {"position_m": 12.0, "speed_mps": 25.0},
        "PHDV2": {"position_m": 30.0, "speed_mps": 25.0},
    }
    lc = lane_change(0, 1, "inactive", **over)
    timing = replace(Scenario(name="x", lane_changes=(lc,)).timing, max_wait_s=2.0, max_time_s=4.0)
    base = first_release(Scenario(name="closing", lane_changes=(lc,), cav=CavStart(speed_mps=25.0), timing=timing))
    driver = replace(base.profile("active"), name="comfy", comfort_accel_mps2=1.0, keeps_safe=safe)
    return replace(base, cooperation=(*base.cooperation, driver))


def closest(run: RunResult, a: str, b: str) -> float:
    """The smallest centre distance [m] of two vehicles (same lane) over the run."""
    cols = run.trace_columns()
    xa, xb = (cols["x"][cols["vehicle"] == name] for name in (a, b))
    return float(np.min(np.abs(xa - xb)))


def test_a_driver_who_keeps_safe_brakes_harder_than_his_comfort_allows() -> None:
    """The safety layer is every driver's and overrides his comfort: where his advice, limited by his comfort,
    leaves him closing on FHDV1, he brakes as hard as keeping out of its buffer needs, at once."""
    unsafe, safe = run_scenario(closing_follower(False)), run_scenario(closing_follower(True))
    a_unsafe, a_safe = (r.trace_columns()["a"][r.trace_columns()["vehicle"] == "lc0.FHDV2"] for r in (unsafe, safe))
    assert a_unsafe[0] == -1.0 and unsafe.outcomes[0].safety_brakes == 0  # his comfort limits the advice
    assert a_safe[0] < -1.5 and safe.outcomes[0].safety_brakes > 0  # harder than his comfort limit
    assert closest(safe, "lc0.FHDV2", "lc0.FHDV1") > closest(unsafe, "lc0.FHDV2", "lc0.FHDV1")
    contacts = check_trace(safe.trace_columns(), closing_follower(True)).of_kind("buffer_contact")
    assert not any("FHDV2" in v.vehicles[0] + v.vehicles[1] for v in contacts)
    assert safe.outcomes[0].comfort_limited > 0


def test_noisy_drivers_are_seeded_and_a_run_does_not_depend_on_its_batch() -> None:
    base = closing_follower(True)
    noisy = replace(base.profile("inactive"), execution_noise_mps2=0.3, compliance=0.5, keeps_safe=True)
    profiles = tuple(noisy if p.name == "inactive" else p for p in base.cooperation)
    runs = [replace(base, cooperation=profiles, traffic=replace(base.traffic, seed=s)) for s in (1, 2, 3)]
    together = run_batch(runs)
    for sc, got in zip(runs, together, strict=True):
        alone = run_scenario(sc)
        for c in ("a", "x", "v"):
            assert np.array_equal(got.trace_columns()[c], alone.trace_columns()[c]), c
    a1, a2 = (r.trace_columns()["a"] for r in together[:2])
    assert not np.array_equal(a1, a2)  # other seeds, other noise
