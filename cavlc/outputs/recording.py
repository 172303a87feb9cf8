"""Rerun recordings of a run: every step, its plans, margins and events, in one ``.rrd`` file.

:class:`Recorder` is an observer of the closed loop
(:class:`cavlc.core.loop.Observer`): it only buffers the loop's
:class:`~cavlc.core.loop.StepRecord` and :class:`~cavlc.core.loop.Event`
objects while the run goes on. :meth:`Recorder.finish` turns the buffers into
arrays (:class:`Recorded`, one pass over the rows), builds every entity's
columns with numpy and sends them in three record batches (the per-step data
on the ``step`` and ``sim_time`` timelines, the static data, the events):
Rerun splits a batch into one chunk per entity, so the cost is a handful of
calls from Python, not one per entity. It embeds the blueprint
(:func:`blueprint`, built apart from the logging code) and moves the file into
place. The run's provenance (:mod:`cavlc.provenance`) is in the document of the
run and in the recording's properties (``/__properties/provenance``). Entity
paths, colours, margins, orientation and the cost are documented in
``docs/recording.md``.

This is the only module of cavlc that imports Rerun (and pyarrow, which Rerun
brings), and it does so inside :meth:`Recorder.finish`, so importing it is
cheap.

Files are written beside their target and renamed into place after the
stream is closed: a run that fails or is killed never leaves a file under the
target name.
"""

from __future__ import annotations

import functools
import itertools
import math
import operator
import os
import shlex
import shutil
import subprocess
import sys
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cavlc.core.config import ROLES, Scenario
from cavlc.core.records import Event, RunResult, StepRecord, VehicleRow
from cavlc.errors import EXIT_BAD_INPUT, CavlcError, OutputError
from cavlc.outputs.summary import run_provenance
from cavlc.outputs.tracefile import atomic_write_bytes
from cavlc.provenance import markdown_code

if TYPE_CHECKING:
    import rerun.blueprint as rrb

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

APPLICATION_ID = "cavlc"

#: The road as it is (road coordinates) and in the TCAV's frame (x - x_TCAV); see docs/recording.md.
WORLD = "/road/world"
RELATIVE = "/road/relative"
PLOTS = "/plots"
#: The margins' zero line (their constraint's boundary), drawn in every margin plot.
ZERO = f"{PLOTS}/zero"
#: The vehicles' colours, one entry per vehicle: the legend of every view.
LEGEND = "/legend"
EVENTS = "/events"
#: The lane changes' key events (``KEY_EVENT_KINDS``) and the rest, per step (waiting, solver, fallbacks).
KEY_EVENTS = f"{EVENTS}/lane_changes"
STEP_EVENTS = f"{EVENTS}/steps"
DOCS = "/docs"
#: The document of the run: the scenario as loaded, then the provenance (versions, commit, command).
RUN_DOCUMENT = f"{DOCS}/run"
#: The recording property (``RecordingStream.send_property``) holding the provenance, one component a field.
PROVENANCE_PROPERTY = "provenance"

#: Events that tell a lane change's story (``KEY_EVENTS``); a failure is also one (``is_key_event``).
KEY_EVENT_KINDS = frozenset({"feasible", "lane_change_started", "completed", "aborted"})

# Colours (RGB). The TCAV orange, as in the paper's Figure 2; every CHDV a colour of its own
# (``vehicle_colours``), the same in the road view (box, label, prediction), the legend and every plot.
TCAV_COLOUR = (255, 140, 0)
#: The CHDVs' colours in the scenario's order (lane change by lane change, rear to front): the four
#: of a lane change, on the road together, far apart; bright enough on the viewer's dark background.
CHDV_PALETTE: tuple[tuple[int, int, int], ...] = (
    (70, 150, 255),  # blue
    (60, 205, 95),  # green
    (240, 70, 70),  # red
    (185, 125, 250),  # purple
    (240, 215, 50),  # yellow
    (40, 205, 215),  # cyan
    (250, 130, 205),  # pink
    (165, 220, 80),  # lime
    (210, 155, 105),  # tan
    (20, 160, 140),  # teal
    (215, 55, 155),  # magenta
    (160, 205, 255),  # sky
    (255, 180, 150),  # salmon
    (120, 125, 235),  # indigo
    (195, 195, 70),  # olive
    (140, 235, 190),  # mint
)
#: The buffer circle of a less active (inactive) CHDV: grey, as in the paper's Figure 2.
INACTIVE_COLOUR = (150, 150, 150)
MARKING_COLOUR = (235, 235, 235)
CENTRE_COLOUR = (110, 110, 110)
#: The metre grid of the road view, and its labels.
GRID_COLOUR = (75, 75, 75)
SCALE_COLOUR = (170, 170, 170)
#: The margins' zero line.
ZERO_COLOUR = (230, 230, 230)
PREDICTION_ALPHA = 150

#: Status codes of the ``status`` series. CHDV: the relaxation level of the applied MPC solution.
CHDV_STATUS_CODES = {"solved": 0, "relaxed_velocity": 1, "relaxed_gap": 2, "fallback_input": 3}
#: TCAV: its phase; any ``fallback_*`` action is 3 (the event log names the action).
TCAV_STATUS_CODES = {"waiting": 0, "changing": 1, "aborting": 2, "fallback": 3}

#: Time series: entity name under ``/plots`` -> (view title, applies to the TCAV).
SERIES: dict[str, tuple[str, bool]] = {
    "x": ("x [m]", True),
    "v": ("v [m/s]", True),
    "a": ("a [m/s²]", True),
    "jerk": ("jerk [m/s³]", True),
    "velocity_slack": ("velocity slack δ [m/s]", False),
    "gap_margin": ("gap margin: gap − l1 / l2 [m]", False),
    "circle_margin": ("circle margin: distance − 2R [m]", False),
    "velocity_margin": ("velocity margin [m/s]", False),
    "status": ("status code", True),
    "qps": ("QPs solved per step", False),
    "iterations": ("solver iterations per step", False),
    "solve_time": ("solve time per step [ms]", False),
    "thw_s": ("THW [s], a conflict below the line", True),
    "ttc_s": ("TTC [s], a conflict below the line", True),
    "drac_mps2": ("DRAC [m/s²], a conflict above the line", True),
}
SERIES_GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("margins", ("gap_margin", "circle_margin", "velocity_margin")),
    ("motion", ("x", "v", "a", "jerk")),
    ("solver", ("velocity_slack", "status", "qps", "iterations", "solve_time")),
    ("safety", ("thw_s", "ttc_s", "drac_mps2")),
)
#: The surrogate safety measures (:mod:`cavlc.core.ssm`): trace columns of the same names, each with
#: its threshold (``Scenario.safety_measures``, a field of the same name) drawn as a line, an entity
#: of its own (``threshold_entity``).
SAFETY_SERIES = ("thw_s", "ttc_s", "drac_mps2")
#: The TTC plot's axis, in thresholds: a TTC is often hundreds of seconds where the speeds are close.
TTC_AXIS_THRESHOLDS = 5.0
#: Series of wall-clock times, recorded only when asked (``Recorder(..., timings=True)``): they
#: differ from run to run, so that two recordings of the same run would no longer compare equal.
TIMING_SERIES = frozenset({"solve_time"})

#: Reference of each CHDV role for its margins: the vehicle it is constrained against.
REFERENCE = {"FHDV1": "TCAV", "PHDV1": "TCAV", "FHDV2": "FHDV1", "PHDV2": "PHDV1"}

_DASH_M = 3.0  # lane-marking dash [m]
_DASH_PERIOD_M = 12.0  # dash + gap [m]


#: An .rrd stream starts with Rerun's magic and ends with its footer's (then the footer's 4-byte version):
#: Rerun 0.41 writes both, and ``rerun rrd verify`` rejects a stream without the footer.
RRD_MAGIC = b"RRF2"
RRD_FOOTER = b"RRF2FOOT"


class RecordingError(CavlcError):
    """A recording that could not be written (the CLI prints it and exits with ``exit_code``: 2 for a bad
    path, 3 for the machine's failure)."""

    def __init__(self, message: str, exit_code: int = EXIT_BAD_INPUT) -> None:
        super().__init__(message)
        self.exit_code = exit_code


@dataclass(frozen=True)
class Margins:
    """One CHDV's margins to its reference vehicle (``REFERENCE``), >= 0 when the constraint holds.

    With :math:`s = +1` for a follower (FHDV) and :math:`-1` for a leader (PHDV):
    gap :math:`s (x_{ref} - x) - l` (``l1`` near, ``l2`` far; centre to centre),
    circle :math:`\\lVert p_{ref} - p \\rVert - 2R`, velocity :math:`s (v_{ref} - v)`.
    """

    gap_m: float
    circle_m: float
    velocity_mps: float


def margins(row: VehicleRow, ref: VehicleRow, scenario: Scenario) -> Margins:
    """The margins of CHDV ``row`` against its reference ``ref`` (see :class:`Margins`)."""
    s = 1.0 if row.role.startswith("F") else -1.0
    l = scenario.safety.l1_m if ref.role == "TCAV" else scenario.safety.l2_m  # noqa: E741
    R = scenario.vehicle.buffer_radius_m
    return Margins(
        gap_m=s * (ref.x - row.x) - l,
        circle_m=math.hypot(ref.x - row.x, ref.y - row.y) - 2.0 * R,
        velocity_mps=s * (ref.v - row.v),
    )


