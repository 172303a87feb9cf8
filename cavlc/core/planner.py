r"""The TCAV's lane-change planner (eqs. 1-3, Figure 5), replanned every step.

Path. From the current pose, in local coordinates (:math:`x` along the road
from the TCAV, :math:`y` lateral from the TCAV), a cubic

.. math::

    y(x) = c_1 x + c_2 x^2 + c_3 x^3

with :math:`y(0) = 0`, :math:`y'(0) = \tan\theta`, :math:`y(x_e) = y_e`,
:math:`y'(x_e) = 0` has (derived here; eq. 1 of the paper has every sign
flipped)

.. math::

    c_1 = \tan\theta,\quad
    c_2 = \frac{3 y_e - 2 x_e \tan\theta}{x_e^2},\quad
    c_3 = \frac{x_e \tan\theta - 2 y_e}{x_e^3}.

Speed profile. The TCAV's longitudinal speed :math:`\dot x = v` changes at a
constant :math:`a` (``min(a_eq3, a_max^L)`` = ``a_max^L`` in practice, eq. 3,
or ``controller.tcav_accel_mps2``), so :math:`v^2 = v_0^2 + 2 a x`.

Rollover-free length (eq. 2). The lateral acceleration along the path is

.. math::

    \ddot y = y''(x)\,\dot x^2 + y'(x)\,\ddot x
            = y''(x)\,(v_0^2 + 2 a x) + y'(x)\, a ,

a quadratic in :math:`x`; its peak over :math:`[0, x_e]` must not exceed
:math:`a_s^r`. For :math:`\theta = 0`, :math:`a = 0` this is exactly eq. 2
simplified, :math:`x_f = u\sqrt{6 y_e / a_s^r}`
(:func:`rollover_free_length`). Evaluating the peak along the profile the
TCAV will really have (not eq. 2 at the starting speed) keeps the realised
path within the bound; and since the rest of an admissible cubic is still
admissible, the end point never recedes when replanning.

End point. The end time is searched on the grid :math:`T = k\tau`; the end
point must satisfy the rollover bound and lie in the window
``(e_FHDV1 + gap, e_PHDV1 - gap)`` of the near CHDVs' predicted end positions
(constant speed). The previous end point is kept while it stays admissible
(no recomputation jitter).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Relative tolerance on the lateral-acceleration bound.
_LAT_TOL = 1e-9


@dataclass(frozen=True)
class Pose:
    """The TCAV's state: position [m], longitudinal speed [m/s], heading [rad]."""

    x_m: float
    y_m: float
    v_mps: float
    heading_rad: float = 0.0


def cubic_coefficients(tan_theta: float, x_e: float, y_e: float) -> tuple[float, float, float]:
    """``(c1, c2, c3)`` of ``y = c1 x + c2 x^2 + c3 x^3`` meeting the four boundary conditions (eq. 1)."""
    if x_e <= 0.0:
        raise ValueError(f"cubic needs a positive length x_e, got {x_e}")
    c1 = tan_theta
    c2 = (3.0 * y_e - 2.0 * x_e * tan_theta) / x_e**2
    c3 = (x_e * tan_theta - 2.0 * y_e) / x_e**3
    return c1, c2, c3


def rollover_free_length(speed_mps: float, y_e_m: float, a_lat_mps2: float) -> float:
    """Eq. 2 simplified: ``x_f = u sqrt(6 |y_e| / a_s^r)`` [m] (straight start, constant speed ``u``)."""
    return speed_mps * math.sqrt(6.0 * abs(y_e_m) / a_lat_mps2)


def lane_change_acceleration(
    speed_mps: float, y_e_m: float, a_lat_mps2: float, tau_s: float, a_cap_mps2: float
) -> float:
    """Eq. 3 capped: ``min(2 (x_f - u tau) / tau^2, a_max^L)`` with ``x_f`` of eq. 2 [m/s^2].

    Eq. 3 asks for the acceleration that covers the rollover-free length in
    one step, thousands of m/s^2 at highway speeds: the cap ``a_max^L``
    always binds unless the TCAV is nearly standing. Evaluated once, when a
    lane change starts (re-evaluating it as ``y_e`` shrinks would turn it
    into hard braking near the end).
    """
    x_f = rollover_free_length(speed_mps, y_e_m, a_lat_mps2)
    return min(2.0 * (x_f - speed_mps * tau_s) / tau_s**2, a_cap_mps2)


def distance_travelled(v0_mps: float, a_mps2: float, t_s: FloatArray | float) -> FloatArray:
    """Distance [m] after ``t_s`` at constant acceleration, the speed never going below 0."""
    t = np.asarray(t_s, dtype=np.float64)
    if a_mps2 < 0.0:
        t = np.minimum(t, v0_mps / -a_mps2)
    out: FloatArray = v0_mps * t + 0.5 * a_mps2 * t * t
    return out


