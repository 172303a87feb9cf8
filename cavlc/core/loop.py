"""The closed loop (Figure 4): plan the TCAV, solve the near MPCs, then the far MPCs, advance.

One lane change, step by step (``tau``):

1. **Waiting** (TCAV in its lane centre). Plan the lane change from the
   current pose (:func:`~cavlc.core.planner.plan_lane_change`). It is
   *feasible* when the current gaps already meet l1 (TCAV-near) and l2
   (near-far), the window is non-empty and both near QPs, with the plan
   as reference, are solvable with their hard constraints (relaxation level
   0, the cooperation profile as the paper has it). Feasible: the lane change
   starts at this step with those solutions. Not feasible: the TCAV keeps its
   lane and speed and the CHDVs are controlled (relaxation ladder allowed)
   against the waiting TCAV, which opens the gap ("waiting-adjusting");
   rechecked next step. After ``round(max_wait_s / tau)`` waiting steps
   without feasibility the lane change fails and the sequence stops.
2. **Changing**. Replan (the end point is kept while admissible), solve the
   near QPs (levels 0..1). If one has no solution with its hard gap and
   circle rows, that is a ``solver_failure`` event and the TCAV **fallback**
   is chosen by predicted clearance (see :func:`_Run._fallback`).
3. **Aborting** (a fallback chose to return to the original lane centre;
   only if ``controller.abort_on_infeasible``): same, towards the original
   lane; on arrival the lane change is reported ``aborted`` and the sequence
   stops.

Far QPs are always solved after the near ones, against the near CHDV's
predicted states (ladder 0..2, then a clearance fallback input). Every
relaxation and fallback is counted and is an :class:`Event`.

A lane change is complete when ``|y - y_target| <= COMPLETION_Y_TOL_M`` and
``|heading| <= COMPLETION_HEADING_TOL_RAD``. The CHDVs of a finished lane
change leave the simulation (the paper models only the target lane's four
CHDVs); the next lane change's CHDVs are placed around the TCAV when it
begins (:mod:`cavlc.core.traffic`).
"""

from __future__ import annotations

import math
import operator
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from cavlc.core.config import ROLES, CooperationProfile, Scenario
from cavlc.core.mpc import ChdvMpc, ChdvProblem, ChdvSolution
from cavlc.core.planner import (
    CubicPath,
    PlannerParams,
    Pose,
    TcavPlan,
    advance,
    hold_lane,
    lane_change_acceleration,
    path_plan,
    plan_lane_change,
)
from cavlc.core.qp import QPSolver, QPStatus, SolvesQP
from cavlc.core.traffic import SpeedDraw, draw_speeds, lane_center_y_m, place_chdvs

FloatArray = NDArray[np.float64]

#: Lateral tolerance for "reached the target lane centre" [m].
COMPLETION_Y_TOL_M = 0.05
#: Heading tolerance for "heading ~ 0" at completion [rad].
COMPLETION_HEADING_TOL_RAD = 0.01

#: Share of the lateral distance after which the TCAV no longer aborts (point of no return).
ABORT_MAX_PROGRESS = 0.5

EventKind = Literal[
    "feasible",
    "waiting",
    "infeasible_start",
    "lane_change_started",
    "completed",
    "aborted",
    "solver_failure",
    "fallback",
]
EventLevel = Literal["info", "warn", "error"]
OutcomeStatus = Literal["completed", "failed", "aborted", "not_attempted"]

#: Trace columns, one row per vehicle per step (SI units).
TRACE_COLUMNS: tuple[str, ...] = (
    "step",  # step index
    "t",  # time [s]
    "vehicle",  # vehicle id
    "role",  # TCAV, FHDV2, FHDV1, PHDV1, PHDV2
    "lane_change",  # index of the lane change (TCAV: the current one)
    "lane",  # lane of a CHDV; for the TCAV the lane it starts the current lane change from
    "phase",  # waiting, changing, aborting, released (CHDVs of a finished lane change), final
    "x",  # longitudinal position [m]
    "y",  # lateral position [m]
    "v",  # longitudinal speed [m/s]
    "a",  # acceleration applied over [t, t + tau] [m/s^2]
    "jerk",  # (a - previous a) / tau [m/s^3]
    "heading",  # [rad]
    "slack",  # velocity slack delta of the first predicted step [m/s] (0 if none)
    "status",  # CHDV: solved/relaxed_velocity/relaxed_gap/fallback_input; TCAV: its action
)


