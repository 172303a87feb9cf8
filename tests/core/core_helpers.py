"""Scenario builders for the core tests (dataclasses only, no YAML)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from cavlc.core.config import ROLES, Chdv, Headway, LaneChange, Scenario, Traffic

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
