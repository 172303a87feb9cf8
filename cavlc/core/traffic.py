"""Initial states of the TCAV and of each lane change's four CHDVs (assumptions 1 and 5).

Speeds. One ``numpy.random.default_rng(traffic.seed)`` stream, drawn once at
t = 0 in a fixed order: the TCAV's speed first (drawn even when
``cav.speed_mps`` overrides it, so the stream does not shift), then four
speeds per lane change in ``ROLES`` order, all ~ N(speed_mean, speed_std),
clipped at 0. Every lane change's speeds are thus fixed at t = 0 and do not
depend on how earlier lane changes went (paired comparisons across variants
stay paired).

Positions. A lane change's CHDVs are placed when that lane change begins,
relative to the TCAV's position at that moment: the gap centre between FHDV1
and PHDV1 is at ``x_TCAV - cav.offset_m`` (the same offset for every lane
change); each same-lane pair (follower behind leader: FHDV2-FHDV1,
FHDV1-PHDV1 across the TCAV's gap, PHDV1-PHDV2) is ``L + gap`` apart, centre
to centre (:func:`following_gap_m`). The headway (``traffic.headway``, from
the *follower's* speed) is g(v) = standstill + time_gap * v (``time_gap``) or
standstill (``constant``). With ``traffic.generator = "independent"`` the gap
is g(v_follower) alone, whatever the leader's speed: a follower several m/s
faster than a leader close ahead can start on a collision course that no
braking avoids (unsafe; the first release's numbers). With
``"safe_following"`` the gap is also at least ``min_time_gap * v_follower``
and at least ``g_k + dv^2 / (2 |d_max|)`` for a follower closing at
``dv``: braking at ``limits.d_max`` while its leader holds speed, it matches
the leader's speed with ``g_k`` left, the bumper gap of ``safety.l2`` centre
to centre (at least the standstill gap; :func:`kept_gap_m`): a driver who
takes no advice can still keep the safety check's same-lane distance (the
kinematic criterion; the
speeds themselves, and so their statistics, are the same draw).
The TCAV arrives from a lane change faster than it started (it accelerated
by a_max^L during the manoeuvre). ``controller.later_lane_speeds`` decides
what a later lane's speeds are relative to: ``"tcav"`` (default) shifts the
drawn speeds so their mean is the TCAV's speed at hand-over (the next lane
flows about as fast as the TCAV arrives: each lane change starts from the
same relative situation as the first); ``"traffic"`` keeps N(mean, std),
so the later lane is several m/s slower than the TCAV. An explicit ``position_m`` (relative to the
TCAV then) or ``speed_mps`` of a CHDV overrides the generated value.
Lane centre y of lane k is ``k * lane_width`` (:meth:`cavlc.core.config.Road.lane_center_y_m`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cavlc.core.config import ROLES, CooperationProfile, Headway, Scenario, Traffic


@dataclass(frozen=True)
class ChdvInit:
    """A CHDV's initial state for its lane change."""

    id: str
    role: str
    lane_change: int
    lane: int
    x_m: float
    v_mps: float
    profile: CooperationProfile


@dataclass(frozen=True)
class SpeedDraw:
    """The speeds drawn at t = 0: the TCAV's and, per lane change, one per role (ROLES order)."""

    tcav_mps: float
    chdvs_mps: tuple[tuple[float, ...], ...]


def bumper_gap_m(headway: Headway, follower_speed_mps: float) -> float:
    """Bumper-to-bumper spacing behind a leader for a follower at ``follower_speed_mps`` (assumption 1)."""
    if headway.policy == "constant":
        return headway.standstill_m
    return headway.standstill_m + headway.time_gap_s * max(follower_speed_mps, 0.0)


def kept_gap_m(scenario: Scenario) -> float:
    """The bumper gap [m] a follower braking at ``d_max`` keeps under ``safe_following``: ``l2`` centre to
    centre (the same-lane distance of the safety check), at least the standstill gap."""
    return max(scenario.traffic.headway.standstill_m, scenario.safety.l2_m - scenario.vehicle.length_m)


def following_gap_m(
    traffic: Traffic, d_max_mps2: float, follower_mps: float, leader_mps: float, kept_m: float
) -> float:
    """Bumper-to-bumper gap [m] of a follower behind its leader at the start (module docstring); ``kept_m``:
    :func:`kept_gap_m`."""
    gap = bumper_gap_m(traffic.headway, follower_mps)
    if traffic.generator == "safe_following":
        closing = max(follower_mps - leader_mps, 0.0)
        braking = kept_m + closing**2 / (2.0 * abs(d_max_mps2))
        gap = max(gap, traffic.min_time_gap_s * max(follower_mps, 0.0), braking)
    return gap


def draw_speeds(scenario: Scenario) -> SpeedDraw:
    """All random speeds of a run, in the fixed order documented above."""
    tr = scenario.traffic
    rng = np.random.default_rng(tr.seed)
    tcav = float(rng.normal(tr.speed_mean_mps, tr.speed_std_mps))
    if scenario.cav.speed_mps is not None:
        tcav = scenario.cav.speed_mps
    per_lc = []
    for _ in scenario.lane_changes:
        draws = rng.normal(tr.speed_mean_mps, tr.speed_std_mps, size=len(ROLES))
        per_lc.append(tuple(float(max(v, 0.0)) for v in draws))
    return SpeedDraw(max(tcav, 0.0), tuple(per_lc))


def place_chdvs(
    scenario: Scenario, index: int, tcav_x_m: float, speeds: SpeedDraw, speed_reference_mps: float | None = None
) -> dict[str, ChdvInit]:
    """The CHDVs of lane change ``index``, placed around the TCAV at ``tcav_x_m`` (role -> state).

    ``speed_reference_mps``: if given, the drawn speeds are shifted so that
    their mean is this speed instead of ``traffic.speed_mean`` (the
    ``controller.later_lane_speeds = "tcav"`` reading for later lane changes).
    """
    shift = 0.0 if speed_reference_mps is None else speed_reference_mps - scenario.traffic.speed_mean_mps
    lc = scenario.lane_changes[index]
    L = scenario.vehicle.length_m
    v: dict[str, float] = {}
    for role, drawn in zip(ROLES, speeds.chdvs_mps[index], strict=True):
        given = lc.chdv(role).speed_mps
        v[role] = max(drawn + shift, 0.0) if given is None else given

    kept = kept_gap_m(scenario)

    def spacing(follower: str, leader: str) -> float:
        return L + following_gap_m(scenario.traffic, scenario.limits.d_max_mps2, v[follower], v[leader], kept)

    centre = tcav_x_m - scenario.cav.offset_m
    span = spacing("FHDV1", "PHDV1")
    x = {"FHDV1": centre - 0.5 * span, "PHDV1": centre + 0.5 * span}
    x["FHDV2"] = x["FHDV1"] - spacing("FHDV2", "FHDV1")
    x["PHDV2"] = x["PHDV1"] + spacing("PHDV1", "PHDV2")
    out: dict[str, ChdvInit] = {}
    for role in ROLES:
        c = lc.chdv(role)
        xi = x[role] if c.position_m is None else tcav_x_m + c.position_m
        out[role] = ChdvInit(c.id, role, index, lc.target_lane, xi, v[role], scenario.profile(c.cooperation))
    return out