@dataclass(frozen=True)
class Event:
    """Something worth telling at one step (``lane_change = -1``: not tied to one)."""

    kind: EventKind
    step: int
    t: float  # [s]
    level: EventLevel
    message: str
    lane_change: int = -1
    vehicle: str = ""

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


@dataclass(frozen=True)
class VehicleRow:
    """One vehicle at one step (a trace row)."""

    step: int
    t: float
    vehicle: str
    role: str
    lane_change: int
    lane: int
    phase: str
    x: float
    y: float
    v: float
    a: float
    jerk: float
    heading: float
    slack: float
    status: str


@dataclass(frozen=True)
class StepRecord:
    """Everything an observer may want of one step."""

    step: int
    t: float  # [s]
    lane_change: int
    phase: str
    rows: tuple[VehicleRow, ...]
    plan_x_m: FloatArray  # TCAV predicted positions, k = 1..Np
    plan_y_m: FloatArray
    end_x_m: float  # planned end point (nan while waiting)
    chdv_plan_x_m: dict[str, FloatArray] = field(default_factory=dict)  # role -> applied MPC's x, k = 1..Np
    #: role -> every QP solved for that CHDV at this step (feasibility tests, relaxation levels,
    #: fallback options): how many, the solver's iterations, and their wall time (not deterministic)
    qp_effort: dict[str, QpEffort] = field(default_factory=dict)


@dataclass(frozen=True)
class QpEffort:
    """The QPs one CHDV's controller solved in one step."""

    qps: int
    iterations: int  # summed over the QPs (0 where a backend reports none)
    solve_time_s: float  # summed wall time of the solves [s]


class Observer(Protocol):
    def on_step(self, record: StepRecord) -> None: ...

    def on_event(self, event: Event) -> None: ...


class NullObserver:
    """The default observer: ignores everything."""

    def on_step(self, record: StepRecord) -> None:
        return None

    def on_event(self, event: Event) -> None:
        return None


@dataclass
class LaneChangeOutcome:
    """How one lane change of the sequence went."""

    index: int
    target_lane: int
    status: OutcomeStatus = "not_attempted"
    reason: str = ""
    feasible_first_try: bool = False
    became_feasible: bool = False
    waited_s: float = 0.0  # waiting-adjusting time before the start [s]
    duration_s: float = math.nan  # start to completion (or abort/failure) [s]
    start_t_s: float = math.nan
    end_t_s: float = math.nan
    min_center_distance_m: dict[str, float] = field(default_factory=dict)  # role -> min TCAV distance [m]
    max_abs_jerk_mps3: float = 0.0  # over this lane change's CHDVs [m/s^3]
    tcav_max_abs_jerk_mps3: float = 0.0
    qp_solved: int = 0
    qp_failed: int = 0
    relaxations: int = 0  # applied CHDV solutions above level 0
    fallbacks: int = 0  # TCAV fallbacks + CHDV clearance-fallback inputs

    def as_dict(self) -> dict[str, object]:
        """Plain values (NaN where a time does not apply), for JSON or tables."""
        return asdict(self)


