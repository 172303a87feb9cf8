r"""The TCAV's lane-change planner (eqs. 1-3, Figure 5), replanned every step; batched over runs.

Every function takes arrays over the runs of a batch (shape ``(k,)``, or
``(k, n)`` over candidates or predicted steps); a single run is ``k = 1``.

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

End point. The end time is searched on the grid :math:`T = k\tau` up to
:data:`MAX_MANOEUVRE_S`; the end point must satisfy the rollover bound and
lie in the window ``(e_FHDV1 + gap, e_PHDV1 - gap)`` of the near CHDVs'
predicted end positions (constant speed). The previous end point is kept
while it stays admissible (no recomputation jitter).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from cavlc.core import dynamics
from cavlc.core.arrays import BoolArray, FloatArray, IntArray, take

#: Relative tolerance on the lateral-acceleration bound.
LAT_TOL = 1e-9
#: Longest manoeuvre the end-point search considers [s].
MAX_MANOEUVRE_S = 15.0
#: Shortest path the planner accepts [m] (a shorter one is no path: the TCAV is there, or standing).
MIN_LENGTH_M = 1e-6


@dataclass(frozen=True)
class PlannerParams:
    tau_s: float
    Np: int
    a_lat_max_mps2: float  # a_s^r
    end_gap_m: float  # required centre-to-centre gap to each near CHDV at the end point
    max_duration_s: float = MAX_MANOEUVRE_S

    @property
    def horizon_s(self) -> FloatArray:
        """The predicted steps' times ``k tau``, ``k = 1..Np`` [s]: the one time grid of the MPCs."""
        return horizon_times(self.tau_s, self.Np)

    @property
    def end_times_s(self) -> FloatArray:
        """The candidate end times ``k tau`` up to ``max_duration_s`` [s]."""
        return horizon_times(self.tau_s, max(1, math.ceil(self.max_duration_s / self.tau_s)))


def horizon_times(tau_s: float, n: int) -> FloatArray:
    """``tau * (1, 2, ..., n)`` [s]."""
    return tau_s * np.arange(1, n + 1, dtype=np.float64)


@dataclass(frozen=True)
class Window:
    """The near CHDVs now (position [m], speed [m/s]); the end point must fit between their predictions."""

    fhdv1_x_m: FloatArray
    fhdv1_v_mps: FloatArray
    phdv1_x_m: FloatArray
    phdv1_v_mps: FloatArray


@dataclass
class Plans:
    """The TCAV's plans of ``k`` runs at one step and their predictions over ``k = 1..Np``.

    A run without a path (``has_path`` false) keeps its lane: waiting,
    cruising, or standing; its path coefficients are meaningless.
    ``window_ok``: an end point exists that is rollover-free and inside the
    near CHDVs' window (the planner's half of the feasibility test).
    """

    has_path: BoolArray
    x0: FloatArray  # path start [m]
    y0: FloatArray
    length: FloatArray  # x_e [m]
    y_end: FloatArray
    c1: FloatArray
    c2: FloatArray
    c3: FloatArray
    accel: FloatArray  # the TCAV's longitudinal acceleration [m/s^2]
    window_ok: BoolArray
    x: FloatArray  # (k, Np) predicted [m]
    y: FloatArray
    v: FloatArray  # [m/s]

    @property
    def end_x(self) -> FloatArray:
        return self.x0 + self.length

    def y_at(self, xq: FloatArray) -> FloatArray:
        """``y`` on each run's cubic at ``xq`` (shape ``(k, n)``); the end value past the end."""
        rel = xq - self.x0[:, None]
        s = np.clip(rel, 0.0, self.length[:, None])
        y = self.y0[:, None] + s * (self.c1[:, None] + s * (self.c2[:, None] + s * self.c3[:, None]))
        out: FloatArray = np.where(rel >= self.length[:, None], self.y_end[:, None], y)
        return out

    def slope_at(self, xq: FloatArray) -> FloatArray:
        rel = xq - self.x0[:, None]
        s = np.clip(rel, 0.0, self.length[:, None])
        d = self.c1[:, None] + s * (2.0 * self.c2[:, None] + 3.0 * self.c3[:, None] * s)
        out: FloatArray = np.where(rel >= self.length[:, None], 0.0, d)
        return out


