r"""Surrogate safety measures (SSM) of a trace, as SUMO's SSM device defines them.

Pure numpy on the trace columns (:data:`cavlc.core.records.TRACE_COLUMNS`) and the scenario's
geometry; the thresholds are :class:`cavlc.core.config.SafetyMeasures`. The definitions follow
SUMO's documentation of its SSM device,
https://sumo.dlr.de/docs/Simulation/Output/SSM_Device.html (sections TTC, DRAC, PET, TGAP), and
its implementation (``src/microsim/devices/MSDevice_SSM.cpp``: ``computeTTC``, ``computeDRAC``,
``computeGlobalMeasures``) where the page leaves a case open; ``docs/model.md`` 8 has the whole
account.

**Pairs** (lead/follow situations, SUMO's ``FOLLOWING_FOLLOWER``): at each step every vehicle is
a follower of the nearest vehicle ahead of it (by ``x``) in each lane it occupies. A vehicle
occupies the lane whose centre is nearest its ``y`` (lane k's centre is at ``y = k l_w``); the
TCAV, while it is ``changing`` or ``aborting``, occupies both the lane it started the lane change
from (its ``lane``) and the target lane (the lane of that lane change's CHDVs in the trace). So
during a lane change the TCAV is measured against its target lane's leader and its origin lane's
leader, and the target lane's follower against the TCAV. Where a row has several leaders its
value is the worst: the least THW, the least TTC, the largest DRAC. Only vehicles in the trace
count.

With the follower's speed :math:`v_f`, the leader's :math:`v_l`, the closing speed
:math:`\Delta v = v_f - v_l` and the bumper-to-bumper gap :math:`g = x_l - x_f - l_v`:

- THW (SUMO's TGAP, "time headway ... spacing/speed", gap based): :math:`g / v_f`; NaN at
  :math:`v_f \le 0` (SUMO: undefined at speed 0).
- TTC: :math:`g / \Delta v` when :math:`\Delta v > 0`, NaN otherwise (SUMO: defined only for a
  faster follower).
- DRAC: :math:`\Delta v^2 / (2 g)` when :math:`\Delta v > 0`, 0 otherwise (SUMO's
  ``computeDRAC``: "no need to brake").
- :math:`g \le 0` (the rectangles overlap along the lane: a collision, which
  :mod:`cavlc.core.safety` reports): TTC and THW 0, DRAC NaN (SUMO: "collision already happened").
- No leader: NaN, all three.

**PET at a merge** (SUMO: :math:`PET = t_B - t_A`, the second vehicle's conflict-area entry time
less the first one's exit time; SUMO takes a merge's conflict area as the cross section at the
start of the common lane). A lane change's TCAV enters the target lane at :math:`t_m`, the time
its centre crosses the boundary between the lanes (:math:`y` midway between the two centres;
interpolated linearly between steps), at :math:`x_m`. Its body then covers
:math:`[x_m - l_v/2, x_m + l_v/2]` of the target lane; the two ends are the cross sections:

- front, :math:`x_m + l_v/2` (the TCAV's front bumper): PHDV1, the first vehicle, left it when its
  rear bumper passed it at :math:`t_A`; the TCAV entered it at :math:`t_m`:
  :math:`PET_{P} = t_m - t_A`;
- rear, :math:`x_m - l_v/2` (the TCAV's rear bumper): the TCAV, the first vehicle, leaves it at
  :math:`t_m`; FHDV1's front bumper reaches it at :math:`t_B`: :math:`PET_{F} = t_B - t_m`.

The lane change's PET is the smaller. At equal, constant speeds :math:`v` and bumper gaps
:math:`g` it is :math:`g / v`, the time gap at the merge. A crossing before the first or after
the last row of that vehicle is extrapolated at its speed there (never: :math:`\pm\infty`); a
negative PET means that vehicle was still in (PHDV1) or already in (FHDV1) the TCAV's stretch of
the lane when the TCAV entered it. NaN: the TCAV never crossed into the target lane, or the CHDV
is not in the trace.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cavlc.core.arrays import FloatArray, IntArray
from cavlc.core.config import Scenario
from cavlc.core.records import SSM_COLUMNS

_CHANGING = ("changing", "aborting")


def per_step(columns: Mapping[str, Any], scenario: Scenario) -> dict[str, FloatArray]:
    """The safety measures of every row, that vehicle as a follower (see the module docstring):
    ``thw_s``, ``ttc_s``, ``drac_mps2``, aligned with the rows of ``columns``."""
    step = np.asarray(columns["step"], dtype=np.int64)
    n = len(step)
    x = np.asarray(columns["x"], dtype=np.float64)
    v = np.asarray(columns["v"], dtype=np.float64)
    row, lane = _occupancy(columns, scenario)
    # every (row, lane) entry sorted along its lane at its step: each entry's leader is the next one
    order = np.lexsort((row, x[row], lane, step[row]))
    row, lane = row[order], lane[order]
    same = (step[row[1:]] == step[row[:-1]]) & (lane[1:] == lane[:-1])
    f, lead = row[:-1][same], row[1:][same]
    g = x[lead] - x[f] - scenario.vehicle.length_m  # bumper to bumper [m]
    dv = v[f] - v[lead]  # closing speed [m/s]
    with np.errstate(divide="ignore", invalid="ignore"):
        thw = np.where(v[f] > 0.0, np.maximum(g, 0.0) / v[f], np.nan)
        ttc = np.where(g <= 0.0, 0.0, np.where(dv > 0.0, g / dv, np.nan))
        drac = np.where(g <= 0.0, np.nan, np.where(dv > 0.0, dv * dv / (2.0 * g), 0.0))
    out = {c: np.full(n, np.nan) for c in SSM_COLUMNS}
    np.fmin.at(out["thw_s"], f, thw)  # fmin/fmax: NaN loses to a number, the worst leader wins
    np.fmin.at(out["ttc_s"], f, ttc)
    np.fmax.at(out["drac_mps2"], f, drac)
    return out


def _occupancy(columns: Mapping[str, Any], scenario: Scenario) -> tuple[IntArray, IntArray]:
    """``(row, lane)`` of every lane each row occupies: the lane nearest its ``y``; a TCAV changing
    lanes also its origin and target lanes (each pair once)."""
    y = np.asarray(columns["y"], dtype=np.float64)
    n = len(y)
    role = np.asarray(columns["role"], dtype=object)
    phase = np.asarray(columns["phase"], dtype=object)
    origin = np.asarray(columns["lane"], dtype=np.int64)
    nearest = np.rint(y / scenario.road.lane_width_m).astype(np.int64)
    rows = np.arange(n, dtype=np.int64)
    changing = np.flatnonzero((role == "TCAV") & np.isin(phase, _CHANGING))
    target = target_lanes(columns, scenario)[changing]
    known = target >= 0
    row = np.concatenate([rows, changing, changing[known]])
    lane = np.concatenate([nearest, origin[changing], target[known]])
    pairs = np.unique(np.stack([row, lane], axis=1), axis=0)
    return pairs[:, 0], pairs[:, 1]


def target_lanes(columns: Mapping[str, Any], scenario: Scenario) -> IntArray:
    """Per row, the target lane of its lane change: the scenario's (``lane_changes[j].target_lane``),
    else the lane its CHDVs are in (in the trace; a trace's scenario read from its metadata has no
    lane changes), else, for a TCAV row, the lane next to ``lane`` on the side of its ``y``; -1 where
    none tells."""
    role = np.asarray(columns["role"], dtype=object)
    lc = np.asarray(columns["lane_change"], dtype=np.int64)
    lane = np.asarray(columns["lane"], dtype=np.int64)
    y = np.asarray(columns["y"], dtype=np.float64)
    chdv = role != "TCAV"
    table = np.full(max(int(lc.max(initial=-1)) + 1, len(scenario.lane_changes)), -1, dtype=np.int64)
    mark = chdv & (lc >= 0)
    table[lc[mark]] = lane[mark]  # a lane change's CHDVs all drive on its target lane
    table[: len(scenario.lane_changes)] = [c.target_lane for c in scenario.lane_changes]
    out = np.where(lc >= 0, table[np.maximum(lc, 0)] if len(table) else -1, -1).astype(np.int64)
    side = np.sign(y - lane * scenario.road.lane_width_m).astype(np.int64)
    guess = np.where(side != 0, lane + side, -1)
    return np.where((out < 0) & ~chdv, guess, out).astype(np.int64)


@dataclass(frozen=True)
class MergePet:
    """The PET of one lane change's merge (module docstring): NaN where undefined."""

    lane_change: int
    t_merge_s: float  # when the TCAV's centre crossed into the target lane [s]
    x_merge_m: float  # where [m]
    phdv1_s: float  # PHDV1 left the TCAV's front cross section this long before the TCAV entered [s]
    fhdv1_s: float  # FHDV1 reached the TCAV's rear cross section this long after [s]

    @property
    def pet_s(self) -> float:
        """The merge's PET, the smaller of the two (NaN if neither is defined) [s]."""
        values = [p for p in (self.phdv1_s, self.fhdv1_s) if not math.isnan(p)]
        return min(values) if values else math.nan


