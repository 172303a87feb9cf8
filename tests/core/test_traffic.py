"""Initial states (assumptions 1 and 5): the safe_following generator never starts a same-lane pair on a
collision course that braking at d_max cannot avoid, and keeps the requested speed statistics."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from core_helpers import lane_change
from hypothesis import given, settings
from hypothesis import strategies as st

from cavlc.core import dynamics
from cavlc.core.config import CavStart, Headway, Scenario, Traffic
from cavlc.core.traffic import draw_speeds, kept_gap_m, place_chdvs

#: same-lane pairs of a lane change's CHDVs, (follower, leader), rear to front
PAIRS = (("FHDV2", "FHDV1"), ("FHDV1", "PHDV1"), ("PHDV1", "PHDV2"))


def closest_approach_m(gap_m: float, follower_mps: float, leader_mps: float, d_max_mps2: float) -> float:
    """The bumper gap left when the follower brakes at ``d_max`` until it is no faster than its leader, who
    holds speed: integrated step by step (1 ms), not from the closed form the generator uses."""
    tau, x_f, v_f, x_l = 1e-3, np.array([0.0]), np.array([follower_mps]), gap_m
    least = gap_m
    while v_f[0] > leader_mps:
        u = np.array([max(d_max_mps2, (leader_mps - v_f[0]) / tau)])  # no slower than the leader
        x_f, v_f = dynamics.advance(x_f, v_f, u, tau)
        x_l += leader_mps * tau
        least = min(least, x_l - x_f[0])
    return least


def generated(sc: Scenario) -> list[tuple[float, float, float]]:
    """(bumper gap, follower speed, leader speed) of every same-lane pair of every lane change."""
    speeds = draw_speeds(sc)
    out = []
    for j in range(len(sc.lane_changes)):
        reference = None if j == 0 else speeds.tcav_mps + 3.0  # a later lane, at the TCAV's speed then
        placed = place_chdvs(sc, j, 100.0 * j, speeds, reference)
        for follower, leader in PAIRS:
            f, lead = placed[follower], placed[leader]
            out.append((lead.x_m - f.x_m - sc.vehicle.length_m, f.v_mps, lead.v_mps))
    return out


@settings(max_examples=120, deadline=None)
@given(
    mean=st.floats(5.0, 40.0),
    std=st.floats(0.0, 8.0),
    time_gap=st.floats(0.0, 2.0),
    standstill=st.floats(2.01, 10.0),
    policy=st.sampled_from(["time_gap", "constant"]),
    min_time_gap=st.floats(0.0, 1.5),
    seed=st.integers(0, 2**31),
    n=st.integers(1, 3),
)
def test_safe_following_never_starts_on_an_unavoidable_collision_course(
    mean: float, std: float, time_gap: float, standstill: float, policy: str, min_time_gap: float, seed: int, n: int
) -> None:
    traffic = Traffic(mean, std, Headway(policy, time_gap, standstill), seed, "safe_following", min_time_gap)  # type: ignore[arg-type]
    sc = Scenario(name="t", lane_changes=tuple(lane_change(i, i + 1) for i in range(n)), traffic=traffic)
    d_max = sc.limits.d_max_mps2
    for gap, v_f, v_l in generated(sc):
        assert gap >= min_time_gap * v_f - 1e-9  # the effective time gap
        # braking at d_max, he keeps the safety check's same-lane distance l2 (and the standstill gap)
        kept = max(standstill, sc.safety.l2_m - sc.vehicle.length_m)
        assert closest_approach_m(gap, v_f, v_l, d_max) >= kept - 1e-3 * max(1.0, v_f - v_l)
    # the speeds are the same draw as the independent generator's: the requested statistics are kept
    assert draw_speeds(sc) == draw_speeds(replace(sc, traffic=replace(traffic, generator="independent")))


def test_the_independent_draw_is_unsafe_and_safe_following_is_not() -> None:
    """At the shipped default headway and a wide speed spread, the old draw starts some followers on a
    collision course no braking at d_max avoids (its documented flaw); the safe generator starts none."""
    unsafe = safe = 0
    for seed in range(40):
        for generator in ("independent", "safe_following"):
            tr = Traffic(speed_std_mps=8 * 0.44704, seed=seed, generator=generator)  # type: ignore[arg-type]
            sc = Scenario(name="t", lane_changes=(lane_change(0, 1),), traffic=tr, cav=CavStart())
            hits = sum(closest_approach_m(g, vf, vl, sc.limits.d_max_mps2) < 0.0 for g, vf, vl in generated(sc))
            unsafe, safe = (unsafe + hits, safe) if generator == "independent" else (unsafe, safe + hits)
    assert unsafe > 0 and safe == 0


def test_safe_following_only_widens_gaps() -> None:
    """Where the independent gap is already safe, safe_following leaves it as it is; elsewhere it is wider."""
    base = Scenario(name="t", lane_changes=(lane_change(0, 1),), traffic=Traffic(seed=5, speed_std_mps=2.0))
    old = generated(base)
    new = generated(replace(base, traffic=replace(base.traffic, generator="safe_following", min_time_gap_s=0.0)))
    for (g_old, vf, vl), (g_new, vf2, vl2) in zip(old, new, strict=True):
        assert (vf, vl) == (vf2, vl2) and g_new >= g_old
        closing = max(vf - vl, 0.0)
        needed = kept_gap_m(base) + closing**2 / (2 * abs(base.limits.d_max_mps2))
        assert g_new == (g_old if g_old >= needed else needed)