def distance_travelled(v0: FloatArray, a: FloatArray, t: FloatArray) -> FloatArray:
    """Distance [m] after ``t`` at constant acceleration, the speed never going below 0 (broadcast)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t = np.where(a < 0.0, np.minimum(t, v0 / -a), t)
        out: FloatArray = v0 * t + 0.5 * a * t * t
    return out


def time_to_travel(v0: FloatArray, a: FloatArray, d: FloatArray) -> FloatArray:
    """Time [s] to cover ``d`` >= 0 from speed ``v0`` >= 0 at constant acceleration (inf if never reached).

    The root of ``v0 t + a t^2 / 2 = d``, written ``2 d / (v0 + sqrt(v0^2 + 2 a d))`` so that it does not
    cancel as ``a`` goes to 0 (where it tends to ``d / v0``).
    """
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        disc = v0 * v0 + 2.0 * a * d
        t = np.where(disc < 0.0, np.inf, 2.0 * d / (v0 + np.sqrt(np.maximum(disc, 0.0))))
    out: FloatArray = np.where(d <= 0.0, 0.0, np.where(np.isnan(t), np.inf, t))
    return out


def cubic_coefficients(tan_theta: FloatArray, x_e: FloatArray, y_e: FloatArray) -> tuple[FloatArray, ...]:
    """``(c1, c2, c3)`` of ``y = c1 x + c2 x^2 + c3 x^3`` meeting the four boundary conditions (eq. 1)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        c2 = (3.0 * y_e - 2.0 * x_e * tan_theta) / x_e**2
        c3 = (x_e * tan_theta - 2.0 * y_e) / x_e**3
    return np.asarray(tan_theta, dtype=np.float64), c2, c3


def rollover_free_length(speed_mps: FloatArray, y_e_m: FloatArray, a_lat_mps2: float) -> FloatArray:
    """Eq. 2 simplified: ``x_f = u sqrt(6 |y_e| / a_s^r)`` [m] (straight start, constant speed ``u``)."""
    out: FloatArray = speed_mps * np.sqrt(6.0 * np.abs(y_e_m) / a_lat_mps2)
    return out


def lane_change_acceleration(
    speed_mps: FloatArray, y_e_m: FloatArray, a_lat_mps2: float, tau_s: float, a_cap_mps2: float
) -> FloatArray:
    """Eq. 3 capped: ``min(2 (x_f - u tau) / tau^2, a_max^L)`` with ``x_f`` of eq. 2 [m/s^2].

    Eq. 3 asks for the acceleration that covers the rollover-free length in
    one step, thousands of m/s^2 at highway speeds: the cap ``a_max^L``
    always binds unless the TCAV is nearly standing. Evaluated while the
    TCAV waits, from its lane centre (re-evaluating it as ``y_e`` shrinks
    would turn it into hard braking near the end).
    """
    x_f = rollover_free_length(speed_mps, y_e_m, a_lat_mps2)
    out: FloatArray = np.minimum(2.0 * (x_f - speed_mps * tau_s) / tau_s**2, a_cap_mps2)
    return out


def peak_lateral_acceleration(
    tan_theta: FloatArray, x_e: FloatArray, y_e: FloatArray, v0: FloatArray, a: FloatArray
) -> FloatArray:
    r"""Peak :math:`|\ddot y|` [m/s^2] along the cubic to ``(x_e, y_e)`` driven at ``v0 + a t`` (broadcast).

    With :math:`v^2 = v_0^2 + 2 a x`, :math:`\ddot y = y''(x) v^2 + y'(x) a`
    is a quadratic in ``x``, so its peak is at an end or at the vertex of the
    part actually driven: up to ``x_e``, or up to where a braking TCAV stops
    if that comes first (it never drives the rest).
    """
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        c1, c2, c3 = cubic_coefficients(tan_theta, x_e, y_e)
        beta = 6.0 * c3 * v0**2 + 6.0 * a * c2
        gamma = 15.0 * a * c3
        x_hi = np.where(a >= 0.0, x_e, np.minimum(x_e, v0**2 / (-2.0 * a)))
        vertex = np.where(np.abs(gamma) > 1e-15, -beta / (2.0 * gamma), 0.0)
        best = np.zeros_like(x_hi)
        for p in (np.zeros_like(x_hi), x_hi, np.clip(vertex, 0.0, x_hi)):
            ypp = 2.0 * c2 + 6.0 * c3 * p
            yp = c1 + 2.0 * c2 * p + 3.0 * c3 * p**2
            v2 = np.maximum(v0**2 + 2.0 * a * p, 0.0)
            best = np.maximum(best, np.abs(ypp * v2 + yp * a))
    return best