def time_to_travel(v0_mps: float, a_mps2: float, d_m: float) -> float:
    """Time [s] to cover ``d_m`` at constant acceleration (inf if never reached)."""
    if abs(a_mps2) < 1e-12:
        return d_m / v0_mps if v0_mps > 0 else math.inf
    disc = v0_mps * v0_mps + 2.0 * a_mps2 * d_m
    if disc < 0.0:
        return math.inf
    return (-v0_mps + math.sqrt(disc)) / a_mps2


def peak_lateral_acceleration(
    tan_theta: float, x_e: FloatArray | float, y_e: float, v0_mps: float, a_mps2: float
) -> FloatArray:
    r"""Peak :math:`|\ddot y|` [m/s^2] along the cubic to ``(x_e, y_e)`` driven at ``v0 + a t``.

    Vectorised over ``x_e``. With :math:`v^2 = v_0^2 + 2 a x`,
    :math:`\ddot y = y''(x) v^2 + y'(x) a` is a quadratic in ``x``, so its
    peak is at an end or at the vertex of the part actually driven: up to
    ``x_e``, or up to where a braking TCAV stops if that comes first (it
    never drives the rest; the planner's candidates never reach past it).
    """
    xe = np.atleast_1d(np.asarray(x_e, dtype=np.float64))
    c1 = tan_theta
    c2 = (3.0 * y_e - 2.0 * xe * tan_theta) / xe**2
    c3 = (xe * tan_theta - 2.0 * y_e) / xe**3
    # ydd(x) = alpha + beta x + gamma x^2 while v^2 = v0^2 + 2 a x >= 0
    beta = 6.0 * c3 * v0_mps**2 + 6.0 * a_mps2 * c2
    gamma = 15.0 * a_mps2 * c3
    x_hi = xe if a_mps2 >= 0.0 else np.minimum(xe, v0_mps**2 / (-2.0 * a_mps2))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        vertex = np.where(np.abs(gamma) > 1e-15, -beta / (2.0 * gamma), 0.0)
    pts = np.stack([np.zeros_like(xe), x_hi, np.clip(vertex, 0.0, x_hi)], axis=1)  # (n, 3): ends and vertex
    c2b, c3b = c2[:, None], c3[:, None]
    ypp = 2.0 * c2b + 6.0 * c3b * pts
    yp = c1 + 2.0 * c2b * pts + 3.0 * c3b * pts**2
    v2 = np.maximum(v0_mps**2 + 2.0 * a_mps2 * pts, 0.0)
    ydd = ypp * v2 + yp * a_mps2
    out: FloatArray = np.max(np.abs(ydd), axis=1)
    return out


@dataclass(frozen=True)
class CubicPath:
    """A planned cubic in road coordinates: starts at ``(x0_m, y0_m)``, ends at ``(x0_m + length_m, y_end_m)``."""

    x0_m: float
    y0_m: float
    length_m: float
    y_end_m: float
    c1: float
    c2: float
    c3: float

    @property
    def end_x_m(self) -> float:
        return self.x0_m + self.length_m

    def y_at(self, x_m: FloatArray) -> FloatArray:
        s = np.clip(np.asarray(x_m, dtype=np.float64) - self.x0_m, 0.0, self.length_m)
        y: FloatArray = self.y0_m + s * (self.c1 + s * (self.c2 + s * self.c3))
        return np.where(np.asarray(x_m) - self.x0_m >= self.length_m, self.y_end_m, y)

    def slope_at(self, x_m: FloatArray) -> FloatArray:
        s = np.clip(np.asarray(x_m, dtype=np.float64) - self.x0_m, 0.0, self.length_m)
        d: FloatArray = self.c1 + s * (2.0 * self.c2 + 3.0 * self.c3 * s)
        return np.where(np.asarray(x_m) - self.x0_m >= self.length_m, 0.0, d)


@dataclass(frozen=True)
class TcavPlan:
    """The TCAV's plan at one step and its prediction over ``k = 1..Np``.

    ``path`` is ``None`` when the TCAV keeps its lane (waiting, cruising).
    ``window_ok``: an end point exists that is rollover-free and inside the
    near CHDVs' window (the planner's half of the feasibility test).
    """

    path: CubicPath | None
    accel_mps2: float
    window_ok: bool
    end_time_s: float
    peak_lat_accel_mps2: float
    x_m: FloatArray
    y_m: FloatArray
    heading_rad: FloatArray
    v_mps: FloatArray


@dataclass(frozen=True)
class PlannerParams:
    tau_s: float
    Np: int
    a_lat_max_mps2: float  # a_s^r
    end_gap_m: float  # required centre-to-centre gap to each near CHDV at the end point
    max_duration_s: float = 15.0  # longest manoeuvre searched


def _predict(pose: Pose, path: CubicPath | None, a: float, params: PlannerParams) -> tuple[FloatArray, ...]:
    t = params.tau_s * np.arange(1, params.Np + 1, dtype=np.float64)
    x = pose.x_m + distance_travelled(pose.v_mps, a, t)
    v = np.maximum(pose.v_mps + a * t, 0.0)
    if path is None:
        return x, np.full(params.Np, pose.y_m), np.zeros(params.Np), v
    return x, path.y_at(x), np.arctan(path.slope_at(x)), v