def pet(columns: Mapping[str, Any], scenario: Scenario) -> tuple[MergePet, ...]:
    """The PET of every lane change the TCAV's rows name, in order (see the module docstring)."""
    t = np.asarray(columns["t"], dtype=np.float64)
    role = np.asarray(columns["role"], dtype=object)
    lc = np.asarray(columns["lane_change"], dtype=np.int64)
    lane = np.asarray(columns["lane"], dtype=np.int64)
    x = np.asarray(columns["x"], dtype=np.float64)
    y = np.asarray(columns["y"], dtype=np.float64)
    v = np.asarray(columns["v"], dtype=np.float64)
    half = 0.5 * scenario.vehicle.length_m
    w = scenario.road.lane_width_m
    target = target_lanes(columns, scenario)
    tcav = role == "TCAV"
    out = []
    for j in np.unique(lc[tcav]).tolist():
        mine = _by_time(t, tcav & (lc == j))
        origin, goal = int(lane[mine[0]]), int(target[mine[0]])
        t_m = x_m = math.nan
        if goal >= 0 and goal != origin:
            # signed distance past the boundary, toward the target lane
            d = (y[mine] - 0.5 * (origin + goal) * w) * np.sign(goal - origin)
            t_m, x_m = _entry(t[mine], x[mine], d)
        p_s = f_s = math.nan
        if not math.isnan(t_m):
            phdv1 = _by_time(t, (role == "PHDV1") & (lc == j))
            fhdv1 = _by_time(t, (role == "FHDV1") & (lc == j))
            if len(phdv1):
                p_s = t_m - _reach(t[phdv1], x[phdv1] - half, v[phdv1], x_m + half)
            if len(fhdv1):
                f_s = _reach(t[fhdv1], x[fhdv1] + half, v[fhdv1], x_m - half) - t_m
        out.append(MergePet(int(j), t_m, x_m, p_s, f_s))
    return tuple(out)