def _predict(x: FloatArray, v0: FloatArray, a: FloatArray, params: PlannerParams) -> tuple[FloatArray, FloatArray]:
    t = params.horizon_s
    xs: FloatArray = x[:, None] + distance_travelled(v0[:, None], a[:, None], t)
    vs: FloatArray = np.maximum(v0[:, None] + a[:, None] * t, 0.0)
    return xs, vs


def hold_lane(x: FloatArray, y: FloatArray, v: FloatArray, accel: FloatArray, params: PlannerParams) -> Plans:
    """Keep lane and heading 0 at constant acceleration (the waiting TCAV: ``accel = 0``)."""
    xs, vs = _predict(x, v, accel, params)
    k = len(x)
    ys = np.repeat(y[:, None], params.Np, axis=1)
    x0, y0, length, y_end, c1, c2, c3 = (np.zeros(k) for _ in range(7))  # no path: arrays of their own
    return Plans(
        np.zeros(k, dtype=bool), x0, y0, length, y_end, c1, c2, c3, accel.copy(), np.ones(k, dtype=bool), xs, ys, vs
    )


def follow_path(x: FloatArray, v: FloatArray, paths: Plans, accel: FloatArray, params: PlannerParams) -> Plans:
    """Keep the paths of ``paths`` and drive them at ``accel`` instead (the TCAV's fallback options)."""
    xs, vs = _predict(x, v, accel, params)
    k = len(x)
    p = dataclasses.replace(
        paths, has_path=np.ones(k, dtype=bool), accel=accel.copy(), window_ok=np.ones(k, dtype=bool)
    )
    p.x, p.y, p.v = xs, p.y_at(xs), vs
    return p


def _candidates(
    x: FloatArray,
    tan: FloatArray,
    y_e: FloatArray,
    v0: FloatArray,
    a: FloatArray,
    d: FloatArray,
    T: FloatArray,
    window: Window | None,
    params: PlannerParams,
) -> tuple[BoolArray, BoolArray, FloatArray]:
    """Per run and candidate end point (``d`` ahead, reached at ``T``; ``(k, n)``): rollover-free and in
    the window (``good``), rollover-free (``roll_ok``), and the peak lateral acceleration."""
    peak = peak_lateral_acceleration(tan[:, None], d, y_e[:, None], v0[:, None], a[:, None])
    roll_ok = peak <= params.a_lat_max_mps2 * (1.0 + LAT_TOL)
    if window is None:
        return roll_ok, roll_ok, peak
    end_x = x[:, None] + d
    gap = params.end_gap_m
    with np.errstate(invalid="ignore"):  # a standing CHDV at an end time never reached: 0 * inf (not in the window)
        win_ok = (end_x >= window.fhdv1_x_m[:, None] + window.fhdv1_v_mps[:, None] * T + gap) & (
            end_x <= window.phdv1_x_m[:, None] + window.phdv1_v_mps[:, None] * T - gap
        )
    return roll_ok & win_ok, roll_ok, peak


