r"""The near-CHDV MPC (J1, eqs. 9-14) as a researcher would write it in cvxpy, for ``benchmarks/run.py``.

Written from the paper's formulation and ``docs/model.md`` (sections 3.1-3.8),
not from cavlc's QP cast: decision variables :math:`U` (``Nc`` inputs), the
velocity slacks :math:`\delta` and, at relaxation level 2, the position slacks
:math:`\sigma`; the predicted states are expressions of :math:`U` (eq. 8):

.. math::

    x = M_{x,x}\,\bar x(k) + S_x U, \qquad v = M_{x,v}\,\bar x(k) + S_v U

    J = Q\|x - x^r\|^2 + Q\|v - v^r\|^2 + R\|U\|^2 + w_j \sum_j (u_{j+1} - u_j)^2
        \;[+\, w_j (u_1 - u_{prev})^2] + P\|\delta\|^2 + P_g\|\sigma\|^2

subject to, with :math:`s = +1` behind the reference (FHDV1) and :math:`-1`
ahead (PHDV1): :math:`s(x_k - b_k) \le \sigma_k` (gap ``l1`` and circles, eqs.
13-1..3, 14-1..3), :math:`s(v_k - v^b_k) \le \delta_k` on the first ``nv``
rows and :math:`\le 0` on the rest, the hard same-lane rows
:math:`s(x_k - c_k) \le 0` and secondary-collision rows
:math:`-s(x_k - e_k) \le 0` (eqs. 13-4, 14-4 over the horizon), the driver's
envelope :math:`w^-_k \le u_{\min(k, N_c)} \le w^+_k` where his profile has one
(``docs/model.md`` 3.19, 3.20), and the input range of the cooperation profile
(eq. 11), or the physical range for a driver who does more than apply the
advice (his envelope then bounds what he applies).

Everything that changes from step to step is a ``cp.Parameter``; the problem
is built (and compiled, on its first solve) once per *structure*: side,
number of slacks, slack weight, which optional rows exist, whether the
applied input enters the jerk term. Per step only the parameter values are
set and ``problem.solve()`` is called.

The benchmark reads from cavlc only the problem data at one step, one row of
the engine's batched :class:`cavlc.core.mpc.Problems` (:class:`NearRow`:
initial state, the bounds of each constraint family, the tracked states, the
applied input, and the row's cooperation profile), and the scenario's
configuration.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np

from cavlc.core.config import CooperationProfile, Scenario
from cavlc.core.dynamics import prediction_matrices
from cavlc.core.mpc import Problems, Rows

FloatArray = Any


@dataclass(frozen=True)
class NearRow:
    """One near CHDV's problem data at one step: row ``r`` of a batched :class:`Problems` (views, not copies).

    ``bounds``: the constraint families present, each over the predicted steps ``k = 1..Np``
    (``POSITION`` b_k, ``VELOCITY`` vb_k, and for near CHDVs ``SAME_LANE`` c_k and ``SECONDARY`` e_k).
    """

    role: str
    side: int  # +1 behind its reference (FHDV1), -1 ahead (PHDV1)
    profile: CooperationProfile
    x0: FloatArray  # [x m, v m/s]
    bounds: Mapping[Rows, FloatArray]
    x_track: FloatArray  # [m]
    v_track: FloatArray  # [m/s]
    u_prev: float | None  # the input applied last step [m/s^2], when the jerk term includes it

    @classmethod
    def of(cls, pb: Problems, r: int, profiles: Sequence[CooperationProfile]) -> NearRow:
        """Row ``r`` of ``pb``; ``profiles``: the batch's table that ``pb.profile`` indexes."""
        return cls(
            role=pb.role,
            side=pb.side,
            profile=profiles[int(pb.profile[r])],
            x0=pb.x0[r],
            bounds={family: b[r] for family, b in pb.bounds.items()},
            x_track=pb.x_track[r],
            v_track=pb.v_track[r],
            u_prev=None if pb.u_prev is None else float(pb.u_prev[r]),
        )


