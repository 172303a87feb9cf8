"""The independent safety check: from the trace alone.

It reuses no controller code: it reads the trace's state columns (see
``cavlc.core.records.STATE_COLUMNS``: a trace written before the surrogate
safety measures has them all) and the geometry of the scenario, and
reports every violation of:

- ``overlap``: two vehicles' rectangles (``length x width``) overlap. Each
  rectangle is replaced by the axis-aligned box that bounds it at its logged
  heading, so the check is conservative (it can report a near miss of
  rotated boxes as an overlap, never miss one).
- ``buffer_contact``: two buffer circles (radius R) intersect or touch
  (centre distance <= 2R), for the pairs the framework controls: the TCAV
  with the CHDVs of its current lane change once it has left the centre of
  the lane it started that lane change from (|y - y_lane| > 0.01 m), and any
  two vehicles in the same lane (|dy| < 0.5 m). Circles of vehicles side by
  side on adjacent lanes always overlap (2R = 6 m > 3.7 m) and are not checked.
- ``gap_l1`` / ``gap_l2``: while the TCAV is changing lanes or aborting, the
  signed centre-to-centre gaps TCAV - FHDV1, PHDV1 - TCAV >= l1 and
  FHDV1 - FHDV2, PHDV2 - PHDV1 >= l2 of its current lane change.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cavlc.core.config import Scenario

#: Numerical tolerance of the checks [m].
TOL_M = 1e-6
_LEFT_LANE_M = 0.01
_SAME_LANE_M = 0.5


@dataclass(frozen=True)
class Violation:
    kind: str  # overlap, buffer_contact, gap_l1, gap_l2
    step: int
    t: float  # [s]
    vehicles: tuple[str, str]
    value: float  # measured [m]
    limit: float  # required [m]


@dataclass(frozen=True)
class SafetyReport:
    violations: tuple[Violation, ...] = field(default=())
    steps_checked: int = 0
    pairs_checked: int = 0

    @property
    def ok(self) -> bool:
        return not self.violations

    def of_kind(self, kind: str) -> tuple[Violation, ...]:
        return tuple(v for v in self.violations if v.kind == kind)

    def summary(self) -> str:
        if self.ok:
            return f"safe: {self.steps_checked} steps, {self.pairs_checked} pair checks"
        kinds: dict[str, int] = {}
        for v in self.violations:
            kinds[v.kind] = kinds.get(v.kind, 0) + 1
        return ", ".join(f"{k}: {n}" for k, n in sorted(kinds.items()))


def check_trace(columns: Mapping[str, Any], scenario: Scenario) -> SafetyReport:
    """Check a trace given as columns (name -> array or list), see the module docstring."""
    step = np.asarray(columns["step"], dtype=np.int64)
    t = np.asarray(columns["t"], dtype=np.float64)
    vid = np.asarray(columns["vehicle"], dtype=object)
    role = np.asarray(columns["role"], dtype=object)
    lc = np.asarray(columns["lane_change"], dtype=np.int64)
    lane = np.asarray(columns["lane"], dtype=np.int64)
    phase = np.asarray(columns["phase"], dtype=object)
    x = np.asarray(columns["x"], dtype=np.float64)
    y = np.asarray(columns["y"], dtype=np.float64)
    heading = np.asarray(columns.get("heading", np.zeros_like(x)), dtype=np.float64)
    L, W = scenario.vehicle.length_m, scenario.vehicle.width_m
    R = scenario.vehicle.buffer_radius_m
    w_lane = scenario.road.lane_width_m
    l1, l2 = scenario.safety.l1_m, scenario.safety.l2_m
    # half extents of the bounding boxes
    c, s = np.abs(np.cos(heading)), np.abs(np.sin(heading))
    hx = 0.5 * L * c + 0.5 * W * s
    hy = 0.5 * L * s + 0.5 * W * c

    out: list[Violation] = []
    pairs = 0
    order = np.argsort(step, kind="stable")
    uniq, starts = np.unique(step[order], return_index=True)
    bounds = [*starts.tolist(), len(order)]
    for n in range(len(uniq)):
        idx = order[bounds[n] : bounds[n + 1]]
        k, tk = int(uniq[n]), float(t[idx[0]])
        tcav = [i for i in idx if role[i] == "TCAV"]
        ti = tcav[0] if tcav else None
        left_lane = ti is not None and abs(y[ti] - lane[ti] * w_lane) > _LEFT_LANE_M
        for a_pos, i in enumerate(idx):
            for j in idx[a_pos + 1 :]:
                if vid[i] == vid[j]:
                    continue
                pairs += 1
                dx, dy = float(abs(x[i] - x[j])), float(abs(y[i] - y[j]))
                names = (str(vid[i]), str(vid[j]))
                if dx < hx[i] + hx[j] - TOL_M and dy < hy[i] + hy[j] - TOL_M:
                    out.append(Violation("overlap", k, tk, names, math.hypot(dx, dy), float(hx[i] + hx[j])))
                same_lane = dy < _SAME_LANE_M
                controlled = False
                if ti is not None and (i == ti or j == ti):
                    other = j if i == ti else i
                    controlled = left_lane and role[other] != "TCAV" and lc[other] == lc[ti]
                if same_lane or controlled:
                    d = math.hypot(dx, dy)
                    if d <= 2.0 * R + TOL_M:
                        out.append(Violation("buffer_contact", k, tk, names, float(d), 2.0 * R))
        if ti is not None and phase[ti] in ("changing", "aborting"):
            xs = {str(role[i]): x[i] for i in idx if role[i] != "TCAV" and lc[i] == lc[ti]}
            ids = {str(role[i]): str(vid[i]) for i in idx if role[i] != "TCAV" and lc[i] == lc[ti]}
            me = str(vid[ti])
            checks = [
                ("gap_l1", "FHDV1", None, l1),
                ("gap_l1", None, "PHDV1", l1),
                ("gap_l2", "FHDV2", "FHDV1", l2),
                ("gap_l2", "PHDV1", "PHDV2", l2),
            ]
            for kind, back, front, limit in checks:
                if (back is not None and back not in xs) or (front is not None and front not in xs):
                    continue
                xb = x[ti] if back is None else xs[back]
                xf = x[ti] if front is None else xs[front]
                gap = float(xf - xb)
                if gap < limit - TOL_M:
                    nb = me if back is None else ids[back]
                    nf = me if front is None else ids[front]
                    out.append(Violation(kind, k, tk, (nb, nf), gap, float(limit)))
    return SafetyReport(tuple(out), len(uniq), pairs)