def status_code(row: VehicleRow) -> int:
    """The ``status`` series value of a trace row (see the code tables above)."""
    return _status_code(row.role, row.status)


def _status_code(role: str, status: str) -> int:
    if role == "TCAV":
        return 3 if status.startswith("fallback") else TCAV_STATUS_CODES.get(status, 1)
    return CHDV_STATUS_CODES[status]


def road_y(y_m: float | NDArray[np.floating[Any]]) -> Any:
    """View coordinate of a lateral position: 2D views draw y downwards, so lane 0 is at the bottom."""
    return -np.asarray(y_m, dtype=np.float64)


_ROW_FIELDS = ("vehicle", "role", "lane_change", "phase", "status", "x", "y", "v", "a", "jerk", "slack")


@dataclass(frozen=True)
class Recorded:
    """The recorded steps as flat arrays, made in one pass over the loop's rows.

    A *frame* is one recorded step (every ``StepRecord``, then the run's final state when it is
    later); a *row* is one vehicle drawn at a frame (frame-major, in the loop's row order, the
    TCAV first). Strips (the TCAV's plan, the CHDVs' predictions) are points in view
    coordinates ``(x, -y)`` with a length per strip (see :func:`road_y`).
    """

    step: IntArray  # (F,) per frame
    t_s: FloatArray  # (F,) [s]
    counts: IntArray  # (F,) rows per frame
    frame: IntArray  # (R,) frame of each row
    vehicle: list[str]  # (R,)
    role: list[str]  # (R,)
    lane_change: IntArray  # (R,)
    live: NDArray[np.bool_]  # (R,) an applied input (phase neither final nor released)
    status: FloatArray  # (R,) the status code (see CHDV_STATUS_CODES, TCAV_STATUS_CODES)
    x: FloatArray  # (R,) [m]
    y: FloatArray  # (R,) [m]
    v: FloatArray  # (R,) [m/s]
    a: FloatArray  # (R,) [m/s^2]
    jerk: FloatArray  # (R,) [m/s^3]
    slack: FloatArray  # (R,) [m/s]
    qps: FloatArray  # (R,) QPs the CHDV's controller solved at the step (NaN: none, e.g. the TCAV)
    iterations: FloatArray  # (R,) solver iterations of those QPs (NaN: none)
    solve_ms: FloatArray  # (R,) their wall-clock solve time [ms] (NaN: none)
    tcav_x: FloatArray  # (F,) [m]
    plan_points: FloatArray  # (P, 2) the TCAV's plans, k = 0..Np (0: its position)
    plan_counts: IntArray  # (F,) points of the frame's plan (0: none)
    pred_points: FloatArray  # (Q, 2) the CHDVs' predictions, k = 0..Np, on their lanes
    pred_lengths: IntArray  # (S,) points per prediction
    pred_frame: IntArray  # (S,) frame of each prediction
    pred_row: IntArray  # (S,) row (the CHDV) of each prediction
    #: (R,) each row's surrogate safety measures by trace column (``SAFETY_SERIES``; NaN: none), from
    #: the run's trace (``Recorder.recorded`` with the result): the loop's rows do not carry them
    measures: dict[str, FloatArray] = field(default_factory=dict)

    @property
    def frames(self) -> int:
        return len(self.step)

    @property
    def pred_counts(self) -> IntArray:
        """Predictions per frame."""
        return np.bincount(self.pred_frame, minlength=self.frames).astype(np.int64)

    @staticmethod
    def of(steps: Sequence[StepRecord], final: Sequence[VehicleRow] = ()) -> Recorded:
        """The arrays of ``steps`` and, when given, the final state's rows (one more frame)."""
        frames_rows = [r.rows for r in steps] + ([tuple(final)] if final else [])
        counts = np.array([len(rows) for rows in frames_rows], dtype=np.int64)
        flat = [row for rows in frames_rows for row in rows]
        get = operator.attrgetter(*_ROW_FIELDS)
        cols = list(zip(*map(get, flat), strict=True)) if flat else [()] * len(_ROW_FIELDS)
        vehicle, role, lane_change, phase, status, x, y, v, a, jerk, slack = cols
        frame = np.repeat(np.arange(len(frames_rows), dtype=np.int64), counts)
        live = np.array([p not in ("final", "released") for p in phase], dtype=bool)
        xs, ys = np.array(x, dtype=np.float64), np.array(y, dtype=np.float64)
        is_tcav = np.array([r == "TCAV" for r in role], dtype=bool)
        tcav_x = np.full(len(frames_rows), np.nan)
        tcav_x[frame[is_tcav]] = xs[is_tcav]
        tcav_y = np.full(len(frames_rows), np.nan)
        tcav_y[frame[is_tcav]] = ys[is_tcav]
        # the TCAV's plan from its position, then k = 1..Np
        with_plan = np.array([f for f, r in enumerate(steps) if len(r.plan_x_m)], dtype=np.int64)
        plan_points, plan_lengths = _strips(
            tcav_x[with_plan],
            tcav_y[with_plan],
            [steps[f].plan_x_m for f in with_plan.tolist()],
            [steps[f].plan_y_m for f in with_plan.tolist()],
        )
        plan_counts = np.zeros(len(frames_rows), dtype=np.int64)
        plan_counts[with_plan] = plan_lengths
        # each CHDV's prediction from its position, on its lane; the QPs its controller solved
        pred_x0, pred_y, pred_rest, pred_frame, pred_row = [], [], [], [], []
        effort = np.full((len(flat), 3), np.nan)
        i = 0
        for f, r in enumerate(steps):
            plans, efforts = r.chdv_plan_x_m, r.qp_effort
            for row in r.rows:
                rest = plans.get(row.role)
                if rest is not None:
                    pred_x0.append(row.x)
                    pred_y.append(row.y)
                    pred_rest.append(rest)
                    pred_frame.append(f)
                    pred_row.append(i)
                e = efforts.get(row.role)
                if e is not None and row.lane_change == r.lane_change:
                    effort[i] = (e.qps, e.iterations, e.solve_time_s * 1e3)
                i += 1
        pred_points, pred_lengths = _strips(np.array(pred_x0), np.array(pred_y), pred_rest, None)
        return Recorded(
            step=np.array([r.step for r in steps] + ([final[0].step] if final else []), dtype=np.int64),
            t_s=np.array([r.t for r in steps] + ([final[0].t] if final else []), dtype=np.float64),
            counts=counts,
            frame=frame,
            vehicle=list(vehicle),
            role=list(role),
            lane_change=np.array(lane_change, dtype=np.int64),
            live=live,
            status=np.array(
                [_status_code(r, s) if ok else np.nan for r, s, ok in zip(role, status, live.tolist(), strict=True)],
                dtype=np.float64,
            ),
            x=xs,
            y=ys,
            v=np.array(v, dtype=np.float64),
            a=np.array(a, dtype=np.float64),
            jerk=np.array(jerk, dtype=np.float64),
            slack=np.array(slack, dtype=np.float64),
            qps=effort[:, 0],
            iterations=effort[:, 1],
            solve_ms=effort[:, 2],
            tcav_x=tcav_x,
            plan_points=plan_points,
            plan_counts=plan_counts,
            pred_points=pred_points,
            pred_lengths=pred_lengths,
            pred_frame=np.array(pred_frame, dtype=np.int64),
            pred_row=np.array(pred_row, dtype=np.int64),
        )


def _strips(
    x0: FloatArray, y0: FloatArray, rest_x: Sequence[FloatArray], rest_y: Sequence[FloatArray] | None
) -> tuple[FloatArray, IntArray]:
    """Strips from ``(x0[i], y0[i])`` on through ``(rest_x[i], rest_y[i])`` (``rest_y`` None: at ``y0[i]``), as
    view points (P, 2) and a length per strip; one numpy operation when the strips have one length."""
    lengths = np.array([len(r) + 1 for r in rest_x], dtype=np.int64)
    if len(lengths) == 0:
        return np.zeros((0, 2)), lengths
    if np.all(lengths == lengths[0]):
        xs = np.column_stack([x0, np.array(rest_x, dtype=np.float64)])
        if rest_y is None:
            ys = np.repeat(y0[:, None], lengths[0], axis=1)
        else:
            ys = np.column_stack([y0, np.array(rest_y, dtype=np.float64)])
        return np.column_stack([xs.ravel(), -ys.ravel()]), lengths
    xs_flat = np.concatenate([np.concatenate([[a], r]) for a, r in zip(x0, rest_x, strict=True)])
    if rest_y is None:
        ys_flat = np.repeat(y0, lengths)
    else:
        ys_flat = np.concatenate([np.concatenate([[a], r]) for a, r in zip(y0, rest_y, strict=True)])
    return np.column_stack([xs_flat, -ys_flat]), lengths


