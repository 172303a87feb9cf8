r"""The CHDVs' MPCs: near (J1, eqs. 9-14) and far (J2, eqs. 15-19), condensed in U; batched over runs.

Decision vector :math:`z = [U; \delta; \sigma]`: ``Nc`` inputs, the velocity
slacks :math:`\delta` (``nv`` of them) and, only at relaxation level 2, the
position slacks :math:`\sigma`. With :math:`S_x, S_v` the position and speed
rows of :math:`M_u` (eq. 8) and :math:`p_x, p_v` those of :math:`M_x \bar x(k)`:

.. math::

    J = Q\|S_x U + p_x - x^r\|^2 + Q\|S_v U + p_v - v^r\|^2
        + R\|U\|^2 + P\|\delta\|^2 + w_j\, U^\top C U + P_g \|\sigma\|^2

(eqs. 9, 15; :math:`C` of eq. 12-2), plus :math:`w_j (u_1 - u_{prev})^2`
with ``controller.jerk_from_applied_input``. The constant Hessian is
precomputed; per step only :math:`q`, :math:`h` and the bounds change.

Constraints come in named families (:class:`Rows`), with :math:`s = +1` for
a CHDV that must stay *behind* its reference (FHDV1 behind the TCAV, FHDV2
behind FHDV1) and :math:`s = -1` for one that must stay *ahead* (PHDVs):

- ``POSITION`` (eqs. 13-1/2, 14-1/2, 18, 19 and the buffer circles 13-3,
  14-3): :math:`s\,(x_k - b_k) \le \sigma_k`, with
  :math:`b_k = x^{\rm ref}_k - s\,\max(l, \sqrt{4R^2 - \Delta y_k^2} + m)`
  while :math:`|\Delta y_k| < 2R` (else :math:`\max(l, 0)`), where ``l`` is
  ``l1`` (near) or ``l2`` (far) and ``m`` the "not touch" margin;
- ``VELOCITY``: :math:`s\,(v_k - v^{\rm ref}_k) \le \delta_k` (FHDV not
  faster than its reference, PHDV not slower);
- ``SAME_LANE`` (near CHDVs only, hard at every level): FHDV1 and PHDV1 keep
  apart even when their TCAV rows are relaxed (:meth:`ChdvMpc.near_problems`);
- ``SECONDARY`` (near CHDVs only, hard at every level): eqs. 13-4, 14-4
  extended over the horizon (:meth:`ChdvMpc.secondary_collision_rows`);
- inputs (eqs. 11, 17) from the cooperation profile, as bounds.

The relaxation levels that soften these rows are :mod:`cavlc.core.ladder`'s.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from cavlc.core.arrays import BoolArray, FloatArray, IntArray, rowdot
from cavlc.core.config import CooperationProfile, Scenario
from cavlc.core.drivers import Prediction
from cavlc.core.dynamics import jerk_matrix, prediction_matrices
from cavlc.core.planner import horizon_times
from cavlc.core.qp import QPGroup, QPStructure, structure

FOLLOWER = 1  # must stay behind its reference (FHDV1, FHDV2)
LEADER = -1  # must stay ahead of its reference (PHDV1, PHDV2)

#: [m/s] a velocity row clipped to what the input range reaches is this much looser than full braking needs
REACH_TOL_MPS = 1e-4


def circle_separation(dy_m: FloatArray, radius_m: float, margin_m: float) -> FloatArray:
    r"""Longitudinal centre distance [m] for two buffer circles to be apart by ``margin_m``.

    :math:`\sqrt{4R^2 - \Delta y^2} + m` while :math:`|\Delta y| < 2R`, else 0
    (eqs. 13-3, 14-3; "not intersect, not touch").
    """
    dy = np.abs(np.asarray(dy_m, dtype=np.float64))
    out: FloatArray = np.where(dy < 2.0 * radius_m, np.sqrt(np.maximum(4.0 * radius_m**2 - dy**2, 0.0)) + margin_m, 0.0)
    return out


def required_gap_m(gap_m: float, radius_m: float, margin_m: float) -> float:
    """The centre-to-centre gap a CHDV keeps in its own lane: the hard gap ``l1``/``l2`` or, if larger,
    two buffer circles apart by the margin (``max(l, 2R + m)``)."""
    return max(gap_m, 2.0 * radius_m + margin_m)


#: [m] How far from its lane's centre a TCAV has to be to count as having left it (``Problems.tcav_in_lane``).
LEFT_CENTRE_TOL_M = 0.01


class Rows(enum.StrEnum):
    """The constraint families of a CHDV's QP, in the order of ``G``'s blocks."""

    POSITION = "position"  # s (x_k - b_k) <= sigma_k
    VELOCITY = "velocity"  # s (v_k - vb_k) <= delta_k
    SAME_LANE = "same_lane"  # s (x_k - c_k) <= 0
    SECONDARY = "secondary"  # -s (x_k - e_k) <= 0
    DRIVER_UP = "driver_up"  # u_k <= w+_k: what the driver applies (docs/model.md 3.19, 3.20)
    DRIVER_DOWN = "driver_down"  # -u_k <= -w-_k

    @property
    def state(self) -> str:
        """What the family bounds: predicted position ``x`` or speed ``v``, or the input ``u``."""
        if self in (Rows.DRIVER_UP, Rows.DRIVER_DOWN):
            return "u"
        return "v" if self is Rows.VELOCITY else "x"

    def signed(self, side: int) -> float:
        """The sign of the family's rows in ``G``: ``s`` times the family's own (input rows: either side alike)."""
        if self is Rows.DRIVER_UP:
            return 1.0
        if self is Rows.DRIVER_DOWN:
            return -1.0
        return float(-side if self is Rows.SECONDARY else side)


#: The far CHDV as a near one's secondary-collision rows see it: state ``(k, 2)``, best-response input
#: ``(k,)``, planned positions ``(k, Np)`` or ``None``, and ``(applied input, comfort jerk)`` or ``None``.
FarView = tuple[FloatArray, FloatArray, "FloatArray | None", "tuple[FloatArray, FloatArray] | None"]

#: A driver envelope: ``(shaped, w-, w+)``, where each run's envelope differs from its range ``(k,)`` and the
#: bounds of its inputs ``(k, Np)`` (the DRIVER_UP / DRIVER_DOWN rows).
Envelope = tuple[BoolArray, FloatArray, FloatArray]

NEAR_ROWS = (Rows.POSITION, Rows.VELOCITY, Rows.SAME_LANE, Rows.SECONDARY)
FAR_ROWS = (Rows.POSITION, Rows.VELOCITY)


@dataclass(frozen=True)
class StructureKey:
    """What fixes a CHDV QP's ``P`` and ``G``: equal keys, equal matrices."""

    side: int
    rows: tuple[Rows, ...]
    velocity_slacks: int  # nv: slacked VELOCITY rows (the first nv)
    position_slacks: int  # npos: slacked POSITION rows (level 2: all Np)
    velocity_slack_weight: float  # the profile's P
    jerk_from_previous: bool  # the w_jerk (u_1 - u_prev)^2 term


