"""What a closed-loop run produces: its outcome per lane change, its events, its trace, and what observers see.

Plain data, made by :mod:`cavlc.core.loop` and read by the outputs (trace
files, recordings, summaries) and the experiments.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from cavlc.core.arrays import FloatArray

EventKind = Literal[
    "feasible",
    "waiting",
    "infeasible_start",
    "lane_change_started",
    "completed",
    "aborted",
    "solver_failure",
    "fallback",
]
EventLevel = Literal["info", "warn", "error"]
OutcomeStatus = Literal["completed", "failed", "aborted", "not_attempted"]

#: The state columns of a trace, one row per vehicle per step (SI units): what every trace has,
#: traces written before the surrogate safety measures included, and what ``cavlc check`` needs.
STATE_COLUMNS: tuple[str, ...] = (
    "step",  # step index
    "t",  # time [s]
    "vehicle",  # vehicle id
    "role",  # TCAV, FHDV2, FHDV1, PHDV1, PHDV2
    "lane_change",  # index of the lane change (TCAV: the current one)
    "lane",  # lane of a CHDV; for the TCAV the lane it starts the current lane change from
    "phase",  # waiting, changing, aborting, released (CHDVs of a finished lane change), final
    "x",  # longitudinal position [m]
    "y",  # lateral position [m]
    "v",  # longitudinal speed [m/s]
    "a",  # acceleration applied over [t, t + tau] [m/s^2]
    "jerk",  # (a - previous a) / tau [m/s^3]
    "heading",  # [rad]
    "slack",  # velocity slack delta of the first predicted step [m/s] (0 if none)
    "status",  # CHDV: solved/relaxed_velocity/relaxed_gap/fallback_input; TCAV: its action
)
#: The surrogate safety measures of each row, that vehicle as a follower (:func:`cavlc.core.ssm.per_step`;
#: NaN where it has no leader, or the measure is undefined).
SSM_COLUMNS: tuple[str, ...] = (
    "thw_s",  # time headway to its leader: bumper gap / own speed [s]
    "ttc_s",  # time to collision: bumper gap / closing speed [s] (NaN when not closing)
    "drac_mps2",  # deceleration rate to avoid a crash: closing speed^2 / (2 bumper gap) [m/s^2] (0 when not closing)
)
#: Trace columns, one row per vehicle per step (SI units): the state, then the safety measures.
TRACE_COLUMNS: tuple[str, ...] = STATE_COLUMNS + SSM_COLUMNS
INT_COLUMNS = frozenset({"step", "lane_change", "lane"})
TEXT_COLUMNS = frozenset({"vehicle", "role", "phase", "status"})


@dataclass(frozen=True)
class Event:
    """Something worth telling at one step (``lane_change = -1``: not tied to one)."""

    kind: EventKind
    step: int
    t: float  # [s]
    level: EventLevel
    message: str
    lane_change: int = -1
    vehicle: str = ""

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


@dataclass(frozen=True)
class VehicleRow:
    """One vehicle at one step (a trace row).

    The safety measures (``SSM_COLUMNS``) are computed once per run from the whole trace: they are
    NaN in the rows a :class:`StepRecord` carries, and set in the rows of a :class:`Trace`.
    """

    step: int
    t: float
    vehicle: str
    role: str
    lane_change: int
    lane: int
    phase: str
    x: float
    y: float
    v: float
    a: float
    jerk: float
    heading: float
    slack: float
    status: str
    thw_s: float = math.nan
    ttc_s: float = math.nan
    drac_mps2: float = math.nan


@dataclass(frozen=True)
class QpEffort:
    """The QPs one CHDV's controller solved in one step."""

    qps: int
    iterations: int  # summed over the QPs (0 where a backend reports none)
    solve_time_s: float  # summed wall time of the solves [s]


