"""Scenario configuration: a tree of frozen, typed dataclasses in SI units.

This module is pure: it knows nothing of YAML, JSON Schema or files. The
loader (:mod:`cavlc.scenario`) builds these objects from a validated YAML
document; everything downstream (planner, MPC, closed loop, experiments)
reads only these objects.

Naming convention, relied on by the loader and the dumper: a physical field
ends with its SI unit, and its YAML key is the field name without that
suffix unless the field's metadata gives ``key``:

=========  ============  ======================
suffix     quantity      unit
=========  ============  ======================
``_m``     length        metre
``_s``     duration      second
``_mps``   speed         metre per second
``_mps2``  acceleration  metre per second squared
``_mps3``  jerk          metre per second cubed
=========  ============  ======================

Defaults are the paper's values (Du et al., TRB 2021, section IV) where the
paper gives one; the others are documented in ``docs/model.md`` and marked
"not in the paper" below.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

#: CHDV roles on a target lane, ordered from rear to front along the lane
#: (``FHDV2 < FHDV1 < gap for the TCAV < PHDV1 < PHDV2``).
ROLES: tuple[str, ...] = ("FHDV2", "FHDV1", "PHDV1", "PHDV2")
Role = Literal["FHDV2", "FHDV1", "PHDV1", "PHDV2"]

#: Names of the two cooperation profiles every scenario has.
BUILTIN_PROFILES: tuple[str, ...] = ("active", "inactive")

#: Outcomes a sweep can report (see ``docs/scenarios.md``).
OUTCOMES: tuple[str, ...] = (
    "feasible_first_try",
    "feasible_within_wait",
    "completed",
    "failed",
    "waiting_time",
    "lane_change_duration",
    "total_time",
    "min_center_distance",
    "max_abs_jerk",
    "solver_failures",
)


def _key(name: str) -> dict[str, str]:
    """Field metadata naming the YAML key when it is not the field name less its unit."""
    return {"key": name}


@dataclass(frozen=True)
class Road:
    """A straight multi-lane road; lane 0 is the TCAV's starting lane."""

    lanes: int = 3
    lane_width_m: float = 3.7  # l_w [m]

    def lane_center_y_m(self, lane: Any) -> Any:
        """Lateral position of lane ``lane``'s centre [m] (an int, or an array of them): ``lane * l_w``."""
        return lane * self.lane_width_m


@dataclass(frozen=True)
class Timing:
    """Discretisation and horizons.

    ``step_s`` is the paper's tau; ``prediction_horizon`` is Np and
    ``control_horizon`` is Nc (paper: Np = Nc + 1, the last input held).
    """

    step_s: float = 0.2  # tau [s]
    prediction_horizon: int = 5  # Np [steps]
    control_horizon: int = 4  # Nc [steps]
    max_wait_s: float = 4.0  # waiting limit per lane change [s]: the paper's "20 time steps" (docs/model.md)
    max_time_s: float = 30.0  # simulated time limit for the whole sequence [s]; not in the paper


@dataclass(frozen=True)
class VehicleGeometry:
    """Geometry shared by every vehicle."""

    length_m: float = 4.0  # l_v [m]
    width_m: float = 1.8  # [m]; not in the paper
    buffer_radius_m: float = 3.0  # l_r, R [m]


@dataclass(frozen=True)
class Limits:
    """Input limits (eqs. 11, 17), the TCAV's longitudinal cap and the rollover bound."""

    d_max_mps2: float = -5.08  # d_max, maximum deceleration (negative) [m/s^2]
    a_max_mps2: float = 5.08  # a_max [m/s^2]
    a_max_lane_change_mps2: float = 3.024  # a_max^L, TCAV cap during a lane change [m/s^2]
    a_lat_max_mps2: float = 6.958  # a_s^r, lateral acceleration bound (eq. 2) [m/s^2]


@dataclass(frozen=True)
class Safety:
    """Hard longitudinal gaps, centre to centre."""

    l1_m: float = 5.0  # TCAV <-> near CHDV [m]
    l2_m: float = 10.0  # near CHDV <-> far CHDV [m]


