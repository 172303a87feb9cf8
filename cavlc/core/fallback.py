"""The TCAV's fallback: what it does when, mid-manoeuvre, a near CHDV's QP has no solution with its hard rows.

Batched over the runs that need it. Options, in order of preference:

1. the nominal plan, with the near CHDVs' gap-softened (level 2) or
   fallback (level 3) inputs, if its predicted clearance is >= 0;
2. keep the path and hold speed (``hold``), brake at ``-a_max^L``
   (``brake``), brake at ``d_max`` (``brake_hard``);
3. abort to the centre of the lane the TCAV came from, holding speed,
   braking, braking hard or accelerating at the lane change's acceleration
   (``abort_*``): only with ``controller.abort_on_infeasible`` and while the
   TCAV has covered less than :data:`ABORT_MAX_PROGRESS` of the lateral
   distance (past that point going back takes longer than going on, and the
   squeeze that caused the failure keeps closing meanwhile). Once aborting,
   only the abort options remain (``abort_hold`` is then the nominal plan).

The first option whose near QPs solve with their hard rows (levels 0..1),
or whose predicted clearance (:func:`cavlc.core.ladder.score`, with the
level-2 / fallback inputs) is >= 0, wins; if none does, the option with the
largest predicted clearance (the first of equals) wins. Each run tries the
options in this order and stops at its winner, so its QPs are the same
whatever the other runs of its batch do.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cavlc.core.arrays import BoolArray, FloatArray, IntArray, put, take
from cavlc.core.ladder import Solutions
from cavlc.core.planner import Plans

#: Share of the lateral distance after which the TCAV no longer aborts (point of no return).
ABORT_MAX_PROGRESS = 0.5


@dataclass(frozen=True)
class Option:
    """A fallback option: its name, whether it returns to the original lane, and its acceleration's name
    (``hold`` 0, ``brake`` -a_max^L, ``emergency`` d_max, ``lane_change`` the lane change's own)."""

    name: str
    to_origin: bool
    accel: str


OPTIONS: tuple[Option, ...] = (
    Option("hold", False, "hold"),
    Option("brake", False, "brake"),
    Option("brake_hard", False, "emergency"),
    Option("abort_hold", True, "hold"),
    Option("abort_brake", True, "brake"),
    Option("abort_brake_hard", True, "emergency"),
    Option("abort_accelerate", True, "lane_change"),
)


def eligible(aborting: BoolArray, abort_allowed: bool, progress: FloatArray) -> BoolArray:
    """Which options each run may try, ``(k, len(OPTIONS))`` (the module docstring)."""
    k = len(aborting)
    out = np.zeros((k, len(OPTIONS)), dtype=bool)
    may_abort = aborting | (abort_allowed & (progress < ABORT_MAX_PROGRESS))
    for j, opt in enumerate(OPTIONS):
        if not opt.to_origin:
            out[:, j] = ~aborting
        else:
            out[:, j] = may_abort & ~(aborting & (opt.name == "abort_hold"))
    return out


@dataclass
class Choice:
    """Each run's chosen option: its plan and near solutions, name, whether its near QPs solved
    (levels 0..1), its predicted clearance [m] and whether it goes back to the original lane."""

    plans: Plans
    near: dict[str, Solutions]
    name: NDArray[np.object_]
    ok: BoolArray
    score: FloatArray
    to_origin: BoolArray


#: The near CHDVs' solutions for the runs ``rows`` under ``plans``: (solutions by role, solved at levels 0..1,
#: predicted clearance). Supplied by the loop.
Evaluate = Callable[[IntArray, Plans], tuple[dict[str, Solutions], BoolArray, FloatArray]]
#: The plan of option ``Option`` for the runs at positions ``IntArray`` of the fallback's rows.
PlanOption = Callable[[Option, IntArray], Plans]


def choose(nominal: Choice, allowed: BoolArray, plan_option: PlanOption, rows: IntArray, evaluate: Evaluate) -> Choice:
    """The fallback for the runs ``rows`` (the module docstring), starting from ``nominal``.

    ``nominal``: the nominal plan with its level-2 / fallback near solutions and their clearance;
    ``allowed``: :func:`eligible`. Returns the choice for every run, in ``rows``' order.
    """
    best = nominal  # the best so far; rows are final once decided
    decided = nominal.score >= 0.0
    for j, opt in enumerate(OPTIONS):
        here = np.flatnonzero(~decided & allowed[:, j])
        if not here.size:
            continue
        plans = plan_option(opt, here)
        near, ok, score = evaluate(rows[here], plans)
        wins = ok | (score >= 0.0)
        better = wins | (score > best.score[here])
        pick = here[better]
        if pick.size:
            sub = np.flatnonzero(better)
            put(best.plans, pick, take(plans, sub))
            for role, s in near.items():
                best.near[role].put(pick, s.take(sub))
            best.name[pick] = opt.name
            best.ok[pick], best.score[pick], best.to_origin[pick] = ok[sub], score[sub], opt.to_origin
        decided[here[wins]] = True
    return best