def _end_points(
    x: FloatArray,
    tan: FloatArray,
    y_e: FloatArray,
    v0: FloatArray,
    a: FloatArray,
    prev_end: FloatArray,
    window: Window | None,
    params: PlannerParams,
) -> tuple[FloatArray, BoolArray, BoolArray]:
    """Each run's path length ``x_e``, whether it fits the window, and whether any candidate exists.

    The kept end point (``prev_end``; NaN: none) first, where it is still
    good; else the first good point of the grid; else the first
    rollover-free one; else the gentlest.
    """
    k = len(x)
    L, window_ok, any_valid = np.zeros(k), np.zeros(k, dtype=bool), np.zeros(k, dtype=bool)
    with np.errstate(invalid="ignore"):
        d_prev = np.where(np.isnan(prev_end), 0.0, prev_end - x)
    has_prev = d_prev > MIN_LENGTH_M
    t_prev = time_to_travel(v0, a, d_prev)
    rest = np.arange(k)
    if has_prev.any():
        sub = (x, tan, y_e, v0, a)
        good0 = has_prev & _candidates(*sub, d_prev[:, None], t_prev[:, None], window, params)[0][:, 0]
        L[good0], window_ok[good0], any_valid[good0] = d_prev[good0], True, True
        rest = np.flatnonzero(~good0)
    if rest.size:
        T_grid = params.end_times_s
        d = distance_travelled(v0[rest, None], a[rest, None], T_grid[None, :])
        d = np.concatenate([d_prev[rest, None], d], axis=1)  # column 0: the kept end point (if any)
        T = np.concatenate([t_prev[rest, None], np.broadcast_to(T_grid, (rest.size, T_grid.size))], axis=1)
        valid = d > MIN_LENGTH_M
        valid[:, 0] &= has_prev[rest]
        w = None if window is None else take(window, rest)
        r = (x[rest], tan[rest], y_e[rest], v0[rest], a[rest])
        good, roll_ok, peak = _candidates(*r, np.where(valid, d, 1.0), T, w, params)
        good &= valid
        roll_ok &= valid
        any_good, any_roll = good.any(axis=1), roll_ok.any(axis=1)
        choice = np.where(any_good, np.argmax(good, axis=1), np.where(any_roll, np.argmax(roll_ok, axis=1), 0))
        gentlest = np.argmin(np.where(valid, peak, np.inf), axis=1)
        choice = np.where(any_good | any_roll, choice, gentlest)
        L[rest] = d[np.arange(rest.size), choice]
        window_ok[rest], any_valid[rest] = any_good, valid.any(axis=1)
    return L, window_ok, any_valid


def plan_lane_change(
    x: FloatArray,
    y: FloatArray,
    v: FloatArray,
    heading: FloatArray,
    y_target: FloatArray,
    accel: FloatArray,
    params: PlannerParams,
    window: Window | None,
    prev_end: FloatArray,
) -> Plans:
    """Plan each run's cubic from its pose to the lane centre ``y_target`` (Figure 5).

    ``window``: the near CHDVs now (``None``: no window, as when aborting
    to the lane the TCAV came from). ``prev_end``: the end point to keep
    while still admissible (NaN: none). A run already at its target
    (centred, straight) holds its lane at ``accel``; one that cannot move
    (no candidate ahead: standing) holds its lane at 0, ``accel`` kept.
    """
    y_e = y_target - y
    tan = np.tan(heading)
    L, window_ok, any_valid = _end_points(x, tan, y_e, v, accel, prev_end, window, params)
    c1, c2, c3 = cubic_coefficients(tan, L, y_e)
    straight = (np.abs(y_e) < 1e-9) & (np.abs(tan) < 1e-9)
    standing = ~any_valid & ~straight
    has_path = ~straight & ~standing
    xs, vs = _predict(x, v, accel, params)
    plans = Plans(has_path, x, y, L, y_target, c1, c2, c3, accel.copy(), window_ok | straight, xs, xs, vs)
    with np.errstate(invalid="ignore", over="ignore"):  # rows without a path have no coefficients
        plans.y = np.where(has_path[:, None], plans.y_at(xs), y[:, None])
    if standing.any():
        still_x, still_v = _predict(x[standing], v[standing], np.zeros(int(standing.sum())), params)
        plans.x[standing], plans.v[standing] = still_x, still_v
    return plans


def advance(
    x: FloatArray, y: FloatArray, v: FloatArray, plans: Plans, on_path: BoolArray, tau_s: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Move each TCAV one step at its plan's acceleration, along its path where ``on_path`` (else straight,
    heading 0); the speed never goes below 0. Returns ``(x, y, v, heading)``."""
    a = np.maximum(plans.accel, -v / tau_s)  # a braking TCAV stops within the step, it does not reverse
    x_new, v_new = dynamics.advance(x, v, a, tau_s)
    v_new = np.maximum(v_new, 0.0)
    y_new, heading = y.copy(), np.zeros(len(x))
    rows: IntArray = np.flatnonzero(on_path)
    if rows.size:
        p = take(plans, rows)
        xq = x_new[rows, None]
        y_new[rows] = p.y_at(xq)[:, 0]
        heading[rows] = np.arctan(p.slope_at(xq)[:, 0])
    return x_new, y_new, v_new, heading