@dataclass(frozen=True)
class StepRecord:
    """Everything an observer may want of one step."""

    step: int
    t: float  # [s]
    lane_change: int
    phase: str
    rows: tuple[VehicleRow, ...]
    plan_x_m: FloatArray  # TCAV predicted positions, k = 1..Np
    plan_y_m: FloatArray
    end_x_m: float  # planned end point (nan while waiting)
    chdv_plan_x_m: dict[str, FloatArray] = field(default_factory=dict)  # role -> applied MPC's x, k = 1..Np
    #: role -> every QP solved for that CHDV at this step (feasibility tests, relaxation levels,
    #: fallback options): how many, the solver's iterations, and their wall time (not deterministic)
    qp_effort: dict[str, QpEffort] = field(default_factory=dict)


class Observer(Protocol):
    def on_step(self, record: StepRecord) -> None: ...

    def on_event(self, event: Event) -> None: ...


@dataclass
class LaneChangeOutcome:
    """How one lane change of the sequence went."""

    index: int
    target_lane: int
    status: OutcomeStatus = "not_attempted"
    reason: str = ""
    feasible_first_try: bool = False
    became_feasible: bool = False
    waited_s: float = 0.0  # waiting-adjusting time before the start [s]
    duration_s: float = math.nan  # start to completion (or abort/failure) [s]
    start_t_s: float = math.nan
    end_t_s: float = math.nan
    min_center_distance_m: dict[str, float] = field(default_factory=dict)  # role -> min TCAV distance [m]
    max_abs_jerk_mps3: float = 0.0  # over this lane change's CHDVs [m/s^3]
    tcav_max_abs_jerk_mps3: float = 0.0
    max_abs_accel_mps2: float = 0.0  # the largest |input| its CHDVs applied [m/s^2]
    qp_solved: int = 0
    qp_failed: int = 0
    relaxations: int = 0  # applied CHDV solutions above level 0
    fallbacks: int = 0  # TCAV fallbacks + CHDV clearance-fallback inputs
    comfort_limited: int = 0  # CHDV-steps whose driver's comfort limited the advice (cavlc.core.drivers)
    safety_brakes: int = 0  # CHDV-steps whose driver braked harder than his input, to keep out of a buffer

    def as_dict(self) -> dict[str, object]:
        """Plain values (NaN where a time does not apply), for JSON or tables."""
        return asdict(self)


class Trace:
    """A run's trace as columns (every name of ``TRACE_COLUMNS``, equal lengths; read-only)."""

    def __init__(self, columns: dict[str, NDArray[np.generic]]) -> None:
        if set(columns) != set(TRACE_COLUMNS):
            raise ValueError(f"trace columns must be {TRACE_COLUMNS}, got {tuple(columns)}")
        self._columns = {c: columns[c] for c in TRACE_COLUMNS}
        for a in self._columns.values():
            a.flags.writeable = False
        self._length = len(columns["step"])

    def __len__(self) -> int:
        return self._length

    def columns(self) -> dict[str, NDArray[np.generic]]:
        """Name -> numpy array (ints, floats, or str objects for ids/labels); read-only, shared by callers."""
        return dict(self._columns)

    def rows(self, where: NDArray[np.bool_] | None = None) -> list[VehicleRow]:
        """The rows (all, or where ``where``) as :class:`VehicleRow`."""
        cols = [self._columns[c] if where is None else self._columns[c][where] for c in TRACE_COLUMNS]
        return [row_of(values, TRACE_COLUMNS) for values in zip(*cols, strict=True)]


def row_of(values: Sequence[Any], names: Sequence[str] = STATE_COLUMNS) -> VehicleRow:
    """A :class:`VehicleRow` from one value per column of ``names`` (numpy scalars made plain)."""
    plain: dict[str, Any] = {
        c: v.item() if isinstance(v, np.generic) else v for c, v in zip(names, values, strict=True)
    }
    return VehicleRow(**plain)


@dataclass(frozen=True, eq=False)
class RunResult:
    scenario_name: str
    outcomes: tuple[LaneChangeOutcome, ...]
    events: tuple[Event, ...]
    trace: Trace
    steps: int
    end_t_s: float
    wall_time_s: float = 0.0  # not part of any comparison

    @property
    def completed(self) -> bool:
        return all(o.status == "completed" for o in self.outcomes)

    def trace_columns(self) -> dict[str, NDArray[np.generic]]:
        return self.trace.columns()