class Trace:
    """Rows accumulated as they come; columns made on demand."""

    def __init__(self) -> None:
        self._rows: list[VehicleRow] = []
        self._columns: dict[str, NDArray[np.generic]] | None = None  # made once, until the next append
        self._length: int | None = None  # set for a trace made from columns

    @classmethod
    def from_columns(cls, columns: dict[str, NDArray[np.generic]]) -> Trace:
        """A finished trace given as columns (every name of ``TRACE_COLUMNS``, equal lengths); no appends."""
        if set(columns) != set(TRACE_COLUMNS):
            raise ValueError(f"trace columns must be {TRACE_COLUMNS}, got {tuple(columns)}")
        trace = cls()
        trace._columns = {c: columns[c] for c in TRACE_COLUMNS}
        for a in trace._columns.values():
            a.flags.writeable = False
        trace._length = len(columns["step"])
        return trace

    def append(self, row: VehicleRow) -> None:
        if self._length is not None:
            raise ValueError("a trace made from columns is finished: no rows can be appended")
        self._rows.append(row)
        self._columns = None

    def __len__(self) -> int:
        return len(self._rows) if self._length is None else self._length

    def columns(self) -> dict[str, NDArray[np.generic]]:
        """Name -> numpy array (ints, floats, or str objects for ids/labels); read-only, shared by callers."""
        if self._columns is None:
            self._columns = self._make_columns()
        return dict(self._columns)

    def _make_columns(self) -> dict[str, NDArray[np.generic]]:
        out: dict[str, NDArray[np.generic]] = {}
        get = operator.attrgetter(*TRACE_COLUMNS)
        transposed = list(zip(*map(get, self._rows), strict=True)) if self._rows else [()] * len(TRACE_COLUMNS)
        for c, vals in zip(TRACE_COLUMNS, transposed, strict=True):
            if c in ("step", "lane_change", "lane"):
                out[c] = np.asarray(vals, dtype=np.int64)
            elif c in ("vehicle", "role", "phase", "status"):
                out[c] = np.asarray(vals, dtype=object)
            else:
                out[c] = np.asarray(vals, dtype=np.float64)
            out[c].flags.writeable = False
        return out


@dataclass(frozen=True, eq=False)
class RunResult:
    scenario_name: str
    outcomes: tuple[LaneChangeOutcome, ...]
    events: tuple[Event, ...]
    trace: Trace
    steps: int
    end_t_s: float
    wall_time_s: float = 0.0  # not part of any comparison

    @property
    def completed(self) -> bool:
        return all(o.status == "completed" for o in self.outcomes)

    def trace_columns(self) -> dict[str, NDArray[np.generic]]:
        return self.trace.columns()


@dataclass
class _Chdv:
    id: str
    role: str
    lane_change: int
    lane: int
    profile: CooperationProfile
    x: float
    v: float
    # the input applied last step [m/s^2]; before its lane change a CHDV cruises at its initial speed (0),
    # as the TCAV does: its first step's jerk (trace, MPC jerk term) is counted from 0
    a_prev: float = 0.0

    @property
    def state(self) -> FloatArray:
        return np.array([self.x, self.v])


@dataclass
class _Option:
    name: str
    plan: TcavPlan
    aborting: bool
    near: dict[str, ChdvSolution]
    ok: bool
    score: float


def _waiting_references(hold: TcavPlan, start: TcavPlan) -> dict[str, TcavPlan]:
    """What the near CHDVs refer to while the TCAV waits.

    Each is held to the more demanding of the TCAV's two futures: keeping its
    lane at constant speed (``hold``), or starting the lane change now
    (``start``, accelerating). FHDV1 gets the elementwise minimum of position
    and speed, PHDV1 the maximum; the lateral position is the waiting TCAV's
    (its own lane, so the buffer-circle rows are inactive). This makes the
    CHDVs open the gap the *manoeuvre* needs, not only the one the waiting
    TCAV needs.
    """

    def bound(pick: Callable[[FloatArray, FloatArray], FloatArray]) -> TcavPlan:
        x, v = pick(hold.x_m, start.x_m), pick(hold.v_mps, start.v_mps)
        return TcavPlan(None, 0.0, True, 0.0, 0.0, x, hold.y_m, hold.heading_rad, v)

    lo, hi = bound(np.minimum), bound(np.maximum)
    return {"FHDV1": lo, "PHDV1": hi}


def run_scenario(scenario: Scenario, observer: Observer | None = None, *, solver: SolvesQP | None = None) -> RunResult:
    """Run the whole lane-change sequence of ``scenario`` in closed loop.

    ``solver`` replaces the one built from ``scenario.solver`` (for tests,
    e.g. a solver that fails on purpose).
    """
    return _Run(scenario, observer or NullObserver(), solver).run()


