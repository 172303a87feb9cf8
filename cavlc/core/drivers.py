r"""The human drivers of the CHDVs: what each does with the controller's advice; batched over runs.

A CHDV is a car driven by a human who receives the MPC's input as advice
(V2V) and keeps himself safe. The paper supports the reading: "human drivers'
compliance will affect the performance of the control framework", and "the
human driver in the CHDVs will not accept a certain threshold level of sharp
change in speed". Per step, for each CHDV, from the advised input
:math:`u_a` (``docs/model.md`` 3.18):

1. **compliance** :math:`c` (``profile.compliance``): the driver applies
   :math:`u = u_o + c\,(u_a - u_o)`, where :math:`u_o` is his own
   car-following input toward the vehicle ahead in his lane, the Intelligent
   Driver Model (:func:`idm_acceleration`) at the traffic's time gap, with the
   desired speed that makes his initial state an equilibrium
   (:func:`equilibrium_speed`); :math:`c = 1` applies the advice as it is;
2. **comfort**: no more than ``comfort_accel`` in magnitude, and no more than
   ``comfort_jerk`` times the step away from his last input, except when the
   advice is an emergency (the relaxation ladder's fallback input, level 3:
   no QP had a solution), which he follows past his comfort as a driver
   brakes hard when he must;
3. **execution noise**: plus a seeded :math:`N(0, \sigma^2)` error
   (``execution_noise``), drawn from each run's own stream;
4. **safety** (``keeps_safe``): whatever 1-3 gave, once keeping out of the
   buffer circle of the vehicle ahead (as if it held its speed, the gap seen
   ``reaction_time`` late: :func:`needed_braking`) needs at least his
   comfortable deceleration (``drivers.decel``), he brakes at that
   deceleration, up to ``limits.d_max``;
5. the physical range ``[limits.d_max, limits.a_max]``.

With a profile's defaults (``compliance = 1``, no comfort limits, no noise,
``keeps_safe = false``) the advice is the applied input, bit for bit: the
first release's reading, in which the controller's input is the car's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cavlc.core.arrays import BoolArray, FloatArray
from cavlc.core.config import CooperationProfile, Drivers


@dataclass
class DriverTable:
    """The driver settings of each run's CHDVs, ``(B, 4)`` in ROLES order (``inf``: no comfort limit)."""

    compliance: FloatArray
    keeps_safe: BoolArray
    reaction_s: FloatArray
    noise_mps2: FloatArray
    comfort_accel_mps2: FloatArray
    comfort_jerk_mps3: FloatArray

    @staticmethod
    def empty(B: int) -> DriverTable:
        ones, zeros, inf = np.ones((B, 4)), np.zeros((B, 4)), np.full((B, 4), np.inf)
        return DriverTable(ones, np.zeros((B, 4), dtype=bool), zeros, zeros.copy(), inf, inf.copy())

    def set(self, i: int, r: int, p: CooperationProfile) -> None:
        """Run ``i``'s CHDV of role index ``r`` is driven as profile ``p`` says."""
        self.compliance[i, r], self.keeps_safe[i, r] = p.compliance, p.keeps_safe
        self.reaction_s[i, r], self.noise_mps2[i, r] = p.reaction_time_s, p.execution_noise_mps2
        self.comfort_accel_mps2[i, r] = np.inf if p.comfort_accel_mps2 is None else p.comfort_accel_mps2
        self.comfort_jerk_mps3[i, r] = np.inf if p.comfort_jerk_mps3 is None else p.comfort_jerk_mps3


def is_human(p: CooperationProfile) -> bool:
    """Whether a profile's driver does more than apply the advice as it is."""
    comfort = p.comfort_accel_mps2 is not None or p.comfort_jerk_mps3 is not None
    return p.compliance != 1.0 or p.keeps_safe or p.execution_noise_mps2 > 0.0 or comfort


#: The largest desired speed an equilibrium start gives a driver, over his initial speed.
MAX_DESIRED_RATIO = 1.5


def desired_gap(v: FloatArray, closing: FloatArray, p: Drivers, time_gap_s: FloatArray) -> FloatArray:
    """The IDM's desired bumper gap :math:`s^*` [m] (:func:`idm_acceleration`)."""
    out: FloatArray = p.jam_distance_m + np.maximum(
        0.0, v * time_gap_s + v * closing / (2.0 * np.sqrt(p.accel_mps2 * p.decel_mps2))
    )
    return out


