"""The relaxation ladder: how a CHDV's MPC still gives an input when its QP has no solution.

Levels, tried in order from the first asked for (every use of level >= 1 is
counted and told by the loop):

0. the cooperation profile as the paper has it: ``hard`` -> no slack;
   ``soft`` -> slack on the velocity rows ``1..Nc``, hard at ``Np``;
1. slack on every velocity row (gaps and circles still hard);
2. also the ``POSITION`` rows (TCAV gap ``l1``, circles) softened with the
   large weight ``controller.gap_slack_weight``, and the secondary bound's
   input range clipped; the ``SAME_LANE`` and ``SECONDARY`` rows stay hard
   (near CHDVs only; a far CHDV's ``l2`` rows are same-lane safety and are
   never softened: the loop goes from level 1 to the fallback input for
   them);
3. no QP solution: the constant input among (brake, hold, accelerate) at the
   physical limits with the largest predicted clearance
   (:func:`fallback_inputs`).

Level -1: no solution and no fallback asked for (the loop decides then).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from cavlc.core.arrays import FloatArray, IntArray, rowdot
from cavlc.core.config import CooperationProfile
from cavlc.core.mpc import ChdvMpc, Problems
from cavlc.core.qp import GroupSolution, QPBackend, QPStatus, solve_group

#: A level's failures worth telling: (level, status, message) of QPs that failed other than as infeasible.
Note = tuple[int, QPStatus, str]


@dataclass
class Solutions:
    """What each run's CHDV MPC of one role decided (batched over runs), and how it got there."""

    U: FloatArray  # (k, Nc) inputs [m/s^2]; NaN at level -1
    x: FloatArray  # (k, Np) predicted [m]
    v: FloatArray  # (k, Np) [m/s]
    slack0: FloatArray  # (k,) velocity slack of the first predicted step [m/s]
    level: IntArray  # (k,) the level used: 0..3, or -1
    last_status: NDArray[np.object_]  # (k,) QPStatus of each run's last attempt
    solved: IntArray  # (k,) QPs solved
    failed: IntArray  # (k,) QPs not solved
    iterations: IntArray  # (k,) the solver's iterations (with effort)
    seconds: FloatArray  # (k,) wall time of the solves [s] (with effort)
    notes: dict[int, list[Note]] = field(default_factory=dict)  # by row

    def take(self, rows: IntArray) -> Solutions:
        """The rows ``rows`` (in that order)."""
        where = {int(old): new for new, old in enumerate(rows.tolist())}
        notes = {where[r]: n for r, n in self.notes.items() if r in where}
        return dataclasses.replace(self, **{name: getattr(self, name)[rows] for name in _ARRAYS}, notes=notes)

    def put(self, rows: IntArray, other: Solutions) -> None:
        """Rows ``rows`` become ``other``'s (its notes replace theirs)."""
        for name in ("U", "x", "v", "slack0", "level", "last_status"):
            getattr(self, name)[rows] = getattr(other, name)
        for r in rows.tolist():
            self.notes.pop(r, None)
        self.notes.update({int(rows[r]): n for r, n in other.notes.items()})

    @staticmethod
    def concat(parts: list[Solutions]) -> Solutions:
        if len(parts) == 1:
            return parts[0]
        notes: dict[int, list[Note]] = {}
        offset = 0
        for s in parts:
            notes.update({offset + r: n for r, n in s.notes.items()})
            offset += len(s.level)
        arrays = {name: np.concatenate([getattr(s, name) for s in parts]) for name in _ARRAYS}
        return dataclasses.replace(parts[0], **arrays, notes=notes)


_ARRAYS = ("U", "x", "v", "slack0", "level", "last_status", "solved", "failed", "iterations", "seconds")


def solve_ladder(
    mpc: ChdvMpc,
    backend: QPBackend,
    pb: Problems,
    profiles: Sequence[CooperationProfile],
    first: int,
    last: int,
    fallback: bool,
    effort: bool = False,
) -> Solutions:
    """Each run's QP at levels ``first..last`` until one solves; then, if ``fallback``, the fallback
    input (level 3), else level -1 with NaN inputs."""
    Nc, Np = mpc.Nc, mpc.Np
    k = len(pb.runs)
    if k and first <= last:  # the usual case first: every QP solves at the first level tried
        U0, slack0_, sol = _solve_level(mpc, backend, pb, np.arange(k), first, profiles, effort)
        if sol.solved.all():
            x, v = mpc.predict(pb.x0, U0)
            ones, zeros = np.ones(k, dtype=np.int64), np.zeros(k, dtype=np.int64)
            return Solutions(U0, x, v, slack0_, np.full(k, first, dtype=np.int64), sol.status, ones, zeros,
                             sol.iterations, sol.seconds, {})  # fmt: skip
        first_try: tuple[FloatArray, FloatArray, GroupSolution] | None = (U0, slack0_, sol)
    else:
        first_try = None
    U = np.full((k, Nc), math.nan)
    slack0 = np.zeros(k)
    level = np.full(k, -1, dtype=np.int64)
    last_status = np.full(k, QPStatus.ERROR, dtype=object)
    solved_n, failed_n = np.zeros(k, dtype=np.int64), np.zeros(k, dtype=np.int64)
    its, secs = np.zeros(k, dtype=np.int64), np.zeros(k)
    notes: dict[int, list[Note]] = {}
    pending = np.arange(k)
    for lv in range(first, last + 1):
        if pending.size == 0:
            break
        rows_now = pending
        if lv == first and first_try is not None:
            U_now, slack_now, sol = first_try
        else:
            U_now, slack_now, sol = _solve_level(mpc, backend, pb, rows_now, lv, profiles, effort)
        solved = sol.solved
        done = pending[solved]
        solved_n[done] += 1
        level[done] = lv
        U[done] = U_now[solved]
        slack0[done] = slack_now[solved]
        last_status[rows_now] = sol.status
        if effort:
            its[rows_now] += sol.iterations
            secs[rows_now] += sol.seconds
        pending = pending[~solved]
        failed_n[pending] += 1
        for r_local, (st, message) in sol.notes.items():
            notes.setdefault(int(rows_now[r_local]), []).append((lv, st, message))
    if pending.size and fallback:
        U[pending] = fallback_inputs(mpc, pb, pending)[:, None]
        level[pending] = 3
    x, v = np.full((k, Np), math.nan), np.full((k, Np), math.nan)
    some = level >= 0
    if some.any():
        x[some], v[some] = mpc.predict(pb.x0[some], U[some])
    slack0[level == 3] = 0.0
    slack0[level < 0] = math.nan
    return Solutions(U, x, v, slack0, level, last_status, solved_n, failed_n, its, secs, notes)