def _by_time(t: FloatArray, where: NDArray[np.bool_]) -> IntArray:
    idx = np.flatnonzero(where)
    return idx[np.argsort(t[idx], kind="stable")]


def _entry(t: FloatArray, x: FloatArray, d: FloatArray) -> tuple[float, float]:
    """``(t, x)`` where ``d`` first reaches 0 from below, linear between rows; NaN if it never does."""
    past = np.flatnonzero(d >= 0.0)
    if len(past) == 0:
        return math.nan, math.nan
    k = int(past[0])
    if k == 0:
        return float(t[0]), float(x[0])
    a = float(-d[k - 1] / (d[k] - d[k - 1]))
    return float(t[k - 1] + a * (t[k] - t[k - 1])), float(x[k - 1] + a * (x[k] - x[k - 1]))


def _reach(t: FloatArray, pos: FloatArray, v: FloatArray, at: float) -> float:
    """When ``pos`` (a bumper moving at ``v``) first reaches ``at``: linear between rows,
    extrapolated at the speed of the first or last row outside them (never: +-inf)."""
    s = pos - at
    past = np.flatnonzero(s >= 0.0)
    if len(past) == 0:
        return float(t[-1] - s[-1] / v[-1]) if v[-1] > 0.0 else math.inf
    k = int(past[0])
    if k > 0:
        return float(t[k - 1] + (-s[k - 1]) / (s[k] - s[k - 1]) * (t[k] - t[k - 1]))
    if s[0] == 0.0:
        return float(t[0])
    return float(t[0] - s[0] / v[0]) if v[0] > 0.0 else -math.inf