@dataclass(frozen=True)
class SafetyMeasures:
    """Thresholds of the surrogate safety measures (:mod:`cavlc.core.ssm`, ``docs/model.md`` 8):
    a value past its threshold is a conflict. The defaults are the SUMO SSM device's
    (``device.ssm.thresholds``, https://sumo.dlr.de/docs/Simulation/Output/SSM_Device.html);
    they are not in the paper and do not change a run, only what its summary and rows count."""

    ttc_s: float = 3.0  # time to collision below it [s] (SUMO: TTC < 3.0 s)
    thw_s: float = 0.5  # time headway below it [s] (SUMO's TGAP: < 0.5 s)
    drac_mps2: float = 3.0  # deceleration rate to avoid a crash above it [m/s^2] (SUMO: DRAC > 3.0 m/s^2)
    pet_s: float = 2.0  # post-encroachment time at a merge below it [s] (SUMO: PET < 2.0 s)


@dataclass(frozen=True)
class Weights:
    """MPC weights of J1 (eq. 9) and J2 (eq. 15)."""

    q_tracking: float = field(default=10.0, metadata=_key("Q"))  # Q
    r_input: float = field(default=10.0, metadata=_key("R"))  # R
    p_slack: float = field(default=15.0, metadata=_key("P"))  # P, default slack weight
    jerk: float = 1.0  # weight of u' C u (eq. 12-1); not in the paper


@dataclass(frozen=True)
class CooperationProfile:
    """What a CHDV's cooperation level changes in its MPC.

    ``velocity``: ``"hard"`` keeps the velocity constraints (13-1..14-2)
    strict at every step; ``"soft"`` relaxes them with a slack delta >= 0
    over steps 1..Nc (weighted by ``slack_weight``) and keeps them hard at Np.
    ``d_max_mps2``/``a_max_mps2`` narrow the input range of eq. 11/17.
    """

    name: str
    velocity: Literal["hard", "soft"] = "hard"
    d_max_mps2: float = -5.08  # [m/s^2]
    a_max_mps2: float = 5.08  # [m/s^2]
    slack_weight: float = 15.0  # P for this profile
    # the human who drives the CHDV (docs/model.md 3.18; cavlc.core.drivers). The defaults are the
    # plausible preset's (cavlc.experiments.readings): he keeps safe, seeing the gap 1 s late, and takes
    # at most ISO 15622's 2.5 m/s^3 from the advice. The first release's reading (the advice is the
    # car's input): keeps_safe false, reaction_time 0, comfort_jerk null (preset paper-literal).
    compliance: float = 1.0  # share of the advised input applied, beside his own car-following input
    keeps_safe: bool = True  # the safety layer: brakes up to limits.d_max for the vehicle ahead and its buffer
    reaction_time_s: float = 1.0  # [s] how late the safety layer sees the gap closing
    execution_noise_mps2: float = 0.0  # [m/s^2] standard deviation of a seeded error in the applied input
    comfort_accel_mps2: float | None = None  # [m/s^2] largest |input| he takes from the advice (None: any)
    comfort_jerk_mps3: float | None = 2.5  # [m/s^3] largest change of his input per second (None: any)


#: Half-width of the inactive profile's input range [m/s^2]: the advice an inactive driver takes,
#: around cruising. Not in the paper: calibrated (cavlc.experiments.calibration.CALIBRATED; the
#: first release's 1.15625 was fitted in traffic no road carries).
INACTIVE_RANGE_MPS2 = 0.25


def builtin_profiles(limits: Limits | None = None, p_slack: float = 15.0) -> tuple[CooperationProfile, ...]:
    """The ``active`` and ``inactive`` profiles a scenario starts from.

    ``active`` uses the full input range of ``limits`` and hard velocity
    constraints; ``inactive`` soft velocity constraints and the range
    +-``INACTIVE_RANGE_MPS2`` (inside ``limits``). The inactive range is not
    given in the paper: it is a calibrated free parameter (``docs/model.md``).
    Both take the slack weight ``p_slack`` (P).
    """
    lim = limits or Limits()
    return (
        CooperationProfile("active", "hard", lim.d_max_mps2, lim.a_max_mps2, p_slack),
        CooperationProfile(
            "inactive",
            "soft",
            max(lim.d_max_mps2, -INACTIVE_RANGE_MPS2),
            min(lim.a_max_mps2, INACTIVE_RANGE_MPS2),
            p_slack,
        ),
    )


def profile_defaults(name: str, limits: Limits | None = None, p_slack: float = 15.0) -> CooperationProfile:
    """What a profile called ``name`` holds where the scenario does not say:
    the built-in profile of that name, else the active one renamed."""
    builtins = {p.name: p for p in builtin_profiles(limits, p_slack)}
    base = builtins.get(name, builtins["active"])
    return dataclasses.replace(base, name=name)