class _Run:
    def __init__(self, scenario: Scenario, observer: Observer, solver: SolvesQP | None = None) -> None:
        self.sc = scenario
        self.obs = observer
        self.tau = scenario.timing.step_s
        self.mpc = ChdvMpc(scenario)
        self.solver: SolvesQP = solver or QPSolver(scenario.solver.backend, scenario.solver.options_dict())
        lim, ctl = scenario.limits, scenario.controller
        self.a_cap = lim.a_max_lane_change_mps2 if ctl.tcav_accel_mps2 is None else ctl.tcav_accel_mps2
        self.a_lc = self.a_cap  # this lane change's TCAV acceleration, set when it is planned
        self.a_brake = -abs(lim.a_max_lane_change_mps2)  # comfortable fallback braking [m/s^2]
        self.a_emergency = lim.d_max_mps2  # emergency braking [m/s^2]
        R, m = scenario.vehicle.buffer_radius_m, ctl.circle_margin_m
        self.pparams = PlannerParams(
            tau_s=self.tau,
            Np=scenario.timing.prediction_horizon,
            a_lat_max_mps2=lim.a_lat_max_mps2,
            end_gap_m=max(scenario.safety.l1_m, 2.0 * R + m),
        )
        self.max_wait_steps = round(scenario.timing.max_wait_s / self.tau)
        self.max_steps = round(scenario.timing.max_time_s / self.tau)
        self.step = 0
        self.events: list[Event] = []
        self.trace = Trace()
        self.tcav_a_prev = 0.0
        self._y_target = 0.0
        self._effort: dict[str, list[float]] = {}  # role -> [QPs, iterations, solve time s] this step

    # ---- helpers --------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.step * self.tau

    def _event(self, kind: EventKind, level: EventLevel, message: str, lc: int, vehicle: str = "") -> None:
        ev = Event(kind, self.step, self.t, level, message, lc, vehicle)
        self.events.append(ev)
        self.obs.on_event(ev)

    def _count(self, role: str, sol: ChdvSolution, out: LaneChangeOutcome) -> None:
        effort = self._effort.setdefault(role, [0, 0, 0.0])
        for _, r in sol.attempts:
            if r.solved:
                out.qp_solved += 1
            else:
                out.qp_failed += 1
            effort[0] += 1
            effort[1] += r.iterations or 0
            effort[2] += r.solve_time_s

    def _apply_events(self, sol: ChdvSolution, c: _Chdv, out: LaneChangeOutcome, lc: int) -> None:
        """Events and counters for a solution that is *applied*."""
        for level, r in sol.attempts:
            if r.status not in (QPStatus.SOLVED, QPStatus.INFEASIBLE):
                self._event(
                    "solver_failure",
                    "error",
                    f"{c.role} QP level {level}: {r.status.value} {r.message}".strip(),
                    lc,
                    c.id,
                )
        if sol.level == 3:
            out.fallbacks += 1
            self._event(
                "fallback",
                "error",
                f"{c.role}: no QP solution, clearance fallback input {sol.U[0]:.2f} m/s^2",
                lc,
                c.id,
            )
        elif sol.level >= 1:
            out.relaxations += 1
            what = "velocity rows softened" if sol.level == 1 else "gap rows softened"
            self._event("fallback", "warn", f"{c.role}: relaxed to level {sol.level} ({what})", lc, c.id)

    # ---- MPC calls ------------------------------------------------------------------------------
    def _near_problems(self, chdvs: dict[str, _Chdv], plan: TcavPlan | dict[str, TcavPlan]) -> dict[str, ChdvProblem]:
        out = {}
        for near, far in (("FHDV1", "FHDV2"), ("PHDV1", "PHDV2")):
            c, f = chdvs[near], chdvs[far]
            p = plan[near] if isinstance(plan, dict) else plan
            other = chdvs["PHDV1" if near == "FHDV1" else "FHDV1"]
            out[near] = self.mpc.near_problem(
                near,
                c.profile,
                c.state,
                p.x_m,
                p.v_mps,
                p.y_m,
                lane_center_y_m(self.sc, c.lane),
                f.state,
                f.profile,
                other.state,
                self._applied_input(c),
            )
        return out

    def _applied_input(self, c: _Chdv) -> float | None:
        """The input applied last step, for the MPC's jerk term (``controller.jerk_from_applied_input``)."""
        return c.a_prev if self.sc.controller.jerk_from_applied_input else None

    def _solve_near(
        self,
        chdvs: dict[str, _Chdv],
        plan: TcavPlan | dict[str, TcavPlan],
        first: int,
        last: int,
        out: LaneChangeOutcome,
    ) -> tuple[dict[str, ChdvProblem], dict[str, ChdvSolution]]:
        pbs = self._near_problems(chdvs, plan)
        sols = {r: self.mpc.solve(pb, self.solver, first, last, fallback=last >= 2) for r, pb in pbs.items()}
        for role, s in sols.items():
            self._count(role, s, out)
        return pbs, sols

    def _solve_far(
        self, chdvs: dict[str, _Chdv], near: dict[str, ChdvSolution], out: LaneChangeOutcome
    ) -> dict[str, ChdvSolution]:
        sols = {}
        for near_role, far_role in (("FHDV1", "FHDV2"), ("PHDV1", "PHDV2")):
            f, n = chdvs[far_role], near[near_role]
            pb = self.mpc.far_problem(far_role, f.profile, f.state, n.x_m, n.v_mps, self._applied_input(f))
            sols[far_role] = self.mpc.solve(pb, self.solver, 0, 1, fallback=True)
            self._count(far_role, sols[far_role], out)
        return sols

    def _short_gaps(self, chdvs: dict[str, _Chdv], pose: Pose) -> str:
        """Which hard gaps (l1 TCAV-near, l2 near-far) the *current* state misses ("" if none)."""
        l1, l2 = self.sc.safety.l1_m, self.sc.safety.l2_m
        x = {r: c.x for r, c in chdvs.items()}
        gaps = {
            "FHDV1": (pose.x_m - x["FHDV1"], l1),
            "PHDV1": (x["PHDV1"] - pose.x_m, l1),
            "FHDV2": (x["FHDV1"] - x["FHDV2"], l2),
            "PHDV2": (x["PHDV2"] - x["PHDV1"], l2),
        }
        return ", ".join(r for r, (g, lim) in gaps.items() if g < lim)

    # ---- the fallback -------------------------------------------------------------------------------
    def _score(self, pbs: dict[str, ChdvProblem], sols: dict[str, ChdvSolution]) -> float:
        """Predicted clearance [m]: the worst margin of the near CHDVs' predicted states to their
        TCAV rows (gap l1, circles) and to their hard same-lane/secondary rows (>= 0: all met)."""
        return min(
            min(self.mpc.clearance(pbs[r], s.x_m), self.mpc.lane_clearance(pbs[r], s.x_m)) for r, s in sols.items()
        )

    def _evaluate(
        self, name: str, chdvs: dict[str, _Chdv], plan: TcavPlan, aborting: bool, out: LaneChangeOutcome
    ) -> _Option:
        """Near QPs for one TCAV option: levels 0..1; if not solved, level 2 / fallback inputs for the score."""
        pbs, sols = self._solve_near(chdvs, plan, 0, 1, out)
        ok = all(s.level >= 0 for s in sols.values())
        if not ok:
            pbs, sols = self._solve_near(chdvs, plan, 2, 2, out)
        return _Option(name, plan, aborting, sols, ok, self._score(pbs, sols))

    def _fallback(
        self,
        chdvs: dict[str, _Chdv],
        pose: Pose,
        path: CubicPath,
        aborting: bool,
        abort_end: float | None,
        y_origin: float,
        nominal: _Option,
        out: LaneChangeOutcome,
    ) -> _Option:
        """Choose the TCAV's action when a near QP has no solution with its hard rows.

        Options, in order of preference: the nominal plan (with the near
        CHDVs' gap-softened or fallback inputs); keep the path and hold
        speed; keep the path and brake (``-a_max^L``); keep the path and
        brake hard (``d_max``); abort to the original lane centre (only if
        ``controller.abort_on_infeasible``) holding speed, braking, braking
        hard, accelerating; and only while the TCAV has covered
        less than ``ABORT_MAX_PROGRESS`` of the lateral distance: past that
        point going back takes longer than going on, and the squeeze that
        caused the failure keeps closing meanwhile. The first option whose near QPs solve
        with their hard rows, or whose predicted clearance (:meth:`_score`)
        is >= 0, wins; if none, the option with the largest predicted
        clearance wins. Once aborting, only the abort options remain.
        """
        specs: list[tuple[str, bool, float]] = []
        if not aborting:
            specs += [("hold", False, 0.0), ("brake", False, self.a_brake), ("brake_hard", False, self.a_emergency)]
        progress = abs(pose.y_m - y_origin) / max(abs(self._y_target - y_origin), 1e-9)
        if aborting or (self.sc.controller.abort_on_infeasible and progress < ABORT_MAX_PROGRESS):
            specs += [
                ("abort_hold", True, 0.0),
                ("abort_brake", True, self.a_brake),
                ("abort_brake_hard", True, self.a_emergency),
                ("abort_accelerate", True, self.a_lc),
            ]
        if aborting:
            specs = [s for s in specs if s[0] != "abort_hold"]  # abort_hold is the nominal then
        if nominal.score >= 0.0:
            return nominal
        options = [nominal]
        for name, to_origin, a in specs:
            if to_origin:
                prev = abort_end if aborting else None
                plan = plan_lane_change(pose, y_origin, a, self.pparams, previous_end_x_m=prev)
            else:
                plan = path_plan(pose, path, a, self.pparams)
            opt = self._evaluate(name, chdvs, plan, to_origin, out)
            if opt.ok or opt.score >= 0.0:
                return opt
            options.append(opt)
        return max(options, key=lambda o: o.score)

    # ---- recording ------------------------------------------------------------------------------
    def _rows(
        self,
        lc: int,
        phase: str,
        pose: Pose,
        tcav_a: float,
        tcav_status: str,
        tcav_lane: int,
        chdvs: dict[str, _Chdv],
        sols: dict[str, ChdvSolution],
    ) -> list[VehicleRow]:
        rows = [
            VehicleRow(
                self.step,
                self.t,
                self.sc.cav.id,
                "TCAV",
                lc,
                tcav_lane,
                phase,
                pose.x_m,
                pose.y_m,
                pose.v_mps,
                tcav_a,
                (tcav_a - self.tcav_a_prev) / self.tau,
                pose.heading_rad,
                0.0,
                tcav_status,
            )
        ]
        labels = {0: "solved", 1: "relaxed_velocity", 2: "relaxed_gap", 3: "fallback_input"}
        for role in ROLES:
            c, s = chdvs[role], sols[role]
            a = float(s.U[0])
            prev = c.a_prev
            y = lane_center_y_m(self.sc, c.lane)
            rows.append(
                VehicleRow(
                    self.step,
                    self.t,
                    c.id,
                    role,
                    c.lane_change,
                    c.lane,
                    phase,
                    c.x,
                    y,
                    c.v,
                    a,
                    (a - prev) / self.tau,
                    0.0,
                    float(s.velocity_slack_mps[0]),
                    labels[s.level],
                )
            )
        return rows

    def _record(
        self, rows: Sequence[VehicleRow], lc: int, phase: str, plan: TcavPlan, sols: dict[str, ChdvSolution]
    ) -> None:
        for r in rows:
            self.trace.append(r)
        end = plan.path.end_x_m if plan.path is not None else math.nan
        predicted = {r: s.x_m for r, s in sols.items()}
        effort = {r: QpEffort(int(n), int(it), t) for r, (n, it, t) in self._effort.items()}
        self._effort = {}
        self.obs.on_step(
            StepRecord(self.step, self.t, lc, phase, tuple(rows), plan.x_m, plan.y_m, end, predicted, effort)
        )

    # ---- the run --------------------------------------------------------------------------------
    def run(self) -> RunResult:
        wall0 = time.perf_counter()
        speeds = draw_speeds(self.sc)
        lane0 = self.sc.cav.lane
        pose = Pose(0.0, lane_center_y_m(self.sc, lane0), speeds.tcav_mps, 0.0)
        outcomes: list[LaneChangeOutcome] = []
        origin = lane0
        stopped = False
        last = 0
        for j, lc in enumerate(self.sc.lane_changes):
            out = LaneChangeOutcome(index=j, target_lane=lc.target_lane)
            outcomes.append(out)
            if stopped:
                out.reason = "an earlier lane change did not complete"
                continue
            last = j
            pose = self._lane_change(j, origin, pose, speeds, out)
            if out.status != "completed":
                stopped = True
            else:
                origin = lc.target_lane
        # the TCAV's final state
        final = VehicleRow(
            self.step,
            self.t,
            self.sc.cav.id,
            "TCAV",
            last,
            origin,
            "final",
            pose.x_m,
            pose.y_m,
            pose.v_mps,
            0.0,
            0.0,
            pose.heading_rad,
            0.0,
            "final",
        )
        self.trace.append(final)
        return RunResult(
            self.sc.name,
            tuple(outcomes),
            tuple(self.events),
            self.trace,
            self.step,
            self.t,
            time.perf_counter() - wall0,
        )

    def _plan_to(
        self, pose: Pose, y_target: float, chdvs: dict[str, _Chdv], previous_end_x_m: float | None = None
    ) -> TcavPlan:
        """The TCAV's lane-change plan towards ``y_target`` in the window of the near CHDVs (Figure 5)."""
        near = (chdvs["FHDV1"].x, chdvs["FHDV1"].v), (chdvs["PHDV1"].x, chdvs["PHDV1"].v)
        return plan_lane_change(pose, y_target, self.a_lc, self.pparams, *near, previous_end_x_m=previous_end_x_m)

    def _lane_change(self, j: int, origin: int, pose: Pose, speeds: SpeedDraw, out: LaneChangeOutcome) -> Pose:
        sc = self.sc
        lc = sc.lane_changes[j]
        speed_ref = None if j == 0 or sc.controller.later_lane_speeds == "traffic" else pose.v_mps
        chdvs = {
            r: _Chdv(i.id, r, j, i.lane, i.profile, i.x_m, i.v_mps)
            for r, i in place_chdvs(sc, j, pose.x_m, speeds, speed_ref).items()
        }
        y_target = lane_center_y_m(sc, lc.target_lane)
        self._y_target = y_target
        y_origin = lane_center_y_m(sc, origin)
        phase = "waiting"
        wait_steps = 0
        path: CubicPath | None = None
        abort_end: float | None = None
        min_dist = dict.fromkeys(ROLES, math.inf)
        while True:
            if self.step >= self.max_steps:
                out.status, out.reason = "failed", f"time limit {sc.timing.max_time_s:g} s reached ({phase})"
                self._event("infeasible_start" if phase == "waiting" else "aborted", "error", out.reason, j)
                break
            for r, c in chdvs.items():
                min_dist[r] = min(min_dist[r], math.hypot(c.x - pose.x_m, lane_center_y_m(sc, c.lane) - pose.y_m))
            tcav_status = phase
            if phase == "waiting":
                if sc.controller.tcav_accel_mps2 is None:  # eq. 3, capped by a_max^L
                    self.a_lc = lane_change_acceleration(
                        pose.v_mps, y_target - pose.y_m, sc.limits.a_lat_max_mps2, self.tau, self.a_cap
                    )
                plan = self._plan_to(pose, y_target, chdvs)
                feasible, why = False, "window empty"
                short = self._short_gaps(chdvs, pose)
                if short:
                    why = f"gaps below l1/l2 now ({short})"
                elif plan.window_ok:
                    _, near = self._solve_near(chdvs, plan, 0, 0, out)
                    bad = [r for r, s in near.items() if s.level != 0]
                    feasible = not bad
                    why = f"near QP infeasible ({', '.join(bad)})"
                if feasible:
                    out.feasible_first_try = wait_steps == 0
                    out.became_feasible = True
                    out.waited_s = wait_steps * self.tau
                    out.start_t_s = self.t
                    self._event("feasible", "info", f"lane change {j} feasible after {out.waited_s:g} s", j)
                    self._event(
                        "lane_change_started",
                        "info",
                        f"to lane {lc.target_lane}, end x {plan.path.end_x_m if plan.path else pose.x_m:.1f} m",
                        j,
                    )
                    phase, path, tcav_status = "changing", plan.path, "changing"
                else:
                    if wait_steps >= self.max_wait_steps:
                        out.status = "failed"
                        out.waited_s = wait_steps * self.tau
                        out.reason = f"not feasible within {sc.timing.max_wait_s:g} s ({why})"
                        self._event("infeasible_start", "error", out.reason, j)
                        break
                    if wait_steps == 0:
                        self._event("infeasible_start", "warn", f"lane change {j} not feasible: {why}", j)
                    else:
                        self._event("waiting", "info", f"waiting {wait_steps * self.tau:g} s: {why}", j)
                    lc_plan = plan
                    plan = hold_lane(pose, self.pparams)
                    _, near = self._solve_near(chdvs, _waiting_references(plan, lc_plan), 0, 2, out)
                    wait_steps += 1
            else:
                aborting = phase == "aborting"
                assert path is not None
                if aborting:
                    plan = plan_lane_change(pose, y_origin, 0.0, self.pparams, previous_end_x_m=abort_end)
                else:
                    plan = self._plan_to(pose, y_target, chdvs, previous_end_x_m=path.end_x_m)
                _, near = self._solve_near(chdvs, plan, 0, 1, out)
                if any(s.level < 0 for s in near.values()):
                    failed = ", ".join(f"{r}: {s.attempts[-1][1].status.value}" for r, s in near.items() if s.level < 0)
                    self._event("solver_failure", "warn", f"near QP not solved mid-manoeuvre ({failed})", j)
                    pbs2, near2 = self._solve_near(chdvs, plan, 2, 2, out)
                    nominal = _Option("nominal", plan, aborting, near2, False, self._score(pbs2, near2))
                    cur_path = plan.path if plan.path is not None else path
                    choice = self._fallback(chdvs, pose, cur_path, aborting, abort_end, y_origin, nominal, out)
                    out.fallbacks += 1
                    safe = choice.ok or choice.score >= 0.0
                    self._event(
                        "fallback",
                        "warn" if safe else "error",
                        f"TCAV {choice.name} (near QPs {'solved' if choice.ok else 'not solved'}, "
                        f"predicted clearance {choice.score:.2f} m)",
                        j,
                        sc.cav.id,
                    )
                    plan, near = choice.plan, choice.near
                    tcav_status = f"fallback_{choice.name}"
                    if choice.aborting and not aborting:
                        phase = "aborting"
                        self._event("aborted", "warn", f"lane change {j} aborted back to lane {origin}", j)
                if phase == "aborting":
                    abort_end = plan.path.end_x_m if plan.path is not None else abort_end
                if plan.path is not None:
                    path = plan.path
            far = self._solve_far(chdvs, near, out)
            sols = {**near, **far}
            for r in ROLES:
                self._apply_events(sols[r], chdvs[r], out, j)
            tcav_a = max(plan.accel_mps2, -pose.v_mps / self.tau)
            rows = self._rows(j, phase, pose, tcav_a, tcav_status, origin, chdvs, sols)
            self._record(rows, j, phase, plan, sols)
            for row in rows:
                if row.role == "TCAV":
                    out.tcav_max_abs_jerk_mps3 = max(out.tcav_max_abs_jerk_mps3, abs(row.jerk))
                else:
                    out.max_abs_jerk_mps3 = max(out.max_abs_jerk_mps3, abs(row.jerk))
            # advance every vehicle by tau
            self.tcav_a_prev = tcav_a
            pose = advance(pose, plan.path if phase != "waiting" else None, tcav_a, self.tau)
            for r, c in chdvs.items():
                u = float(sols[r].U[0])
                c.x, c.v = c.x + c.v * self.tau + 0.5 * u * self.tau**2, c.v + u * self.tau
                c.a_prev = u
            self.step += 1
            target = y_target if phase == "changing" else y_origin
            if (
                phase != "waiting"
                and abs(pose.y_m - target) <= COMPLETION_Y_TOL_M
                and abs(pose.heading_rad) <= COMPLETION_HEADING_TOL_RAD
            ):
                pose = Pose(pose.x_m, target, pose.v_mps, 0.0)
                out.end_t_s = self.t
                out.duration_s = self.t - out.start_t_s
                if phase == "changing":
                    out.status, out.reason = "completed", ""
                    self._event("completed", "info", f"lane change {j} completed in {out.duration_s:.1f} s", j)
                else:
                    out.status, out.reason = "aborted", "no safe continuation; returned to the original lane"
                    self._event("aborted", "warn", f"lane change {j} aborted after {out.duration_s:.1f} s", j)
                break
        if math.isnan(out.end_t_s):
            out.end_t_s = self.t
            if not math.isnan(out.start_t_s):
                out.duration_s = self.t - out.start_t_s
        # the released CHDVs' last state, and this lane change's statistics
        for r, c in chdvs.items():
            self.trace.append(
                VehicleRow(
                    self.step,
                    self.t,
                    c.id,
                    r,
                    j,
                    c.lane,
                    "released",
                    c.x,
                    lane_center_y_m(sc, c.lane),
                    c.v,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    "released",
                )
            )
            min_dist[r] = min(min_dist[r], math.hypot(c.x - pose.x_m, lane_center_y_m(sc, c.lane) - pose.y_m))
        out.min_center_distance_m = min_dist
        return pose