@dataclass(frozen=True)
class RunMeasures:
    """The surrogate safety measures of a run, against :class:`cavlc.core.config.SafetyMeasures`.

    NaN where no row defines the measure (no leader ever, never closing in, no merge); the time
    columns count the steps at which some row is past the threshold, times the step tau (0.0 when
    none is). Thresholds compare strictly, as SUMO's: TTC < ``ttc_s``, THW < ``thw_s``, DRAC >
    ``drac_mps2``, PET < ``pet_s``.
    """

    min_ttc_s: float  # least TTC over rows and steps [s]; NaN: no pair ever closed in
    min_thw_s: float  # least time headway [s]; NaN: no row had a moving follower with a leader
    max_drac_mps2: float  # largest DRAC [m/s^2]; 0: pairs, none closing in; NaN: no pair
    min_pet_s: float  # least finite PET over the lane changes' merges [s]; NaN: none
    ttc_below_s: float  # time in which some pair had TTC below the threshold [s]
    thw_below_s: float  # ... THW below its threshold [s]
    drac_above_s: float  # ... DRAC above its threshold [s]
    pet_below: int  # lane changes whose merge's PET is below its threshold


def run_measures(columns: Mapping[str, Any], scenario: Scenario) -> RunMeasures:
    """The measures of a run's trace: its ``SSM_COLUMNS`` where it has them (else :func:`per_step`
    computes them) and the PET of each merge (:func:`pet`)."""
    if all(c in columns for c in SSM_COLUMNS):
        m = {c: np.asarray(columns[c], dtype=np.float64) for c in SSM_COLUMNS}
    else:
        m = per_step(columns, scenario)
    thr = scenario.safety_measures
    step = np.asarray(columns["step"], dtype=np.int64)
    tau = scenario.timing.step_s

    def steps_s(flagged: NDArray[np.bool_]) -> float:
        return float(len(np.unique(step[flagged]))) * tau

    pets = np.array([p.pet_s for p in pet(columns, scenario)], dtype=np.float64)
    finite = pets[np.isfinite(pets)]
    with np.errstate(invalid="ignore"):
        return RunMeasures(
            min_ttc_s=_reduce(np.fmin, m["ttc_s"]),
            min_thw_s=_reduce(np.fmin, m["thw_s"]),
            max_drac_mps2=_reduce(np.fmax, m["drac_mps2"]),
            min_pet_s=float(finite.min()) if len(finite) else math.nan,
            ttc_below_s=steps_s(m["ttc_s"] < thr.ttc_s),
            thw_below_s=steps_s(m["thw_s"] < thr.thw_s),
            drac_above_s=steps_s(m["drac_mps2"] > thr.drac_mps2),
            pet_below=int(np.count_nonzero(pets < thr.pet_s)),
        )


def _reduce(op: np.ufunc, values: FloatArray) -> float:
    """``op`` (``np.fmin``/``np.fmax``) over ``values``, NaN ignored; NaN if there is no number."""
    return float(op.reduce(values)) if len(values) else math.nan


__all__ = ["MergePet", "RunMeasures", "per_step", "pet", "run_measures", "target_lanes"]