@dataclass
class Problems:
    """One role's MPC data at one step for ``k`` runs, before the cast to QPs (batched over runs).

    Every ``bounds`` array is ``(k, Np)``, over the predicted steps ``k = 1..Np``. ``q_u`` and ``h``
    are the QP vectors every relaxation level shares (:meth:`ChdvMpc.vectors`): the input part of
    ``q``, and ``h = sign (bounds - M x0)`` over the rows of ``G``.
    """

    role: str
    side: int
    runs: IntArray  # the runs (owners) of the rows
    profile: IntArray  # index of each row's cooperation profile in the batch's table
    x0: FloatArray  # (k, 2): [x m, v m/s]
    bounds: dict[Rows, FloatArray]
    x_track: FloatArray  # [m]
    v_track: FloatArray  # [m/s]
    u_prev: FloatArray | None  # the input applied last step [m/s^2], with the jerk term; else None
    q_u: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))  # (k, Nc)
    h: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))  # (k, rows of G)
    # (k,) near CHDVs: whether the TCAV, at the first predicted step, has left its lane's centre toward this
    # lane (changing or aborting: its POSITION rows are then a vehicle beside or in the lane, not only the gap
    # it will need, as while it waits); None: nowhere (far CHDVs)
    tcav_in_lane: BoolArray | None = None

    @property
    def rows(self) -> tuple[Rows, ...]:
        return tuple(self.bounds)

    def take(self, rows: IntArray) -> Problems:
        """The problems of the runs at positions ``rows``."""
        bounds = {family: b[rows] for family, b in self.bounds.items()}
        u_prev = None if self.u_prev is None else self.u_prev[rows]
        in_lane = None if self.tcav_in_lane is None else self.tcav_in_lane[rows]
        return Problems(self.role, self.side, self.runs[rows], self.profile[rows], self.x0[rows], bounds,
                        self.x_track[rows], self.v_track[rows], u_prev, self.q_u[rows], self.h[rows],
                        in_lane)  # fmt: skip