@dataclass(frozen=True)
class ViewBounds:
    """What the road views frame [m, road coordinates]: the run's extent and the spread around the TCAV."""

    x_min_m: float
    x_max_m: float
    ahead_m: float  # half-width of the TCAV-following view
    lanes: int
    lane_width_m: float
    half_width_m: float = 0.9  # a vehicle's half width [m]
    buffer_radius_m: float = 3.0  # R [m]


#: The drawing area of the road view in a 1600 x 900 window (logical pixels) with the blueprint's
#: shares: the labels' offsets are made for it. A label has a size in pixels, the road in metres;
#: in a larger window the labels only get further apart.
ROAD_VIEW_PX = (1580.0, 330.0)
LABEL_PX = 24.0  # a label's height with its background: 5 px below its point, text, 4 px padding [px]
CHAR_PX = 7.5  # a label character's width, at most [px]
LABEL_PAD_PX = 12.0  # a label's background beyond its text, left and right together [px]


def label_width_px(text: str) -> float:
    """The width a label takes in the viewer, at most (``CHAR_PX`` a character, its background)."""
    return CHAR_PX * len(text) + LABEL_PAD_PX


@dataclass(frozen=True)
class RoadLayout:
    """Where the road view puts things (view coordinates, y down [m]), at its nominal scale.

    Lane 0's centre is at ``y = 0``, lane ``k``'s at ``-k w``. Labels hang below their point
    (Rerun draws a point's label from 5 px below it): a label *above* a box has its point
    ``label_m + gap_m`` above the box's top edge, one *below* it at its bottom edge plus ``gap_m``.
    Above the road, room for the labels of the top lane's CHDVs; below it, room for the TCAV's
    label in lane 0, then the metre scale (a grid line every ``tick_m``, labelled at ``scale_y``)."""

    px_per_m: float  # the nominal scale (``ROAD_VIEW_PX``)
    label_m: float  # a label's height [m]
    gap_m: float  # between a box and its label [m]
    x_range: tuple[float, float]
    y_range: tuple[float, float]
    scale_y: float  # the scale's labels' points
    tick_m: float  # the grid's spacing [m]
    ticks: tuple[float, ...]  # x of the grid lines [m, x - x_TCAV]
    lane_label_x: float  # the lane labels' points, in the left margin


