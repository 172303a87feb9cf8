"""Scenario builders for the core tests (dataclasses only, no YAML)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from cavlc.core.config import ROLES, Chdv, CooperationProfile, Headway, LaneChange, Scenario, Traffic

#: Spacious initial traffic (1 s time gap), so that the core's tests do not depend on the calibrated
#: (dense) default headway.
BENIGN_HEADWAY = Headway(time_gap_s=1.0)


def lane_change(
    index: int, target_lane: int, cooperation: str | Sequence[str] = "active", **overrides: dict[str, Any]
) -> LaneChange:
    """Four CHDVs; ``cooperation`` one name or one per role (ROLES order); ``overrides[role]`` fields."""
    coops = [cooperation] * 4 if isinstance(cooperation, str) else list(cooperation)
    chdvs = []
    for role, coop in zip(ROLES, coops, strict=True):
        c = Chdv(role=role, id=f"lc{index}.{role}", cooperation=coop)  # type: ignore[arg-type]
        if role in overrides:
            c = replace(c, **overrides[role])
        chdvs.append(c)
    return LaneChange(target_lane=target_lane, chdvs=tuple(chdvs))


def scenario(
    n_lane_changes: int = 1,
    cooperation: str | Sequence[str] = "active",
    seed: int = 0,
    speed_std_mps: float = 1.34112,
    **kwargs: Any,
) -> Scenario:
    lcs = tuple(lane_change(i, i + 1, cooperation) for i in range(n_lane_changes))
    traffic = kwargs.pop("traffic", Traffic(seed=seed, speed_std_mps=speed_std_mps, headway=BENIGN_HEADWAY))
    return Scenario(name="t", lane_changes=lcs, traffic=traffic, **kwargs)


#: The first release's driver: he applies the advice as it is (no safety layer, no comfort limit).
ADVICE_ONLY: dict[str, Any] = {"keeps_safe": False, "reaction_time_s": 0.0, "comfort_jerk_mps3": None}

#: The first release's inactive range [m/s^2] (its calibration in traffic no road carries).
FIRST_INACTIVE_RANGE_MPS2 = 1.15625


def advice_only(p: CooperationProfile) -> CooperationProfile:
    """``p`` driven as the first release drove every CHDV: the advice is the car's input."""
    return replace(p, **ADVICE_ONLY)


def first_release(sc: Scenario) -> Scenario:
    """``sc`` under the first release's model readings (preset paper-literal's, apart from the headway):
    drivers who apply the advice, the first inactive range, the far CHDV at the physical limits in the near
    rows, eq. 3's TCAV acceleration, independent speeds. The mechanism tests whose scenarios were built on
    them (a squeeze that aborts, a QP that relaxes) keep testing the mechanism, not the defaults."""
    r = FIRST_INACTIVE_RANGE_MPS2
    profiles = tuple(
        advice_only(replace(p, d_max_mps2=-r, a_max_mps2=r) if p.name == "inactive" else p) for p in sc.cooperation
    )
    return replace(
        sc,
        cooperation=profiles,
        controller=replace(sc.controller, far_rows="physical", tcav_accel_mps2=None),
        traffic=replace(sc.traffic, generator="independent"),
    )
