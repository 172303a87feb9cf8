"""The closed loop (Figure 4), for a batch of runs at once: plan the TCAVs, solve the near MPCs, then the far
MPCs, advance every vehicle. A single run is a batch of one (:func:`run_scenario`).

One lane change of one run, step by step (``tau``):

1. **Waiting** (TCAV in its lane centre). Plan the lane change from the
   current pose (:func:`~cavlc.core.planner.plan_lane_change`). It is
   *feasible* when the current gaps already meet l1 (TCAV-near) and l2
   (near-far), the window is non-empty and both near QPs, with the plan
   as reference, are solvable with their hard constraints (relaxation level
   0, the cooperation profile as the paper has it). Feasible: the lane change
   starts at this step with those solutions. Not feasible: the TCAV keeps its
   lane and speed and the CHDVs are controlled (relaxation ladder allowed)
   against the waiting TCAV, which opens the gap ("waiting-adjusting"; each
   near CHDV refers to the more demanding of the TCAV's two futures, see
   :meth:`_Batch._waiting_references`); rechecked next step. After
   ``round(max_wait_s / tau)`` waiting steps without feasibility the lane
   change fails and the sequence stops.
2. **Changing**. Replan (the end point is kept while admissible), solve the
   near QPs (levels 0..1). If one has no solution with its hard gap and
   circle rows, that is a ``solver_failure`` event and the TCAV **fallback**
   is chosen by predicted clearance (:mod:`cavlc.core.fallback`).
3. **Aborting** (a fallback chose to return to the original lane centre):
   the same, towards the original lane; on arrival the lane change is
   reported ``aborted`` and the sequence stops.

Far QPs are always solved after the near ones, against the near CHDV's
predicted states (ladder 0..1, then the fallback input; :mod:`cavlc.core.ladder`).
Every relaxation and fallback is counted and is an :class:`~cavlc.core.records.Event`.

A lane change is complete when ``|y - y_target| <= COMPLETION_Y_TOL_M`` and
``|heading| <= COMPLETION_HEADING_TOL_RAD``. The CHDVs of a finished lane
change leave the simulation (the paper models only the target lane's four
CHDVs); the next lane change's CHDVs are placed around the TCAV when it
begins (:mod:`cavlc.core.traffic`).

The batch. Runs step together: at each step the plans of every run are one
array computation, so are the CHDVs' problems and QP vectors, the checks and
the motion; only the QP solves go one by one to the backend. Which runs may
share a batch is explicit (:data:`PER_RUN_FIELDS`); a run's numbers do not
depend on the other runs of its batch, bit for bit (:mod:`cavlc.core.arrays`,
and a solver per run in :mod:`cavlc.core.qp`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cavlc.core import dynamics, ssm
from cavlc.core.arrays import BoolArray, FloatArray, IntArray, concat, put, take
from cavlc.core.config import ROLES, CooperationProfile, Scenario
from cavlc.core.drivers import (
    DriverTable,
    Prediction,
    advice_for,
    equilibrium_speed,
    idm_acceleration,
    is_human,
    needed_braking,
    safety_cap,
)
from cavlc.core.drivers import apply as apply_drivers
from cavlc.core.fallback import OPTIONS, Choice, Option, choose, eligible
from cavlc.core.ladder import Solutions, score, solve_ladder
from cavlc.core.mpc import FOLLOWER, LEADER, ChdvMpc, FarView, Problems, required_gap_m
from cavlc.core.planner import (
    PlannerParams,
    Plans,
    Window,
    advance,
    follow_path,
    hold_lane,
    lane_change_acceleration,
    plan_lane_change,
)
from cavlc.core.qp import QPBackend, SolveStats, make_backend
from cavlc.core.records import (
    INT_COLUMNS,
    STATE_COLUMNS,
    TEXT_COLUMNS,
    Event,
    EventKind,
    EventLevel,
    LaneChangeOutcome,
    Observer,
    QpEffort,
    RunResult,
    StepRecord,
    Trace,
    row_of,
)
from cavlc.core.traffic import SpeedDraw, draw_speeds, place_chdvs

#: Most runs stepped together. A step's array work is shared by more runs the wider the batch, and
#: outweighs the solvers' larger working set: on the benchmark's 641 runs, overhead over PIQP's own time
#: 1.61-1.63x at 128, 1.50-1.52x at 256, 1.47-1.49x at 512, 1.43x at 1024 (one batch); peak memory
#: 139, 192 and 218 MB at 256, 512 and 1024 (measured here, alternated).
DEFAULT_WIDTH = 1024
#: The fields of a scenario that may differ between the runs of one batch: each run reads its own.
#: Runs that differ in any other field (a new section too) go to different batches (:func:`batch_key`).
PER_RUN_FIELDS: tuple[str, ...] = (
    "name",
    "description",
    "traffic",
    "cav",
    "lane_changes",
    "cooperation",
    "safety_measures",  # thresholds of what a run's summary counts: no part of the loop
    "sweep",
)
#: Lateral tolerance for "reached the target lane centre" [m].
COMPLETION_Y_TOL_M = 0.05
#: Heading tolerance for "heading ~ 0" at completion [rad].
COMPLETION_HEADING_TOL_RAD = 0.01

WAITING, CHANGING, ABORTING = 0, 1, 2
_PHASES = np.array(["waiting", "changing", "aborting"], dtype=object)
_LABELS = np.array(["solved", "relaxed_velocity", "relaxed_gap", "fallback_input"], dtype=object)
_ROLE_NAMES = np.array(["TCAV", *ROLES], dtype=object)
# role indices in ROLES order (FHDV2, FHDV1, PHDV1, PHDV2)
F2, F1, P1, P2 = (ROLES.index(r) for r in ("FHDV2", "FHDV1", "PHDV1", "PHDV2"))
#: near role -> (side, its far role, the other near role); far role -> (side, its near role)
NEAR = {F1: (FOLLOWER, F2, P1), P1: (LEADER, P2, F1)}
FAR = {F2: (FOLLOWER, F1), P2: (LEADER, P1)}
#: the current gaps of the feasibility test: TCAV-FHDV1, PHDV1-TCAV (l1), FHDV1-FHDV2, PHDV2-PHDV1 (l2)
_GAP_ROLES = ("FHDV1", "PHDV1", "FHDV2", "PHDV2")

#: one part of a step: the runs, their TCAV plans and their near CHDVs' solutions (by role index)
Part = tuple[IntArray, Plans, dict[int, Solutions]]


def batch_key(scenario: Scenario) -> tuple[tuple[str, Any], ...]:
    """Runs with equal keys may share a batch: every field of the scenario but :data:`PER_RUN_FIELDS`."""
    return tuple(
        (f.name, getattr(scenario, f.name)) for f in dataclasses.fields(scenario) if f.name not in PER_RUN_FIELDS
    )


def run_batch(
    scenarios: Sequence[Scenario],
    observers: Sequence[Observer | None] | None = None,
    *,
    backend: QPBackend | None = None,
    width: int = DEFAULT_WIDTH,
    events: bool = True,
    stats: SolveStats | None = None,
) -> list[RunResult]:
    """Run every scenario, up to ``width`` runs of one :func:`batch_key` at a time. Results in input order.

    ``observers[i]`` (if any) sees run ``i``'s steps and events as they come. ``backend`` replaces the
    one the scenarios' ``solver`` section names (for tests: e.g. one that fails on purpose).
    ``events=False``: the results hold no events, and their messages are never written (sweeps).
    ``stats``: the QP solves' cost is added to it (benchmarks).
    """
    if width < 1:
        raise ValueError(f"width must be >= 1, got {width}")
    obs = list(observers) if observers is not None else [None] * len(scenarios)
    if len(obs) != len(scenarios):
        raise ValueError(f"{len(obs)} observers for {len(scenarios)} scenarios")
    groups: dict[tuple[tuple[str, Any], ...], list[int]] = {}
    for i, sc in enumerate(scenarios):
        groups.setdefault(batch_key(sc), []).append(i)
    results: list[RunResult | None] = [None] * len(scenarios)
    for members in groups.values():
        for start in range(0, len(members), width):
            chunk = members[start : start + width]
            sc = scenarios[chunk[0]]
            solver = backend or make_backend(sc.solver.backend, sc.solver.options_dict())
            before = dataclasses.replace(solver.stats)
            done = _Batch([scenarios[i] for i in chunk], [obs[i] for i in chunk], solver, events).run()
            if stats is not None:
                stats.add(
                    SolveStats(
                        *(getattr(solver.stats, f) - getattr(before, f) for f in ("qps", "setups", "solve_time_s"))
                    )
                )
            for i, r in zip(chunk, done, strict=True):
                results[i] = r
    return [r for r in results if r is not None]


def run_scenario(scenario: Scenario, observer: Observer | None = None, *, solver: QPBackend | None = None) -> RunResult:
    """Run the whole lane-change sequence of ``scenario`` in closed loop: a batch of one."""
    return run_batch([scenario], [observer], backend=solver)[0]


class _Batch:
    """The runs of one batch: the loop's state as arrays over the runs (index ``i``, ROLES order for CHDVs)."""

    def __init__(self, scenarios: list[Scenario], observers: list[Observer | None], backend: QPBackend, events: bool):
        self.scs, self.observers, self.backend, self.keep_events = scenarios, observers, backend, events
        self.effort = any(o is not None for o in observers)
        sc = scenarios[0]  # every field read from it is the same for the whole batch (batch_key)
        self.B = B = len(scenarios)
        self.tau = sc.timing.step_s
        self.road, self.safety, self.controller = sc.road, sc.safety, sc.controller
        self.mpc = ChdvMpc(sc)
        self.Np = self.mpc.Np
        lim = sc.limits
        self.a_cap = (
            lim.a_max_lane_change_mps2 if sc.controller.tcav_accel_mps2 is None else sc.controller.tcav_accel_mps2
        )
        self.accels = {"hold": 0.0, "brake": -abs(lim.a_max_lane_change_mps2), "emergency": lim.d_max_mps2}
        self.a_lat_max = lim.a_lat_max_mps2
        self.params = PlannerParams(
            self.tau,
            self.Np,
            lim.a_lat_max_mps2,
            required_gap_m(sc.safety.l1_m, sc.vehicle.buffer_radius_m, sc.controller.circle_margin_m),
        )
        self.max_wait_steps = round(sc.timing.max_wait_s / self.tau)
        self.max_steps = round(sc.timing.max_time_s / self.tau)
        self.max_time_s, self.max_wait_s = sc.timing.max_time_s, sc.timing.max_wait_s
        self.step = 0
        self.speeds: list[SpeedDraw] = [draw_speeds(s) for s in scenarios]
        # the TCAVs
        self.origin = np.array([s.cav.lane for s in scenarios], dtype=np.int64)
        self.x, self.y = np.zeros(B), np.asarray(self.road.lane_center_y_m(self.origin), dtype=np.float64)
        self.v = np.array([sp.tcav_mps for sp in self.speeds], dtype=np.float64)
        self.heading, self.tcav_a_prev, self.a_lc = np.zeros(B), np.zeros(B), np.full(B, self.a_cap)
        self.lc = np.zeros(B, dtype=np.int64)  # current lane change
        self.y_target, self.y_origin = np.zeros(B), np.zeros(B)
        self.phase, self.wait_steps = np.zeros(B, dtype=np.int64), np.zeros(B, dtype=np.int64)
        self.kept = hold_lane(self.x, self.y, self.v, np.zeros(B), self.params)  # the path being followed
        self.abort_end = np.full(B, math.nan)  # end point of the path back (NaN: none)
        # the CHDVs of each run's current lane change
        self.cx, self.cv, self.c_aprev = np.zeros((B, 4)), np.zeros((B, 4)), np.zeros((B, 4))
        self.c_lane = np.zeros(B, dtype=np.int64)
        self.c_ids = np.empty((B, 5), dtype=object)  # TCAV, then ROLES
        self.c_ids[:, 0] = [s.cav.id for s in scenarios]
        self.profiles: list[CooperationProfile] = []  # the distinct profiles of the batch
        self.p_code = np.zeros((B, 4), dtype=np.int64)  # run, role -> index in profiles
        self.p_lo, self.p_hi = np.zeros((B, 4)), np.zeros((B, 4))  # the profiles' input ranges
        self.p_jerk = np.full((B, 4), np.inf)  # their drivers' comfort jerk [m/s^3] (inf: none), the MPC's too
        self.drivers = DriverTable.empty(B)  # the humans who drive the CHDVs (cavlc.core.drivers)
        self.human = np.zeros((B, 4), dtype=bool)  # a driver who does more than apply the advice
        self.c_v0 = np.zeros((B, 4))  # each CHDV's driver's desired speed (an equilibrium at the start) [m/s]
        # the drivers' IDM time gap per run [s]: drivers.time_gap, else the traffic's headway's
        self.idm_T = np.array(
            [sc.drivers.time_gap_s if sc.drivers.time_gap_s is not None else sc.traffic.headway.time_gap_s
             for sc in scenarios]
        )  # fmt: skip
        self.idm, self.width, self.buffer = sc.drivers, sc.vehicle.width_m, 2.0 * self.mpc.radius + self.mpc.margin
        self.length = sc.vehicle.length_m
        self.limits = (lim.d_max_mps2, lim.a_max_mps2)
        self.rngs: list[np.random.Generator | None] = [None] * B  # each run's execution-noise stream
        self._predicted: tuple[int, Prediction] | None = None  # (step, every run's driver prediction)
        self.g2 = required_gap_m(sc.safety.l2_m, sc.vehicle.buffer_radius_m, sc.controller.circle_margin_m)
        # each far CHDV's predicted positions and speeds of the last step (NaN: none yet): its plan
        self.far_plan_x, self.far_plan_v = np.full((B, 4, self.Np), np.nan), np.full((B, 4, self.Np), np.nan)
        self.comfort_steps, self.safety_steps = np.zeros(B, dtype=np.int64), np.zeros(B, dtype=np.int64)
        # this lane change's statistics
        self.min_dist = np.full((B, 4), math.inf)
        self.qp_solved, self.qp_failed = np.zeros(B, dtype=np.int64), np.zeros(B, dtype=np.int64)
        self.relaxations, self.fallbacks = np.zeros(B, dtype=np.int64), np.zeros(B, dtype=np.int64)
        self.jerk_chdv, self.jerk_tcav = np.zeros(B), np.zeros(B)
        self.accel_chdv = np.zeros(B)  # largest |input| a CHDV applied [m/s^2]
        self.spent = np.zeros((B, 4, 3))  # this step's QPs, iterations and solve time per role (observers)
        self.outcomes: list[list[LaneChangeOutcome]] = [[] for _ in range(B)]
        self.events: list[list[Event]] = [[] for _ in range(B)]
        self.active, self.end_step = np.ones(B, dtype=bool), np.zeros(B, dtype=np.int64)
        self._blocks: list[dict[str, NDArray[Any]]] = []  # trace rows, appended in each run's order

    # ---- small helpers -----------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.step * self.tau

    def _event(self, i: int, kind: EventKind, level: EventLevel, message: str, vehicle: str = "") -> None:
        if not self.keep_events:
            return
        ev = Event(kind, self.step, self.t, level, message, int(self.lc[i]), vehicle)
        self.events[i].append(ev)
        observer = self.observers[i]
        if observer is not None:
            observer.on_event(ev)

    def _rows(self, idx: IntArray, n_per: int, cols: dict[str, NDArray[Any]]) -> None:
        """Append trace rows: ``n_per`` rows per run of ``idx``, each column ``(len(idx), n_per)``."""
        block = {c: np.array(v).reshape(-1) for c, v in cols.items()}  # copies: the state arrays change
        block["_run"] = np.repeat(idx, n_per)
        self._blocks.append(block)

    def _state(self, idx: IntArray, role: int) -> FloatArray:
        return np.stack([self.cx[idx, role], self.cv[idx, role]], axis=1)

    def _solve(self, pb: Problems, role: int, first: int, last: int, fallback: bool) -> Solutions:
        """The ladder for ``pb``; every QP it solves is counted for its run (and, observed, its effort)."""
        s = solve_ladder(self.mpc, self.backend, pb, self.profiles, first, last, fallback, self.effort)
        self.qp_solved[pb.runs] += s.solved
        self.qp_failed[pb.runs] += s.failed
        if self.effort:
            self.spent[pb.runs, role] += np.stack([s.solved + s.failed, s.iterations, s.seconds], axis=1)
        return s

    # ---- lane changes ------------------------------------------------------------------------------
    def _begin(self, i: int) -> None:
        """Start lane change ``lc[i]`` of run ``i``: place its CHDVs around the TCAV."""
        sc = self.scs[i]
        j = int(self.lc[i])
        lc = sc.lane_changes[j]
        self.outcomes[i].append(LaneChangeOutcome(index=j, target_lane=lc.target_lane))
        speed_ref = None if j == 0 or self.controller.later_lane_speeds == "traffic" else float(self.v[i])
        placed = place_chdvs(sc, j, float(self.x[i]), self.speeds[i], speed_ref)
        for r, role in enumerate(ROLES):
            c = placed[role]
            self.cx[i, r], self.cv[i, r] = c.x_m, c.v_mps
            self.c_ids[i, r + 1] = c.id
            self.p_lo[i, r], self.p_hi[i, r] = c.profile.d_max_mps2, c.profile.a_max_mps2
            jerk = c.profile.comfort_jerk_mps3
            self.p_jerk[i, r] = np.inf if jerk is None else jerk
            self.drivers.set(i, r, c.profile)
            self.human[i, r] = is_human(c.profile)
            if c.profile not in self.profiles:
                self.profiles.append(c.profile)
            self.p_code[i, r] = self.profiles.index(c.profile)
        self.c_aprev[i] = 0.0  # before its lane change a CHDV cruised (a = 0), as the TCAV did
        self.c_lane[i] = lc.target_lane
        self.y_target[i] = self.road.lane_center_y_m(lc.target_lane)
        self.y_origin[i] = self.road.lane_center_y_m(self.origin[i])
        run = np.array([i])  # each driver's desired speed makes his start an equilibrium of his IDM
        centre, _, _ = self._leaders(run)
        self.c_v0[i] = equilibrium_speed(self.cv[i], centre[0] - self.length, self.idm, self.idm_T[run])
        self.phase[i], self.wait_steps[i], self.abort_end[i] = WAITING, 0, math.nan
        self.min_dist[i] = math.inf
        self.qp_solved[i] = self.qp_failed[i] = self.relaxations[i] = self.fallbacks[i] = 0
        self.jerk_chdv[i] = self.jerk_tcav[i] = self.accel_chdv[i] = 0.0
        self.comfort_steps[i] = self.safety_steps[i] = 0
        self.far_plan_x[i] = self.far_plan_v[i] = np.nan

    def _still_rows(self, i: int, who: slice, lane: int, phase: str, x: FloatArray, y: FloatArray, v: FloatArray,
                    heading: FloatArray) -> None:  # fmt: skip
        """Rows of run ``i``'s vehicles ``who`` (of TCAV, then ROLES) that no longer move: ``phase`` in phase and
        status, no input. The CHDVs of a finished lane change (``released``), the TCAV at the end (``final``)."""
        n = len(x)
        z, text = np.zeros(n), np.full(n, phase, dtype=object)
        ints = {
            c: np.full(n, value, dtype=np.int64)
            for c, value in (("step", self.step), ("lane_change", self.lc[i]), ("lane", lane))
        }
        cols = {"t": np.full(n, self.t), "vehicle": self.c_ids[i, who], "role": _ROLE_NAMES[who], "phase": text}
        cols |= {
            "x": x.copy(),
            "y": y.copy(),
            "v": v.copy(),
            "a": z,
            "jerk": z,
            "heading": heading.copy(),
            "slack": z,
            "status": text,
        }
        self._rows(np.array([i]), n, ints | cols)

    def _end(self, i: int) -> None:
        """After lane change ``lc[i]`` stopped (completed, failed, aborted): its last rows and statistics; then
        the next lane change, or the end of the run."""
        out = self.outcomes[i][-1]
        if math.isnan(out.end_t_s):
            out.end_t_s = self.t
            if not math.isnan(out.start_t_s):
                out.duration_s = self.t - out.start_t_s
        lane_y = self.road.lane_center_y_m(float(self.c_lane[i]))
        self._still_rows(
            i, slice(1, 5), int(self.c_lane[i]), "released", self.cx[i], np.full(4, lane_y), self.cv[i], np.zeros(4)
        )
        md = np.minimum(self.min_dist[i], np.hypot(self.cx[i] - self.x[i], lane_y - self.y[i]))
        out.min_center_distance_m = {r: float(md[k]) for k, r in enumerate(ROLES)}
        out.qp_solved, out.qp_failed = int(self.qp_solved[i]), int(self.qp_failed[i])
        out.relaxations, out.fallbacks = int(self.relaxations[i]), int(self.fallbacks[i])
        out.max_abs_jerk_mps3, out.tcav_max_abs_jerk_mps3 = float(self.jerk_chdv[i]), float(self.jerk_tcav[i])
        out.max_abs_accel_mps2 = float(self.accel_chdv[i])
        out.comfort_limited, out.safety_brakes = int(self.comfort_steps[i]), int(self.safety_steps[i])
        sc, j = self.scs[i], int(self.lc[i])
        if out.status == "completed":
            self.origin[i] = sc.lane_changes[j].target_lane
            if j + 1 < len(sc.lane_changes):
                self.lc[i] = j + 1
                self._begin(i)
                return
        for k in range(j + 1, len(sc.lane_changes)):
            later = LaneChangeOutcome(index=k, target_lane=sc.lane_changes[k].target_lane)
            later.reason = "an earlier lane change did not complete"
            self.outcomes[i].append(later)
        one = slice(i, i + 1)
        self._still_rows(
            i, slice(0, 1), int(self.origin[i]), "final", self.x[one], self.y[one], self.v[one], self.heading[one]
        )
        self.active[i] = False
        self.end_step[i] = self.step
        self.backend.release(i)

    def _fail(self, i: int, reason: str, kind: EventKind) -> None:
        out = self.outcomes[i][-1]
        out.status, out.reason = "failed", reason
        self._event(i, kind, "error", reason)
        self._end(i)

    # ---- the CHDVs' problems -----------------------------------------------------------------------
    def _near_problem(self, role: int, idx: IntArray, ref: Plans) -> Problems:
        side, far, other = NEAR[role]
        return self.mpc.near_problems(
            ROLES[role],
            side,
            idx,
            self.p_code[idx, role],
            self._state(idx, role),
            np.asarray(self.road.lane_center_y_m(self.c_lane[idx]), dtype=np.float64),
            (ref.x, ref.v, ref.y),
            self._far_response(idx, side, far),
            self._state(idx, other),
            (self.p_lo[idx, role], self.p_hi[idx, role]),
            self.c_aprev[idx, role],
            self.p_jerk[idx, role],
            self._driver(idx, role),
        )

    def _predict(self, idx: IntArray) -> Prediction | None:
        """What the CHDVs' MPCs know of their drivers (:class:`cavlc.core.drivers.Prediction`), ``(k, 4)``,
        from the state now: each driver's own car-following input (IDM toward the vehicle ahead in his
        lane) and his safety layer's cap; ``None`` where every driver of these runs only applies the advice
        (the first release's reading: nothing to predict). The state changes only when the step advances:
        the whole batch's prediction is made once a step, and each caller takes its runs' rows."""
        t = self.drivers
        if not ((t.compliance[idx] != 1.0).any() or t.keeps_safe[idx].any()):
            return None
        if self._predicted is None or self._predicted[0] != self.step:
            self._predicted = (self.step, self._predict_all())
        return self._predicted[1].take(idx)

    def _predict_all(self) -> Prediction:
        """:meth:`_predict` for every run of the batch."""
        t = self.drivers
        idx = np.arange(len(self.scs))
        partial, safe = bool((t.compliance != 1.0).any()), bool(t.keeps_safe.any())
        centre, v_lead, lead = self._leaders(idx)
        cv = self.cv[idx]
        own = cv * 0
        if partial:
            gap = centre - self.length
            own = idm_acceleration(cv, self.c_v0[idx], gap, cv - v_lead, self.idm, self.idm_T[idx, None])
        cap, cap_s = np.full_like(cv, np.inf), np.zeros_like(cv)
        if safe:
            # brake lights: a CHDV ahead that brakes and is faster than the vehicle ahead of it brakes on
            # until it has that one's speed (the TCAV ahead is taken to hold its speed)
            chdv = lead < 4
            j = np.minimum(lead, 3)
            a_lead = np.take_along_axis(self.c_aprev[idx], j, axis=1)
            v_next = np.take_along_axis(v_lead, j, axis=1)
            slows = np.where(np.isfinite(centre) & chdv & (a_lead < 0.0), np.maximum(v_lead - v_next, 0.0), 0.0)
            closing = cv - (v_lead - slows)
            needed = needed_braking(centre - self.buffer, closing, t.reaction_s[idx], slows, -a_lead)
            cap = safety_cap(needed, t.keeps_safe[idx], self.idm.decel_mps2, self.limits[0])
            with np.errstate(divide="ignore", invalid="ignore"):
                cap_s = np.where(np.isfinite(cap), closing / -cap, 0.0)
        return Prediction(t.compliance[idx], own, t.keeps_safe[idx], cap, cap_s)

    def _driver(self, idx: IntArray, role: int) -> Prediction | None:
        predicted = self._predict(idx)
        return None if predicted is None else predicted.role(role)

    def _near(
        self, idx: IntArray, refs: Plans | dict[int, Plans], first: int, last: int, fallback: bool
    ) -> tuple[list[Problems], dict[int, Solutions]]:
        """Both near CHDVs' problems for the runs ``idx`` against the TCAV's ``refs``, and their ladders."""
        problems, sols = [], {}
        for role in (F1, P1):
            pb = self._near_problem(role, idx, refs[role] if isinstance(refs, dict) else refs)
            problems.append(pb)
            sols[role] = self._solve(pb, role, first, last, fallback)
        return problems, sols

    def _far_response(self, idx: IntArray, side: int, far: int) -> FarView:
        """The far CHDV as the near one's secondary-collision rows see it (``controller.far_rows``): its state,
        the input of its best response, where it plans to be (``None``: not used), and how fast his driver's
        comfort lets him get to that input (``None``: at once)."""
        state = self._state(idx, far)
        jerk = self.p_jerk[idx, far]
        ramp = (self.c_aprev[idx, far], jerk) if np.isfinite(jerk).any() else None
        mode = self.controller.far_rows
        if mode == "physical":
            return state, np.full(len(idx), self.limits[0] if side == FOLLOWER else self.limits[1]), None, ramp
        response = self.p_lo[idx, far] if side == FOLLOWER else self.p_hi[idx, far]
        driver = self._driver(idx, far)
        if driver is not None:  # what a driver who complies in part applies when so advised (drivers, step 1)
            c, own = driver.compliance, driver.own
            response = np.where(c == 1.0, response, np.clip(own + c * (response - own), *self.limits))
        if mode == "cooperation":
            return state, response, None, ramp
        return state, response, self._far_plan(idx, far)[0], ramp

    def _far_plan(self, idx: IntArray, far: int) -> tuple[FloatArray, FloatArray]:
        """Where the far CHDV of role index ``far`` plans to be, ``(x, v)`` each ``(k, Np)``: its MPC's
        prediction of the last step, one step on (the last position held at its speed), moved to where it is
        now; NaN rows where it has none yet (the first step of a lane change)."""
        px, pv = self.far_plan_x[idx, far], self.far_plan_v[idx, far]
        on_x = np.concatenate([px[:, 1:], (px[:, -1] + pv[:, -1] * self.tau)[:, None]], axis=1)
        on_v = np.concatenate([pv[:, 1:], pv[:, -1:]], axis=1)
        return on_x + (self.cx[idx, far] - px[:, 0])[:, None], on_v

    def _far_motion(self, idx: IntArray, far: int) -> tuple[FloatArray, FloatArray]:
        """:meth:`_far_plan`, at constant speed where it has none yet."""
        x, v = self._far_plan(idx, far)
        x0, v0 = self.cx[idx, far, None], self.cv[idx, far, None]
        unknown = np.isnan(x[:, :1])
        return np.where(unknown, x0 + v0 * self.mpc.k_t[None, :], x), np.where(unknown, v0, v)

    def _to_target(self, idx: IntArray, plans: Plans) -> BoolArray:
        """Which plans have a path to the target lane (not waiting in the lane, not aborting)."""
        out: BoolArray = plans.has_path & (np.abs(plans.y_end - self.y_target[idx]) < 1e-9)
        return out

    def _room_left(self, idx: IntArray, plans: Plans, near: dict[int, Solutions]) -> FloatArray:
        """Per run, the margin [m] (>= 0: room) the TCAV's plan leaves the near CHDVs (not in the paper;
        docs/model.md 3.21), the smaller of two; ``inf`` for plans without a path to the target lane:

        - PHDV1 behind PHDV2 (:meth:`_room`): without it the near QPs, which see 1 s ahead, accept a plan
          that squeezes PHDV1 between the TCAV and a slower PHDV2 a few steps later;
        - at the near CHDVs' predicted ends: FHDV1, ``g1`` behind the TCAV, can still match its speed
          braking at ``limits.d_max`` (his safety layer's and the ladder's limit), and the TCAV, ``g1``
          behind PHDV1, can match PHDV1's at its ``brake`` rate; the near QPs keep ``g1`` only over their
          1 s, and a FHDV1 still closing fast at its end runs out of room a few steps later. Where a near
          CHDV has no solution (its failure is counted already) this part is ``inf``."""
        g1 = self.params.end_gap_m
        tx, tv = plans.x[:, -1], plans.v[:, -1]
        fx, fv, px, pv = near[F1].x[:, -1], near[F1].v[:, -1], near[P1].x[:, -1], near[P1].v[:, -1]
        behind = np.maximum(fv - tv, 0.0)
        ahead = np.maximum(tv - pv, 0.0)
        ends = np.minimum(
            tx - fx - g1 - behind * behind / (2.0 * abs(self.limits[0])),
            px - tx - g1 - ahead * ahead / (2.0 * abs(self.accels["brake"])),
        )
        room = np.minimum(self._room(idx, plans, P2), np.where(np.isnan(ends), np.inf, ends))
        out: FloatArray = np.where(self._to_target(idx, plans), room, np.inf)
        return out

    def _room(self, idx: IntArray, plans: Plans, far: int) -> FloatArray:
        """The margin [m] the TCAV's plan leaves the near CHDV between it and the far CHDV ``far`` (P2 ahead,
        F2 behind): over the horizon ``g1 + g2`` apart, and at its end the follower of the two matches the
        leader's speed with that room left, braking at the TCAV's ``brake`` rate (``a_max^L``: its hard brake
        stays in reserve) behind PHDV2, at ``limits.d_max`` (FHDV2's safety layer) ahead of FHDV2."""
        g1, g2 = self.params.end_gap_m, self.g2
        fx, fv = self._far_motion(idx, far)
        side = 1.0 if far == P2 else -1.0
        gap = side * (fx - plans.x) - (g1 + g2)
        closing = np.maximum(side * (plans.v[:, -1] - fv[:, -1]), 0.0)
        braking = abs(self.accels["brake"]) if far == P2 else abs(self.limits[0])
        terminal = gap[:, -1] - closing * closing / (2.0 * braking)
        out: FloatArray = np.minimum(gap.min(axis=1), terminal)
        return out

    def _far(self, idx: IntArray, near: dict[int, Solutions]) -> dict[int, Solutions]:
        out = {}
        for role, (side, near_role) in FAR.items():
            pb = self.mpc.far_problems(
                ROLES[role],
                side,
                idx,
                self.p_code[idx, role],
                self._state(idx, role),
                (near[near_role].x, near[near_role].v),
                (self.p_lo[idx, role], self.p_hi[idx, role]),
                self.c_aprev[idx, role],
                self.p_jerk[idx, role],
                self._driver(idx, role),
            )
            out[role] = self._solve(pb, role, 0, 1, True)
            self.far_plan_x[idx, role], self.far_plan_v[idx, role] = out[role].x, out[role].v
        return out

    # ---- the TCAV's plans ----------------------------------------------------------------------------
    def _plan(self, idx: IntArray, to_origin: bool, accel: FloatArray, prev_end: FloatArray) -> Plans:
        """The runs' cubics to the target lane, in the near CHDVs' window (or back to the original lane, no window)."""
        window = None
        if not to_origin:
            cx, cv = self.cx[idx], self.cv[idx]
            window = Window(cx[:, F1], cv[:, F1], cx[:, P1], cv[:, P1])
        target = self.y_origin[idx] if to_origin else self.y_target[idx]
        return plan_lane_change(
            self.x[idx], self.y[idx], self.v[idx], self.heading[idx], target, accel, self.params, window, prev_end
        )

    def _waiting_references(self, hold: Plans, start: Plans) -> dict[int, Plans]:
        """What the near CHDVs refer to while the TCAV waits.

        Each is held to the more demanding of the TCAV's two futures: keeping
        its lane at constant speed (``hold``), or starting the lane change now
        (``start``, accelerating). FHDV1 gets the elementwise minimum of
        position and speed, PHDV1 the maximum; the lateral position is the
        waiting TCAV's (its own lane, so the buffer-circle rows are inactive).
        This makes the CHDVs open the gap the *manoeuvre* needs, not only the
        one the waiting TCAV needs.
        """
        lo = dataclasses.replace(hold, x=np.minimum(hold.x, start.x), v=np.minimum(hold.v, start.v))
        hi = dataclasses.replace(hold, x=np.maximum(hold.x, start.x), v=np.maximum(hold.v, start.v))
        return {F1: lo, P1: hi}

    # ---- one step ------------------------------------------------------------------------------------
    def _step(self) -> None:
        act = np.flatnonzero(self.active)
        if self.step >= self.max_steps:
            for i in act.tolist():
                phase = str(_PHASES[self.phase[i]])
                kind: EventKind = "infeasible_start" if phase == "waiting" else "aborted"
                self._fail(i, f"time limit {self.max_time_s:g} s reached ({phase})", kind)
            return
        lane_y = self.road.lane_center_y_m(self.c_lane[act])
        dist = np.hypot(self.cx[act] - self.x[act, None], lane_y[:, None] - self.y[act, None])
        self.min_dist[act] = np.minimum(self.min_dist[act], dist)
        status = _PHASES[self.phase].copy()  # the TCAV's status column: its phase at the step's start
        waiting = act[self.phase[act] == WAITING]
        moving = act[self.phase[act] != WAITING]
        parts: list[Part] = []
        if waiting.size:
            parts += self._waiting(waiting, status)
        if moving.size:
            parts.append(self._manoeuvre(moving, status))
        parts = [p for p in parts if p[0].size]
        if not parts:
            return
        idx = np.concatenate([p[0] for p in parts])
        plans = concat([p[1] for p in parts])
        near = {r: Solutions.concat([p[2][r] for p in parts]) for r in (F1, P1)}
        sols = {**near, **self._far(idx, near)}
        self._apply_events(idx, sols)
        self._advance(idx, plans, sols, status)

    def _waiting(self, idx: IntArray, status: NDArray[Any]) -> list[Part]:
        """The waiting runs: start the lane change where it is feasible; elsewhere wait, or fail at the limit."""
        if self.controller.tcav_accel_mps2 is None:  # eq. 3, capped by a_max^L
            y_e = np.abs(self.y_target[idx] - self.y[idx])
            self.a_lc[idx] = lane_change_acceleration(self.v[idx], y_e, self.a_lat_max, self.tau, self.a_cap)
        else:
            self.a_lc[idx] = self.a_cap
        plan = self._plan(idx, False, self.a_lc[idx], np.full(len(idx), math.nan))
        if self.controller.hold_to_fit:  # no end point in the window at a_lc: holding its speed, one may be
            miss = np.flatnonzero(~plan.window_ok & (self.a_lc[idx] != 0.0))
            if miss.size:
                held = self._plan(idx[miss], False, np.zeros(miss.size), np.full(miss.size, math.nan))
                fits = np.flatnonzero(held.window_ok)
                put(plan, miss[fits], take(held, fits))
        x, cx = self.x[idx], self.cx[idx]
        l1, l2 = self.safety.l1_m, self.safety.l2_m
        gaps = np.stack([x - cx[:, F1], cx[:, P1] - x, cx[:, F1] - cx[:, F2], cx[:, P2] - cx[:, P1]], axis=1)
        short = gaps < np.array([l1, l1, l2, l2])
        candidates = np.flatnonzero(~short.any(axis=1) & plan.window_ok)
        feasible = np.zeros(len(idx), dtype=bool)
        near0: dict[int, Solutions] = {}
        behind = self._room(idx, plan, F2)  # FHDV1 between FHDV2 and the TCAV
        if candidates.size:
            sub = take(plan, candidates)
            _, near0 = self._near(idx[candidates], sub, 0, 0, False)
            room = np.minimum(self._room_left(idx[candidates], sub, near0), behind[candidates])
            feasible[candidates] = (near0[F1].level == 0) & (near0[P1].level == 0) & (room >= 0.0)
        out: list[Part] = []
        go = np.flatnonzero(feasible)
        if go.size:
            out.append(
                self._start(
                    idx[go],
                    take(plan, go),
                    {r: s.take(np.searchsorted(candidates, go)) for r, s in near0.items()},
                    status,
                )
            )
        stay = np.flatnonzero(~feasible)
        if stay.size:

            def why(n: int) -> str:
                """Why the run at position ``stay[n]`` is not feasible (its outcome's reason, its events)."""
                m = int(stay[n])
                if short[m].any():
                    return f"gaps below l1/l2 now ({', '.join(r for k, r in enumerate(_GAP_ROLES) if short[m, k])})"
                if plan.window_ok[m]:
                    c = int(np.searchsorted(candidates, m))
                    bad = [ROLES[r] for r in (F1, P1) if near0[r].level[c] != 0]
                    return f"near QP infeasible ({', '.join(bad)})" if bad else "no room for a near CHDV by a far one"
                return "window empty"

            out.append(self._wait(idx[stay], take(plan, stay), why))
        return out

    def _start(self, gi: IntArray, started: Plans, near: dict[int, Solutions], status: NDArray[Any]) -> Part:
        """The runs ``gi`` start their lane change now, with the plan and near solutions of the feasibility test."""
        for n, i in enumerate(gi.tolist()):
            o = self.outcomes[i][-1]
            w = int(self.wait_steps[i])
            o.feasible_first_try, o.became_feasible = w == 0, True
            o.waited_s, o.start_t_s = w * self.tau, self.t
            self.a_lc[i] = started.accel[n]  # the acceleration it starts with is the lane change's
            j = int(self.lc[i])
            if self.keep_events:
                end = started.end_x[n] if started.has_path[n] else self.x[i]
                self._event(i, "feasible", "info", f"lane change {j} feasible after {o.waited_s:g} s")
                self._event(
                    i,
                    "lane_change_started",
                    "info",
                    f"to lane {self.scs[i].lane_changes[j].target_lane}, end x {end:.1f} m, "
                    f"at {started.accel[n]:g} m/s^2",
                )
        self.phase[gi] = CHANGING
        status[gi] = "changing"
        keep = np.flatnonzero(started.has_path)
        put(self.kept, gi[keep], take(started, keep))
        return gi, started, near

    def _wait(self, wi: IntArray, start: Plans, why: Callable[[int], str]) -> Part:
        """The runs ``wi`` are not feasible (``why(n)`` says why for ``wi[n]``): at the waiting limit they fail;
        the others wait one step more, their CHDVs controlled against the waiting TCAV (the ladder allowed)."""
        over = self.wait_steps[wi] >= self.max_wait_steps
        for n in np.flatnonzero(over).tolist():
            i = int(wi[n])
            self.outcomes[i][-1].waited_s = int(self.wait_steps[i]) * self.tau
            self._fail(i, f"not feasible within {self.max_wait_s:g} s ({why(n)})", "infeasible_start")
        if self.keep_events:
            for n in np.flatnonzero(~over).tolist():
                i, w = int(wi[n]), int(self.wait_steps[wi[n]])
                if w == 0:
                    self._event(i, "infeasible_start", "warn", f"lane change {int(self.lc[i])} not feasible: {why(n)}")
                else:
                    self._event(i, "waiting", "info", f"waiting {w * self.tau:g} s: {why(n)}")
        rows = np.flatnonzero(~over)
        wi = wi[rows]
        hold = hold_lane(self.x[wi], self.y[wi], self.v[wi], np.zeros(len(wi)), self.params)
        _, near = self._near(wi, self._waiting_references(hold, take(start, rows)), 0, 2, True)
        self.wait_steps[wi] += 1
        return wi, hold, near

    def _manoeuvre(self, idx: IntArray, status: NDArray[Any]) -> Part:
        """The changing and aborting runs: replan, solve the near QPs, and where one fails, the TCAV fallback."""
        aborting = self.phase[idx] == ABORTING
        plans = self._replan(idx, aborting)
        _, near = self._near(idx, plans, 0, 1, False)
        room = self._room_left(idx, plans, near)
        failed = np.flatnonzero((near[F1].level < 0) | (near[P1].level < 0) | (room < 0.0))
        if failed.size:
            choice = self._fallback(
                idx[failed], take(plans, failed), aborting[failed], {r: near[r].take(failed) for r in (F1, P1)}
            )
            put(plans, failed, choice.plans)
            for r in (F1, P1):
                near[r].put(failed, choice.near[ROLES[r]])
            self._chosen(idx[failed], choice, aborting[failed], status)
        now_aborting = np.flatnonzero((self.phase[idx] == ABORTING) & plans.has_path)
        self.abort_end[idx[now_aborting]] = plans.end_x[now_aborting]
        keep = np.flatnonzero(plans.has_path)
        put(self.kept, idx[keep], take(plans, keep))
        return idx, plans, near

    def _replan(self, idx: IntArray, aborting: NDArray[np.bool_]) -> Plans:
        """Changing runs replan to the target lane keeping their end point; aborting ones back to the original
        lane at constant speed, keeping theirs."""
        parts, pos = [], []
        changing = np.flatnonzero(~aborting)
        if changing.size:
            sub = idx[changing]
            parts.append(self._plan(sub, False, self.a_lc[sub], self.kept.end_x[sub]))
            pos.append(changing)
        back = np.flatnonzero(aborting)
        if back.size:
            sub = idx[back]
            parts.append(self._plan(sub, True, np.zeros(back.size), self.abort_end[sub]))
            pos.append(back)
        plans = concat(parts)
        order = np.argsort(np.concatenate(pos), kind="stable")
        return take(plans, order) if len(parts) > 1 else plans

    def _fallback(
        self, runs: IntArray, nominal: Plans, aborting: NDArray[np.bool_], near: dict[int, Solutions]
    ) -> Choice:
        """The TCAV's fallback for the runs ``runs`` whose near QPs failed (:mod:`cavlc.core.fallback`)."""
        if self.keep_events:
            for n, i in enumerate(runs.tolist()):
                failed = ", ".join(
                    f"{ROLES[r]}: {near[r].last_status[n].value}" for r in (F1, P1) if near[r].level[n] < 0
                )
                self._event(i, "solver_failure", "warn", f"near QP not solved mid-manoeuvre ({failed})")
        problems, near2 = self._near(runs, nominal, 2, 2, True)
        cur = dataclasses.replace(nominal)  # the path the options keep: the replanned one, else the kept one
        no_path = np.flatnonzero(~nominal.has_path)
        if no_path.size:
            cur = take(nominal, np.arange(len(runs)))
            put(cur, no_path, take(self.kept, runs[no_path]))
        k = len(runs)
        start = Choice(
            take(nominal, np.arange(k)),
            {ROLES[r]: s for r, s in near2.items()},
            np.full(k, "nominal", dtype=object),
            np.zeros(k, dtype=bool),
            np.minimum(score(self.mpc, problems, list(near2.values())), self._room_left(runs, nominal, near2)),
            aborting.copy(),
        )
        span = np.maximum(np.abs(self.y_target[runs] - self.y_origin[runs]), 1e-9)
        allowed = eligible(
            aborting, self.controller.abort_on_infeasible, np.abs(self.y[runs] - self.y_origin[runs]) / span
        )

        def plan_option(opt: Option, here: IntArray) -> Plans:
            sub = runs[here]
            accel = self.a_lc[sub] if opt.accel == "lane_change" else np.full(here.size, self.accels[opt.accel])
            if opt.to_origin:
                prev = np.where(aborting[here], self.abort_end[sub], math.nan)
                return self._plan(sub, True, accel, prev)
            return follow_path(self.x[sub], self.v[sub], take(cur, here), accel, self.params)

        def evaluate(sub: IntArray, plans: Plans) -> tuple[dict[str, Solutions], NDArray[np.bool_], FloatArray]:
            problems, sols = self._near(sub, plans, 0, 1, False)
            room = self._room_left(sub, plans, sols)
            ok = (sols[F1].level >= 0) & (sols[P1].level >= 0) & (room >= 0.0)
            bad = np.flatnonzero(~ok)
            if bad.size:
                _, relaxed = self._near(sub[bad], take(plans, bad), 2, 2, True)
                for r in (F1, P1):
                    sols[r].put(bad, relaxed[r])
            clearance = np.minimum(score(self.mpc, problems, list(sols.values())), room)
            return {ROLES[r]: s for r, s in sols.items()}, ok, clearance

        return choose(start, allowed, plan_option, runs, evaluate)

    def _chosen(self, runs: IntArray, choice: Choice, aborting: NDArray[np.bool_], status: NDArray[Any]) -> None:
        """Count and tell the fallbacks chosen; the runs that now go back to their lane abort."""
        self.fallbacks[runs] += 1
        status[runs] = ["fallback_" + str(n) for n in choice.name]
        for n, i in enumerate(runs.tolist()):
            if self.keep_events:
                safe = bool(choice.ok[n] or choice.score[n] >= 0.0)
                solved = "solved" if choice.ok[n] else "not solved"
                self._event(
                    i,
                    "fallback",
                    "warn" if safe else "error",
                    f"TCAV {choice.name[n]} (near QPs {solved}, predicted clearance {choice.score[n]:.2f} m)",
                    str(self.c_ids[i, 0]),
                )
            if choice.to_origin[n] and not aborting[n]:
                self.phase[i] = ABORTING
                self._event(
                    i, "aborted", "warn", f"lane change {int(self.lc[i])} aborted back to lane {int(self.origin[i])}"
                )

    def _apply_events(self, idx: IntArray, sols: dict[int, Solutions]) -> None:
        """Counters and events of the solutions applied this step, roles in ROLES order."""
        levels = np.stack([sols[r].level for r in range(4)], axis=1)
        self.relaxations[idx] += ((levels >= 1) & (levels <= 2)).sum(axis=1)
        self.fallbacks[idx] += (levels == 3).sum(axis=1)
        if not self.keep_events:
            return
        noted = np.zeros(len(idx), dtype=bool)
        for r in range(4):
            noted[list(sols[r].notes)] = True
        for n in np.flatnonzero(noted | (levels >= 1).any(axis=1)).tolist():
            i = int(idx[n])
            for r, role in enumerate(ROLES):
                s, cid = sols[r], str(self.c_ids[i, r + 1])
                for lv, st, msg in s.notes.get(n, []):
                    self._event(i, "solver_failure", "error", f"{role} QP level {lv}: {st.value} {msg}".strip(), cid)
                lv = int(s.level[n])
                if lv == 3:
                    self._event(
                        i,
                        "fallback",
                        "error",
                        f"{role}: no QP solution, clearance fallback input {s.U[n, 0]:.2f} m/s^2",
                        cid,
                    )
                elif lv >= 1:
                    what = "velocity rows softened" if lv == 1 else "gap rows softened"
                    self._event(i, "fallback", "warn", f"{role}: relaxed to level {lv} ({what})", cid)

    def _advance(self, idx: IntArray, plans: Plans, sols: dict[int, Solutions], status: NDArray[Any]) -> None:
        """Record the step, move every vehicle by tau, and end the lane changes that are complete."""
        tau = self.tau
        v = self.v[idx]
        tcav_a = np.maximum(plans.accel, -v / tau)
        levels = np.stack([sols[r].level for r in range(4)], axis=1)
        u = self._drive(idx, np.stack([sols[r].U[:, 0] for r in range(4)], axis=1), levels == 3)  # as applied
        tcav_jerk = (tcav_a - self.tcav_a_prev[idx]) / tau
        chdv_jerk = (u - self.c_aprev[idx]) / tau
        cols = self._step_rows(idx, tcav_a, u, tcav_jerk, chdv_jerk, sols, status)
        self._rows(idx, 5, cols)
        if self.effort:
            self._observe(idx, plans, sols, cols)
        self.jerk_tcav[idx] = np.maximum(self.jerk_tcav[idx], np.abs(tcav_jerk))
        self.jerk_chdv[idx] = np.maximum(self.jerk_chdv[idx], np.abs(chdv_jerk).max(axis=1))
        self.accel_chdv[idx] = np.maximum(self.accel_chdv[idx], np.abs(u).max(axis=1))
        self.tcav_a_prev[idx] = tcav_a
        on_path = (self.phase[idx] != WAITING) & plans.has_path
        self.x[idx], self.y[idx], self.v[idx], self.heading[idx] = advance(
            self.x[idx], self.y[idx], v, plans, on_path, tau
        )
        self.cx[idx], self.cv[idx] = dynamics.advance(self.cx[idx], self.cv[idx], u, tau)
        self.c_aprev[idx] = u
        self.step += 1
        target = np.where(self.phase[idx] == CHANGING, self.y_target[idx], self.y_origin[idx])
        done = (
            (self.phase[idx] != WAITING)
            & (np.abs(self.y[idx] - target) <= COMPLETION_Y_TOL_M)
            & (np.abs(self.heading[idx]) <= COMPLETION_HEADING_TOL_RAD)
        )
        for n in np.flatnonzero(done).tolist():
            self._arrive(int(idx[n]), float(target[n]))

    def _drive(self, idx: IntArray, planned: FloatArray, emergency: BoolArray) -> FloatArray:
        """The inputs the CHDVs' drivers apply (:mod:`cavlc.core.drivers`), given the MPCs' inputs ``planned``:
        the input each driver is predicted to apply, sent as the advice that makes a driver who complies in
        part apply it (:func:`cavlc.core.drivers.advice_for`); ``emergency``: the ladder's fallback inputs,
        sent as they are, which comfort does not limit. The planned input itself, bit for bit, where a
        driver only applies the advice."""
        human = self.human[idx]
        if not human.any():
            return planned
        t = self.drivers
        predicted = self._predict(idx)
        own = cap = None
        advised = planned
        if predicted is not None:
            cap = predicted.cap  # inf where a driver does not keep safe
            if (t.compliance[idx] != 1.0).any():
                own = predicted.own
                advised = np.where(emergency, planned, advice_for(planned, own, t.compliance[idx]))
        noise = None
        if (t.noise_mps2[idx] > 0.0).any():
            noise = np.stack([self._rng(i).standard_normal(4) for i in idx.tolist()])
        a = apply_drivers(advised, own, self.c_aprev[idx], t, idx, noise, cap, self.limits, self.tau, emergency)
        self.comfort_steps[idx] += (a.comfort & human).sum(axis=1)
        self.safety_steps[idx] += (a.safety & human).sum(axis=1)
        return np.where(human, a.u, planned)

    def _leaders(self, idx: IntArray) -> tuple[FloatArray, FloatArray, IntArray]:
        """Each CHDV's vehicle ahead in its lane, among the other CHDVs and the TCAV once its body is in the
        lane: centre gap [m] (``inf``: none), speed [m/s] and which (ROLES index, 4: the TCAV), ``(k, 4)``."""
        cx, cv = self.cx[idx], self.cv[idx]
        lane_y = self.road.lane_center_y_m(self.c_lane[idx])
        in_lane = np.abs(self.y[idx] - lane_y) < 0.5 * (self.road.lane_width_m + self.width)
        X, V = np.column_stack([cx, self.x[idx]]), np.column_stack([cv, self.v[idx]])
        ahead = X[:, None, :] - cx[:, :, None]  # (k, 4 CHDVs, 5 candidates)
        ok = ahead > 0.0
        ok[:, :, 4] &= in_lane[:, None]
        ahead = np.where(ok, ahead, np.inf)
        j = np.argmin(ahead, axis=2)
        centre = np.take_along_axis(ahead, j[:, :, None], axis=2)[:, :, 0]
        v_lead = np.where(np.isfinite(centre), np.take_along_axis(V, j, axis=1), cv)
        return centre, v_lead, j

    def _rng(self, i: int) -> np.random.Generator:
        """Run ``i``'s execution-noise stream (apart from the traffic draw's)."""
        rng = self.rngs[i]
        if rng is None:
            rng = self.rngs[i] = np.random.default_rng((self.scs[i].traffic.seed, 1))
        return rng

    def _arrive(self, i: int, target_y: float) -> None:
        """Run ``i`` reached the lane centre it was heading for: its lane change completed (or aborted)."""
        self.y[i], self.heading[i] = target_y, 0.0
        o = self.outcomes[i][-1]
        o.end_t_s = self.t
        o.duration_s = self.t - o.start_t_s
        j = int(self.lc[i])
        if self.phase[i] == CHANGING:
            o.status, o.reason = "completed", ""
            self._event(i, "completed", "info", f"lane change {j} completed in {o.duration_s:.1f} s")
        else:
            o.status, o.reason = "aborted", "no safe continuation; returned to the original lane"
            self._event(i, "aborted", "warn", f"lane change {j} aborted after {o.duration_s:.1f} s")
        self._end(i)

    def _step_rows(
        self,
        idx: IntArray,
        tcav_a: FloatArray,
        u: FloatArray,
        tcav_jerk: FloatArray,
        chdv_jerk: FloatArray,
        sols: dict[int, Solutions],
        status: NDArray[Any],
    ) -> dict[str, NDArray[Any]]:
        """The trace rows of this step, ``(k, 5)`` per column: the TCAV, then the CHDVs in ROLES order."""
        k = len(idx)
        col = np.column_stack
        lane = self.c_lane[idx]
        phase = _PHASES[self.phase[idx]]
        return {
            "step": np.full((k, 5), self.step, dtype=np.int64),
            "t": np.full((k, 5), self.t),
            "vehicle": self.c_ids[idx],
            "role": np.broadcast_to(_ROLE_NAMES, (k, 5)),
            "lane_change": np.repeat(self.lc[idx, None], 5, axis=1),
            "lane": col([self.origin[idx], np.repeat(lane[:, None], 4, axis=1)]),
            "phase": np.repeat(phase[:, None], 5, axis=1),
            "x": col([self.x[idx], self.cx[idx]]),
            "y": col([self.y[idx], np.repeat(self.road.lane_center_y_m(lane)[:, None], 4, axis=1)]),
            "v": col([self.v[idx], self.cv[idx]]),
            "a": col([tcav_a, u]),
            "jerk": col([tcav_jerk, chdv_jerk]),
            "heading": col([self.heading[idx], np.zeros((k, 4))]),
            "slack": col([np.zeros(k), np.stack([sols[r].slack0 for r in range(4)], axis=1)]),
            "status": col([status[idx], _LABELS[np.stack([sols[r].level for r in range(4)], axis=1)]]),
        }

    def _observe(self, idx: IntArray, plans: Plans, sols: dict[int, Solutions], cols: dict[str, NDArray[Any]]) -> None:
        """Hand each observed run of ``idx`` its :class:`StepRecord`."""
        for n, i in enumerate(idx.tolist()):
            observer = self.observers[i]
            if observer is None:
                continue
            rows = tuple(row_of([cols[c][n, v] for c in STATE_COLUMNS]) for v in range(5))
            effort = {
                role: QpEffort(int(self.spent[i, r, 0]), int(self.spent[i, r, 1]), float(self.spent[i, r, 2]))
                for r, role in enumerate(ROLES)
            }
            self.spent[i] = 0.0
            end = float(plans.end_x[n]) if plans.has_path[n] else math.nan
            predicted = {ROLES[r]: sols[r].x[n].copy() for r in (F1, P1, F2, P2)}
            observer.on_step(
                StepRecord(
                    self.step,
                    self.t,
                    int(self.lc[i]),
                    str(cols["phase"][n, 0]),
                    rows,
                    plans.x[n].copy(),
                    plans.y[n].copy(),
                    end,
                    predicted,
                    effort,
                )
            )

    # ---- the runs ------------------------------------------------------------------------------------
    def run(self) -> list[RunResult]:
        wall0 = time.perf_counter()
        for i in range(self.B):
            self._begin(i)
        while self.active.any():
            self._step()
        return self._results(time.perf_counter() - wall0)

    def _results(self, wall: float) -> list[RunResult]:
        cols = {c: np.concatenate([b[c] for b in self._blocks]) for c in (*STATE_COLUMNS, "_run")}
        order = np.argsort(cols["_run"], kind="stable")
        cuts = np.searchsorted(cols["_run"][order], np.arange(self.B + 1))
        out = []
        for i, sc in enumerate(self.scs):
            sel = order[cuts[i] : cuts[i + 1]]
            state = {c: _typed(c, cols[c][sel]) for c in STATE_COLUMNS}
            trace = Trace({**state, **ssm.per_step(state, sc)})  # the safety measures, once per run
            step = int(self.end_step[i])
            events = tuple(self.events[i])
            out.append(RunResult(sc.name, tuple(self.outcomes[i]), events, trace, step, step * self.tau, wall / self.B))
        return out


def _typed(name: str, values: NDArray[Any]) -> NDArray[Any]:
    if name in INT_COLUMNS:
        return values.astype(np.int64)
    if name in TEXT_COLUMNS:
        return values.astype(object)
    return values.astype(np.float64)


__all__ = ["OPTIONS", "PER_RUN_FIELDS", "batch_key", "run_batch", "run_scenario"]