@dataclass(frozen=True)
class Drivers:
    """The human drivers' own car-following, the Intelligent Driver Model (Treiber, Hennecke and
    Helbing 2000) with its published parameters: what a CHDV's driver does where he does not follow
    the advice (``CooperationProfile.compliance`` < 1). His desired time gap is the traffic's (the
    published 1.5 s would have every driver of 0.5 s traffic brake hard from the first step), and his
    desired speed the one at which the IDM holds his initial gap, so that his initial state is an
    equilibrium (at most ``1.5`` times his initial speed, :data:`cavlc.core.drivers.MAX_DESIRED_RATIO`)."""

    time_gap_s: float | None = None  # T [s]; None: the traffic's headway time gap
    accel_mps2: float = 1.0  # a [m/s^2]
    decel_mps2: float = 2.0  # b, comfortable deceleration [m/s^2]
    jam_distance_m: float = 2.0  # s0, bumper to bumper [m]
    exponent: float = 4.0  # delta


@dataclass(frozen=True)
class SolverConfig:
    """The QP backend (a qpsolvers name) and its options, checked against a closed list."""

    backend: str = "piqp"
    options: tuple[tuple[str, float | int | bool], ...] = ()  # sorted (name, value) pairs

    def options_dict(self) -> dict[str, float | int | bool]:
        return dict(self.options)


@dataclass(frozen=True)
class Controller:
    """Choices the paper leaves open in the closed loop (see ``docs/model.md``).

    ``tcav_accel_mps2``: the TCAV's longitudinal acceleration during a lane
    change; eq. 3 asks for more than ``a_max^L`` in practice, so the paper's
    literal reading is ``min(a, a_max^L) = a_max^L`` (``None``); the default
    is ISO 15622's limit on an ACC's acceleration, 2 m/s^2.
    """

    tcav_accel_mps2: float | None = 2.0  # [m/s^2]; None: the paper's min(a, a_max^L)
    abort_on_infeasible: bool = True  # abort back to the lane centre when no safe fallback exists
    circle_margin_m: float = 0.05  # "not touch" margin added to the buffer-circle distance [m]
    tracking_extra_gap_m: float = 1.0  # CHDVs track the required gap plus this [m]
    gap_slack_weight: float = 1.0e4  # weight of softened gap rows (last-resort relaxation only)
    # speeds of a later lane change's CHDVs: "tcav" = the TCAV's speed at hand-over plus the drawn
    # deviation from the mean; "traffic" = N(speed_mean, speed_std) like the first lane change
    later_lane_speeds: Literal["tcav", "traffic"] = "tcav"
    # clip velocity rows to the speeds the input range can reach from the current state (no
    # infeasibility from the current speed alone); False: the paper's rows as printed
    reachable_velocity_rows: bool = True
    # the jerk term also penalises the step from the input applied last step (0 at a CHDV's first step:
    # it cruised before); False: eq. 12 as printed
    jerk_from_applied_input: bool = True
    # the far CHDV in the near CHDVs' secondary-collision rows (eqs. 13-4, 14-4; docs/model.md 3.6):
    # "physical": its best response at limits.d_max / a_max, whatever its cooperation (the first
    # release's reading); "cooperation": at its own profile's d_max / a_max; "planned": where it planned
    # to be at the last step (its MPC's prediction, moved to its state now), else as "cooperation"
    far_rows: Literal["physical", "cooperation", "planned"] = "planned"
    # where the lane change's acceleration puts every end point outside the near CHDVs' window, the TCAV
    # may start holding its speed if that end point fits (it matches its speed to the gap, docs/model.md
    # 3.9); False (the default, and the first release's): it waits
    hold_to_fit: bool = False


@dataclass(frozen=True)
class Headway:
    """Initial bumper-to-bumper spacing from the follower's initial speed (assumption 1).

    ``time_gap``: gap = standstill + time_gap * v; ``constant``: gap = standstill.
    """

    policy: Literal["time_gap", "constant"] = "time_gap"
    time_gap_s: float = 0.5  # [s]; not in the paper: calibrated (cavlc.experiments.calibration.CALIBRATED)
    standstill_m: float = 3.0  # [m]; not in the paper


