r"""The CHDVs' MPCs: near (J1, eqs. 9-14) and far (J2, eqs. 15-19), condensed in U.

Decision vector :math:`z = [U; \delta; \sigma]`: ``Nc`` inputs, the velocity
slacks :math:`\delta` (``nv`` of them) and, only at relaxation level 2, the
position slacks :math:`\sigma`. With :math:`S_x, S_v` the position and speed
rows of :math:`M_u` (eq. 8) and :math:`p_x, p_v` those of :math:`M_x \bar x(k)`:

.. math::

    J = Q\|S_x U + p_x - x^r\|^2 + Q\|S_v U + p_v - v^r\|^2
        + R\|U\|^2 + P\|\delta\|^2 + w_j\, U^\top C U + P_g \|\sigma\|^2

(eqs. 9, 15; :math:`C` of eq. 12-2). The constant Hessian is precomputed;
per step only :math:`q`, :math:`h` and the bounds change.

Constraints, with :math:`s = +1` for a CHDV that must stay *behind* its
reference (FHDV1 behind the TCAV, FHDV2 behind FHDV1) and :math:`s = -1` for
one that must stay *ahead* (PHDVs):

- position (eqs. 13-1/2, 14-1/2, 18, 19 and the buffer circles 13-3, 14-3):
  :math:`s\,(x_k - b_k) \le \sigma_k`, with
  :math:`b_k = x^{\rm ref}_k - s\,\max(l, \sqrt{4R^2 - \Delta y_k^2} + m)`
  while :math:`|\Delta y_k| < 2R` (else :math:`\max(l, 0)`), where ``l`` is
  ``l1`` (near) or ``l2`` (far) and ``m`` the "not touch" margin;
- velocity: :math:`s\,(v_k - v^{\rm ref}_k) \le \delta_k` (FHDV not faster
  than its reference, PHDV not slower);
- inputs (eqs. 11, 17) from the cooperation profile;
- near CHDVs only, hard at every level: the secondary-collision rows (eqs.
  13-4, 14-4 extended over the horizon, :meth:`ChdvMpc.secondary_collision_rows`)
  and the same-lane rows between FHDV1 and PHDV1 (see
  :meth:`ChdvMpc.near_problem`).

Relaxation levels (every use of level >= 1 is counted by the loop):

0. the profile as the paper has it: ``hard`` -> no slack; ``soft`` -> slack on
   velocity rows ``1..Nc``, hard at ``Np``;
1. slack on every velocity row (gaps and circles still hard);
2. also the TCAV rows (gap l1, circles) softened with the large weight
   ``controller.gap_slack_weight`` and the secondary bound clipped into the
   input range; the same-lane rows between FHDV1 and PHDV1 stay hard (near
   CHDVs only; a far CHDV's l2 rows are same-lane safety and are never
   softened: the loop goes from level 1 to the fallback input for them);
3. no QP solution: the constant input among (brake, hold, accelerate) with
   the largest predicted clearance (:meth:`ChdvMpc._fallback`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from cavlc.core.config import CooperationProfile, Scenario
from cavlc.core.dynamics import jerk_matrix, prediction_matrices
from cavlc.core.qp import QP, QPResult, QPStatus, SolvesQP

FloatArray = NDArray[np.float64]

FOLLOWER = 1  # must stay behind its reference (FHDV1, FHDV2)
LEADER = -1  # must stay ahead of its reference (PHDV1, PHDV2)


def side_of(role: str) -> int:
    """+1 for the FHDVs (behind), -1 for the PHDVs (ahead)."""
    return FOLLOWER if role.startswith("F") else LEADER


def circle_separation(dy_m: FloatArray, radius_m: float, margin_m: float) -> FloatArray:
    r"""Longitudinal centre distance [m] for two buffer circles to be apart by ``margin_m``.

    :math:`\sqrt{4R^2 - \Delta y^2} + m` while :math:`|\Delta y| < 2R`, else 0
    (eqs. 13-3, 14-3; "not intersect, not touch").
    """
    dy = np.abs(np.asarray(dy_m, dtype=np.float64))
    inside = dy < 2.0 * radius_m
    sep: FloatArray = np.where(inside, np.sqrt(np.maximum(4.0 * radius_m**2 - dy**2, 0.0)) + margin_m, 0.0)
    return sep


def secondary_collision_bounds(
    side: int, x0: FloatArray, far0: FloatArray, l2_m: float, tau_s: float, far_d_max_mps2: float, far_a_max_mps2: float
) -> tuple[float, float]:
    r"""Bounds on the near CHDV's first input so the far one can still keep ``l2`` (eqs. 13-4, 14-4).

    FHDV1 (far follower behind): :math:`u \ge 2(l_2 - p)/\tau^2 + d_{max}`;
    PHDV1 (far leader ahead): :math:`u \le a_{max} + 2(p - l_2)/\tau^2`, where
    :math:`p = \Delta x + \Delta v\,\tau` is the near-far gap after one step
    without inputs (the paper's :math:`p(\Delta x)`) and :math:`d_{max}`,
    :math:`a_{max}` the far CHDV's own input limits (its best response).
    Applied to the first input only: later far states are not known when the
    near QP is solved (the far QP is solved after it and keeps ``l2`` itself).
    Returns ``(lower, upper)``; the unused side is infinite.
    """
    if side == FOLLOWER:
        p = (x0[0] - far0[0]) + (x0[1] - far0[1]) * tau_s
        return 2.0 * (l2_m - p) / tau_s**2 + far_d_max_mps2, math.inf
    p = (far0[0] - x0[0]) + (far0[1] - x0[1]) * tau_s
    return -math.inf, far_a_max_mps2 + 2.0 * (p - l2_m) / tau_s**2


@dataclass(frozen=True, eq=False)
class ChdvProblem:
    """One CHDV's MPC data at one step, before the cast to a QP.

    All arrays over the predicted steps ``k = 1..Np`` (``u_lo``/``u_hi`` over ``Nc``).
    """

    role: str
    side: int
    profile: CooperationProfile
    x0: FloatArray  # [x m, v m/s]
    pos_bound_m: FloatArray  # b_k: s (x_k - b_k) <= 0
    vel_bound_mps: FloatArray  # s (v_k - vb_k) <= delta_k
    x_track_m: FloatArray
    v_track_mps: FloatArray
    u_lo_mps2: FloatArray
    u_hi_mps2: FloatArray
    lane_bound_m: FloatArray | None = None  # same-lane rows s (x_k - c_k) <= 0, hard at every level
    secondary_bound_m: FloatArray | None = None  # far-side rows -s (x_k - e_k) <= 0, hard at every level
    #: The input applied at the previous step [m/s^2]; when given, the jerk term also
    #: penalises the first move, w_jerk (u_1 - u_prev)^2 (a deviation: eq. 12 stops
    #: at the horizon's own differences; see docs/model.md).
    u_prev_mps2: float | None = None


@dataclass(frozen=True, eq=False)
class ChdvSolution:
    """What a CHDV's MPC decided: inputs, predicted states, slacks, and how it got there."""

    U: FloatArray  # [m/s^2], Nc
    x_m: FloatArray  # predicted, Np
    v_mps: FloatArray
    velocity_slack_mps: FloatArray  # delta per velocity row (0 where hard), Np
    position_slack_m: FloatArray  # sigma per position row (0 unless level 2), Np
    level: int  # relaxation level used; 3 = no QP solution, clearance fallback input
    attempts: tuple[tuple[int, QPResult], ...] = field(default=())


@dataclass(frozen=True, eq=False)
class _Structure:
    """What every QP of one structure shares (read-only): ``G``, ``P``, the free-motion rows
    ``M`` and ``sign`` of ``h``, the QP's structure key, and its ``lb``/``ub`` per input range."""

    G: FloatArray
    P: FloatArray
    M: FloatArray
    sign: FloatArray
    qp_key: tuple[object, ...]
    n: int
    nv: int
    npos: int
    _bounds: dict[tuple[bytes, bytes, bool], tuple[FloatArray, FloatArray]]

    def bounds(self, lo: FloatArray, hi: FloatArray, clip: bool) -> tuple[FloatArray, FloatArray]:
        """``lb = [lo; 0]``, ``ub = [hi; inf]`` over ``[U; slacks]`` (level 2 clips ``lo <= hi``)."""
        key = (lo.tobytes(), hi.tobytes(), clip)
        cached = self._bounds.get(key)
        if cached is None:
            k = self.nv + self.npos
            lb = np.concatenate([np.minimum(lo, hi) if clip else lo, np.zeros(k)])
            ub = np.concatenate([hi, np.full(k, np.inf)])
            lb.flags.writeable = ub.flags.writeable = False
            cached = self._bounds[key] = (lb, ub)
        return cached


class ChdvMpc:
    """Condensed MPC for every CHDV of a scenario (same tau, Np, Nc, weights).

    Precomputes ``Mx``, ``Mu`` (eq. 8), ``C`` (eq. 12-2) and the input
    Hessian once; caches the constraint matrix and Hessian of each QP
    structure.
    """

    _REACH_TOL = 1e-4  # [m/s] a clipped velocity row is this much looser than full braking needs

    def __init__(self, scenario: Scenario) -> None:
        t, w, c = scenario.timing, scenario.weights, scenario.controller
        self.tau = t.step_s
        self.Np, self.Nc = t.prediction_horizon, t.control_horizon
        self.Mx, self.Mu = prediction_matrices(self.tau, self.Np, self.Nc)
        self.Sx, self.Sv = self.Mu[0::2], self.Mu[1::2]  # position / speed rows
        self.MxX, self.MxV = self.Mx[0::2], self.Mx[1::2]
        self.C_jerk = jerk_matrix(self.Nc)
        self.Q, self.R, self.w_jerk = w.q_tracking, w.r_input, w.jerk
        self.Huu = 2.0 * (
            self.Q * (self.Sx.T @ self.Sx + self.Sv.T @ self.Sv) + self.R * np.eye(self.Nc) + self.w_jerk * self.C_jerk
        )
        self.gap_slack_weight = c.gap_slack_weight
        self.radius = scenario.vehicle.buffer_radius_m
        self.margin = c.circle_margin_m
        self.l1, self.l2 = scenario.safety.l1_m, scenario.safety.l2_m
        self.extra = c.tracking_extra_gap_m
        self.d_max, self.a_max = scenario.limits.d_max_mps2, scenario.limits.a_max_mps2
        self.reachable_rows = c.reachable_velocity_rows
        self.k_t = self.tau * np.arange(1, self.Np + 1)
        # q's input part: 2Q (Sx'(px - x^r) + Sv'(pv - v^r)) with px = MxX x0, pv = MxV x0, i.e.
        # W0 x0 - Wx x^r - Wv v^r (the products precomputed; one matmul each per QP)
        self.Wx, self.Wv = 2.0 * self.Q * self.Sx.T, 2.0 * self.Q * self.Sv.T
        self.W0 = self.Wx @ self.MxX + self.Wv @ self.MxV
        self._structures: dict[tuple[int, int, int, float, bool, bool, bool], _Structure] = {}
        self._input_bounds: dict[tuple[float, float], tuple[FloatArray, FloatArray]] = {}

    # ---- predictions -------------------------------------------------------------------------
    def predict(self, x0: FloatArray, U: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(x_k, v_k)``, ``k = 1..Np``: ``X = Mx x0 + Mu U`` (eq. 8)."""
        return self.MxX @ x0 + self.Sx @ U, self.MxV @ x0 + self.Sv @ U

    # ---- problems ----------------------------------------------------------------------------
    def _tracking(
        self, side: int, x0: FloatArray, gap_x: FloatArray, ref_v: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Track the gap target, unless cruising leaves a larger gap already (never close a gap)."""
        cruise = x0[0] + x0[1] * self.k_t
        use_gap = (gap_x < cruise) if side == FOLLOWER else (gap_x > cruise)
        return np.where(use_gap, gap_x, cruise), np.where(use_gap, ref_v, x0[1])

    def _reachable(self, side: int, x0: FloatArray, v_ref: FloatArray, profile: CooperationProfile) -> FloatArray:
        """The velocity-row bounds, clipped to what the profile's input range can reach.

        A follower already faster than its reference cannot be slower than
        ``v0 + d_max k tau`` at step k, a leader not faster than
        ``v0 + a_max k tau``: with ``controller.reachable_velocity_rows`` the
        hard velocity rows ask for the reachable speed closest to the
        reference (full braking / acceleration until it is met) instead of
        being infeasible from the current state alone.
        """
        if not self.reachable_rows:
            return v_ref.copy()
        if side == FOLLOWER:
            out: FloatArray = np.maximum(v_ref, x0[1] + profile.d_max_mps2 * self.k_t + self._REACH_TOL)
        else:
            out = np.minimum(v_ref, x0[1] + profile.a_max_mps2 * self.k_t - self._REACH_TOL)
        return out

    def near_problem(
        self,
        role: str,
        profile: CooperationProfile,
        x0: FloatArray,
        tcav_x_m: FloatArray,
        tcav_v_mps: FloatArray,
        tcav_y_m: FloatArray,
        lane_y_m: float,
        far0: FloatArray | None = None,
        far_profile: CooperationProfile | None = None,
        other_near0: FloatArray | None = None,
        u_prev_mps2: float | None = None,
    ) -> ChdvProblem:
        """J1 (eqs. 9-14) for FHDV1/PHDV1 given the TCAV's predicted (planned) states.

        ``other_near0``: the other near CHDV's state (same lane, across the
        gap). If given, hard same-lane rows keep the two apart even when the
        TCAV rows are relaxed: each stays on its side of the midpoint of the
        two constant-speed predictions by half of ``2R + margin`` (not in
        the paper, where both are tied to the TCAV by hard rows; relaxation
        unties them and they could meet in the gap). ``u_prev_mps2``: the
        input applied last step (see :attr:`ChdvProblem.u_prev_mps2`).
        """
        s = side_of(role)
        sep = circle_separation(tcav_y_m - lane_y_m, self.radius, self.margin)
        req = np.maximum(self.l1, sep)
        pos_bound = tcav_x_m - s * req
        end_gap = max(self.l1, 2.0 * self.radius + self.margin)
        xr, vr = self._tracking(s, x0, tcav_x_m - s * (end_gap + self.extra), tcav_v_mps)
        lo, hi = self._input_range(profile)
        secondary = None
        if far0 is not None:
            fp = far_profile or profile
            secondary = self.secondary_collision_rows(s, far0, fp)
        lane_bound = None
        if other_near0 is not None:
            mid = 0.5 * (x0[0] + other_near0[0] + (x0[1] + other_near0[1]) * self.k_t)
            lane_bound = mid - s * 0.5 * (2.0 * self.radius + self.margin)
        vb = self._reachable(s, x0, tcav_v_mps, profile)
        return ChdvProblem(role, s, profile, x0, pos_bound, vb, xr, vr, lo, hi, lane_bound, secondary, u_prev_mps2)

    def secondary_collision_rows(self, side: int, far0: FloatArray, far_profile: CooperationProfile) -> FloatArray:
        r"""Eqs. 13-4 / 14-4 over the whole horizon, as position rows.

        The far CHDV's best response is to brake at ``d_max`` (FHDV2,
        behind) or accelerate at ``a_max`` (PHDV2, ahead), the physical limits
        of eqs. 13-4/14-4 (``limits``), not its cooperation profile's range:
        to avoid a crash even an inactive driver brakes fully, which is what
        its emergency input does (:meth:`_fallback`); the near CHDV
        must keep ``l2`` from that trajectory :math:`\hat x^b_k`:
        FHDV1 :math:`x_k \ge \hat x^b_k + l_2`, PHDV1
        :math:`x_k \le \hat x^b_k - l_2`. At ``k = 1`` this is exactly the
        paper's input bound (:func:`secondary_collision_bounds`); the later
        rows stop the near CHDV from braking (or accelerating) into a far
        one that closes faster than one step can show. Returns ``e_k``.
        """
        u = self.d_max if side == FOLLOWER else self.a_max
        t = self.k_t
        if u < 0.0 and far0[1] > 0.0:
            t = np.minimum(t, far0[1] / -u)  # the braking far CHDV stops, it does not reverse
        x_best = far0[0] + far0[1] * t + 0.5 * u * t * t
        out: FloatArray = x_best + side * self.l2
        return out

    def far_problem(
        self,
        role: str,
        profile: CooperationProfile,
        x0: FloatArray,
        near_x_m: FloatArray,
        near_v_mps: FloatArray,
        u_prev_mps2: float | None = None,
    ) -> ChdvProblem:
        """J2 (eqs. 15-19) for FHDV2/PHDV2 given the near CHDV's predicted states (same lane)."""
        s = side_of(role)
        req = max(self.l2, 2.0 * self.radius + self.margin)
        pos_bound = near_x_m - s * req
        xr, vr = self._tracking(s, x0, near_x_m - s * (req + self.extra), near_v_mps)
        lo, hi = self._input_range(profile)
        vb = self._reachable(s, x0, near_v_mps, profile)
        return ChdvProblem(role, s, profile, x0, pos_bound, vb, xr, vr, lo, hi, u_prev_mps2=u_prev_mps2)

    # ---- cast to a QP --------------------------------------------------------------------------
    def _n_velocity_slacks(self, profile: CooperationProfile, level: int) -> int:
        if level >= 1:
            return self.Np
        return self.Nc if profile.velocity == "soft" else 0

    def _input_range(self, profile: CooperationProfile) -> tuple[FloatArray, FloatArray]:
        """The profile's input bounds over ``Nc`` (eqs. 11, 17), shared read-only arrays."""
        key = (profile.d_max_mps2, profile.a_max_mps2)
        cached = self._input_bounds.get(key)
        if cached is None:
            lo, hi = np.full(self.Nc, key[0]), np.full(self.Nc, key[1])
            lo.flags.writeable = hi.flags.writeable = False
            cached = self._input_bounds[key] = (lo, hi)
        return cached

    def _structure(
        self, side: int, nv: int, npos: int, w_v: float, lane: bool, sec: bool, applied: bool = False
    ) -> _Structure:
        key = (side, nv, npos, w_v, lane, sec, applied)
        cached = self._structures.get(key)
        if cached is not None:
            return cached
        Np, Nc = self.Np, self.Nc
        n = Nc + nv + npos
        G = np.zeros(((2 + int(lane) + int(sec)) * Np, n))
        G[:Np, :Nc] = side * self.Sx
        G[Np : 2 * Np, :Nc] = side * self.Sv
        if lane:
            G[2 * Np : 3 * Np, :Nc] = side * self.Sx
        if sec:
            G[(2 + int(lane)) * Np :, :Nc] = -side * self.Sx
        if nv:
            G[Np : Np + nv, Nc : Nc + nv] = -np.eye(nv)
        if npos:
            G[:Np, Nc + nv :] = -np.eye(npos)
        P = np.zeros((n, n))
        P[:Nc, :Nc] = self.Huu
        if applied:
            P[0, 0] += 2.0 * self.w_jerk  # w_jerk (u_1 - u_prev)^2
        if nv:
            P[Nc : Nc + nv, Nc : Nc + nv] = 2.0 * w_v * np.eye(nv)
        if npos:
            P[Nc + nv :, Nc + nv :] = 2.0 * self.gap_slack_weight * np.eye(npos)
        # h = sign * (bounds - M x0): the rows' free motion M (MxX for position rows, MxV for
        # velocity rows) and sign (s, or -s for the secondary rows) in the order of G's blocks
        blocks = [(self.MxX, side), (self.MxV, side)] + [(self.MxX, side)] * int(lane) + [(self.MxX, -side)] * int(sec)
        M = np.vstack([b for b, _ in blocks])
        sign = np.concatenate([np.full(Np, float(sg)) for _, sg in blocks])
        for a in (G, P, M, sign):
            a.flags.writeable = False  # shared by every QP of this structure
        qp_key = ("chdv", id(self), *key)
        st = _Structure(G, P, M, sign, qp_key, n, nv, npos, {})
        self._structures[key] = st
        return st

    def to_qp(self, pb: ChdvProblem, level: int) -> tuple[QP, int, int]:
        """Cast ``pb`` at relaxation ``level``; returns ``(qp, nv, npos)``."""
        nv = self._n_velocity_slacks(pb.profile, level)
        npos = self.Np if level >= 2 else 0
        applied = pb.u_prev_mps2 is not None and self.w_jerk > 0.0
        lane, sec = pb.lane_bound_m is not None, pb.secondary_bound_m is not None
        st = self._structure(pb.side, nv, npos, pb.profile.slack_weight, lane, sec, applied)
        q_u = self.W0 @ pb.x0 - self.Wx @ pb.x_track_m - self.Wv @ pb.v_track_mps
        if applied:
            assert pb.u_prev_mps2 is not None
            q_u[0] -= 2.0 * self.w_jerk * pb.u_prev_mps2
        q = q_u if st.n == self.Nc else np.concatenate([q_u, np.zeros(st.n - self.Nc)])
        bounds = [pb.pos_bound_m, pb.vel_bound_mps]
        if pb.lane_bound_m is not None:
            bounds.append(pb.lane_bound_m)
        if pb.secondary_bound_m is not None:
            bounds.append(pb.secondary_bound_m)
        h = st.sign * (np.concatenate(bounds) - st.M @ pb.x0)
        lb, ub = st.bounds(pb.u_lo_mps2, pb.u_hi_mps2, clip=level >= 2)
        return QP(P=st.P, q=q, G=st.G, h=h, lb=lb, ub=ub, structure_key=st.qp_key), nv, npos

    # ---- solve ---------------------------------------------------------------------------------
    def clearance(self, pb: ChdvProblem, x_m: FloatArray) -> float:
        """Worst predicted margin to the position rows [m] (negative: predicted violation)."""
        return float(np.min(-pb.side * (x_m - pb.pos_bound_m)))

    def lane_clearance(self, pb: ChdvProblem, x_m: FloatArray) -> float:
        """Worst predicted margin to the hard same-lane and secondary-collision rows [m] (inf if none)."""
        worst = math.inf
        if pb.lane_bound_m is not None:
            worst = min(worst, float(np.min(-pb.side * (x_m - pb.lane_bound_m))))
        if pb.secondary_bound_m is not None:
            worst = min(worst, float(np.min(pb.side * (x_m - pb.secondary_bound_m))))
        return worst

    def solve(
        self, pb: ChdvProblem, solver: SolvesQP, first_level: int = 0, last_level: int = 2, fallback: bool = True
    ) -> ChdvSolution:
        """Try levels ``first_level..last_level``; if none solves and ``fallback``, the
        clearance fallback input (level 3); else a solution with ``level = -1`` and NaN inputs."""
        attempts: list[tuple[int, QPResult]] = []
        for level in range(first_level, last_level + 1):
            qp, nv, npos = self.to_qp(pb, level)
            res = solver.solve(qp)
            attempts.append((level, res))
            if res.x is not None:
                U = res.x[: self.Nc].copy()
                x, v = self.predict(pb.x0, U)
                dv = np.zeros(self.Np)
                dv[:nv] = res.x[self.Nc : self.Nc + nv]
                dp = np.zeros(self.Np)
                dp[:npos] = res.x[self.Nc + nv :]
                return ChdvSolution(U, x, v, dv, dp, level, tuple(attempts))
        if not fallback:
            U = np.full(self.Nc, math.nan)
            nan = np.full(self.Np, math.nan)
            return ChdvSolution(U, nan, nan, nan, nan, -1, tuple(attempts))
        return self._fallback(pb, tuple(attempts))

    def _fallback(self, pb: ChdvProblem, attempts: tuple[tuple[int, QPResult], ...]) -> ChdvSolution:
        """No QP solution: the constant input (brake, hold, accelerate) with the largest clearance.

        Same-lane clearance first (a violation there is a collision course),
        then the clearance to the position rows. The candidates use the full
        physical range ``limits.d_max``/``a_max``, not the profile's: even an
        inactive driver brakes fully to avoid a crash.
        """
        candidates = (self.d_max, 0.0, self.a_max)
        scores = []
        for u in candidates:
            x = self.predict(pb.x0, np.full(self.Nc, u))[0]
            scores.append((min(self.lane_clearance(pb, x), 0.0), self.clearance(pb, x)))
        best = max(range(len(candidates)), key=lambda i: scores[i])
        U = np.full(self.Nc, candidates[best])
        x, v = self.predict(pb.x0, U)
        zeros = np.zeros(self.Np)
        return ChdvSolution(U, x, v, zeros, zeros, 3, attempts)


def failed_statuses(sol: ChdvSolution) -> list[QPStatus]:
    """Statuses of the failed attempts of ``sol`` (in order)."""
    return [r.status for _, r in sol.attempts if not r.solved]