def _solve_level(
    mpc: ChdvMpc, backend: QPBackend, pb: Problems, rows: IntArray, level: int,
    profiles: Sequence[CooperationProfile], effort: bool,
) -> tuple[FloatArray, FloatArray, GroupSolution]:  # fmt: skip
    """The QPs of ``pb``'s ``rows`` at ``level``: their inputs ``U``, first velocity slacks (both NaN where not
    solved) and the checked solution (its rows in ``rows``' order; ``x`` zero-padded to the widest group)."""
    Nc = mpc.Nc
    groups = [(sel, solve_group(backend, group, effort=effort)) for sel, group in mpc.cast(pb, rows, level, profiles)]
    sol = groups[0][1] if len(groups) == 1 else _merged(len(rows), groups)
    n = sol.x.shape[1]
    slack0 = sol.x[:, Nc] if n > Nc else np.where(sol.solved, 0.0, np.nan)
    return sol.x[:, :Nc], slack0, sol


def _merged(k: int, groups: list[tuple[IntArray, GroupSolution]]) -> GroupSolution:
    """The solutions of several groups as one, rows back in order (``x`` NaN-padded; slacks of a narrower
    structure are 0 where solved)."""
    n = max(s.x.shape[1] for _, s in groups)
    out = GroupSolution(np.full((k, n), np.nan), np.zeros(k, dtype=bool), np.full(k, QPStatus.ERROR, dtype=object),
                        {}, np.zeros(k, dtype=np.int64), np.zeros(k))  # fmt: skip
    for sel, s in groups:
        width = s.x.shape[1]
        out.x[sel, :width] = s.x
        out.x[sel[s.solved], width:] = 0.0  # [U; delta (nv); sigma (npos)]: a slack a structure lacks is 0
        out.solved[sel], out.status[sel] = s.solved, s.status
        out.iterations[sel], out.seconds[sel] = s.iterations, s.seconds
        out.notes.update({int(sel[r]): note for r, note in s.notes.items()})
    return out


def fallback_inputs(mpc: ChdvMpc, pb: Problems, rows: IntArray) -> FloatArray:
    """Level 3: per run, the constant input among (brake, hold, accelerate) with the largest clearance.

    Same-lane clearance first (a violation there is a collision course),
    then the clearance to the ``POSITION`` rows; where the TCAV has left its
    lane's centre toward the near CHDV's lane (``Problems.tcav_in_lane``:
    changing or aborting, not waiting) its ``POSITION`` rows are a vehicle
    there too, and the worst of both comes
    first (a near CHDV squeezed between a far one and the TCAV does not
    escape one into the other). The candidates are the physical limits
    ``limits.d_max``/``a_max``, not the profile's: even an inactive driver
    brakes fully to avoid a crash.
    """
    x0 = pb.x0[rows]
    free = rowdot(mpc.MxX, x0)
    best_key: list[tuple[float, float]] | None = None
    best_u = np.zeros(len(rows))
    sub = pb.take(rows)
    for u in (mpc.d_max, 0.0, mpc.a_max):
        x = free + rowdot(mpc.Sx, np.full((len(rows), mpc.Nc), u))
        clear = mpc.clearance(sub, x)
        lane = mpc.lane_clearance(sub, x)
        first = lane if sub.tcav_in_lane is None else np.where(sub.tcav_in_lane, np.minimum(lane, clear), lane)
        keys = list(zip(np.minimum(first, 0.0).tolist(), clear.tolist(), strict=True))
        if best_key is None:
            best_key, best_u[:] = keys, u
            continue
        for r in range(len(rows)):
            if keys[r] > best_key[r]:
                best_key[r], best_u[r] = keys[r], u
    return best_u


def score(mpc: ChdvMpc, problems: Sequence[Problems], sols: Sequence[Solutions]) -> FloatArray:
    """Predicted clearance [m] per run: the worst margin of the near CHDVs' predicted states to their TCAV
    rows (gap l1, circles) and to their hard same-lane and secondary rows (>= 0: all met)."""
    out = np.full(len(sols[0].level), np.inf)
    for pb, s in zip(problems, sols, strict=True):
        out = np.minimum(out, np.minimum(mpc.clearance(pb, s.x), mpc.lane_clearance(pb, s.x)))
    return out