def hold_lane(pose: Pose, params: PlannerParams, accel_mps2: float = 0.0) -> TcavPlan:
    """Keep lane and heading 0 at constant acceleration (the waiting TCAV: ``accel = 0``)."""
    x, y, h, v = _predict(Pose(pose.x_m, pose.y_m, pose.v_mps, 0.0), None, accel_mps2, params)
    return TcavPlan(None, accel_mps2, True, 0.0, 0.0, x, y, h, v)


def path_plan(
    pose: Pose, path: CubicPath, accel_mps2: float, params: PlannerParams, window_ok: bool = True
) -> TcavPlan:
    """Follow an existing ``path`` with a different acceleration (fallback options)."""
    x, y, h, v = _predict(pose, path, accel_mps2, params)
    remaining = max(path.end_x_m - pose.x_m, 0.0)
    t_end = time_to_travel(pose.v_mps, accel_mps2, remaining)
    return TcavPlan(path, accel_mps2, window_ok, t_end, math.nan, x, y, h, v)


def plan_lane_change(
    pose: Pose,
    y_target_m: float,
    accel_mps2: float,
    params: PlannerParams,
    fhdv1: tuple[float, float] | None = None,
    phdv1: tuple[float, float] | None = None,
    previous_end_x_m: float | None = None,
) -> TcavPlan:
    """Plan the cubic from ``pose`` to the lane centre ``y_target_m`` (Figure 5).

    ``fhdv1``/``phdv1`` are the near CHDVs' ``(x [m], v [m/s])`` now; their end
    positions are predicted at constant speed. ``None`` means no window
    (aborting to an empty lane). ``previous_end_x_m`` is kept when still
    admissible.
    """
    y_e = y_target_m - pose.y_m
    tan_theta = math.tan(pose.heading_rad)
    if abs(y_e) < 1e-9 and abs(tan_theta) < 1e-9:
        plan = hold_lane(pose, params, accel_mps2)
        return TcavPlan(None, accel_mps2, True, 0.0, 0.0, plan.x_m, plan.y_m, plan.heading_rad, plan.v_mps)
    a = accel_mps2
    K = max(1, math.ceil(params.max_duration_s / params.tau_s))
    T = params.tau_s * np.arange(1, K + 1, dtype=np.float64)
    d = distance_travelled(pose.v_mps, a, T)
    if previous_end_x_m is not None and previous_end_x_m - pose.x_m > 1e-6:
        d_prev = previous_end_x_m - pose.x_m
        T = np.concatenate([[time_to_travel(pose.v_mps, a, d_prev)], T])
        d = np.concatenate([[d_prev], d])
        has_prev = True
    else:
        has_prev = False
    ok_len = d > 1e-6
    T, d = T[ok_len], d[ok_len]
    if d.size == 0:  # standing still: nothing can be planned
        plan = hold_lane(pose, params, 0.0)
        return TcavPlan(None, a, False, math.inf, math.nan, plan.x_m, plan.y_m, plan.heading_rad, plan.v_mps)
    has_prev = has_prev and bool(ok_len[0])
    peak = peak_lateral_acceleration(tan_theta, d, y_e, pose.v_mps, a)
    roll_ok = peak <= params.a_lat_max_mps2 * (1.0 + _LAT_TOL)
    end_x = pose.x_m + d
    win_ok = np.ones_like(roll_ok)
    if fhdv1 is not None:
        win_ok &= end_x >= fhdv1[0] + fhdv1[1] * T + params.end_gap_m
    if phdv1 is not None:
        win_ok &= end_x <= phdv1[0] + phdv1[1] * T - params.end_gap_m
    good = roll_ok & win_ok
    if has_prev and good[0]:
        i, window_ok = 0, True
    elif np.any(good):
        i, window_ok = int(np.argmax(good)), True
    else:
        window_ok = False
        if has_prev and roll_ok[0]:
            i = 0
        elif np.any(roll_ok):
            i = int(np.argmax(roll_ok))
        else:
            i = int(np.argmin(peak))
    c1, c2, c3 = cubic_coefficients(tan_theta, float(d[i]), y_e)
    path = CubicPath(pose.x_m, pose.y_m, float(d[i]), y_target_m, c1, c2, c3)
    x, y, h, v = _predict(pose, path, a, params)
    return TcavPlan(path, a, window_ok, float(T[i]), float(peak[i]), x, y, h, v)


def advance(pose: Pose, path: CubicPath | None, accel_mps2: float, tau_s: float) -> Pose:
    """Move the TCAV one step along ``path`` (or straight) at ``accel_mps2``; speed stays >= 0."""
    a = max(accel_mps2, -pose.v_mps / tau_s)
    x = pose.x_m + pose.v_mps * tau_s + 0.5 * a * tau_s * tau_s
    v = max(pose.v_mps + a * tau_s, 0.0)
    if path is None:
        return Pose(x, pose.y_m, v, 0.0)
    xs = np.array([x])
    return Pose(x, float(path.y_at(xs)[0]), v, float(np.arctan(path.slope_at(xs))[0]))
