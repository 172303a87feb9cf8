r"""Many closed-loop runs at once, in lockstep, as arrays: the sweeps' engine.

:func:`run_lockstep` runs scenarios that share everything but their traffic
(speeds, seeds, placements, cooperation of each CHDV, lane-change targets)
step by step *together*: at each step ``tau`` the TCAV plans of every run
are one array computation, so are the CHDVs' problems and QP vectors, the
solution checks and the motion. Only the QP solves themselves go one by one
to PIQP. The per-run work of :mod:`cavlc.core.loop` (dozens of small numpy
calls per QP) is thereby shared by up to ``width`` runs.

It is the same closed loop (Figure 4; see :mod:`cavlc.core.loop` for the
algorithm) and gives the same :class:`~cavlc.core.loop.RunResult`: the same
outcomes and events, the trace to the solver's precision (the engines round
differently, and PIQP turns a last-bit difference in its data into one of
its own precision). A run's numbers do not depend on which other runs share
its batch (bit for bit, whatever ``width`` and its neighbours; tested), for
two reasons: matrix-vector products are computed by :func:`rowdot`
(``einsum``; BLAS rounds a row differently with the number of rows), and
each run has its own PIQP solver per QP structure, as in the single-run
loop (a PIQP solver's result depends on what it solved before).

Not done in lockstep, and then left to :func:`~cavlc.core.loop.run_scenario`
(which gives that run's result exactly):

- a run whose scenario uses another QP backend than native PIQP;
- a run that, mid-manoeuvre, finds a near QP without solution: the TCAV
  fallback and the abort (:meth:`cavlc.core.loop._Run._fallback`) are rare
  and branchy, so the run is given up here and run again from the start
  by the single-run loop (its time in lockstep is lost, its result is the
  single-run loop's).

No observer: a run that must be recorded goes through ``run_scenario``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cavlc.core.config import ROLES, CooperationProfile, Scenario
from cavlc.core.loop import (
    COMPLETION_HEADING_TOL_RAD,
    COMPLETION_Y_TOL_M,
    TRACE_COLUMNS,
    Event,
    EventKind,
    EventLevel,
    LaneChangeOutcome,
    RunResult,
    Trace,
    run_scenario,
)
from cavlc.core.mpc import FOLLOWER, LEADER, ChdvMpc, _Structure
from cavlc.core.planner import _LAT_TOL
from cavlc.core.qp import DEFAULT_TOLERANCE, QP, NativePiqp, QPResult, QPStatus, _piqp_statuses, validate
from cavlc.core.traffic import SpeedDraw, draw_speeds, place_chdvs

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Most runs stepped together. The per-step array work is shared by more runs the wider the
#: batch (overhead over PIQP's solve time on the fig7 samples: 1.63x at 64, 1.51x at 128, 1.42x
#: at 256, measured); a sweep batch holds at most this many samples.
DEFAULT_WIDTH = 256

# role indices in ROLES order (FHDV2, FHDV1, PHDV1, PHDV2)
_F2, _F1, _P1, _P2 = (ROLES.index(r) for r in ("FHDV2", "FHDV1", "PHDV1", "PHDV2"))
#: near role index -> (side, far role index, other near role index)
_NEAR = {_F1: (FOLLOWER, _F2, _P1), _P1: (LEADER, _P2, _F1)}
#: far role index -> (side, its near role index)
_FAR = {_F2: (FOLLOWER, _F1), _P2: (LEADER, _P1)}
_WAITING, _CHANGING = 0, 1
_PHASES = np.array(["waiting", "changing"], dtype=object)
_LABELS = np.array(["solved", "relaxed_velocity", "relaxed_gap", "fallback_input"], dtype=object)
_ROLE_NAMES = np.array(["TCAV", *ROLES], dtype=object)
#: the gaps of ``_Run._short_gaps``, in its order: TCAV-FHDV1, PHDV1-TCAV (l1), FHDV1-FHDV2, PHDV2-PHDV1 (l2)
_GAP_ROLES = ("FHDV1", "PHDV1", "FHDV2", "PHDV2")


def rowdot(A: FloatArray, X: FloatArray) -> FloatArray:
    """``X @ A.T``, each row's result depending on that row alone.

    A BLAS product (``@``) may round a row differently with the number of
    rows in the batch (measured here: it does); ``einsum``'s own loops do
    not, which keeps a run's numbers independent of its batch (tested).
    """
    out: FloatArray = np.einsum("bk,mk->bm", X, A)
    return out


@dataclass
class SolveStats:
    """What the QP solves of :func:`run_lockstep` cost, for benchmarks.

    ``piqp_solve_s`` (PIQP's own ``info.solve_time``) is summed only when
    the scenarios' solver options set ``compute_timings``. Runs given up
    and run again by the single-run loop count in ``rerun``; their QPs
    count twice, in lockstep until given up and again in the single-run
    loop (both are spent).
    """

    qps: int = 0
    piqp_solve_s: float = 0.0
    lockstep_runs: int = 0
    rerun: int = 0
    single: int = 0  # runs that never were in lockstep (another backend)
    setups: int = 0  # PIQP set-ups in lockstep (a solver per run and structure)


class _CountingSolver:
    """A :class:`NativePiqp` that adds its solves to :class:`SolveStats` (for reruns)."""

    def __init__(self, options: dict[str, Any], stats: SolveStats) -> None:
        self.native = NativePiqp(options)
        self.stats = stats
        self.timings = bool(options.get("compute_timings", False))

    def solve(self, qp: QP) -> QPResult:
        result = self.native.solve(qp)
        self.stats.qps += 1
        current = self.native._current
        if self.timings and current is not None and result.iterations is not None and result.solve_time_s > 0.0:
            self.stats.piqp_solve_s += float(current.result.info.solve_time)
        return result


def _group_key(sc: Scenario) -> tuple[object, ...] | None:
    """Runs with equal keys can be stepped together (``None``: only the single-run loop)."""
    if sc.solver.backend != "piqp":
        return None
    return (sc.road, sc.timing, sc.vehicle, sc.limits, sc.safety, sc.weights, sc.solver, sc.controller)


def run_lockstep(
    scenarios: Sequence[Scenario], width: int = DEFAULT_WIDTH, stats: SolveStats | None = None, events: bool = True
) -> list[RunResult]:
    """Run every scenario; compatible ones ``width`` at a time in lockstep. Results in input order.

    ``events=False``: the results hold no events (``RunResult.events`` empty), and the lockstep engine
    does not write their messages (sweeps keep only the outcomes and the trace).
    """
    if width < 1:
        raise ValueError(f"width must be >= 1, got {width}")
    results: list[RunResult | None] = [None] * len(scenarios)
    groups: dict[tuple[object, ...], list[int]] = {}
    for i, sc in enumerate(scenarios):
        key = _group_key(sc)
        if key is None:
            results[i] = run_scenario(sc)
            if stats is not None:
                stats.single += 1
        else:
            groups.setdefault(key, []).append(i)
    for members in groups.values():
        for start in range(0, len(members), width):
            chunk = members[start : start + width]
            outs = _Lockstep([scenarios[i] for i in chunk], stats, events).run()
            for i, r in zip(chunk, outs, strict=True):
                if r is None:  # given up in lockstep: the single-run loop, from the start
                    sc = scenarios[i]
                    solver = _CountingSolver(sc.solver.options_dict(), stats) if stats is not None else None
                    r = run_scenario(sc, solver=solver)
                    if stats is not None:
                        stats.rerun += 1
                elif stats is not None:
                    stats.lockstep_runs += 1
                results[i] = r
    done = [r for r in results if r is not None]
    return done if events else [r if not r.events else replace(r, events=()) for r in done]


@dataclass
class _Problems:
    """One role's MPC data (a batched :class:`~cavlc.core.mpc.ChdvProblem`) for the runs ``idx``."""

    role: int
    side: int
    idx: IntArray
    x0: FloatArray  # (k, 2)
    pos_bound: FloatArray  # (k, Np)
    vel_bound: FloatArray
    x_track: FloatArray
    v_track: FloatArray
    lane_bound: FloatArray | None = None
    secondary: FloatArray | None = None


@dataclass
class _Solutions:
    """One role's applied solutions for the runs ``idx`` (a batched :class:`~cavlc.core.mpc.ChdvSolution`)."""

    U: FloatArray  # (k, Nc)
    x: FloatArray  # (k, Np)
    v: FloatArray
    slack0: FloatArray  # (k,) first velocity slack
    level: IntArray  # (k,): 0..3, -1 = no solution (no fallback asked)
    #: position -> the attempts whose status is neither solved nor infeasible (they make events)
    notes: dict[int, list[tuple[int, QPStatus, str]]] = field(default_factory=dict)


@dataclass
class _Plans:
    """The TCAV plans of the runs ``idx`` (a batched :class:`~cavlc.core.planner.TcavPlan`)."""

    has_path: NDArray[np.bool_]
    x0: FloatArray  # path start and coefficients (meaningless where not has_path)
    y0: FloatArray
    length: FloatArray
    y_end: FloatArray
    c1: FloatArray
    c2: FloatArray
    c3: FloatArray
    accel: FloatArray
    window_ok: NDArray[np.bool_]
    x: FloatArray  # (k, Np) predicted
    y: FloatArray
    v: FloatArray


class _Lockstep:
    """One batch of compatible runs (the loop's state as arrays over the runs)."""

    def __init__(self, scenarios: list[Scenario], stats: SolveStats | None, events: bool = True) -> None:
        self.scs = scenarios
        self.keep_events = events
        self.stats = stats
        sc = scenarios[0]
        self.sc0 = sc
        self.B = B = len(scenarios)
        self.tau = tau = sc.timing.step_s
        self.mpc = mpc = ChdvMpc(sc)
        self.Np, self.Nc = mpc.Np, mpc.Nc
        options = sc.solver.options_dict()
        self.native = NativePiqp(options)  # validates the settings; makes the solvers
        self.timings = bool(options.get("compute_timings", False))
        self.tolerance = DEFAULT_TOLERANCE
        self.solvers: list[list[Any]] = []  # structure id -> run -> its PIQP solver (None: not set up)
        self.structure_ids: dict[object, int] = {}
        self.fortran: list[tuple[FloatArray, FloatArray]] = []  # structure id -> P, G in Fortran order
        self.run_sids: list[list[int]] = [[] for _ in range(B)]  # the structures a run has a solver of
        self.statuses = _piqp_statuses()
        lim, ctl = sc.limits, sc.controller
        self.a_cap = lim.a_max_lane_change_mps2 if ctl.tcav_accel_mps2 is None else ctl.tcav_accel_mps2
        R, m = sc.vehicle.buffer_radius_m, ctl.circle_margin_m
        self.end_gap = max(sc.safety.l1_m, 2.0 * R + m)
        self.max_wait_steps = round(sc.timing.max_wait_s / tau)
        self.max_steps = round(sc.timing.max_time_s / tau)
        self.K = max(1, math.ceil(15.0 / tau))  # PlannerParams.max_duration_s
        self.t_np = tau * np.arange(1, self.Np + 1, dtype=np.float64)
        self.T_grid = tau * np.arange(1, self.K + 1, dtype=np.float64)
        self.lane_w = sc.road.lane_width_m
        self.step = 0
        # per run
        self.speeds: list[SpeedDraw] = [draw_speeds(s) for s in scenarios]
        self.x = np.zeros(B)
        self.y = np.array([s.cav.lane * self.lane_w for s in scenarios], dtype=np.float64)
        self.v = np.array([sp.tcav_mps for sp in self.speeds], dtype=np.float64)
        self.heading = np.zeros(B)
        self.tcav_a_prev = np.zeros(B)
        self.a_lc = np.full(B, self.a_cap)
        self.lc = np.zeros(B, dtype=np.int64)  # current lane change
        self.origin = np.array([s.cav.lane for s in scenarios], dtype=np.int64)
        self.y_target = np.zeros(B)
        self.y_origin = np.zeros(B)
        self.phase = np.zeros(B, dtype=np.int64)
        self.wait_steps = np.zeros(B, dtype=np.int64)
        self.path = np.zeros((B, 7))  # x0, y0, length, y_end, c1, c2, c3 of the kept path
        self.has_path = np.zeros(B, dtype=bool)
        self.cx = np.zeros((B, 4))  # CHDVs, ROLES order
        self.cv = np.zeros((B, 4))
        self.c_aprev = np.zeros((B, 4))  # the input applied last step; 0 before a lane change (cruising)
        self.c_lane = np.zeros(B, dtype=np.int64)
        self.c_ids = np.empty((B, 5), dtype=object)  # TCAV, then ROLES
        self.c_ids[:, 0] = [s.cav.id for s in scenarios]
        self.profile_table: list[CooperationProfile] = []  # the distinct profiles of the batch
        self.profile_codes: dict[CooperationProfile, int] = {}
        self.p_index = np.zeros((B, 4), dtype=np.int64)  # run, role -> index in profile_table
        self.p_dmax = np.zeros((B, 4))
        self.p_amax = np.zeros((B, 4))
        self.min_dist = np.full((B, 4), math.inf)
        # this lane change's counters
        self.qp_solved = np.zeros(B, dtype=np.int64)
        self.qp_failed = np.zeros(B, dtype=np.int64)
        self.relaxations = np.zeros(B, dtype=np.int64)
        self.fallbacks = np.zeros(B, dtype=np.int64)
        self.jerk_chdv = np.zeros(B)
        self.jerk_tcav = np.zeros(B)
        self.outcomes: list[list[LaneChangeOutcome]] = [[] for _ in range(B)]
        self.events: list[list[Event]] = [[] for _ in range(B)]
        self.active = np.ones(B, dtype=bool)
        self.given_up = np.zeros(B, dtype=bool)
        self.end_step = np.zeros(B, dtype=np.int64)
        self._blocks: list[dict[str, NDArray[Any]]] = []  # trace rows, appended in each run's order
        self._bounds: dict[tuple[object, float, float, bool], tuple[FloatArray, FloatArray, bool]] = {}

    # ---- small helpers -----------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self.step * self.tau

    def _event(self, i: int, kind: EventKind, level: EventLevel, message: str, vehicle: str = "") -> None:
        if not self.keep_events:
            return
        self.events[i].append(Event(kind, self.step, self.t, level, message, int(self.lc[i]), vehicle))

    def _rows(self, idx: IntArray, n_per: int, cols: dict[str, NDArray[Any]]) -> None:
        """Append trace rows: ``n_per`` rows per run of ``idx``, each column ``(len(idx), n_per)``."""
        block = {c: np.array(v).reshape(-1) for c, v in cols.items()}  # copies: the state arrays change
        block["_run"] = np.repeat(idx, n_per)
        self._blocks.append(block)

    # ---- lane changes ------------------------------------------------------------------------------
    def _begin(self, i: int) -> None:
        """Start lane change ``self.lc[i]`` of run ``i``: place its CHDVs (as ``_Run._lane_change`` does)."""
        sc = self.scs[i]
        j = int(self.lc[i])
        lc = sc.lane_changes[j]
        self.outcomes[i].append(LaneChangeOutcome(index=j, target_lane=lc.target_lane))
        speed_ref = None if j == 0 or sc.controller.later_lane_speeds == "traffic" else float(self.v[i])
        placed = place_chdvs(sc, j, float(self.x[i]), self.speeds[i], speed_ref)
        for r, role in enumerate(ROLES):
            c = placed[role]
            self.cx[i, r], self.cv[i, r] = c.x_m, c.v_mps
            self.c_ids[i, r + 1] = c.id
            self.p_dmax[i, r], self.p_amax[i, r] = c.profile.d_max_mps2, c.profile.a_max_mps2
        for r, prof in enumerate(placed[role].profile for role in ROLES):
            if prof not in self.profile_codes:
                self.profile_codes[prof] = len(self.profile_table)
                self.profile_table.append(prof)
            self.p_index[i, r] = self.profile_codes[prof]
        self.c_aprev[i] = 0.0
        self.c_lane[i] = lc.target_lane
        self.y_target[i] = lc.target_lane * self.lane_w
        self.y_origin[i] = self.origin[i] * self.lane_w
        self.phase[i] = _WAITING
        self.wait_steps[i] = 0
        self.has_path[i] = False
        self.min_dist[i] = math.inf
        self.qp_solved[i] = self.qp_failed[i] = self.relaxations[i] = self.fallbacks[i] = 0
        self.jerk_chdv[i] = self.jerk_tcav[i] = 0.0

    def _end(self, i: int) -> None:
        """After lane change ``lc[i]`` stopped (completed, failed): its last rows and statistics; then the next."""
        out = self.outcomes[i][-1]
        t = self.t
        if math.isnan(out.end_t_s):
            out.end_t_s = t
            if not math.isnan(out.start_t_s):
                out.duration_s = t - out.start_t_s
        j = int(self.lc[i])
        lane_y = float(self.c_lane[i]) * self.lane_w
        n = 4
        self._rows(
            np.array([i]),
            n,
            {
                "step": np.full(n, self.step, dtype=np.int64),
                "t": np.full(n, t),
                "vehicle": self.c_ids[i, 1:],
                "role": _ROLE_NAMES[1:],
                "lane_change": np.full(n, j, dtype=np.int64),
                "lane": np.full(n, self.c_lane[i], dtype=np.int64),
                "phase": np.full(n, "released", dtype=object),
                "x": self.cx[i].copy(),
                "y": np.full(n, lane_y),
                "v": self.cv[i].copy(),
                "a": np.zeros(n),
                "jerk": np.zeros(n),
                "heading": np.zeros(n),
                "slack": np.zeros(n),
                "status": np.full(n, "released", dtype=object),
            },
        )
        dist = np.hypot(self.cx[i] - self.x[i], lane_y - self.y[i])
        md = np.minimum(self.min_dist[i], dist)
        out.min_center_distance_m = {r: float(md[k]) for k, r in enumerate(ROLES)}
        out.qp_solved, out.qp_failed = int(self.qp_solved[i]), int(self.qp_failed[i])
        out.relaxations, out.fallbacks = int(self.relaxations[i]), int(self.fallbacks[i])
        out.max_abs_jerk_mps3, out.tcav_max_abs_jerk_mps3 = float(self.jerk_chdv[i]), float(self.jerk_tcav[i])
        sc = self.scs[i]
        if out.status == "completed" and j + 1 < len(sc.lane_changes):
            self.origin[i] = sc.lane_changes[j].target_lane
            self.lc[i] = j + 1
            self._begin(i)
            return
        if out.status == "completed":
            self.origin[i] = sc.lane_changes[j].target_lane
        for k in range(j + 1, len(sc.lane_changes)):
            later = LaneChangeOutcome(index=k, target_lane=sc.lane_changes[k].target_lane)
            later.reason = "an earlier lane change did not complete"
            self.outcomes[i].append(later)
        self._rows(
            np.array([i]),
            1,
            {
                "step": np.array([self.step], dtype=np.int64),
                "t": np.array([t]),
                "vehicle": self.c_ids[i, :1],
                "role": _ROLE_NAMES[:1],
                "lane_change": np.array([j], dtype=np.int64),
                "lane": np.array([self.origin[i]], dtype=np.int64),
                "phase": np.array(["final"], dtype=object),
                "x": self.x[i : i + 1].copy(),
                "y": self.y[i : i + 1].copy(),
                "v": self.v[i : i + 1].copy(),
                "a": np.zeros(1),
                "jerk": np.zeros(1),
                "heading": self.heading[i : i + 1].copy(),
                "slack": np.zeros(1),
                "status": np.array(["final"], dtype=object),
            },
        )
        self.active[i] = False
        self.end_step[i] = self.step
        self._free(i)

    def _free(self, i: int) -> None:
        """Drop run ``i``'s PIQP solvers (it is finished or given up)."""
        for sid in self.run_sids[i]:
            self.solvers[sid][i] = None
        self.run_sids[i] = []

    def _fail(self, i: int, reason: str, kind: EventKind) -> None:
        out = self.outcomes[i][-1]
        out.status, out.reason = "failed", reason
        self._event(i, kind, "error", reason)
        self._end(i)

    # ---- the TCAV planner (batched plan_lane_change / hold_lane) -----------------------------------
    def _distance(self, v0: FloatArray, a: FloatArray, T: FloatArray) -> FloatArray:
        """``distance_travelled`` per run: ``v0`` and ``a`` of shape (k, 1), ``T`` broadcast."""
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(a < 0.0, np.minimum(T, v0 / -a), T)
        out: FloatArray = v0 * t + 0.5 * a * t * t
        return out

    def _hold(self, idx: IntArray, accel: FloatArray) -> _Plans:
        """``hold_lane``: the runs ``idx`` keep lane and heading 0 at ``accel``."""
        v0, a = self.v[idx, None], accel[:, None]
        x = self.x[idx, None] + self._distance(v0, a, self.t_np)
        v = np.maximum(v0 + a * self.t_np, 0.0)
        k = len(idx)
        z = np.zeros(k)
        return _Plans(
            np.zeros(k, dtype=bool), z, z, z, z, z, z, z, accel.copy(), np.ones(k, dtype=bool), x,
            np.repeat(self.y[idx, None], self.Np, axis=1), v,
        )  # fmt: skip

    def _plan(self, idx: IntArray, prev_end: FloatArray | None) -> _Plans:
        """``plan_lane_change`` for the runs ``idx`` towards ``y_target`` in the near CHDVs' window."""
        x, y, v0 = self.x[idx], self.y[idx], self.v[idx]
        a = self.a_lc[idx]
        y_e = self.y_target[idx] - y
        tan = np.tan(self.heading[idx])
        k = len(idx)
        col_a, col_v = a[:, None], v0[:, None]
        L = np.zeros(k)
        window_ok = np.zeros(k, dtype=bool)
        any_valid = np.zeros(k, dtype=bool)
        rest = np.arange(k)
        d_prev = np.zeros(k)
        t_prev = np.zeros(k)
        has_prev = np.zeros(k, dtype=bool)
        if prev_end is not None:
            d_prev = prev_end - x
            has_prev = d_prev > 1e-6
            t_prev = self._time_to_travel(v0, a, d_prev)
            # the kept end point alone first: where it is still good it is the choice (the grid is not needed)
            good0 = (
                has_prev
                & self._candidates_ok(idx, x, tan, y_e, col_v, col_a, d_prev[:, None], t_prev[:, None])[0][:, 0]
            )
            L[good0], window_ok[good0], any_valid[good0] = d_prev[good0], True, True
            rest = np.flatnonzero(~good0)
        if rest.size:
            r_idx, r_x = idx[rest], x[rest]
            d = self._distance(col_v[rest], col_a[rest], self.T_grid[None, :])  # (k, K)
            T = np.broadcast_to(self.T_grid, (rest.size, self.K))
            d = np.concatenate([d_prev[rest, None], d], axis=1)  # column 0: the kept end point (if any)
            T = np.concatenate([t_prev[rest, None], T], axis=1)
            valid = d > 1e-6
            valid[:, 0] &= has_prev[rest]
            good, roll_ok, peak = self._candidates_ok(
                r_idx, r_x, tan[rest], y_e[rest], col_v[rest], col_a[rest], np.where(valid, d, 1.0), T
            )
            good &= valid
            roll_ok &= valid
            any_good, any_roll = good.any(axis=1), roll_ok.any(axis=1)
            # the first good candidate (the kept end point first), else the first rollover-free, else the gentlest
            choice = np.where(any_good, np.argmax(good, axis=1), np.where(any_roll, np.argmax(roll_ok, axis=1), 0))
            gentlest = np.argmin(np.where(valid, peak, np.inf), axis=1)
            choice = np.where(any_good | any_roll, choice, gentlest)
            L[rest] = d[np.arange(rest.size), choice]
            window_ok[rest], any_valid[rest] = any_good, valid.any(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            c2 = (3.0 * y_e - 2.0 * L * tan) / L**2
            c3 = (L * tan - 2.0 * y_e) / L**3
        straight = (np.abs(y_e) < 1e-9) & (np.abs(tan) < 1e-9)  # at the target already: hold_lane(accel)
        standing = ~any_valid & ~straight  # nothing can be planned: hold_lane(0), accel kept
        has_path = ~straight & ~standing
        xs = x[:, None] + self._distance(col_v, col_a, self.t_np)
        vs = np.maximum(col_v + col_a * self.t_np, 0.0)
        plans = _Plans(has_path, x, y, L, self.y_target[idx], tan, c2, c3, a.copy(), window_ok | straight, xs, xs, vs)
        with np.errstate(invalid="ignore", over="ignore"):  # rows without a path have no coefficients
            plans.y = np.where(has_path[:, None], self._y_at(plans, xs), y[:, None])
        if standing.any():
            still = self._hold(idx[standing], np.zeros(int(standing.sum())))
            plans.x[standing], plans.v[standing] = still.x, still.v
        return plans

    def _candidates_ok(
        self,
        idx: IntArray,
        x: FloatArray,
        tan: FloatArray,
        y_e: FloatArray,
        v0: FloatArray,
        a: FloatArray,
        d: FloatArray,
        T: FloatArray,
    ) -> tuple[NDArray[np.bool_], NDArray[np.bool_], FloatArray]:
        """Per run and candidate end point (``d`` ahead, reached at ``T``): rollover-free and in the window
        (``good``), rollover-free (``roll_ok``), and the peak lateral acceleration."""
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            peak = self._peak(tan[:, None], d, y_e[:, None], v0, a)
        roll_ok = peak <= self.sc0.limits.a_lat_max_mps2 * (1.0 + _LAT_TOL)
        end_x = x[:, None] + d
        fx, fv = self.cx[idx, _F1, None], self.cv[idx, _F1, None]
        px, pv = self.cx[idx, _P1, None], self.cv[idx, _P1, None]
        win_ok = (end_x >= fx + fv * T + self.end_gap) & (end_x <= px + pv * T - self.end_gap)
        return roll_ok & win_ok, roll_ok, peak

    @staticmethod
    def _time_to_travel(v0: FloatArray, a: FloatArray, d: FloatArray) -> FloatArray:
        with np.errstate(divide="ignore", invalid="ignore"):
            disc = v0 * v0 + 2.0 * a * d
            moving = np.where(v0 > 0, d / v0, np.inf)
            accel = np.where(disc < 0.0, np.inf, (-v0 + np.sqrt(np.maximum(disc, 0.0))) / a)
        out: FloatArray = np.where(np.abs(a) < 1e-12, moving, accel)
        return out

    @staticmethod
    def _peak(tan: FloatArray, xe: FloatArray, y_e: FloatArray, v0: FloatArray, a: FloatArray) -> FloatArray:
        """``peak_lateral_acceleration`` per run and candidate (every argument broadcast to ``xe``)."""
        c1 = tan
        c2 = (3.0 * y_e - 2.0 * xe * tan) / xe**2
        c3 = (xe * tan - 2.0 * y_e) / xe**3
        beta = 6.0 * c3 * v0**2 + 6.0 * a * c2
        gamma = 15.0 * a * c3
        x_hi = np.where(a >= 0.0, xe, np.minimum(xe, v0**2 / (-2.0 * a)))
        vertex = np.where(np.abs(gamma) > 1e-15, -beta / (2.0 * gamma), 0.0)
        best = np.zeros_like(xe)
        for p in (np.zeros_like(xe), x_hi, np.clip(vertex, 0.0, x_hi)):
            ypp = 2.0 * c2 + 6.0 * c3 * p
            yp = c1 + 2.0 * c2 * p + 3.0 * c3 * p**2
            v2 = np.maximum(v0**2 + 2.0 * a * p, 0.0)
            best = np.maximum(best, np.abs(ypp * v2 + yp * a))
        return best

    @staticmethod
    def _y_at(p: _Plans, xq: FloatArray) -> FloatArray:
        """``CubicPath.y_at`` per run (``xq`` of shape (k, n))."""
        rel = xq - p.x0[:, None]
        s = np.clip(rel, 0.0, p.length[:, None])
        y = p.y0[:, None] + s * (p.c1[:, None] + s * (p.c2[:, None] + s * p.c3[:, None]))
        out: FloatArray = np.where(rel >= p.length[:, None], p.y_end[:, None], y)
        return out

    # ---- the CHDVs' problems (batched near_problem / far_problem) ---------------------------------
    def _tracking(
        self, side: int, x0: FloatArray, gap_x: FloatArray, ref_v: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        cruise = x0[:, 0, None] + x0[:, 1, None] * self.mpc.k_t
        use_gap = (gap_x < cruise) if side == FOLLOWER else (gap_x > cruise)
        return np.where(use_gap, gap_x, cruise), np.where(use_gap, ref_v, x0[:, 1, None])

    def _reachable(self, side: int, x0: FloatArray, v_ref: FloatArray, role: int, idx: IntArray) -> FloatArray:
        if not self.mpc.reachable_rows:
            return v_ref.copy()
        tol = ChdvMpc._REACH_TOL
        if side == FOLLOWER:
            out: FloatArray = np.maximum(v_ref, x0[:, 1, None] + self.p_dmax[idx, role, None] * self.mpc.k_t + tol)
        else:
            out = np.minimum(v_ref, x0[:, 1, None] + self.p_amax[idx, role, None] * self.mpc.k_t - tol)
        return out

    def _state(self, idx: IntArray, role: int) -> FloatArray:
        return np.stack([self.cx[idx, role], self.cv[idx, role]], axis=1)

    def _near_problems(self, role: int, idx: IntArray, tx: FloatArray, tv: FloatArray, ty: FloatArray) -> _Problems:
        """J1 (eqs. 9-14) for the near ``role`` of the runs ``idx`` given the TCAV's predicted states."""
        mpc = self.mpc
        s, far, other = _NEAR[role]
        x0 = self._state(idx, role)
        lane_y = (self.c_lane[idx] * self.lane_w)[:, None]
        dy = np.abs(ty - lane_y)
        R, m = mpc.radius, mpc.margin
        sep = np.where(dy < 2.0 * R, np.sqrt(np.maximum(4.0 * R**2 - dy**2, 0.0)) + m, 0.0)
        pos_bound = tx - s * np.maximum(mpc.l1, sep)
        end_gap = max(mpc.l1, 2.0 * R + m)
        xr, vr = self._tracking(s, x0, tx - s * (end_gap + mpc.extra), tv)
        # secondary-collision rows (eqs. 13-4, 14-4): the far CHDV's best response at the physical limit
        u = mpc.d_max if s == FOLLOWER else mpc.a_max
        fx, fv = self.cx[idx, far, None], self.cv[idx, far, None]
        t = mpc.k_t[None, :]
        if u < 0.0:
            with np.errstate(divide="ignore"):
                t = np.where(fv > 0.0, np.minimum(t, fv / -u), t)
        secondary = fx + fv * t + 0.5 * u * t * t + s * mpc.l2
        ox, ov = self.cx[idx, other, None], self.cv[idx, other, None]
        mid = 0.5 * (x0[:, 0, None] + ox + (x0[:, 1, None] + ov) * mpc.k_t)
        lane_bound = mid - s * 0.5 * (2.0 * R + m)
        vb = self._reachable(s, x0, tv, role, idx)
        return _Problems(role, s, idx, x0, pos_bound, vb, xr, vr, lane_bound, secondary)

    def _far_problems(self, role: int, idx: IntArray, nx: FloatArray, nv: FloatArray) -> _Problems:
        """J2 (eqs. 15-19) for the far ``role`` given its near CHDV's predicted states."""
        mpc = self.mpc
        s, _ = _FAR[role]
        x0 = self._state(idx, role)
        req = max(mpc.l2, 2.0 * mpc.radius + mpc.margin)
        xr, vr = self._tracking(s, x0, nx - s * (req + mpc.extra), nv)
        return _Problems(role, s, idx, x0, nx - s * req, self._reachable(s, x0, nv, role, idx), xr, vr)

    # ---- QPs: cast, solve, check (batched to_qp, NativePiqp.solve, ChdvMpc.solve) ---------------------
    def _bounds_for(
        self, st: _Structure, profile: CooperationProfile, clip: bool
    ) -> tuple[FloatArray, FloatArray, bool]:
        key = (st.qp_key, profile.d_max_mps2, profile.a_max_mps2, clip)
        got = self._bounds.get(key)
        if got is None:
            lo, hi = self.mpc._input_range(profile)
            lb, ub = st.bounds(lo, hi, clip)
            conflict = bool((lb > ub + self.tolerance).any())
            got = self._bounds[key] = (lb, ub, conflict)
        return got

    def _solve_level(
        self, pb: _Problems, rows: IntArray, level: int
    ) -> tuple[FloatArray, NDArray[np.bool_], dict[int, tuple[QPStatus, str]]]:
        """Solve the QPs of ``pb``'s runs ``rows`` (positions in ``pb.idx``) at relaxation ``level``.

        Returns ``x`` (len(rows), n_max), which runs are solved, and the status and message of each QP
        that failed other than as infeasible (by position in ``rows``: the notes of ``ChdvMpc.solve``).
        The runs are grouped by profile: one QP structure and one ``lb``/``ub`` per group.
        """
        mpc, Nc, Np = self.mpc, self.Nc, self.Np
        idx = pb.idx[rows]
        x0 = pb.x0[rows]
        q_u = rowdot(mpc.W0, x0) - rowdot(mpc.Wx, pb.x_track[rows]) - rowdot(mpc.Wv, pb.v_track[rows])
        applied = self.sc0.controller.jerk_from_applied_input and mpc.w_jerk > 0.0  # the (u_1 - u_prev)^2 term
        if applied:
            q_u[:, 0] -= 2.0 * mpc.w_jerk * self.c_aprev[idx, pb.role]
        parts = [pb.pos_bound[rows], pb.vel_bound[rows]]
        lane, sec = pb.lane_bound is not None, pb.secondary is not None
        if pb.lane_bound is not None:
            parts.append(pb.lane_bound[rows])
        if pb.secondary is not None:
            parts.append(pb.secondary[rows])
        bounds = np.concatenate(parts, axis=1)
        npos = Np if level >= 2 else 0
        X = np.full((len(rows), Nc + Np + npos), np.nan)
        solved = np.zeros(len(rows), dtype=bool)
        failed: dict[int, tuple[QPStatus, str]] = {}
        code = self.p_index[idx, pb.role]
        M_h: FloatArray | None = None
        timings, statuses, tol = self.timings, self.statuses, self.tolerance
        for c in np.unique(code).tolist():
            sel = np.flatnonzero(code == c)
            prof = self.profile_table[c]
            nv = Np if level >= 1 else (Nc if prof.velocity == "soft" else 0)
            st = mpc._structure(pb.side, nv, npos, prof.slack_weight, lane, sec, applied)
            if M_h is None:  # the free-motion rows and signs are the same for every structure of this role
                M_h = st.sign * (bounds - rowdot(st.M, x0))
            lb, ub, conflict = self._bounds_for(st, prof, level >= 2)
            n = st.n
            Q = np.zeros((len(sel), n))
            Q[:, :Nc] = q_u[sel]
            H = M_h[sel]
            ok = np.isfinite(np.add.reduce(Q, axis=1)) & ~np.isnan(np.add.reduce(H, axis=1))
            status: list[QPStatus] = [QPStatus.ERROR] * len(sel)
            xs: list[Any] = [None] * len(sel)  # PIQP's x (views into its solver, read before its next solve)
            errors: dict[int, str] = {}  # a backend's exception, by position in sel
            piqp_s = 0.0
            todo = [] if conflict else np.flatnonzero(ok).tolist()
            # a solver per run and structure, as in the single-run loop: a PIQP solve depends on what that
            # solver solved before (measured), so sharing one across runs would tie a run to its batch
            sid = self.structure_ids.setdefault(st.qp_key, len(self.structure_ids))
            if sid == len(self.solvers):
                self.solvers.append([None] * self.B)
                self.fortran.append((np.asfortranarray(st.P), np.asfortranarray(st.G)))
            solvers, (P_f, G_f) = self.solvers[sid], self.fortran[sid]
            runs = idx[sel].tolist()
            q_rows, h_rows = list(Q), list(H)  # row views
            for r_local in todo:
                run = runs[r_local]
                q, h = q_rows[r_local], h_rows[r_local]
                d = solvers[run]
                try:
                    if d is None:
                        d = solvers[run] = self.native.new_solver()
                        self.run_sids[run].append(sid)
                        self._setups += 1
                        d.setup(P=P_f, c=q, G=G_f, h_u=h, x_l=lb, x_u=ub)
                    d.update(c=q, h_u=h, x_l=lb, x_u=ub)
                    status[r_local] = statuses.get(d.solve(), QPStatus.ERROR)
                    res = d.result
                    xs[r_local] = res.x
                    if timings:  # PIQP's own time, for benchmarks only
                        piqp_s += res.info.solve_time
                except Exception as exc:  # a backend failure is a status
                    solvers[run] = None
                    xs[r_local] = None
                    errors[r_local] = f"{type(exc).__name__}: {exc}"
            Xs = np.full((len(sel), n), np.nan)
            got = [r for r in todo if xs[r] is not None]
            if got:
                Xs[got] = xs if len(got) == len(sel) else [xs[r] for r in got]
            self._qps += len(sel)
            self._piqp_s += piqp_s
            # the checks of qp._checked, for the whole group at once
            finite = np.isfinite(np.add.reduce(Xs, axis=1))
            with np.errstate(invalid="ignore"):
                worst = np.maximum.reduce(rowdot(st.G, Xs) - H, axis=1)
                worst = np.maximum(worst, np.maximum.reduce(lb - Xs, axis=1))
                worst = np.maximum(worst, np.maximum.reduce(Xs - ub, axis=1))
                worst = np.maximum(worst, 0.0)
            good = finite & (worst <= tol) & np.array([x is QPStatus.SOLVED for x in status], dtype=bool)
            X[sel[good], :n] = Xs[good]
            X[sel[good], n:] = 0.0  # [U; delta (nv); sigma (npos)]; npos > 0 only at level 2, where nv = Np
            solved[sel[good]] = True
            if conflict:  # every QP of the group is infeasible ("lb > ub"): nothing to note
                continue
            for r_local in np.flatnonzero(~good).tolist():
                stat = status[r_local]
                note: tuple[QPStatus, str] | None = None
                if r_local in errors:
                    note = (QPStatus.ERROR, errors[r_local])
                elif not ok[r_local]:
                    qp = QP(P=st.P, q=Q[r_local], G=st.G, h=H[r_local], lb=lb, ub=ub)
                    note = (QPStatus.ERROR, validate(qp) or "invalid vectors")
                elif not finite[r_local]:
                    note = (QPStatus.NUMERICAL if stat is QPStatus.SOLVED else stat, "no finite x")
                elif stat is not QPStatus.SOLVED:
                    note = (stat, "")
                else:
                    note = (QPStatus.NUMERICAL, f"residual {float(worst[r_local]):.3g} above tolerance {tol:.3g}")
                if note[0] is not QPStatus.INFEASIBLE:
                    failed[int(sel[r_local])] = note
        return X, solved, failed

    def _ladder(self, pb: _Problems, first: int, last: int, fallback: bool) -> _Solutions:
        """``ChdvMpc.solve`` for every run of ``pb``: levels ``first..last``, then the fallback input or level -1."""
        Nc, Np = self.Nc, self.Np
        k = len(pb.idx)
        U = np.full((k, Nc), math.nan)
        slack0 = np.zeros(k)
        level = np.full(k, -1, dtype=np.int64)
        notes: dict[int, list[tuple[int, QPStatus, str]]] = {}
        pending = np.arange(k)
        for lv in range(first, last + 1):
            if pending.size == 0:
                break
            rows_now = pending
            X, solved, failed = self._solve_level(pb, rows_now, lv)
            done = pending[solved]
            self.qp_solved[pb.idx[done]] += 1
            level[done] = lv
            U[done] = X[solved, :Nc]
            slack0[done] = X[solved, Nc]
            pending = pending[~solved]
            self.qp_failed[pb.idx[pending]] += 1
            for r_local, (status, message) in failed.items():
                notes.setdefault(int(rows_now[r_local]), []).append((lv, status, message))
        x0 = pb.x0
        if pending.size and fallback:
            self._fallback_inputs(pb, pending, U, level)
        solved_any = level >= 0
        x = np.full((k, Np), math.nan)
        v = np.full((k, Np), math.nan)
        if solved_any.any():
            Us, x0s = U[solved_any], x0[solved_any]
            x[solved_any] = rowdot(self.mpc.MxX, x0s) + rowdot(self.mpc.Sx, Us)
            v[solved_any] = rowdot(self.mpc.MxV, x0s) + rowdot(self.mpc.Sv, Us)
        slack0[level == 3] = 0.0
        slack0[level < 0] = math.nan
        return _Solutions(U, x, v, slack0, level, notes)

    def _fallback_inputs(self, pb: _Problems, rows: IntArray, U: FloatArray, level: IntArray) -> None:
        """``ChdvMpc._fallback``: the constant input (brake, hold, accelerate) with the largest clearance."""
        mpc = self.mpc
        s = pb.side
        x0 = pb.x0[rows]
        free = rowdot(mpc.MxX, x0)
        best_key: list[tuple[float, float]] | None = None
        best_u = np.zeros(len(rows))
        for u in (mpc.d_max, 0.0, mpc.a_max):
            x = free + rowdot(mpc.Sx, np.full((len(rows), self.Nc), u))
            clear = np.min(-s * (x - pb.pos_bound[rows]), axis=1)
            lane = np.full(len(rows), math.inf)
            if pb.lane_bound is not None:
                lane = np.minimum(lane, np.min(-s * (x - pb.lane_bound[rows]), axis=1))
            if pb.secondary is not None:
                lane = np.minimum(lane, np.min(s * (x - pb.secondary[rows]), axis=1))
            keys = list(zip(np.minimum(lane, 0.0).tolist(), clear.tolist(), strict=True))
            if best_key is None:
                best_key, best_u[:] = keys, u
                continue
            for r in range(len(rows)):
                if keys[r] > best_key[r]:
                    best_key[r], best_u[r] = keys[r], u
        U[rows] = best_u[:, None]
        level[rows] = 3

    # ---- one step --------------------------------------------------------------------------------------
    def _near(
        self, idx: IntArray, plans: dict[int, _Plans], first: int, last: int, fallback: bool
    ) -> dict[int, _Solutions]:
        out = {}
        for role in (_F1, _P1):
            p = plans[role]
            pb = self._near_problems(role, idx, p.x, p.v, p.y)
            out[role] = self._ladder(pb, first, last, fallback)
        return out

    def _step(self) -> None:
        act = np.flatnonzero(self.active)
        if self.step >= self.max_steps:
            for i in act:
                phase = _PHASES[self.phase[i]]
                kind: EventKind = "infeasible_start" if phase == "waiting" else "aborted"
                self._fail(int(i), f"time limit {self.scs[i].timing.max_time_s:g} s reached ({phase})", kind)
            return
        lane_y = self.c_lane[act] * self.lane_w
        dist = np.hypot(self.cx[act] - self.x[act, None], lane_y[:, None] - self.y[act, None])
        self.min_dist[act] = np.minimum(self.min_dist[act], dist)
        status = _PHASES[self.phase].copy()  # the TCAV's status column: its phase at the step's start
        waiting = act[self.phase[act] == _WAITING]
        changing = act[self.phase[act] == _CHANGING]
        parts: list[tuple[IntArray, _Plans, dict[int, _Solutions]]] = []
        if waiting.size:
            parts += self._waiting(waiting, status)
        if changing.size:
            parts += self._changing(changing)
        parts = [p for p in parts if p[0].size]
        if not parts:
            return
        idx = np.concatenate([p[0] for p in parts])
        plans = _concat_plans([p[1] for p in parts])
        near = {r: _concat_sols([p[2][r] for p in parts]) for r in (_F1, _P1)}
        far = {}
        for role, (_, near_role) in _FAR.items():
            pb = self._far_problems(role, idx, near[near_role].x, near[near_role].v)
            far[role] = self._ladder(pb, 0, 1, True)
        sols = {**near, **far}
        self._apply_events(idx, sols)
        self._advance(idx, plans, sols, status)

    def _waiting(self, idx: IntArray, status: NDArray[Any]) -> list[tuple[IntArray, _Plans, dict[int, _Solutions]]]:
        sc0 = self.sc0
        if sc0.controller.tcav_accel_mps2 is None:  # eq. 3, capped by a_max^L
            v = self.v[idx]
            x_f = v * np.sqrt(6.0 * np.abs(self.y_target[idx] - self.y[idx]) / sc0.limits.a_lat_max_mps2)
            self.a_lc[idx] = np.minimum(2.0 * (x_f - v * self.tau) / self.tau**2, self.a_cap)
        plan = self._plan(idx, None)
        x = self.x[idx]
        cx = self.cx[idx]
        l1, l2 = sc0.safety.l1_m, sc0.safety.l2_m
        gaps = np.stack([x - cx[:, _F1], cx[:, _P1] - x, cx[:, _F1] - cx[:, _F2], cx[:, _P2] - cx[:, _P1]], axis=1)
        short: NDArray[np.bool_] = gaps < np.array([l1, l1, l2, l2])
        any_short = np.asarray(short.any(axis=1), dtype=bool)
        cand = ~any_short & plan.window_ok
        feasible = np.zeros(len(idx), dtype=bool)
        near0: dict[int, _Solutions] | None = None
        pos_c = np.flatnonzero(cand)
        if pos_c.size:
            sub = _take_plans(plan, pos_c)
            near0 = self._near(idx[pos_c], {_F1: sub, _P1: sub}, 0, 0, False)
            ok = (near0[_F1].level == 0) & (near0[_P1].level == 0)
            feasible[pos_c] = ok
        out: list[tuple[IntArray, _Plans, dict[int, _Solutions]]] = []
        go = np.flatnonzero(feasible)
        if go.size and near0 is not None:
            in_c = np.searchsorted(pos_c, go)
            for i in idx[go]:
                o = self.outcomes[i][-1]
                w = int(self.wait_steps[i])
                o.feasible_first_try = w == 0
                o.became_feasible = True
                o.waited_s = w * self.tau
                o.start_t_s = self.t
                j = int(self.lc[i])
                self._event(int(i), "feasible", "info", f"lane change {j} feasible after {o.waited_s:g} s")
            started = _take_plans(plan, go)
            end_x = np.where(started.has_path, started.x0 + started.length, self.x[idx[go]])
            for g_, i in enumerate(idx[go]):
                target = self.scs[i].lane_changes[int(self.lc[i])].target_lane
                self._event(int(i), "lane_change_started", "info", f"to lane {target}, end x {end_x[g_]:.1f} m")
            gi = idx[go]
            self.phase[gi] = _CHANGING
            status[gi] = "changing"
            keep = started.has_path
            self.path[gi[keep]] = _path_rows(started)[keep]
            self.has_path[gi[keep]] = True
            out.append((gi, started, {r: _take_sols(near0[r], in_c) for r in (_F1, _P1)}))
        stay = np.flatnonzero(~feasible)
        if not stay.size:
            return out

        def why(n_: int) -> str:
            if any_short[n_]:
                names = ", ".join(r for k, r in enumerate(_GAP_ROLES) if short[n_, k])
                return f"gaps below l1/l2 now ({names})"
            if plan.window_ok[n_]:
                assert near0 is not None
                c = int(np.searchsorted(pos_c, n_))
                bad = [ROLES[r] for r in (_F1, _P1) if near0[r].level[c] != 0]
                return f"near QP infeasible ({', '.join(bad)})"
            return "window empty"

        over = self.wait_steps[idx[stay]] >= self.max_wait_steps
        for n_ in stay[over].tolist():
            run = int(idx[n_])
            o = self.outcomes[run][-1]
            o.waited_s = int(self.wait_steps[run]) * self.tau
            self._fail(
                run, f"not feasible within {self.scs[run].timing.max_wait_s:g} s ({why(n_)})", "infeasible_start"
            )
        rows = stay[~over]
        if self.keep_events:
            for n_ in rows.tolist():
                run = int(idx[n_])
                w = int(self.wait_steps[run])
                if w == 0:
                    self._event(
                        run, "infeasible_start", "warn", f"lane change {int(self.lc[run])} not feasible: {why(n_)}"
                    )
                else:
                    self._event(run, "waiting", "info", f"waiting {w * self.tau:g} s: {why(n_)}")
        if not rows.size:
            return out
        wi = idx[rows]
        hold = self._hold(wi, np.zeros(len(wi)))
        start = _take_plans(plan, rows)
        lo = _Plans(**{**hold.__dict__, "x": np.minimum(hold.x, start.x), "v": np.minimum(hold.v, start.v)})
        hi = _Plans(**{**hold.__dict__, "x": np.maximum(hold.x, start.x), "v": np.maximum(hold.v, start.v)})
        near = self._near(wi, {_F1: lo, _P1: hi}, 0, 2, True)
        self.wait_steps[wi] += 1
        out.append((wi, hold, near))
        return out

    def _changing(self, idx: IntArray) -> list[tuple[IntArray, _Plans, dict[int, _Solutions]]]:
        prev_end = self.path[idx, 0] + self.path[idx, 2]
        plan = self._plan(idx, prev_end)
        near = self._near(idx, {_F1: plan, _P1: plan}, 0, 1, False)
        failed = (near[_F1].level < 0) | (near[_P1].level < 0)
        if failed.any():  # the TCAV fallback: not in lockstep; these runs go to the single-run loop
            gone = idx[failed]
            self.active[gone] = False
            self.given_up[gone] = True
            for i in gone.tolist():
                self._free(i)
            keep = np.flatnonzero(~failed)
            idx, plan = idx[keep], _take_plans(plan, keep)
            near = {r: _take_sols(s, keep) for r, s in near.items()}
        new = plan.has_path
        self.path[idx[new]] = _path_rows(plan)[new]
        return [(idx, plan, near)]

    def _apply_events(self, idx: IntArray, sols: dict[int, _Solutions]) -> None:
        """Events and counters of the applied solutions (``_Run._apply_events``), roles in ROLES order."""
        levels = np.stack([sols[r].level for r in range(4)], axis=1)  # (k, 4) in ROLES order
        relaxed = (levels >= 1) & (levels <= 2)
        self.relaxations[idx] += relaxed.sum(axis=1)
        self.fallbacks[idx] += (levels == 3).sum(axis=1)
        if not self.keep_events:
            return
        noted = np.zeros(len(idx), dtype=bool)
        for r in range(4):
            noted[list(sols[r].notes)] = True
        for n in np.flatnonzero(noted | (levels >= 1).any(axis=1)).tolist():
            i = int(idx[n])
            for r, role in enumerate(ROLES):
                s = sols[r]
                cid = str(self.c_ids[i, r + 1])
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

    def _advance(self, idx: IntArray, plans: _Plans, sols: dict[int, _Solutions], status: NDArray[Any]) -> None:
        tau = self.tau
        k = len(idx)
        v = self.v[idx]
        tcav_a = np.maximum(plans.accel, -v / tau)
        u = np.stack([sols[r].U[:, 0] for r in range(4)], axis=1)  # (k, 4)
        prev = self.c_aprev[idx]
        phase = _PHASES[self.phase[idx]]
        lane = self.c_lane[idx]
        tcav_jerk = (tcav_a - self.tcav_a_prev[idx]) / tau
        chdv_jerk = (u - prev) / tau
        slack = np.stack([sols[r].slack0 for r in range(4)], axis=1)
        labels = _LABELS[np.stack([sols[r].level for r in range(4)], axis=1)]
        col = np.column_stack
        self._rows(
            idx,
            5,
            {
                "step": np.full((k, 5), self.step, dtype=np.int64),
                "t": np.full((k, 5), self.t),
                "vehicle": self.c_ids[idx],
                "role": np.broadcast_to(_ROLE_NAMES, (k, 5)),
                "lane_change": np.repeat(self.lc[idx, None], 5, axis=1),
                "lane": col([self.origin[idx], np.repeat(lane[:, None], 4, axis=1)]),
                "phase": np.repeat(phase[:, None], 5, axis=1),
                "x": col([self.x[idx], self.cx[idx]]),
                "y": col([self.y[idx], np.repeat((lane * self.lane_w)[:, None], 4, axis=1)]),
                "v": col([v, self.cv[idx]]),
                "a": col([tcav_a, u]),
                "jerk": col([tcav_jerk, chdv_jerk]),
                "heading": col([self.heading[idx], np.zeros((k, 4))]),
                "slack": col([np.zeros(k), slack]),
                "status": col([status[idx], labels]),
            },
        )
        self.jerk_tcav[idx] = np.maximum(self.jerk_tcav[idx], np.abs(tcav_jerk))
        self.jerk_chdv[idx] = np.maximum(self.jerk_chdv[idx], np.abs(chdv_jerk).max(axis=1))
        # advance every vehicle by tau (planner.advance; the CHDVs' double integrator)
        self.tcav_a_prev[idx] = tcav_a
        a = np.maximum(tcav_a, -v / tau)
        x_new = self.x[idx] + v * tau + 0.5 * a * tau * tau
        self.v[idx] = np.maximum(v + a * tau, 0.0)
        on_path = (self.phase[idx] != _WAITING) & plans.has_path
        self.x[idx] = x_new
        if on_path.any():
            p = _take_plans(plans, np.flatnonzero(on_path))
            xq = x_new[on_path, None]
            rel = xq - p.x0[:, None]
            s = np.clip(rel, 0.0, p.length[:, None])
            slope = np.where(
                rel >= p.length[:, None], 0.0, p.c1[:, None] + s * (2.0 * p.c2[:, None] + 3.0 * p.c3[:, None] * s)
            )
            self.y[idx[on_path]] = self._y_at(p, xq)[:, 0]
            self.heading[idx[on_path]] = np.arctan(slope[:, 0])
        self.heading[idx[~on_path]] = 0.0
        cx, cv = self.cx[idx], self.cv[idx]
        self.cx[idx] = cx + cv * tau + 0.5 * u * tau**2
        self.cv[idx] = cv + u * tau
        self.c_aprev[idx] = u
        self.step += 1
        # completion
        changing = self.phase[idx] == _CHANGING
        done = (
            changing
            & (np.abs(self.y[idx] - self.y_target[idx]) <= COMPLETION_Y_TOL_M)
            & (np.abs(self.heading[idx]) <= COMPLETION_HEADING_TOL_RAD)
        )
        for i in idx[done]:
            i = int(i)
            self.y[i], self.heading[i] = self.y_target[i], 0.0
            o = self.outcomes[i][-1]
            o.end_t_s = self.t
            o.duration_s = self.t - o.start_t_s
            o.status, o.reason = "completed", ""
            self._event(i, "completed", "info", f"lane change {int(self.lc[i])} completed in {o.duration_s:.1f} s")
            self._end(i)

    # ---- the runs ------------------------------------------------------------------------------------
    def run(self) -> list[RunResult | None]:
        wall0 = time.perf_counter()
        self._qps = self._setups = 0
        self._piqp_s = 0.0
        for i in range(self.B):
            self._begin(i)
        while self.active.any():
            self._step()
        wall = time.perf_counter() - wall0
        if self.stats is not None:
            self.stats.qps += self._qps
            self.stats.piqp_solve_s += self._piqp_s
            self.stats.setups += self._setups
        return self._results(wall)

    def _results(self, wall: float) -> list[RunResult | None]:
        cols = {c: np.concatenate([b[c] for b in self._blocks]) for c in (*TRACE_COLUMNS, "_run")}
        order = np.argsort(cols["_run"], kind="stable")
        runs = cols["_run"][order]
        cuts = np.searchsorted(runs, np.arange(self.B + 1))
        out: list[RunResult | None] = []
        for i, sc in enumerate(self.scs):
            if self.given_up[i]:
                out.append(None)
                continue
            sel = order[cuts[i] : cuts[i + 1]]
            trace = Trace.from_columns({c: _typed(c, cols[c][sel]) for c in TRACE_COLUMNS})
            step = int(self.end_step[i])
            out.append(
                RunResult(
                    sc.name, tuple(self.outcomes[i]), tuple(self.events[i]), trace, step, step * self.tau, wall / self.B
                )
            )
        return out


def _typed(name: str, values: NDArray[Any]) -> NDArray[Any]:
    if name in ("step", "lane_change", "lane"):
        return values.astype(np.int64)
    if name in ("vehicle", "role", "phase", "status"):
        return values.astype(object)
    return values.astype(np.float64)


def _path_rows(p: _Plans) -> FloatArray:
    return np.stack([p.x0, p.y0, p.length, p.y_end, p.c1, p.c2, p.c3], axis=1)


def _take_plans(p: _Plans, rows: IntArray) -> _Plans:
    return _Plans(**{k: v[rows] for k, v in p.__dict__.items()})


def _concat_plans(ps: list[_Plans]) -> _Plans:
    if len(ps) == 1:
        return ps[0]
    return _Plans(**{k: np.concatenate([getattr(p, k) for p in ps]) for k in ps[0].__dict__})


def _take_sols(s: _Solutions, rows: IntArray) -> _Solutions:
    notes = {}
    if s.notes:
        where = {int(old): new for new, old in enumerate(rows.tolist())}
        notes = {where[old]: n for old, n in s.notes.items() if old in where}
    return _Solutions(s.U[rows], s.x[rows], s.v[rows], s.slack0[rows], s.level[rows], notes)


def _concat_sols(ss: list[_Solutions]) -> _Solutions:
    if len(ss) == 1:
        return ss[0]

    def cat(name: str) -> NDArray[Any]:
        return np.concatenate([getattr(s, name) for s in ss])

    notes: dict[int, list[tuple[int, QPStatus, str]]] = {}
    offset = 0
    for s in ss:
        notes.update({offset + r: n for r, n in s.notes.items()})
        offset += len(s.level)
    return _Solutions(cat("U"), cat("x"), cat("v"), cat("slack0"), cat("level"), notes)