def has_driver_rows(profile: CooperationProfile) -> bool:
    """Whether a profile's QPs have the ``DRIVER_UP``/``DRIVER_DOWN`` rows (a comfort jerk, a compliance
    below 1, a safety layer); without, a QP is the first release's."""
    return profile.comfort_jerk_mps3 is not None or not applies_advice_only(profile)


def applies_advice_only(profile: CooperationProfile) -> bool:
    """Whether a profile's driver applies what he is advised, within its range (full compliance, no safety
    layer): then his QP's box is his range; otherwise the physical range, his envelope in the input rows."""
    return profile.compliance == 1.0 and not profile.keeps_safe


class ChdvMpc:
    """Condensed MPC for the CHDVs of the runs of a batch (same tau, Np, Nc, weights).

    Precomputes ``Mx``, ``Mu`` (eq. 8), ``C`` (eq. 12-2) and the input
    Hessian once; caches each QP structure and its bounds.
    """

    def __init__(self, scenario: Scenario) -> None:
        t, w, c = scenario.timing, scenario.weights, scenario.controller
        self.tau = t.step_s
        self.Np, self.Nc = t.prediction_horizon, t.control_horizon
        self.Mx, self.Mu = prediction_matrices(self.tau, self.Np, self.Nc)
        self.Sx, self.Sv = self.Mu[0::2], self.Mu[1::2]  # position / speed rows
        # the input applied at predicted step k = 1..Np (held after Nc): u_{min(k, Nc) - 1}
        self.Su = np.eye(self.Nc)[np.minimum(np.arange(self.Np), self.Nc - 1)]
        self.held = np.minimum(np.arange(1, self.Np + 1), self.Nc) * self.tau  # [s] of jerk up to each input
        self.MxX, self.MxV = self.Mx[0::2], self.Mx[1::2]
        self.Q, self.R, self.w_jerk = w.q_tracking, w.r_input, w.jerk
        self.Huu = 2.0 * (
            self.Q * (self.Sx.T @ self.Sx + self.Sv.T @ self.Sv)
            + self.R * np.eye(self.Nc)
            + self.w_jerk * jerk_matrix(self.Nc)
        )
        # q's input part: 2Q (Sx'(px - x^r) + Sv'(pv - v^r)) with px = MxX x0, pv = MxV x0, i.e.
        # W0 x0 - Wx x^r - Wv v^r (the products precomputed)
        self.Wx, self.Wv = 2.0 * self.Q * self.Sx.T, 2.0 * self.Q * self.Sv.T
        self.W0 = self.Wx @ self.MxX + self.Wv @ self.MxV
        self.gap_slack_weight = c.gap_slack_weight
        self.radius, self.margin = scenario.vehicle.buffer_radius_m, c.circle_margin_m
        # a TCAV closer than this to a near CHDV's lane centre has left its own lane's centre toward it
        self.in_lane_dy = scenario.road.lane_width_m - LEFT_CENTRE_TOL_M
        self.l1, self.l2 = scenario.safety.l1_m, scenario.safety.l2_m
        self.extra = c.tracking_extra_gap_m
        self.d_max, self.a_max = scenario.limits.d_max_mps2, scenario.limits.a_max_mps2
        self.reachable_rows = c.reachable_velocity_rows
        self.jerk_from_previous = c.jerk_from_applied_input and self.w_jerk > 0.0
        self.k_t = horizon_times(self.tau, self.Np)
        self._structures: dict[StructureKey, QPStructure] = {}
        self._free: dict[tuple[int, tuple[Rows, ...]], tuple[FloatArray, FloatArray]] = {}
        self._bounds: dict[tuple[StructureKey, float, float, bool], tuple[FloatArray, FloatArray]] = {}

    # ---- predictions ---------------------------------------------------------------------------
    def predict(self, x0: FloatArray, U: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(x_k, v_k)``, ``k = 1..Np``, per run: ``X = Mx x0 + Mu U`` (eq. 8)."""
        return rowdot(self.MxX, x0) + rowdot(self.Sx, U), rowdot(self.MxV, x0) + rowdot(self.Sv, U)

    # ---- problems ------------------------------------------------------------------------------
    def _tracking(
        self, side: int, x0: FloatArray, gap_x: FloatArray, ref_v: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Track the gap target, unless cruising leaves a larger gap already (never close a gap)."""
        cruise = x0[:, 0, None] + x0[:, 1, None] * self.k_t
        use_gap = (gap_x < cruise) if side == FOLLOWER else (gap_x > cruise)
        return np.where(use_gap, gap_x, cruise), np.where(use_gap, ref_v, x0[:, 1, None])

    def comfort_envelope(
        self, u_prev: FloatArray, lo: FloatArray, hi: FloatArray, jerk: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        r"""The inputs a driver who takes no more than ``jerk`` [m/s^3] can be advised, per run and predicted
        step ``k = 1..Np``: :math:`u_{k-1} \in [w^-_k, w^+_k]`, :math:`w^\pm_k = {\rm clip}(u_{\rm prev}
        \pm J \tau \min(k, N_c), lo, hi)` (inputs after ``Nc`` held; ``u_prev`` the input applied last
        step). Every input sequence whose steps change by at most ``J tau`` lies inside; clipped to the
        range, the envelope always meets it. ``jerk`` = inf: the range itself. ``(w^-, w^+)``, ``(k, Np)``."""
        reach = jerk[:, None] * self.held[None, :]
        lo2, hi2 = lo[:, None], hi[:, None]
        down: FloatArray = np.clip(u_prev[:, None] - reach, lo2, hi2)
        up: FloatArray = np.clip(u_prev[:, None] + reach, lo2, hi2)
        return down, up

    def compliance_envelope(
        self, u_prev: FloatArray, lo: FloatArray, hi: FloatArray, jerk: FloatArray, c: FloatArray, own: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        r"""The inputs a driver of compliance ``c`` can be made to apply, per run and predicted step:
        advised :math:`u_a \in [lo, hi]` (his profile's range), he applies :math:`u_o + c (u_a - u_o)`
        (:mod:`cavlc.core.drivers`, step 1), :math:`u_o` his own car-following input ``own``, predicted
        held over the horizon: :math:`[(1 - c) u_o + c\,lo, (1 - c) u_o + c\,hi]`, clipped into his
        comfort jerk's reach from ``u_prev`` (step 2) and then into the physical range (step 5), which is
        the box of his QP. ``c = 0``: his own input, whatever the advice; ``c = 1``: unlike
        :meth:`comfort_envelope`, an input outside his range (after a safety brake) comes back at his
        comfort jerk, as he applies it. ``(w^-, w^+)``, ``(k, Np)``."""
        reach = jerk[:, None] * self.held[None, :]
        near, far = u_prev[:, None] - reach, u_prev[:, None] + reach
        keep = (1.0 - c) * own
        down: FloatArray = np.clip(np.clip((keep + c * lo)[:, None], near, far), self.d_max, self.a_max)
        up: FloatArray = np.clip(np.clip((keep + c * hi)[:, None], near, far), self.d_max, self.a_max)
        return down, up

    def _reachable(
        self,
        side: int,
        x0: FloatArray,
        v_ref: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
        envelope: Envelope | None = None,
    ) -> FloatArray:
        """The velocity-row bounds, clipped to what the profile's input range (``lo``, ``hi`` per run) reaches.

        A follower already faster than its reference cannot be slower than
        ``v0 + d_max k tau`` at step k, a leader not faster than
        ``v0 + a_max k tau``: with ``controller.reachable_velocity_rows`` the
        hard velocity rows ask for the reachable speed closest to the
        reference (full braking / acceleration until it is met) instead of
        being infeasible from the current state alone. ``envelope``: ``(jerk,
        w-, w+)`` of :meth:`_envelope`; where a run's driver has one (a comfort
        jerk, a compliance below 1) the reachable speed is the envelope's
        (braking, accelerating, as fast as his comfort jerk and compliance
        let), ``v0 + tau sum w``.
        """
        if not self.reachable_rows:
            return v_ref.copy()
        v0 = x0[:, 1, None]
        reach = v0 + (lo if side == FOLLOWER else hi)[:, None] * self.k_t
        if envelope is not None:
            shaped, down, up = envelope
            ramped = v0 + self.tau * np.cumsum(down if side == FOLLOWER else up, axis=1)
            reach = np.where(shaped[:, None], ramped, reach)
        if side == FOLLOWER:
            out: FloatArray = np.maximum(v_ref, reach + REACH_TOL_MPS)
        else:
            out = np.minimum(v_ref, reach - REACH_TOL_MPS)
        return out

    def _envelope(
        self,
        u_prev: FloatArray,
        input_range: tuple[FloatArray, FloatArray],
        jerk: FloatArray | None,
        driver: Prediction | None,
    ) -> Envelope | None:
        """``(shaped, w-, w+)``: the inputs each run's driver can be made to apply, and where that differs
        from his range: his :meth:`comfort_envelope`, or, where he does more than apply the advice (his
        compliance is below 1, he keeps safe), his :meth:`compliance_envelope`, under his safety layer's cap
        on the steps it holds (``driver``); ``None`` where no run's driver has a comfort jerk or does more
        than apply the advice (no input rows)."""
        k = len(u_prev)
        jerk = np.full(k, np.inf) if jerk is None else jerk
        shaped = np.isfinite(jerk)
        partial = np.zeros(k, dtype=bool) if driver is None else driver.more_than_advice
        capped = np.zeros(k, dtype=bool) if driver is None else np.isfinite(driver.cap)
        if not (shaped.any() or partial.any() or capped.any()):
            return None
        down, up = self.comfort_envelope(u_prev, *input_range, jerk)
        if driver is not None and partial.any():
            c_down, c_up = self.compliance_envelope(u_prev, *input_range, jerk, driver.compliance, driver.own)
            down, up = np.where(partial[:, None], c_down, down), np.where(partial[:, None], c_up, up)
        if driver is not None and capped.any():  # the input u_{k-1} applied at (k - 1) tau, while the cap holds
            holds = (self.k_t[None, :] - self.tau) < driver.cap_s[:, None]
            cap = np.where(holds, driver.cap[:, None], np.inf)
            down, up = np.minimum(down, cap), np.minimum(up, cap)
        return shaped | partial | capped, down, up

    @staticmethod
    def _with_driver(bounds: dict[Rows, FloatArray], envelope: Envelope | None) -> dict[Rows, FloatArray]:
        if envelope is not None:
            bounds[Rows.DRIVER_UP], bounds[Rows.DRIVER_DOWN] = envelope[2], envelope[1]
        return bounds

    def near_problems(
        self,
        role: str,
        side: int,
        runs: IntArray,
        profile: IntArray,
        x0: FloatArray,
        lane_y: FloatArray,
        tcav: tuple[FloatArray, FloatArray, FloatArray],
        far: FarView,
        other0: FloatArray,
        input_range: tuple[FloatArray, FloatArray],
        u_prev: FloatArray,
        comfort_jerk: FloatArray | None = None,
        driver: Prediction | None = None,
    ) -> Problems:
        """J1 (eqs. 9-14) for FHDV1 or PHDV1 given the TCAV's predicted ``(x, v, y)`` (each ``(k, Np)``).

        ``comfort_jerk``: each run's driver's comfort jerk [m/s^3] (inf: none); where finite, the
        ``DRIVER_UP``/``DRIVER_DOWN`` rows keep the inputs in his :meth:`comfort_envelope` and the velocity
        rows ask only for what it reaches (docs/model.md 3.19).
        ``driver``: what the MPC knows of each run's driver (``None``: all only apply the advice); the
        QP's inputs are the ones he will apply: in his :meth:`compliance_envelope` where his compliance is
        below 1, under his safety layer's cap while it holds (docs/model.md 3.20).
        ``far``: the far CHDV behind (ahead): its state ``(k, 2)``, the input of its best response
        ``(k,)``, where it plans to be ``(k, Np)`` (``None`` or NaN rows: not known) and its ramp
        (applied input, comfort jerk; ``None``: none), for the :meth:`secondary_collision_rows`.
        ``other0``: the other near CHDV across the gap, ``(k, 2)``.
        The ``SAME_LANE`` rows keep each near CHDV on its side of the midpoint of the two near CHDVs'
        constant-speed predictions by half of ``2R + margin`` (not in the paper, where both are tied to
        the TCAV by hard rows; relaxation unties them and they could meet in the gap); FHDV1 also keeps
        ``2R + margin`` behind PHDV1 holding its speed, so that it does not close on a PHDV1 that cannot
        keep its half (held up by PHDV2, or on its fallback input).
        """
        tx, tv, ty = tcav
        sep = circle_separation(ty - lane_y[:, None], self.radius, self.margin)
        position = tx - side * np.maximum(self.l1, sep)
        gap = required_gap_m(self.l1, self.radius, self.margin)
        xr, vr = self._tracking(side, x0, tx - side * (gap + self.extra), tv)
        apart = 2.0 * self.radius + self.margin
        mid = 0.5 * (x0[:, 0, None] + other0[:, 0, None] + (x0[:, 1, None] + other0[:, 1, None]) * self.k_t)
        same_lane = mid - side * 0.5 * apart
        if side == FOLLOWER:  # FHDV1 does not count on PHDV1 keeping its half: it stays out of its buffer
            same_lane = np.minimum(same_lane, other0[:, 0, None] + other0[:, 1, None] * self.k_t - apart)
        envelope = self._envelope(u_prev, input_range, comfort_jerk, driver)
        bounds = {
            Rows.POSITION: position,
            Rows.VELOCITY: self._reachable(side, x0, tv, *input_range, envelope),
            Rows.SAME_LANE: same_lane,
            Rows.SECONDARY: self.secondary_collision_rows(side, *far),
        }
        bounds = self._with_driver(bounds, envelope)
        pb = Problems(role, side, runs, profile, x0, bounds, xr, vr, self._u_prev(u_prev))
        pb.tcav_in_lane = np.abs(ty[:, 0] - lane_y) < self.in_lane_dy
        return self.vectors(pb)

    def secondary_collision_rows(
        self,
        side: int,
        far0: FloatArray,
        response: FloatArray,
        plan: FloatArray | None = None,
        ramp: tuple[FloatArray, FloatArray] | None = None,
    ) -> FloatArray:
        r"""Eqs. 13-4 / 14-4 over the whole horizon, as position rows ``e_k`` (``(k, Np)``).

        The far CHDV's best response is to brake (FHDV2, behind) or accelerate
        (PHDV2, ahead) at ``response`` per run: the physical limits
        ``limits.d_max`` / ``a_max`` of eqs. 13-4/14-4 in the first release's
        reading (to avoid a crash even an inactive driver brakes fully), or its
        own cooperation profile's (``controller.far_rows``); the near CHDV must
        keep ``l2`` from that trajectory :math:`\hat x^b_k`: FHDV1
        :math:`x_k \ge \hat x^b_k + l_2`, PHDV1 :math:`x_k \le \hat x^b_k - l_2`.
        At ``k = 1`` this is exactly the paper's bound on the first input; the
        later rows stop the near CHDV from braking (or accelerating) into a far
        one that closes faster than one step can show. ``ramp``: the far
        CHDV's applied input and its driver's comfort jerk per run; where the
        jerk is finite his response is reached at that jerk from the input he
        applies (:meth:`ramped_response`), not at once. Where ``plan`` is known
        (``controller.far_rows: planned``), :math:`\hat x^b` is where the far
        CHDV plans to be instead.
        """
        u = response[:, None]
        fx, fv = far0[:, 0, None], far0[:, 1, None]
        t = np.broadcast_to(self.k_t[None, :], (len(far0), self.Np))
        with np.errstate(divide="ignore", invalid="ignore"):  # the braking far CHDV stops, it does not reverse
            t = np.where((u < 0.0) & (fv > 0.0), np.minimum(t, fv / -u), t)
        best: FloatArray = fx + fv * t + 0.5 * u * t * t
        if ramp is not None and np.isfinite(ramp[1]).any():
            best = np.where(np.isfinite(ramp[1])[:, None], self.ramped_response(far0, response, *ramp), best)
        if plan is not None:
            best = np.where(np.isnan(plan), best, plan)
        out: FloatArray = best + side * self.l2
        return out

    def ramped_response(self, far0: FloatArray, response: FloatArray, a0: FloatArray, jerk: FloatArray) -> FloatArray:
        """Positions ``(k, Np)`` of a CHDV whose input goes from ``a0`` toward ``response`` [m/s^2] at ``jerk``
        [m/s^3] (held there), by the double integrator step by step; braking, it stops at 0 m/s."""
        steps = self.tau * np.arange(1, self.Np + 1)[None, :]
        a, r, j = a0[:, None], response[:, None], jerk[:, None]
        u_all = np.where(r < a, np.maximum(r, a - j * steps), np.minimum(r, a + j * steps))
        x, v = far0[:, 0].copy(), far0[:, 1].copy()
        out = np.empty((len(far0), self.Np))
        for k in range(self.Np):
            u = u_all[:, k]
            stops = v + u * self.tau < 0.0  # only when braking
            with np.errstate(divide="ignore", invalid="ignore"):
                x = np.where(stops, x + v * v / (-2.0 * u), x + v * self.tau + 0.5 * u * self.tau**2)
            v = np.where(stops, 0.0, v + u * self.tau)
            out[:, k] = x
        return out

    def far_problems(
        self,
        role: str,
        side: int,
        runs: IntArray,
        profile: IntArray,
        x0: FloatArray,
        near: tuple[FloatArray, FloatArray],
        input_range: tuple[FloatArray, FloatArray],
        u_prev: FloatArray,
        comfort_jerk: FloatArray | None = None,
        driver: Prediction | None = None,
    ) -> Problems:
        """J2 (eqs. 15-19) for FHDV2 or PHDV2 given the near CHDV's predicted ``(x, v)`` (same lane);
        ``comfort_jerk`` and ``driver`` as in :meth:`near_problems`."""
        nx, nv = near
        gap = required_gap_m(self.l2, self.radius, self.margin)
        xr, vr = self._tracking(side, x0, nx - side * (gap + self.extra), nv)
        envelope = self._envelope(u_prev, input_range, comfort_jerk, driver)
        bounds = {
            Rows.POSITION: nx - side * gap,
            Rows.VELOCITY: self._reachable(side, x0, nv, *input_range, envelope),
        }
        bounds = self._with_driver(bounds, envelope)
        return self.vectors(Problems(role, side, runs, profile, x0, bounds, xr, vr, self._u_prev(u_prev)))

    def _u_prev(self, u_prev: FloatArray) -> FloatArray | None:
        return u_prev if self.jerk_from_previous else None

    def vectors(self, pb: Problems) -> Problems:
        """``pb`` with its QP vectors: ``q_u = W0 x0 - Wx x^r - Wv v^r`` (``- 2 w_jerk u_prev`` on the first
        input) and ``h = sign (bounds - M x0)``, the same at every relaxation level."""
        q_u = rowdot(self.W0, pb.x0) - rowdot(self.Wx, pb.x_track) - rowdot(self.Wv, pb.v_track)
        if pb.u_prev is not None:
            q_u[:, 0] -= 2.0 * self.w_jerk * pb.u_prev
        M, sign = self.free_motion(pb.side, pb.rows)
        pb.q_u, pb.h = q_u, sign * (np.concatenate(list(pb.bounds.values()), axis=1) - rowdot(M, pb.x0))
        return pb

    # ---- margins -------------------------------------------------------------------------------
    def clearance(self, pb: Problems, x: FloatArray) -> FloatArray:
        """Per run, the worst predicted margin to the ``POSITION`` rows [m] (negative: predicted violation)."""
        out: FloatArray = np.min(-pb.side * (x - pb.bounds[Rows.POSITION]), axis=1)
        return out

    def lane_clearance(self, pb: Problems, x: FloatArray) -> FloatArray:
        """Per run, the worst predicted margin to the hard ``SAME_LANE`` and ``SECONDARY`` rows [m] (inf if none)."""
        worst = np.full(len(x), np.inf)
        if Rows.SAME_LANE in pb.bounds:
            worst = np.minimum(worst, np.min(-pb.side * (x - pb.bounds[Rows.SAME_LANE]), axis=1))
        if Rows.SECONDARY in pb.bounds:
            worst = np.minimum(worst, np.min(pb.side * (x - pb.bounds[Rows.SECONDARY]), axis=1))
        return worst

    # ---- cast to QPs ---------------------------------------------------------------------------
    def free_motion(self, side: int, rows: tuple[Rows, ...]) -> tuple[FloatArray, FloatArray]:
        """The rows' free motion ``M`` (``MxX`` for position rows, ``MxV`` for speed rows) and ``sign`` (the
        family's sign times ``s``), in the order of ``G``'s blocks: ``h = sign (bounds - M x0)``."""
        key = (side, rows)
        cached = self._free.get(key)
        if cached is None:
            free = {"x": self.MxX, "v": self.MxV, "u": np.zeros_like(self.MxX)}
            M = np.vstack([free[family.state] for family in rows])
            sign = np.concatenate([np.full(self.Np, family.signed(side)) for family in rows])
            M.flags.writeable = sign.flags.writeable = False
            cached = self._free[key] = (M, sign)
        return cached

    def structure(self, key: StructureKey) -> QPStructure:
        """The QP structure of ``key``: ``G`` over ``z = [U; delta; sigma]``, block by constraint family, and ``P``."""
        cached = self._structures.get(key)
        if cached is not None:
            return cached
        Np, Nc, nv, npos = self.Np, self.Nc, key.velocity_slacks, key.position_slacks
        n = Nc + nv + npos
        G = np.zeros((len(key.rows) * Np, n))
        for b, family in enumerate(key.rows):
            block = slice(b * Np, (b + 1) * Np)
            G[block, :Nc] = family.signed(key.side) * {"x": self.Sx, "v": self.Sv, "u": self.Su}[family.state]
            if family is Rows.VELOCITY and nv:
                G[b * Np : b * Np + nv, Nc : Nc + nv] = -np.eye(nv)
            if family is Rows.POSITION and npos:
                G[block, Nc + nv :] = -np.eye(npos)
        P = np.zeros((n, n))
        P[:Nc, :Nc] = self.Huu
        if key.jerk_from_previous:
            P[0, 0] += 2.0 * self.w_jerk  # w_jerk (u_1 - u_prev)^2
        if nv:
            P[Nc : Nc + nv, Nc : Nc + nv] = 2.0 * key.velocity_slack_weight * np.eye(nv)
        if npos:
            P[Nc + nv :, Nc + nv :] = 2.0 * self.gap_slack_weight * np.eye(npos)
        cached = self._structures[key] = structure(key, P, G)
        return cached

    def input_bounds(self, key: StructureKey, profile: CooperationProfile, clip: bool) -> tuple[FloatArray, FloatArray]:
        """``lb = [d_max; 0]``, ``ub = [a_max; inf]`` over ``[U; slacks]`` (eqs. 11, 17; ``clip``: ``lb <= ub``);
        for a driver who does more than apply the advice (:func:`applies_advice_only`), the physical range
        where his envelope is in the input rows (a problem built without them keeps his range)."""
        physical = Rows.DRIVER_UP in key.rows and not applies_advice_only(profile)
        d, a = (self.d_max, self.a_max) if physical else (profile.d_max_mps2, profile.a_max_mps2)
        cache_key = (key, d, a, clip)
        cached = self._bounds.get(cache_key)
        if cached is None:
            lo, hi = np.full(self.Nc, d), np.full(self.Nc, a)
            k = key.velocity_slacks + key.position_slacks
            lb = np.concatenate([np.minimum(lo, hi) if clip else lo, np.zeros(k)])
            ub = np.concatenate([hi, np.full(k, np.inf)])
            lb.flags.writeable = ub.flags.writeable = False
            cached = self._bounds[cache_key] = (lb, ub)
        return cached

    def cast(
        self, pb: Problems, rows: IntArray, level: int, profiles: Sequence[CooperationProfile]
    ) -> list[tuple[IntArray, QPGroup]]:
        """The QPs of ``pb``'s ``rows`` at relaxation ``level`` (:mod:`cavlc.core.ladder`), one group per
        cooperation profile among them: ``(positions in rows, group)``.

        Level 0: the profile's velocity rows (``hard``: no slack, ``soft``: slacks on steps 1..Nc);
        level >= 1: slacks on every velocity row; level 2: slacks on the ``POSITION`` rows too, the
        input range clipped to ``lb <= ub``.
        """
        Nc, Np = self.Nc, self.Np
        q_u, h, code, owners = pb.q_u[rows], pb.h[rows], pb.profile[rows], pb.runs[rows]
        npos = Np if level >= 2 else 0
        if code.min() == code.max():  # one profile: one group (the usual case)
            parts = [(np.arange(len(rows)), int(code[0]))]
        else:
            parts = [(np.flatnonzero(code == c), c) for c in np.unique(code).tolist()]
        out: list[tuple[IntArray, QPGroup]] = []
        for sel, c in parts:
            prof = profiles[c]
            one = len(parts) == 1
            families, h_part = pb.rows, (h if one else h[sel])
            if not has_driver_rows(prof) and Rows.DRIVER_UP in pb.bounds:  # his QP has no input rows
                keep = [b for b, family in enumerate(pb.rows) if family.state != "u"]
                families = tuple(pb.rows[b] for b in keep)
                h_part = h_part[:, np.concatenate([np.arange(b * Np, (b + 1) * Np) for b in keep])]
            nv = Np if level >= 1 else (Nc if prof.velocity == "soft" else 0)
            key = StructureKey(pb.side, families, nv, npos, prof.slack_weight, pb.u_prev is not None)
            st = self.structure(key)
            lb, ub = self.input_bounds(key, prof, clip=level >= 2)
            q = np.zeros((len(sel), st.n))
            q[:, :Nc] = q_u if one else q_u[sel]
            out.append((sel, QPGroup(st, q, h_part, lb, ub, (owners if one else owners[sel]).tolist())))
        return out