def equilibrium_speed(v: FloatArray, gap: FloatArray, p: Drivers, time_gap_s: FloatArray) -> FloatArray:
    r"""The desired speed :math:`v_0` [m/s] at which the IDM holds speed ``v`` at bumper gap ``gap`` (no
    closing): :math:`v_0 = v\,(1 - (s^*/s)^2)^{-1/\delta}`; where no such speed is within
    :data:`MAX_DESIRED_RATIO` times ``v`` (the gap at or under :math:`s^*`), that bound; ``v`` with no
    vehicle ahead."""
    ratio = np.where(np.isfinite(gap), (desired_gap(v, 0.0 * v, p, time_gap_s) / np.maximum(gap, 1e-3)) ** 2, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        v0 = v / np.power(np.maximum(1.0 - ratio, 1e-12), 1.0 / p.exponent)
    out: FloatArray = np.minimum(np.where(ratio < 1.0, v0, np.inf), MAX_DESIRED_RATIO * v)
    return out


def idm_acceleration(
    v: FloatArray, v0: FloatArray, gap: FloatArray, closing: FloatArray, p: Drivers, time_gap_s: FloatArray
) -> FloatArray:
    r"""The Intelligent Driver Model (Treiber, Hennecke, Helbing 2000), elementwise [m/s^2]:

    .. math::

        a\left[1 - (v / v_0)^\delta - (s^* / s)^2\right],\quad
        s^* = s_0 + v T + \frac{v\,\Delta v}{2\sqrt{a b}}

    with ``gap`` the bumper gap :math:`s` (``inf``: no vehicle ahead),
    ``closing`` :math:`\Delta v`, how much faster the vehicle is than the one ahead, and
    ``time_gap_s`` :math:`T` (per run: the traffic's, unless ``drivers.time_gap`` says otherwise).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        free = 1.0 - np.power(np.maximum(v, 0.0) / np.maximum(v0, 1e-3), p.exponent)
        wanted = desired_gap(v, closing, p, time_gap_s)
        interaction = np.where(np.isfinite(gap), (wanted / np.maximum(gap, 1e-3)) ** 2, 0.0)
    out: FloatArray = p.accel_mps2 * (free - interaction)
    return out


def needed_braking(
    room_m: FloatArray, closing_mps: FloatArray, reaction_s: FloatArray,
    leader_slows_mps: FloatArray | float = 0.0, leader_decel_mps2: FloatArray | float = np.inf,
) -> FloatArray:  # fmt: skip
    r"""Deceleration [m/s^2, >= 0] that keeps a driver out of ``room_m`` (the centre gap left before the buffer
    circles touch) until he has the speed the vehicle ahead is heading for, the gap seen ``reaction_s``
    :math:`t_r` late (he holds his speed that long).

    The vehicle ahead brakes on at ``leader_decel_mps2`` :math:`b_l` until it is ``leader_slows_mps``
    :math:`\Delta_l` slower than now (brake lights: it brakes for a slower vehicle ahead of it), then holds
    that speed; ``closing_mps`` :math:`\Delta` is how much faster the driver is than that final speed. The
    gap is smallest where the speeds meet (docs/model.md 3.18): after the leader has finished braking,

    .. math::

        b_1 = \frac{\Delta^2}{2\,(d + \Delta_l^2 / (2 b_l) - \Delta\,t_r)},

    or, if with :math:`b_2` they meet while it still brakes (:math:`u_0 = \Delta - \Delta_l`, the
    closing speed now, :math:`u_1 = u_0 + b_l t_r` once he reacts),

    .. math::

        b_2 = b_l + \frac{u_1^2}{2\,(d - u_0 t_r - b_l t_r^2 / 2)} ;

    the larger of :math:`b_1` and a valid :math:`b_2`. For a leader holding speed (:math:`\Delta_l = 0`)
    this is ``dv^2 / (2 (room - dv t_r))``; 0 when not closing, ``inf`` when there is no room left."""
    dv = np.maximum(closing_mps, 0.0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        slows = np.maximum(np.asarray(leader_slows_mps, dtype=np.float64), 0.0)
        b_l = np.asarray(leader_decel_mps2, dtype=np.float64)
        braking = slows > 0.0
        credit = np.where(braking, slows * slows / (2.0 * b_l), 0.0)
        room = room_m + credit - dv * reaction_s
        b1 = np.where(dv <= 0.0, 0.0, np.where(room > 0.0, dv * dv / (2.0 * room), np.inf))
        t_b = np.where(braking, slows / b_l, 0.0)  # when the leader has finished braking [s]
        u0 = dv - slows
        u1 = u0 + b_l * reaction_s
        left = room_m - u0 * reaction_s - 0.5 * b_l * reaction_s**2
        b2 = np.where(left > 0.0, b_l + u1 * u1 / (2.0 * left), np.inf)
        meet = reaction_s + u1 / (b2 - b_l)
        valid = braking & (reaction_s < t_b) & (u1 > 0.0) & (dv > 0.0) & ((left <= 0.0) | (meet <= t_b))
        out: FloatArray = np.where(valid, np.maximum(b1, b2), b1)
    return out


def advice_for(planned: FloatArray, own: FloatArray, compliance: FloatArray) -> FloatArray:
    r"""The advice :math:`u_a = u_o + (u - u_o) / c` that makes a driver of compliance :math:`c` apply
    ``planned`` :math:`u` (step 1 inverted; ``own`` :math:`u_o`): the MPC plans the input he applies
    (``docs/model.md`` 3.20). Where :math:`c = 1` the planned input itself; where :math:`c = 0` nothing he
    is advised changes what he does, and the advice is the planned input (his own)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        out: FloatArray = np.where(
            (compliance == 1.0) | (compliance == 0.0), planned, own + (planned - own) / compliance
        )
    return out


def safety_cap(safe_braking: FloatArray, keeps_safe: BoolArray, comfortable_mps2: float, d_max: float) -> FloatArray:
    """The highest input a driver's safety layer (step 4) lets him apply [m/s^2]: where he keeps safe and
    keeping out of the buffer of the vehicle ahead needs at least his comfortable deceleration, minus that
    deceleration (down to ``d_max``); ``inf`` elsewhere."""
    out: FloatArray = np.where(
        keeps_safe & (safe_braking >= comfortable_mps2), -np.minimum(safe_braking, -d_max), np.inf
    )
    return out


@dataclass(frozen=True)
class Prediction:
    """What a CHDV's MPC knows of his driver, per run (``docs/model.md`` 3.20): his ``compliance``, his own
    input ``own`` [m/s^2] (step 1), whether he ``keeps_safe``, and the input his safety layer caps him at
    now, ``cap`` [m/s^2] (step 4; ``inf``: none), held for ``cap_s`` [s] (until he has matched the speed of
    the vehicle ahead)."""

    compliance: FloatArray
    own: FloatArray
    keeps_safe: BoolArray
    cap: FloatArray
    cap_s: FloatArray

    def take(self, rows: NDArray[np.int64]) -> Prediction:
        """The prediction of the runs at positions ``rows``."""
        return Prediction(
            self.compliance[rows], self.own[rows], self.keeps_safe[rows], self.cap[rows], self.cap_s[rows]
        )

    def role(self, r: int) -> Prediction:
        """The prediction of the CHDVs of role index ``r`` (columns of ``(k, 4)`` arrays)."""
        return Prediction(
            self.compliance[:, r], self.own[:, r], self.keeps_safe[:, r], self.cap[:, r], self.cap_s[:, r]
        )

    @property
    def more_than_advice(self) -> BoolArray:
        """Where a driver does more than apply the advice within his range (he complies in part, or keeps
        safe): his QP's box is the physical range and its input rows are what he applies."""
        out: BoolArray = (self.compliance != 1.0) | self.keeps_safe
        return out


@dataclass
class Applied:
    """What the drivers applied, ``(k, 4)``, and where their comfort or safety decided it."""

    u: FloatArray
    comfort: BoolArray
    safety: BoolArray


def apply(
    advised: FloatArray, own: FloatArray | None, last: FloatArray, table: DriverTable, rows: NDArray[np.int64],
    noise: FloatArray | None, cap: FloatArray | None, limits: tuple[float, float], tau_s: float,
    emergency: BoolArray | None = None,
) -> Applied:  # fmt: skip
    """Steps 1-5 of the module docstring for the runs ``rows`` of ``table``: ``advised`` and ``last`` (the
    input applied last step) are ``(k, 4)``; ``own`` the drivers' own inputs (``None``: all comply fully),
    ``noise`` standard normal draws (``None``: none), ``cap`` the safety layer's :func:`safety_cap`
    (``None``: nobody keeps safe). Where ``emergency`` (``(k, 4)``; ``None``: nowhere) his comfort does
    not limit the advice."""
    c = table.compliance[rows]
    u = advised.copy() if own is None else np.where(c == 1.0, advised, own + c * (advised - own))
    wanted = u
    comfort_a, comfort_j = table.comfort_accel_mps2[rows], table.comfort_jerk_mps3[rows] * tau_s
    u = np.clip(u, -comfort_a, comfort_a)
    u = np.clip(u, last - comfort_j, last + comfort_j)
    if emergency is not None:
        u = np.where(emergency, wanted, u)
    comfort = u != wanted
    if noise is not None:
        u = u + table.noise_mps2[rows] * noise
    safety = np.zeros_like(comfort)
    if cap is not None:
        safety = u > cap
        u = np.where(safety, cap, u)
    u = np.clip(u, limits[0], limits[1])
    return Applied(u, comfort, safety)