def road_layout(b: ViewBounds) -> RoadLayout:
    """The road view's frame: every vehicle (``b.ahead_m`` each side of the TCAV), its circle and
    label, the lane labels at its left and the metre scale below, with a margin; at the scale a
    ``ROAD_VIEW_PX`` view draws it (the frame depends on the scale through the labels' sizes)."""
    hw, R, top = b.half_width_m, b.buffer_radius_m, -(b.lanes - 1) * b.lane_width_m
    lane_label_px = label_width_px(f"lane {b.lanes - 1}")
    width_px, height_px = ROAD_VIEW_PX
    s = width_px / (2.0 * b.ahead_m)
    for _ in range(4):  # the frame's size depends on the labels', in metres: a fixed point, reached in 2-3
        label, gap, margin = LABEL_PX / s, 3.0 / s, 10.0 / s
        y0 = min(top - R, top - hw - gap - label) - margin
        scale_y = max(R, hw + gap + label) + 4.0 / s
        y1 = scale_y + label + margin
        x0 = -b.ahead_m - (lane_label_px + 6.0) / s
        s = min(width_px / (b.ahead_m - x0), height_px / (y1 - y0))
    tick = next((t for t in (5.0, 10.0, 20.0, 50.0, 100.0) if t * s >= 70.0), 200.0)
    n = int((b.ahead_m - label_width_px("+000 m") / 2.0 / s) // tick)  # each grid label inside the view
    return RoadLayout(
        px_per_m=s,
        label_m=LABEL_PX / s,
        gap_m=3.0 / s,
        x_range=(x0, b.ahead_m),
        y_range=(y0, y1),
        scale_y=scale_y,
        tick_m=tick,
        ticks=tuple(tick * k for k in range(-n, n + 1)),
        lane_label_x=-b.ahead_m - (lane_label_px / 2.0 + 3.0) / s,
    )


def blueprint(
    b: ViewBounds, plots: str = "margins", timings: bool = False, lane_changes: int = 1, ttc_s: float = 3.0
) -> rrb.Blueprint:
    """The viewer layout: the road in the TCAV's frame on top; below it the plots by kind (the tab
    ``plots`` in front, see ``SERIES_GROUPS``; the solve times' plot only with ``timings``) beside the
    legend of the vehicles' colours (``lane_changes`` rows of CHDVs), the lane changes' key events,
    and in tabs the per-step events and the document of the run (scenario and provenance); the time
    panel on ``sim_time``. The TTC plot's axis goes to ``TTC_AXIS_THRESHOLDS`` times ``ttc_s``, its
    threshold.

    Every view, container and view property is one chunk of the file's blueprint, about 0.1 ms each
    (Rerun builds it in Python, then encodes it and lists it in the file's footer): the layout has no
    piece that does not show something (docs/recording.md, "Cost")."""
    import rerun.blueprint as rrb

    frame = road_layout(b)
    follow = rrb.Spatial2DView(
        origin=RELATIVE,
        # the road's entities, seen through the transform of the TCAV's frame, but boxes of its own (_log_vehicles)
        contents=["/road/**", f"- {WORLD}/vehicles"],
        name="Road in the TCAV's frame (x − x_TCAV)",
        visual_bounds=rrb.VisualBounds2D(x_range=frame.x_range, y_range=frame.y_range),
    )
    (x0, x1), (y0, y1) = legend_bounds(lane_changes)
    legend = rrb.Spatial2DView(
        origin=LEGEND,
        contents=_own_contents(),
        name="Vehicles (grey circle on the road: inactive)",
        visual_bounds=rrb.VisualBounds2D(x_range=(x0, x1), y_range=(y0, y1)),
    )
    plots_tabs, key, steps_and_document = _plots_and_side(plots, timings, ttc_s)
    legend_px = y1 - y0 + 34.0  # its title bar
    side = rrb.Vertical(legend, key, steps_and_document, row_shares=[legend_px, 215.0, 140.0])
    return rrb.Blueprint(
        rrb.Vertical(
            follow,
            rrb.Horizontal(plots_tabs, side, column_shares=[3.0, 1.7]),
            row_shares=[ROAD_VIEW_PX[1] + 24.0, 480.0],
        ),
        rrb.TimePanel(timeline="sim_time", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def series_kinds(timings: bool = False) -> tuple[str, ...]:
    """The kinds of series a recording holds (``SERIES``; those of ``TIMING_SERIES`` only with ``timings``)."""
    return tuple(k for k in SERIES if timings or k not in TIMING_SERIES)


@functools.cache
def _own_contents() -> Any:
    """A view's contents ``$origin/**``, made once (a view given a query string makes this archetype
    each time it is logged)."""
    import rerun.blueprint as rrb

    return rrb.archetypes.ViewContents(query=["$origin/**"])


#: Margins whose plots draw the zero line (``ZERO``): 0 is their constraint's boundary.
MARGIN_SERIES = frozenset({"gap_margin", "circle_margin", "velocity_margin"})


@functools.cache
def _plots_and_side(plots: str, timings: bool, ttc_s: float) -> tuple[rrb.Tabs, rrb.TextLogView, rrb.Tabs]:
    """The part of the layout that is the same for every run: the plots' tabs, the key events' view,
    and the tabs of the per-step events and the document. Made once per process (a blueprint only
    reads them)."""
    import rerun.blueprint as rrb

    kinds = series_kinds(timings)
    own = _own_contents()
    with_zero = rrb.archetypes.ViewContents(query=["$origin/**", ZERO])
    # no legend of its own on any plot: the legend view has every vehicle's colour (the viewer's
    # default, a legend on every plot at its lower left, would hide where the margins start)
    no_legend = rrb.PlotLegend(visible=False)
    ttc_axis = rrb.ScalarAxis(range=(0.0, TTC_AXIS_THRESHOLDS * ttc_s))
    tabs = []
    for group, all_names in SERIES_GROUPS:
        names = [n for n in all_names if n in kinds]
        views = [
            rrb.TimeSeriesView(
                origin=f"{PLOTS}/{n}",
                contents=with_zero if n in MARGIN_SERIES else own,
                name=SERIES[n][0],
                plot_legend=no_legend,
                axis_y=ttc_axis if n == "ttc_s" else None,
            )
            for n in names
        ]
        tabs.append(rrb.Grid(*views, grid_columns=len(views) if len(views) < 4 else (len(views) + 1) // 2, name=group))
    # without them, a column of the entity path too, the same on every row
    columns = rrb.TextLogColumns(text_log_columns=[rrb.encodings.TextLogColumn(k) for k in ("LogLevel", "Body")])
    key = rrb.TextLogView(
        origin=KEY_EVENTS,
        contents=own,
        name="Lane changes: feasible, started, completed, aborted, failed",
        columns=columns,
    )
    detail = rrb.Tabs(
        rrb.TextLogView(origin=STEP_EVENTS, contents=own, name="Per-step events", columns=columns),
        rrb.TextDocumentView(origin=RUN_DOCUMENT, contents=own, name="Scenario and provenance"),
    )
    return rrb.Tabs(*tabs, active_tab=[g for g, _ in SERIES_GROUPS].index(plots)), key, detail


# The legend view's grid, in its own units (nominal pixels): a column for the lane changes' names,
# then one per role, rear to front as on the road; a row of the roles' names on top, then the lane
# changes, the last on top as their lanes are, and the TCAV at the bottom.
_LEGEND_FIRST_PX = 112.0
_LEGEND_COLUMN_PX = 86.0
_LEGEND_ROW_PX = 26.0


def legend_bounds(lane_changes: int) -> tuple[tuple[float, float], tuple[float, float]]:
    """The legend view's frame (x, y ranges) for ``lane_changes`` rows of CHDVs."""
    rows = lane_changes + 2
    half = _LEGEND_FIRST_PX / 2.0
    return (-half - 4.0, half + len(ROLES) * _LEGEND_COLUMN_PX + 4.0), (-6.0, rows * _LEGEND_ROW_PX + 2.0)


def legend_entries(scenario: Scenario) -> list[tuple[float, float, str, tuple[int, int, int]]]:
    """The legend's labels: ``(x, y, text, colour)``, their points in the legend's grid (the text
    hangs below). A CHDV's entry is its cooperation, in its colour (its id too when it is not its
    lane change's default, ``lc<j>.<role>``)."""
    colour = vehicle_colours(scenario)
    n = len(scenario.lane_changes)
    x = [0.0] + [(_LEGEND_FIRST_PX + _LEGEND_COLUMN_PX) / 2.0 + k * _LEGEND_COLUMN_PX for k in range(len(ROLES))]
    out = [(x[k + 1], 0.0, role, SCALE_COLOUR) for k, role in enumerate(ROLES)]
    for j, lc in enumerate(scenario.lane_changes):
        y = (n - j) * _LEGEND_ROW_PX
        out.append((x[0], y, f"lc{j} → lane {lc.target_lane}", SCALE_COLOUR))
        for c in lc.chdvs:
            text = c.cooperation if c.id == f"lc{j}.{c.role}" else f"{c.id}: {c.cooperation}"
            out.append((x[1 + ROLES.index(c.role)], y, text, colour[c.id]))
    out.append((x[0], (n + 1) * _LEGEND_ROW_PX, scenario.cav.id, TCAV_COLOUR))
    return out


def provenance_rows(prov: dict[str, Any]) -> list[tuple[str, str]]:
    """The provenance as ``(what, value)`` rows of the run's document: cavlc, git, python, the packages,
    the scenario's hash, the command line."""
    commit = prov.get("git_commit")
    dirty = {True: " (uncommitted changes)", False: "", None: " (state unknown)"}[prov.get("git_dirty")]
    rows = [
        ("cavlc", str(prov.get("cavlc_version"))),
        ("git commit", f"`{commit}`{dirty}" if commit else "none (not a source checkout)"),
        ("python", str(prov.get("python"))),
    ]
    rows += [(k, v if v is not None else "not installed") for k, v in dict(prov.get("packages") or {}).items()]
    rows.append(("scenario hash", f"`{prov.get('scenario_hash')}`"))
    command = shlex.join(prov.get("command") or [])
    rows.append(("command", markdown_code(command).replace("|", "\\|") if command else "none"))  # a cell: no bare |
    return rows


def property_values(prov: dict[str, Any]) -> dict[str, Any]:
    """The provenance as the components of the recording property ``PROVENANCE_PROPERTY`` (``rr.AnyValues``):
    flat (one per package, by its name), the command line as strings; a null (no git commit) is left out."""
    values = {k: v for k, v in prov.items() if k not in ("packages", "command")}
    values.update(dict(prov.get("packages") or {}))
    values["command"] = list(prov.get("command") or [])
    return values


def default_path(scenario: Scenario) -> Path:
    """``recordings/<scenario name>.rrd`` (relative to the current directory)."""
    return Path("recordings") / f"{scenario.name}.rrd"


def rerun_executable() -> str | None:
    """The ``rerun`` viewer binary: next to this Python, else on PATH."""
    beside = Path(sys.executable).parent / ("rerun.exe" if os.name == "nt" else "rerun")
    return str(beside) if beside.is_file() else shutil.which("rerun")


def spawn_viewer(path: Path) -> str:
    """Open ``path`` in the Rerun viewer (detached); returns what happened, for the user. Never raises."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return f"no display (DISPLAY and WAYLAND_DISPLAY unset): not opening the viewer; run 'rerun {path}'"
    exe = rerun_executable()
    if exe is None:
        return f"the 'rerun' viewer was not found: run 'rerun {path}' where it is installed"
    try:
        subprocess.Popen(
            [exe, str(path)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
    except OSError as exc:
        return f"could not start the viewer ({exc}); run 'rerun {path}'"
    return f"viewer opened on {path}"


class Recorder:
    """Observer that records a run to a Rerun ``.rrd`` file (see the module docstring).

    Use it as the observer of :func:`cavlc.core.loop.run_scenario`::

        recorder = Recorder(scenario, path)
        result = run_scenario(scenario, recorder)
        recorder.finish(result)

    Nothing touches the disk before :meth:`finish`: a run that raises writes nothing.
    """

    def __init__(self, scenario: Scenario, path: str | Path, *, timings: bool = False) -> None:
        self.scenario = scenario
        self.path = Path(path)
        #: also record each CHDV's wall-clock solve time (``TIMING_SERIES``): the file then differs run to run
        self.timings = timings
        self.recording_id = str(uuid.uuid4())
        self._steps: list[StepRecord] = []
        self._events: list[Event] = []
        self._done = False

    # ---- the Observer protocol: buffer only ------------------------------------------------------
    def on_step(self, record: StepRecord) -> None:
        self._steps.append(record)

    def on_event(self, event: Event) -> None:
        self._events.append(event)

    # ---- writing ---------------------------------------------------------------------------------
    def recorded(self, result: RunResult | None = None) -> Recorded:
        """The recorded steps; with ``result``, also its final state (the rows after the last step)."""
        last = _final_rows(result) if result is not None else ()
        if last and self._steps and last[0].step <= self._steps[-1].step:
            last = ()
        rec = Recorded.of(self._steps, last)
        return rec if result is None else replace(rec, measures=_measures(rec, result))

    def finish(self, result: RunResult | None = None) -> Path:
        """Write the recording (the run's final state too, given ``result``) and move it into place."""
        if self._done:
            raise RecordingError(f"{self.path}: the recording was already written")
        self._done = True
        rec = self.recorded(result)
        bounds = self.bounds(rec)
        target = self.path
        data = self._encode(rec, bounds)
        try:
            atomic_write_bytes(target, data)  # whole, fsynced, renamed; nothing under the name on a failure
        except OutputError as exc:
            raise RecordingError(
                str(exc).replace(": error: ", ": cannot write the recording: "), exc.exit_code
            ) from None
        return target

    def _encode(self, rec: Recorded, bounds: ViewBounds) -> bytes:
        """The recording as .rrd bytes, made in memory (Rerun's binary stream) and checked: a file sink
        writes from Rerun's own thread, which on a full disk logs an error and hangs in ``disconnect``,
        and the file was renamed into place truncated; here cavlc writes the bytes itself, and a stream
        that does not end with Rerun's end-of-stream footer is an error, not a recording."""
        import rerun as rr

        stream = rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_id)
        stream.set_log_time_enabled(False)
        sink = rr.binary_stream(stream)
        stream.send_blueprint(
            blueprint(
                bounds,
                timings=self.timings,
                lane_changes=len(self.scenario.lane_changes),
                ttc_s=self.scenario.safety_measures.ttc_s,
            ),
            make_active=True,
            make_default=True,
        )
        self._log(stream, rec, bounds)
        stream.disconnect()
        data = sink.read(flush=True) or b""
        if not (data.startswith(RRD_MAGIC) and data[-12:-4] == RRD_FOOTER):
            raise RecordingError(f"{self.path}: Rerun's stream is not a whole .rrd ({len(data)} bytes, no footer)")
        return data

    def _log(self, stream: Any, rec: Recorded, bounds: ViewBounds) -> None:
        import rerun as rr

        stream.send_recording_name(self.scenario.name)
        prov = run_provenance(self.scenario)
        stream.send_property(PROVENANCE_PROPERTY, rr.AnyValues(**property_values(prov)))
        static = _Batch(1)
        _log_documents(static, self.scenario, prov)
        _log_legend(static, self.scenario)
        if rec.frames:
            steps = _Batch(rec.frames, step=rec.step, sim_time=_ns(rec.t_s))
            _log_road_views(steps, static, self.scenario, rec, bounds)
            _log_series(steps, self.scenario, rec, series_kinds(self.timings))
        else:
            _log_road(static, bounds)
        static.send(stream)
        if rec.frames:
            steps.send(stream)
        _log_events(stream, self._events)

    def bounds(self, rec: Recorded) -> ViewBounds:
        """Frames of the road views: every vehicle's position over the run, plus room for the circles."""
        sc = self.scenario
        R = sc.vehicle.buffer_radius_m
        pad = R + 2.0
        geometry = (sc.road.lanes, sc.road.lane_width_m, sc.vehicle.width_m / 2.0, R)
        if len(rec.x) == 0:
            return ViewBounds(-pad, pad, 30.0, *geometry)
        spread = float(np.max(np.abs(rec.x - rec.tcav_x[rec.frame])))
        ahead = min(max(spread + pad, 30.0), 150.0)
        return ViewBounds(float(rec.x.min()) - pad, float(rec.x.max()) + pad, ahead, *geometry)


def _measures(rec: Recorded, result: RunResult) -> dict[str, FloatArray]:
    """The run's surrogate safety measures (its trace's ``SAFETY_SERIES`` columns) at each recorded
    row, found by (step, vehicle); NaN where the trace has none."""
    cols = result.trace_columns()
    have = [k for k in SAFETY_SERIES if k in cols]
    if not have or len(rec.x) == 0:
        return {}
    code = {v: i for i, v in enumerate(dict.fromkeys([*map(str, cols["vehicle"].tolist()), *rec.vehicle]))}
    n = len(code)
    trace_key = cols["step"].astype(np.int64) * n + np.array([code[str(v)] for v in cols["vehicle"].tolist()])
    rec_key = rec.step[rec.frame] * n + np.array([code[v] for v in rec.vehicle], dtype=np.int64)
    order = np.argsort(trace_key, kind="stable")
    at = np.clip(np.searchsorted(trace_key[order], rec_key), 0, len(order) - 1)
    found = trace_key[order][at] == rec_key
    return {k: np.where(found, np.asarray(cols[k], dtype=np.float64)[order][at], np.nan) for k in have}


def threshold_entity(kind: str) -> str:
    """The line of a safety measure's threshold, drawn in its plot (a child of ``/plots/<kind>``)."""
    return f"{PLOTS}/{kind}/threshold"


def _final_rows(result: RunResult) -> tuple[VehicleRow, ...]:
    """The trace rows of the run's last step (phase ``final``/``released``), which no StepRecord carries."""
    cols = result.trace_columns()
    if len(cols["step"]) == 0:
        return ()
    last = int(cols["step"][-1])
    idx = np.flatnonzero(cols["step"] == last)
    phases = {str(cols["phase"][i]) for i in idx}
    if not phases <= {"final", "released"}:
        return ()
    rows = [VehicleRow(**{c: _py(cols[c][i]) for c in cols}) for i in idx]
    return tuple(sorted(rows, key=lambda r: (r.role != "TCAV", ROLES.index(r.role) if r.role in ROLES else 0)))


def _py(value: Any) -> Any:
    return value.item() if hasattr(value, "item") else value


def _ns(t_s: Sequence[float] | FloatArray) -> NDArray[np.timedelta64]:
    """Times [s] as nanosecond durations (one array: Rerun converts a list element by element)."""
    return np.round(np.asarray(t_s, dtype=np.float64) * 1e9).astype("timedelta64[ns]")


def _packed(rgba: Any) -> NDArray[np.uint32]:
    """Colours ``(r, g, b[, a])`` as packed ``0xRRGGBBAA``, Rerun's own encoding of a colour."""
    c = np.asarray(rgba, dtype=np.uint32)
    if c.size == 0:
        return np.zeros(0, dtype=np.uint32)
    c = c.reshape(-1, c.shape[-1])
    alpha = c[:, 3] if c.shape[1] == 4 else np.uint32(255)
    out = (c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | alpha
    return out.astype(np.uint32)


def vehicle_colours(scenario: Scenario) -> dict[str, tuple[int, int, int]]:
    """Each vehicle's colour, by id, in every view: the TCAV orange, the CHDVs ``CHDV_PALETTE`` in
    the scenario's order (lane change by lane change, rear to front), then, past the palette, colours
    spread around the hue circle by the golden angle (distinct from each other and the palette)."""
    out = {scenario.cav.id: TCAV_COLOUR}
    ids = [c.id for lc in scenario.lane_changes for c in lc.chdvs]
    taken = {TCAV_COLOUR, *CHDV_PALETTE}
    for k, vid in enumerate(ids):
        if k < len(CHDV_PALETTE):
            out[vid] = CHDV_PALETTE[k]
            continue
        m = k - len(CHDV_PALETTE)
        while True:
            rgb = _hsv((0.11 + 0.381966 * m) % 1.0, 0.55 + 0.25 * (m % 2), 0.95 - 0.15 * ((m // 2) % 2))
            m += 1
            if rgb not in taken:
                break
        taken.add(rgb)
        out[vid] = rgb
    return out


def _hsv(h: float, s: float, v: float) -> tuple[int, int, int]:
    import colorsys

    r, g, b = colorsys.hsv_to_rgb(h, s, v)
    return (round(r * 255), round(g * 255), round(b * 255))


def _circle_colours(scenario: Scenario) -> dict[str, tuple[int, int, int]]:
    """Each vehicle's buffer circle: its colour, grey for a less active CHDV (the paper's Figure 2)."""
    colour = vehicle_colours(scenario)
    for lc in scenario.lane_changes:
        for c in lc.chdvs:
            if c.cooperation != "active":
                colour[c.id] = INACTIVE_COLOUR
    return colour


# ---- the record batches ----------------------------------------------------------------------------
class _Batch:
    """Columns of many entities over the same rows, sent at once (``RecordingStream.send_record_batch``).

    Rerun splits a batch into one chunk per entity path (``rerun.chunk.Chunk.from_record_batch``),
    so a whole recording is a few calls from Python instead of a ``log`` or ``send_columns`` per
    entity. Each column is an Arrow list array, one list per row, of the component's own Arrow type
    (``rerun.components.<Type>.arrow_type()``), named and tagged after Rerun's descriptor
    (``rerun.<Archetype>.descriptor_<field>()``). With an index (``step=``, ``sim_time=``; a sequence
    is int64, a duration ``timedelta64[ns]``) the rows are temporal; without, the batch is static
    (one row).
    """

    def __init__(self, rows: int, **index: Any) -> None:
        import pyarrow as pa

        self.rows = rows
        self.static = not index
        self.fields: list[Any] = []
        self.arrays: list[Any] = []
        self._uniform: dict[int, Any] = {}  # values per row -> offsets
        for name, values in index.items():
            array = pa.array(values)
            meta = {b"rerun:kind": b"index", b"rerun:index_name": name.encode()}
            self.fields.append(pa.field(name, array.type, nullable=False, metadata=meta))
            self.arrays.append(array)

    def add(self, entity: str, descriptor: Any, values: Any, counts: Any = None) -> None:
        """The component ``descriptor`` of ``entity``: ``counts[i]`` of ``values`` at row ``i`` (None: as
        many at every row). ``values``: numbers, strings, ``(n, 2)`` points, or for a strip component
        ``(points, lengths)``, or an Arrow array of the component's type."""
        import pyarrow as pa

        c = _component(descriptor.archetype, descriptor.component, descriptor.component_type)
        if isinstance(values, pa.Array):
            array = values
        elif c.kind == "strips":  # a list of points each
            points, lengths = values
            inner = pa.FixedSizeListArray.from_arrays(_f32(points), type=c.type.value_type)
            array = pa.ListArray.from_arrays(_offsets(lengths), inner, type=c.type)
        elif c.kind == "points":
            array = pa.FixedSizeListArray.from_arrays(_f32(values), type=c.type)
        elif c.kind == "number":
            array = pa.array(np.asarray(values, dtype=c.numpy), type=c.type)
        else:
            array = pa.array(values, type=c.type)
        if counts is None:  # as many at every row
            per, rest = divmod(len(array), self.rows)
            if rest:
                raise ValueError(f"{entity} {descriptor.component}: {len(array)} values over {self.rows} rows")
            if per not in self._uniform:
                self._uniform[per] = pa.array(np.arange(self.rows + 1, dtype=np.int32) * np.int32(per))
            offsets = self._uniform[per]
        else:
            offsets = _offsets(counts)
        column = pa.ListArray.from_arrays(offsets, array)
        self.fields.append(_field(entity, c, column.type))
        self.arrays.append(column)

    def constant(self, entity: str, descriptor: Any, value: Any) -> None:
        """One value of ``descriptor`` at every row (a style: Rerun applies it to every instance)."""
        self.add(
            entity,
            descriptor,
            np.full(self.rows, value) if isinstance(value, (bool, int, float)) else [value] * self.rows,
        )

    def send(self, stream: Any) -> None:
        import pyarrow as pa

        batch = pa.RecordBatch.from_arrays(self.arrays, schema=pa.schema(self.fields))
        if self.static:
            stream.send_record_batch(batch, index=None)
        else:
            stream.send_record_batch(batch)


def _repeat(strings: list[str], times: int) -> Any:
    """``strings`` over and over, ``times`` times, as one Arrow string array made from its buffers (no
    Python list of them all, and not ``Array.take``: its first use imports ``pyarrow.compute``, ~30 ms)."""
    import pyarrow as pa

    encoded = [s.encode() for s in strings]
    offsets = np.zeros(len(encoded) * times + 1, dtype=np.int32)
    np.cumsum(np.tile(np.array([len(b) for b in encoded], dtype=np.int32), times), out=offsets[1:])
    data = b"".join(encoded) * times
    return pa.StringArray.from_buffers(len(offsets) - 1, pa.py_buffer(offsets), pa.py_buffer(data))


@dataclass(frozen=True, eq=False)  # one per component (_component), hashed by identity (_field)
class _Component:
    """What a column of one component needs: its Arrow type (and how to fill it), its field metadata."""

    type: Any
    kind: str  # strips, points, number, other
    numpy: Any  # numpy dtype of a number
    metadata: dict[bytes, bytes]


@functools.cache
def _field(entity: str, c: _Component, column_type: Any) -> Any:
    """The Arrow field of a column of ``entity`` (made once per process: the same for every recording)."""
    import pyarrow as pa

    meta = {b"rerun:entity_path": entity.encode(), **c.metadata}
    return pa.field(f"{entity}:{c.metadata[b'rerun:component'].decode()}", column_type, metadata=meta)


@functools.cache
def _component(archetype: str, component: str, component_type: str) -> _Component:
    """Of Rerun's descriptor of a component (e.g. ``Boxes2D:centers``, ``rerun.components.Position2D``)."""
    import pyarrow as pa
    import rerun as rr

    typ = getattr(rr.components, component_type.rsplit(".", 1)[1]).arrow_type()
    if pa.types.is_list(typ):
        kind, numpy = "strips", None
    elif pa.types.is_fixed_size_list(typ):
        kind, numpy = "points", None
    elif pa.types.is_floating(typ) or pa.types.is_integer(typ):
        kind, numpy = "number", typ.to_pandas_dtype()
    else:
        kind, numpy = "other", None
    metadata = {
        b"rerun:kind": b"data",
        b"rerun:archetype": archetype.encode(),
        b"rerun:component": component.encode(),
        b"rerun:component_type": component_type.encode(),
    }
    return _Component(typ, kind, numpy, metadata)


def _f32(points: Any) -> Any:
    import pyarrow as pa

    return pa.array(np.ascontiguousarray(points, dtype=np.float32).ravel())


def _offsets(counts: Any) -> Any:
    import pyarrow as pa

    out = np.zeros(len(counts) + 1, dtype=np.int32)
    np.cumsum(counts, out=out[1:])
    return pa.array(out)


# ---- what is logged --------------------------------------------------------------------------------
def _log_documents(static: _Batch, scenario: Scenario, prov: dict[str, Any] | None = None) -> None:
    """The document of the run (``RUN_DOCUMENT``, Markdown): the scenario as loaded, the provenance."""
    import rerun as rr

    static.add(RUN_DOCUMENT, rr.TextDocument.descriptor_text(), [run_document(scenario, prov)])
    static.add(RUN_DOCUMENT, rr.TextDocument.descriptor_media_type(), [rr.MediaType.MARKDOWN.value])


def _log_legend(static: _Batch, scenario: Scenario) -> None:
    """The legend of the vehicles' colours (``LEGEND``, :func:`legend_entries`): labels in colour."""
    import rerun as rr

    entries = legend_entries(scenario)
    dots = rr.Points2D
    static.add(LEGEND, dots.descriptor_positions(), np.array([(x, y) for x, y, _, _ in entries]))
    static.add(LEGEND, dots.descriptor_labels(), [t for _, _, t, _ in entries])
    static.add(LEGEND, dots.descriptor_colors(), _packed([c for _, _, _, c in entries]))
    static.add(LEGEND, dots.descriptor_radii(), [0.0])
    static.add(LEGEND, dots.descriptor_show_labels(), [True])


def run_document(scenario: Scenario, prov: dict[str, Any] | None = None) -> str:
    """The text of ``RUN_DOCUMENT``: the scenario as loaded (YAML, SI units), then a table of its
    provenance (``prov``; by default the run's, :func:`cavlc.outputs.summary.run_provenance`)."""
    rows = provenance_rows(run_provenance(scenario) if prov is None else prov)
    table = "\n".join(f"| {k} | {v} |" for k, v in rows)
    try:
        text = _cached_yaml(scenario)
    except TypeError:  # a scenario that cannot be hashed (none of cavlc's): not cached
        text = _scenario_yaml(scenario)
    return (
        f"**Scenario `{scenario.name}`**, as loaded (SI units):\n\n```yaml\n{text}```\n\n"
        f"**Provenance**:\n\n| what | version or value |\n| --- | --- |\n{table}\n"
    )


def _scenario_yaml(scenario: Scenario) -> str:
    """The scenario as YAML (``cavlc.scenario.to_document``)."""
    import yaml

    from cavlc.scenario import to_document

    dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)  # libyaml when there, ten times faster
    return yaml.dump(to_document(scenario), Dumper=dumper, sort_keys=False, allow_unicode=True)


#: ``_scenario_yaml`` once per scenario value in a process (about 0.4 ms; only repeated recordings
#: of one scenario gain from it, as in the benchmark, not ``cavlc run``'s one recording per process).
_cached_yaml = functools.lru_cache(maxsize=16)(_scenario_yaml)


def _log_road(static: _Batch, b: ViewBounds) -> None:
    """The road, static: its markings as they are (``/road/world/markings``: edges, lane centres,
    dashes) over the run's extent and, beyond it, as far as the TCAV's frame can see."""
    import rerun as rr

    margin = 2.5 * b.ahead_m + _DASH_PERIOD_M  # the view's width and its left margin
    x0, x1 = b.x_min_m - margin, b.x_max_m + margin
    start = math.floor(x0 / _DASH_PERIOD_M) * _DASH_PERIOD_M
    dashes = (
        start + _DASH_M / 2.0 + _DASH_PERIOD_M * np.arange(math.ceil((x1 - start) / _DASH_PERIOD_M), dtype=np.float64)
    )
    points, colours, radii = _markings(b, x0, x1, dashes)
    lines = rr.LineStrips2D
    entity = f"{WORLD}/markings"
    static.add(entity, lines.descriptor_strips(), (points, np.full(len(colours), 2)))
    static.add(entity, lines.descriptor_colors(), colours)
    static.add(entity, lines.descriptor_radii(), radii)
    static.add(entity, lines.descriptor_draw_order(), [1.0])


def _markings(b: ViewBounds, x0: float, x1: float, dash_x: FloatArray) -> tuple[FloatArray, Any, Any]:
    """Road markings as 2-point strips: the two edges and the lane centres over ``[x0, x1]``, and
    3 m dashes between lanes centred at ``dash_x``. Returns the points (P, 2), and a colour and a
    radius per strip."""
    w, lanes = b.lane_width_m, b.lanes
    lo, hi = float(road_y(-0.5 * w)), float(road_y((lanes - 0.5) * w))
    ys = np.concatenate([[lo, hi], road_y(np.arange(lanes) * w)])  # edges, centres
    lines = np.zeros((len(ys), 2, 2))
    lines[:, 0, 0], lines[:, 1, 0], lines[:, :, 1] = x0, x1, ys[:, None]
    divider_y = road_y((np.arange(1, lanes) - 0.5) * w)
    dashes = np.zeros((len(divider_y), len(dash_x), 2, 2))
    dashes[..., 0, 0] = dash_x - _DASH_M / 2.0
    dashes[..., 1, 0] = dash_x + _DASH_M / 2.0
    dashes[..., 1] = divider_y[:, None, None]
    n = dashes.shape[0] * dashes.shape[1]
    colours = _packed([MARKING_COLOUR] * 2 + [CENTRE_COLOUR] * lanes + [MARKING_COLOUR] * n)
    radii = np.array([0.12] * 2 + [0.04] * lanes + [0.1] * n, dtype=np.float32)
    return np.concatenate([lines.reshape(-1, 2), dashes.reshape(-1, 2)]), colours, radii


def _log_road_views(steps: _Batch, static: _Batch, scenario: Scenario, rec: Recorded, b: ViewBounds) -> None:
    """The road as it is (``/road/world``) and, for the view in the TCAV's frame, the transform of
    that frame (``/road/relative``: translated by x_TCAV along the road at each step). That view shows
    the world's entities through it, at ``x - x_TCAV``: the scene is logged once, the road goes by."""
    import rerun as rr

    _log_road(static, b)
    colour = vehicle_colours(scenario)
    row_colours = _packed([colour[v] for v in rec.vehicle])
    _log_scene(steps, WORLD, scenario, rec, row_colours)
    translation = np.column_stack([rec.tcav_x, np.zeros(rec.frames), np.zeros(rec.frames)])
    steps.add(RELATIVE, rr.Transform3D.descriptor_translation(), translation)
    # in that frame: the lane labels at its left, the metre grid and its labels below the road; on the
    # same entity (one chunk, not a static one more)
    frame = road_layout(b)
    dots, lines, n, w = rr.Points2D, rr.LineStrips2D, b.lanes, b.lane_width_m
    ticks = np.array(frame.ticks)
    lane_y = road_y(np.arange(n) * w) - 0.5 * LABEL_PX / frame.px_per_m  # the label's middle on the lane's centre
    where = np.concatenate(
        [
            np.column_stack([np.full(n, frame.lane_label_x), lane_y]),
            np.column_stack([ticks, np.full(len(ticks), frame.scale_y)]),
        ]
    )
    texts = [f"lane {i}" for i in range(n)] + [_metres(t) for t in frame.ticks]
    steps.add(RELATIVE, dots.descriptor_positions(), np.tile(where, (rec.frames, 1)))
    steps.add(RELATIVE, dots.descriptor_labels(), _repeat(texts, rec.frames))
    steps.add(
        RELATIVE,
        dots.descriptor_colors(),
        np.tile(_packed([CENTRE_COLOUR] * n + [SCALE_COLOUR] * len(ticks)), rec.frames),
    )
    steps.constant(RELATIVE, dots.descriptor_radii(), 0.0)
    steps.constant(RELATIVE, dots.descriptor_show_labels(), True)
    steps.constant(RELATIVE, dots.descriptor_draw_order(), 2.0)
    grid = np.zeros((len(ticks), 2, 2))
    grid[:, :, 0] = ticks[:, None]
    grid[:, 0, 1], grid[:, 1, 1] = road_y((n - 0.5) * w), frame.scale_y - 1.0 / frame.px_per_m
    steps.add(
        RELATIVE,
        lines.descriptor_strips(),
        (np.tile(grid.reshape(-1, 2), (rec.frames, 1)), np.full(len(ticks) * rec.frames, 2)),
    )
    steps.add(RELATIVE, lines.descriptor_colors(), _packed([GRID_COLOUR] * rec.frames))
    steps.constant(RELATIVE, lines.descriptor_radii(), -0.75)  # negative: in UI points, whatever the zoom
    steps.constant(RELATIVE, lines.descriptor_draw_order(), 0.5)
    _log_vehicles(steps, RELATIVE, scenario, rec, rec.tcav_x, row_colours, frame)


def _metres(x: float) -> str:
    """A grid line's label: its distance to the TCAV, ``−20 m``, ``0 m``, ``+20 m``."""
    return "0 m" if x == 0 else f"{'+' if x > 0 else '−'}{abs(x):g} m"


def _log_scene(steps: _Batch, root: str, scenario: Scenario, rec: Recorded, row_colours: Any) -> None:
    """Per step under ``root``: boxes, buffer circles, the TCAV's plan, the CHDVs' predictions, and
    the predicted points (``row_colours``: each row's vehicle colour, packed). Styles (draw order,
    radii, ...) are one value per row: no static chunk of their own per entity."""
    import rerun as rr

    colour = vehicle_colours(scenario)
    circle = _circle_colours(scenario)
    centres = np.column_stack([rec.x, -rec.y])
    R = scenario.vehicle.buffer_radius_m
    _log_vehicles(steps, root, scenario, rec, None, row_colours)

    circles, entity = rr.Ellipses2D, f"{root}/buffer_circles"
    steps.add(entity, circles.descriptor_centers(), centres, rec.counts)
    steps.add(entity, circles.descriptor_colors(), _packed([circle[v] for v in rec.vehicle]), rec.counts)
    steps.add(entity, circles.descriptor_half_sizes(), np.full((len(rec.x), 2), R), rec.counts)
    steps.constant(entity, circles.descriptor_line_radii(), 0.05)
    steps.constant(entity, circles.descriptor_draw_order(), 20.0)

    # the TCAV's plan and the CHDVs' predictions: strips from the current position, and the predicted
    # points k = 1..Np as dots (their spacing is the speed) on the same entity, in the vehicle's colour
    lines, dots = rr.LineStrips2D, rr.Points2D
    plan_frame = np.repeat(np.arange(rec.frames), rec.plan_counts)
    plan = rec.plan_points
    plan_lengths = rec.plan_counts[rec.plan_counts > 0]
    later = ~_firsts(plan_lengths, len(plan))
    entity = f"{root}/tcav_plan"
    tcav = _packed([TCAV_COLOUR] * steps.rows)
    steps.add(entity, lines.descriptor_strips(), (plan, plan_lengths), (rec.plan_counts > 0).astype(np.int64))
    steps.add(entity, lines.descriptor_colors(), tcav)
    steps.constant(entity, lines.descriptor_radii(), 0.15)
    steps.constant(entity, lines.descriptor_draw_order(), 25.0)
    steps.add(entity, dots.descriptor_positions(), plan[later], np.bincount(plan_frame[later], minlength=rec.frames))
    steps.add(entity, dots.descriptor_colors(), tcav)  # one a row: every dot of the row
    _horizon_style(steps, entity)

    pred_point_frame = np.repeat(rec.pred_frame, rec.pred_lengths)
    preds = rec.pred_points
    later = ~_firsts(rec.pred_lengths, len(preds))
    strip_rgb = np.array([colour[rec.vehicle[i]] for i in rec.pred_row.tolist()], dtype=np.uint32).reshape(-1, 3)
    alpha = np.full((len(strip_rgb), 1), PREDICTION_ALPHA, dtype=np.uint32)
    entity = f"{root}/chdv_predictions"
    steps.add(entity, lines.descriptor_strips(), (preds, rec.pred_lengths), rec.pred_counts)
    steps.add(entity, lines.descriptor_colors(), _packed(np.hstack([strip_rgb, alpha])), rec.pred_counts)
    steps.constant(entity, lines.descriptor_radii(), 0.12)
    steps.constant(entity, lines.descriptor_draw_order(), 24.0)
    later_frames = np.bincount(pred_point_frame[later], minlength=rec.frames)
    steps.add(entity, dots.descriptor_positions(), preds[later], later_frames)
    steps.add(entity, dots.descriptor_colors(), np.repeat(_packed(strip_rgb), rec.pred_lengths)[later], later_frames)
    _horizon_style(steps, entity)


def _log_vehicles(
    steps: _Batch,
    root: str,
    scenario: Scenario,
    rec: Recorded,
    offset_m: FloatArray | None,
    colours: Any,
    frame: RoadLayout | None = None,
) -> None:
    """The vehicles' boxes, with their ids as labels (``<root>/vehicles``), x less ``offset_m`` of the frame.

    In the TCAV's frame (``frame`` given), the labels shown are short ones on points of the same
    entity (:func:`vehicle_labels`), above or below the box, away from the TCAV's path; the boxes'
    own labels are hidden (the viewer puts them under the box, wrapped to its width). The TCAV's
    frame has boxes of its own and its view leaves out the road's: the viewer (Rerun 0.41) draws the
    labels of entities it shows through a transform at the wrong place."""
    import rerun as rr

    x = rec.x if offset_m is None else rec.x - offset_m[rec.frame]
    half = (scenario.vehicle.length_m / 2.0, scenario.vehicle.width_m / 2.0)
    boxes, entity = rr.Boxes2D, f"{root}/vehicles"
    steps.add(entity, boxes.descriptor_centers(), np.column_stack([x, -rec.y]), rec.counts)
    steps.add(entity, boxes.descriptor_colors(), colours, rec.counts)
    steps.add(entity, boxes.descriptor_labels(), rec.vehicle, rec.counts)
    steps.add(entity, boxes.descriptor_half_sizes(), np.tile(half, (len(rec.x), 1)), rec.counts)  # one per box
    steps.constant(entity, boxes.descriptor_show_labels(), frame is None)
    steps.constant(entity, boxes.descriptor_draw_order(), 30.0)
    steps.constant(entity, boxes.descriptor_radii(), 0.06)
    if frame is None:
        return
    points, texts = vehicle_labels(scenario, rec, frame, x)
    dots = rr.Points2D
    steps.add(entity, dots.descriptor_positions(), points, rec.counts)
    steps.add(entity, dots.descriptor_labels(), texts, rec.counts)
    steps.add(entity, dots.descriptor_colors(), colours, rec.counts)
    steps.constant(entity, dots.descriptor_radii(), 0.0)
    steps.constant(entity, dots.descriptor_show_labels(), True)
    steps.constant(entity, dots.descriptor_draw_order(), 31.0)


def vehicle_labels(scenario: Scenario, rec: Recorded, frame: RoadLayout, x: FloatArray) -> tuple[FloatArray, list[str]]:
    """Each row's label in the road view: its point (view coordinates, x given) and its text.

    The text is short, the CHDV's role (the lane change under way is the only one on the road; the
    legend names the vehicle) or the TCAV's id. A CHDV's label is on the side of its lane away from
    the lane the TCAV comes from (above its box when the TCAV changes to a higher lane), the TCAV's
    on the side away from its target lane: no label is between the TCAV and its target lane, where
    its path is, and the labels of one lane are side by side (``road_layout`` frames them)."""
    lanes = [scenario.cav.lane] + [lc.target_lane for lc in scenario.lane_changes]
    up = np.array([b >= a for a, b in itertools.pairwise(lanes)] or [True])
    j = np.clip(rec.lane_change, 0, len(up) - 1)
    tcav = np.array([r == "TCAV" for r in rec.role], dtype=bool)
    above = up[j] != tcav
    hw = scenario.vehicle.width_m / 2.0
    y = road_y(rec.y)
    label_y = np.where(above, y - hw - frame.gap_m - frame.label_m, y + hw + frame.gap_m)
    texts = [scenario.cav.id if t else r for t, r in zip(tcav.tolist(), rec.role, strict=True)]
    return np.column_stack([x, label_y]), texts


def _horizon_style(steps: _Batch, entity: str) -> None:
    """The predicted points: dots above the strips (their colour is the vehicle's, logged apart)."""
    import rerun as rr

    steps.constant(entity, rr.Points2D.descriptor_radii(), 0.3)
    steps.constant(entity, rr.Points2D.descriptor_draw_order(), 26.0)


def _firsts(lengths: IntArray, n: int) -> NDArray[np.bool_]:
    """Of ``n`` points in strips of ``lengths``: which is a strip's first (k = 0, the current position)."""
    out = np.zeros(n, dtype=bool)
    out[(np.cumsum(lengths) - lengths)[lengths > 0]] = True
    return out


#: What a series holds where a vehicle has no value (see :func:`_log_series`).
NO_VALUE = math.inf


def _log_series(steps: _Batch, scenario: Scenario, rec: Recorded, kinds: Sequence[str]) -> None:
    """One entity per kind, ``/plots/<kind>``, with one scalar per vehicle at every frame: instance
    ``i`` is the series of one vehicle (the TCAV first where the kind applies to it, then the CHDVs
    lane change by lane change, rear to front), named by its id and in its colour (``vehicle_colours``,
    as on the road; ``SeriesLines`` on every row, so that any time range finds them). The margins'
    plots also draw ``ZERO``, a line at 0.

    Where a vehicle has no value (before or after its lane change; what is applied, at the final
    state; a margin without its reference) the series holds ``NO_VALUE``, +inf: the viewer draws
    no point for a value that is not finite, so the line stops there. Not NaN, which it would draw
    the same way, because ``rerun rrd compare`` finds NaN unequal to NaN: two runs would differ.
    Not Arrow nulls: Rerun's scalars may not be null (``rerun rrd verify``). Not one entity per
    lane change: their chunks would cost about 0.1 ms each, nine per lane change.

    Margins are vectorized with the formulas of :func:`margins`, each CHDV against its reference
    (``REFERENCE``) in the same frame.
    """
    import pyarrow as pa
    import rerun as rr

    chdvs = [(j, c.role, c.id) for j, lc in enumerate(scenario.lane_changes) for c in lc.chdvs]
    instance: dict[tuple[int, str], int] = {(j, role): i for i, (j, role, _) in enumerate(chdvs)}
    tcav = np.array([r == "TCAV" for r in rec.role], dtype=bool)
    inst = np.array(  # instance among the CHDVs; -1: the TCAV; -2: not plotted
        [
            -1 if t else instance.get((j, r), -2)
            for t, j, r in zip(tcav, rec.lane_change.tolist(), rec.role, strict=True)
        ],
        dtype=np.int64,
    )
    known = inst >= -1
    # each CHDV row's reference row in the same frame (-1: none)
    at = {(f, r): i for i, (f, r) in enumerate(zip(rec.frame.tolist(), rec.role, strict=True))}
    ref = np.array(
        [
            at.get((f, REFERENCE[r]), -1) if r in REFERENCE else -1
            for f, r in zip(rec.frame.tolist(), rec.role, strict=True)
        ],
        dtype=np.int64,
    )
    s = np.array([1.0 if r.startswith("F") else -1.0 for r in rec.role])
    l1, l2 = scenario.safety.l1_m, scenario.safety.l2_m
    gap_l = np.where(np.array([REFERENCE.get(r) == "TCAV" for r in rec.role]), l1, l2)
    has_ref = rec.live & (ref >= 0) & known & ~tcav
    r_ = np.where(ref >= 0, ref, 0)
    dx, dy, dv = rec.x[r_] - rec.x, rec.y[r_] - rec.y, rec.v[r_] - rec.v
    two_r = 2.0 * scenario.vehicle.buffer_radius_m
    values = {
        "x": (rec.x, known),
        "v": (rec.v, known),
        "a": (rec.a, known & rec.live),
        "jerk": (rec.jerk, known & rec.live),
        "status": (rec.status, known & rec.live),
        "velocity_slack": (rec.slack, known & rec.live & ~tcav),
        "gap_margin": (s * dx - gap_l, has_ref),
        "circle_margin": (np.hypot(dx, dy) - two_r, has_ref),
        "velocity_margin": (s * dv, has_ref),
        "qps": (rec.qps, known & ~np.isnan(rec.qps)),
        "iterations": (rec.iterations, known & ~np.isnan(rec.iterations)),
        "solve_time": (rec.solve_ms, known & ~np.isnan(rec.solve_ms)),
    }
    for k in SAFETY_SERIES:
        m = rec.measures.get(k, np.full(len(rec.x), np.nan))
        values[k] = (m, known & np.isfinite(m))
    # the styles, one Arrow array each for every kind: with the TCAV, and without
    names = [v if v.endswith(role) else f"{v} ({role})" for _, role, v in chdvs]
    colour = vehicle_colours(scenario)
    colours = [colour[v] for _, _, v in chdvs]
    styles = {
        with_tcav: (
            _repeat([scenario.cav.id, *names] if with_tcav else names, rec.frames),
            pa.array(np.tile(_packed([TCAV_COLOUR, *colours] if with_tcav else colours), rec.frames)),
        )
        for with_tcav in (True, False)
    }
    widths = pa.array(np.full(rec.frames, 1.5, dtype=np.float32))
    for kind in kinds:
        v, applies = values[kind]
        with_tcav = SERIES[kind][1]
        col = inst + 1 if with_tcav else inst
        sel = applies & (col >= 0)
        out = np.full((rec.frames, len(chdvs) + int(with_tcav)), NO_VALUE)
        out[rec.frame[sel], col[sel]] = v[sel]
        entity = f"{PLOTS}/{kind}"
        steps.add(entity, rr.Scalars.descriptor_scalars(), out.ravel())
        steps.add(entity, rr.SeriesLines.descriptor_names(), styles[with_tcav][0])
        steps.add(entity, rr.SeriesLines.descriptor_colors(), styles[with_tcav][1])
        steps.add(entity, rr.SeriesLines.descriptor_widths(), widths)
    for kind in SAFETY_SERIES:  # each measure's threshold, a line
        if kind not in kinds:
            continue
        limit = float(getattr(scenario.safety_measures, kind))
        unit = SERIES[kind][0].split("[")[1].split("]")[0]
        entity = threshold_entity(kind)
        steps.add(entity, rr.Scalars.descriptor_scalars(), np.full(rec.frames, limit))
        steps.add(entity, rr.SeriesLines.descriptor_names(), _repeat([f"threshold {limit:g} {unit}"], rec.frames))
        steps.add(entity, rr.SeriesLines.descriptor_colors(), _packed([ZERO_COLOUR] * rec.frames))
        steps.constant(entity, rr.SeriesLines.descriptor_widths(), 1.0)
    if MARGIN_SERIES & set(kinds):  # the margins' zero line: their constraint's boundary
        steps.add(ZERO, rr.Scalars.descriptor_scalars(), np.zeros(rec.frames))
        steps.add(ZERO, rr.SeriesLines.descriptor_names(), _repeat(["0: the constraint's boundary"], rec.frames))
        steps.add(ZERO, rr.SeriesLines.descriptor_colors(), _packed([ZERO_COLOUR] * rec.frames))
        steps.constant(ZERO, rr.SeriesLines.descriptor_widths(), 1.0)


def is_key_event(e: Event) -> bool:
    """Whether ``e`` tells a lane change's story (``KEY_EVENTS``): feasible, started, completed,
    aborted, or failed (an error that ends it: not feasible within the wait, the time limit)."""
    return e.kind in KEY_EVENT_KINDS or (e.kind == "infeasible_start" and e.level == "error")


def _log_events(stream: Any, events: Sequence[Event]) -> None:
    """The loop's events as text logs with levels, one row each, in order: the lane changes' key
    events (``KEY_EVENTS``) apart from the rest (``STEP_EVENTS``: waiting, solver failures, fallbacks)."""
    import rerun as rr

    if not events:
        return
    key = [is_key_event(e) for e in events]
    for entity, chosen in ((KEY_EVENTS, True), (STEP_EVENTS, False)):
        these = [e for e, k in zip(events, key, strict=True) if k == chosen]
        if not these:
            continue
        batch = _Batch(
            len(these), step=np.array([e.step for e in these], dtype=np.int64), sim_time=_ns([e.t for e in these])
        )
        batch.add(entity, rr.TextLog.descriptor_text(), [event_text(e) for e in these])
        batch.add(entity, rr.TextLog.descriptor_level(), [e.level.upper() for e in these])
        batch.send(stream)


def event_text(e: Event) -> str:
    """How an event reads in the recording's log: ``kind: message [lane change j, vehicle]``."""
    where = ", ".join(x for x in (f"lane change {e.lane_change}" if e.lane_change >= 0 else "", e.vehicle) if x)
    return f"{e.kind}: {e.message}" + (f" [{where}]" if where else "")