@dataclass(frozen=True)
class Traffic:
    """Generation of initial states: speeds ~ N(mean, std) (assumption 5), gaps by ``generator``.

    ``generator``: ``"independent"`` places each vehicle at the headway of its own speed, whatever
    its leader's speed (the first release's draw, kept for its published numbers; *unsafe*: a
    follower can start on a collision course that no braking avoids); ``"safe_following"`` keeps
    the same speeds and headway, and widens a gap where needed so that every same-lane pair can
    avoid contact by braking at ``limits.d_max`` while its leader holds speed, at an effective
    time gap (bumper gap over the follower's speed) of at least ``min_time_gap``
    (``docs/model.md`` 3.16).
    """

    speed_mean_mps: float = 29.0576  # 65 mph [m/s]
    speed_std_mps: float = 1.34112  # 3 mph [m/s]
    headway: Headway = field(default_factory=Headway)
    seed: int = 0
    generator: Literal["independent", "safe_following"] = "safe_following"
    # [s] safe_following's floor on the bumper gap over the follower's speed; SUMO's SSM device flags
    # a time gap under 0.5 s (TGAP), ISO 15622 asks ACC for at least 0.8 s
    min_time_gap_s: float = 0.5


@dataclass(frozen=True)
class CavStart:
    """The TCAV's initial state. ``speed_mps=None`` draws it like the traffic."""

    id: str = "TCAV"
    lane: int = 0
    speed_mps: float | None = None  # [m/s]
    offset_m: float = 0.0  # position relative to the gap's centre, + ahead [m]


@dataclass(frozen=True)
class Chdv:
    """One CHDV of a lane change. Explicit ``position_m`` is relative to the
    TCAV when that lane change begins (+ ahead); ``None`` means generated."""

    role: Role
    id: str
    cooperation: str = "inactive"  # name of a CooperationProfile
    position_m: float | None = None  # [m]
    speed_mps: float | None = None  # [m/s]


@dataclass(frozen=True)
class LaneChange:
    """One lane change of the sequence, with its four target-lane CHDVs in
    ROLES order (rear to front)."""

    target_lane: int
    chdvs: tuple[Chdv, ...]

    def chdv(self, role: str) -> Chdv:
        for c in self.chdvs:
            if c.role == role:
                return c
        raise KeyError(role)


@dataclass(frozen=True)
class SweepAxis:
    """A grid axis over a numeric scenario field, values in SI units.

    ``field`` is the YAML path, for example ``traffic.speed_mean``.
    """

    field: str
    values: tuple[float, ...]


@dataclass(frozen=True)
class Override:
    """Set the field(s) at ``path`` to ``value`` (SI). ``*`` in the path
    matches every list item or mapping key at that level."""

    path: str
    value: float | int | str | bool


@dataclass(frozen=True)
class Variant:
    name: str
    overrides: tuple[Override, ...] = field(default=(), metadata=_key("set"))


@dataclass(frozen=True)
class Sweep:
    """A Monte Carlo sweep over the scenario it belongs to (the base)."""

    samples: int = 30  # per (cell, variant)
    seed: int = 0
    # variants of a cell share each sample's initial states (common random numbers)
    paired_variants: bool = True
    axes: tuple[SweepAxis, ...] = field(default=(), metadata=_key("grid"))
    variants: tuple[Variant, ...] = (Variant(name="base"),)
    report: tuple[str, ...] = OUTCOMES


@dataclass(frozen=True)
class Scenario:
    """A whole scenario, as loaded, in SI units."""

    name: str
    lane_changes: tuple[LaneChange, ...]
    description: str = ""
    road: Road = field(default_factory=Road)
    timing: Timing = field(default_factory=Timing)
    vehicle: VehicleGeometry = field(default_factory=VehicleGeometry)
    limits: Limits = field(default_factory=Limits)
    safety: Safety = field(default_factory=Safety)
    safety_measures: SafetyMeasures = field(default_factory=SafetyMeasures)
    weights: Weights = field(default_factory=Weights)
    cooperation: tuple[CooperationProfile, ...] = field(default_factory=builtin_profiles)
    solver: SolverConfig = field(default_factory=SolverConfig)
    controller: Controller = field(default_factory=Controller)
    drivers: Drivers = field(default_factory=Drivers)
    traffic: Traffic = field(default_factory=Traffic)
    cav: CavStart = field(default_factory=CavStart)
    sweep: Sweep | None = None

    def profile(self, name: str) -> CooperationProfile:
        for p in self.cooperation:
            if p.name == name:
                return p
        raise KeyError(name)