@dataclass(frozen=True)
class Structure:
    """What fixes the shape of one near CHDV's QP (one cvxpy problem per value)."""

    side: int  # +1 behind its reference (FHDV1), -1 ahead (PHDV1)
    nv: int  # velocity slacks (rows 1..nv softened)
    npos: int  # position slacks (level 2: Np, else 0)
    slack_weight: float  # P of the cooperation profile
    lane: bool  # same-lane rows present
    secondary: bool  # secondary-collision rows present
    driver: bool  # the driver's envelope rows present
    applied: bool  # the jerk term includes (u_1 - u_prev)^2


class CvxpyNearMpc:
    """One scenario's near-CHDV MPC in cvxpy: a compiled problem per structure, parameters per step."""

    def __init__(self, scenario: Scenario, **solve_options: Any) -> None:
        t, w = scenario.timing, scenario.weights
        self.Np, self.Nc = t.prediction_horizon, t.control_horizon
        Mx, Mu = prediction_matrices(t.step_s, self.Np, self.Nc)
        self.MxX, self.MxV = Mx[0::2], Mx[1::2]  # free motion of position / speed
        self.Sx, self.Sv = Mu[0::2], Mu[1::2]  # response of position / speed to U
        self.Q, self.R, self.w_jerk = w.q_tracking, w.r_input, w.jerk
        self.gap_slack_weight = scenario.controller.gap_slack_weight
        self.physical = (scenario.limits.d_max_mps2, scenario.limits.a_max_mps2)
        self.solve_options = solve_options
        self._problems: dict[Structure, tuple[cp.Problem, dict[str, cp.Parameter], list[cp.Variable]]] = {}
        self.compile_s = 0.0  # wall time of the first solve of each structure (cvxpy's compile + solve)
        self.last_solver = ""  # the solver cvxpy chose (its default, when none is named)

    def structure(self, pb: NearRow, level: int) -> Structure:
        """The structure of ``pb`` at relaxation ``level`` (docs/model.md 3.4, 3.8)."""
        soft = self.Nc if pb.profile.velocity == "soft" else 0  # level 0: as the profile has it
        return Structure(
            side=pb.side,
            nv=self.Np if level >= 1 else soft,
            npos=self.Np if level >= 2 else 0,
            slack_weight=pb.profile.slack_weight,
            lane=Rows.SAME_LANE in pb.bounds,
            secondary=Rows.SECONDARY in pb.bounds,
            driver=Rows.DRIVER_UP in pb.bounds and self.has_envelope(pb.profile),
            applied=pb.u_prev is not None and self.w_jerk > 0.0,
        )

    @staticmethod
    def has_envelope(p: CooperationProfile) -> bool:
        """docs/model.md 3.19/3.20: a comfort jerk, a compliance below 1 or a safety layer."""
        return p.comfort_jerk_mps3 is not None or p.compliance != 1.0 or p.keeps_safe

    def _build(self, st: Structure) -> tuple[cp.Problem, dict[str, cp.Parameter], list[cp.Variable]]:
        Np, Nc, s = self.Np, self.Nc, st.side
        par = {
            "x0": cp.Parameter(2),  # [x m, v m/s] now
            "b": cp.Parameter(Np),  # position bounds b_k (gap l1, circles) [m]
            "vb": cp.Parameter(Np),  # velocity bounds [m/s]
            "xr": cp.Parameter(Np),  # tracked positions [m]
            "vr": cp.Parameter(Np),  # tracked speeds [m/s]
            "lo": cp.Parameter(Nc),  # input range [m/s^2]
            "hi": cp.Parameter(Nc),
        }
        if st.lane:
            par["c"] = cp.Parameter(Np)  # same-lane bounds [m]
        if st.secondary:
            par["e"] = cp.Parameter(Np)  # secondary-collision bounds [m]
        if st.applied:
            par["u_prev"] = cp.Parameter()  # input applied last step [m/s^2]
        if st.driver:
            par["wd"] = cp.Parameter(Np)  # the driver's envelope, over the inputs of steps 1..Np [m/s^2]
            par["wu"] = cp.Parameter(Np)
        u = cp.Variable(Nc)  # U of eq. 8: the inputs over the control horizon
        x = self.MxX @ par["x0"] + self.Sx @ u  # eq. 8
        v = self.MxV @ par["x0"] + self.Sv @ u
        cost = (
            self.Q * cp.sum_squares(x - par["xr"])
            + self.Q * cp.sum_squares(v - par["vr"])
            + self.R * cp.sum_squares(u)
            + self.w_jerk * cp.sum_squares(cp.diff(u))  # eq. 12: U' C U
        )
        if st.applied:
            cost += self.w_jerk * cp.square(u[0] - par["u_prev"])
        variables = [u]
        constraints = [u >= par["lo"], u <= par["hi"]]  # eq. 11
        if st.nv:
            delta = cp.Variable(st.nv, nonneg=True)
            variables.append(delta)
            cost += st.slack_weight * cp.sum_squares(delta)
            constraints.append(s * (v[: st.nv] - par["vb"][: st.nv]) <= delta)
        if st.nv < Np:
            constraints.append(s * (v[st.nv :] - par["vb"][st.nv :]) <= 0)
        if st.npos:
            sigma = cp.Variable(st.npos, nonneg=True)
            variables.append(sigma)
            cost += self.gap_slack_weight * cp.sum_squares(sigma)
            constraints.append(s * (x - par["b"]) <= sigma)
        else:
            constraints.append(s * (x - par["b"]) <= 0)
        if st.lane:
            constraints.append(s * (x - par["c"]) <= 0)
        if st.secondary:
            constraints.append(-s * (x - par["e"]) <= 0)
        if st.driver:
            held = u[np.minimum(np.arange(Np), Nc - 1)]  # the input of each predicted step (held after Nc)
            constraints += [held >= par["wd"], held <= par["wu"]]
        problem = cp.Problem(cp.Minimize(cost), constraints)
        if not problem.is_dpp():
            raise RuntimeError(f"the cvxpy problem of {st} is not DPP: every solve would recompile")
        return problem, par, variables

    def solve(self, pb: NearRow, level: int) -> FloatArray | None:
        """Set the parameters from ``pb`` and solve; ``[U; delta; sigma]`` or ``None`` if not solved."""
        import time

        st = self.structure(pb, level)
        entry = self._problems.get(st)
        first = entry is None
        if entry is None:
            entry = self._problems[st] = self._build(st)
        problem, par, variables = entry
        par["x0"].value = pb.x0
        par["b"].value = pb.bounds[Rows.POSITION]
        par["vb"].value = pb.bounds[Rows.VELOCITY]
        par["xr"].value = pb.x_track
        par["vr"].value = pb.v_track
        # the cooperation profile's input range (eq. 11); level 2 clips it so that lo <= hi (docs/model.md 3.8)
        lo, hi = pb.profile.d_max_mps2, pb.profile.a_max_mps2
        if st.driver and (pb.profile.compliance != 1.0 or pb.profile.keeps_safe):
            lo, hi = self.physical  # what he applies is bounded by his envelope
        if st.driver:
            par["wd"].value = pb.bounds[Rows.DRIVER_DOWN]
            par["wu"].value = pb.bounds[Rows.DRIVER_UP]
        par["lo"].value = np.full(self.Nc, min(lo, hi) if level >= 2 else lo)
        par["hi"].value = np.full(self.Nc, hi)
        if st.lane:
            par["c"].value = pb.bounds[Rows.SAME_LANE]
        if st.secondary:
            par["e"].value = pb.bounds[Rows.SECONDARY]
        if st.applied:
            par["u_prev"].value = pb.u_prev
        t0 = time.perf_counter()
        try:
            problem.solve(**self.solve_options)
        except cp.error.SolverError:
            return None
        finally:
            if first:
                self.compile_s += time.perf_counter() - t0
        if problem.solver_stats is not None:
            self.last_solver = str(problem.solver_stats.solver_name)
        if problem.status != cp.OPTIMAL:
            return None
        return np.concatenate([np.atleast_1d(var.value) for var in variables])

    @property
    def n_structures(self) -> int:
        return len(self._problems)
