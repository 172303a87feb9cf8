"""Rerun recordings of a run: every step, its plans, margins and events, in one ``.rrd`` file.

:class:`Recorder` is an observer of the closed loop
(:class:`cavlc.core.loop.Observer`): it only buffers the loop's
:class:`~cavlc.core.loop.StepRecord` and :class:`~cavlc.core.loop.Event`
objects while the run goes on. :meth:`Recorder.finish` turns the buffers into
columns and sends them at once (``send_columns`` with the ``step`` and
``sim_time`` timelines), logs the static things once (road, scenario,
versions, series styles), embeds the blueprint (:func:`blueprint`, built apart
from the logging code) and moves the file into place. Entity paths, colours,
margins and orientation are documented in ``docs/recording.md``.

This is the only module of cavlc that imports Rerun, and it does so inside
:meth:`Recorder.finish`, so importing it is cheap.

Files are written beside their target and renamed into place after the
stream is flushed and closed: a run that fails or is killed never leaves a
file under the target name.
"""

from __future__ import annotations

import functools
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from cavlc.config import ROLES, Scenario
from cavlc.core.loop import Event, RunResult, StepRecord, VehicleRow
from cavlc.errors import CavlcError
from cavlc.tracefile import publish

if TYPE_CHECKING:
    import rerun.blueprint as rrb

FloatArray = NDArray[np.float64]

APPLICATION_ID = "cavlc"

#: The road as it is (road coordinates) and in the TCAV's frame (x - x_TCAV); see docs/recording.md.
WORLD = "/road/world"
RELATIVE = "/road/relative"
PLOTS = "/plots"
EVENTS = "/events"
DOCS = "/docs"

# Colours (RGB) of the road view: the paper's Figure 2 (active green, less active grey), the TCAV orange.
TCAV_COLOUR = (255, 140, 0)
ACTIVE_COLOUR = (46, 204, 64)
INACTIVE_COLOUR = (150, 150, 150)
MARKING_COLOUR = (235, 235, 235)
CENTRE_COLOUR = (110, 110, 110)
HORIZON_COLOUR = (255, 255, 255)
PREDICTION_ALPHA = 150
#: Colours of the plots, one per role (the road view's colours would make the CHDVs' lines alike).
ROLE_COLOURS: dict[str, tuple[int, int, int]] = {
    "TCAV": TCAV_COLOUR,
    "FHDV2": (148, 103, 189),
    "FHDV1": (31, 119, 180),
    "PHDV1": (214, 39, 40),
    "PHDV2": (227, 119, 194),
}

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
}
SERIES_GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("margins", ("gap_margin", "circle_margin", "velocity_margin")),
    ("motion", ("x", "v", "a", "jerk")),
    ("solver", ("velocity_slack", "status")),
)

#: Reference of each CHDV role for its margins: the vehicle it is constrained against.
REFERENCE = {"FHDV1": "TCAV", "PHDV1": "TCAV", "FHDV2": "FHDV1", "PHDV2": "PHDV1"}

_DASH_M = 3.0  # lane-marking dash [m]
_DASH_PERIOD_M = 12.0  # dash + gap [m]


class RecordingError(CavlcError):
    """A recording that could not be written (the CLI prints it and exits 2)."""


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
    if row.role == "TCAV":
        return 3 if row.status.startswith("fallback") else TCAV_STATUS_CODES.get(row.status, 1)
    return CHDV_STATUS_CODES[row.status]


def road_y(y_m: float | NDArray[np.floating[Any]]) -> Any:
    """View coordinate of a lateral position: 2D views draw y downwards, so lane 0 is at the bottom."""
    return -np.asarray(y_m, dtype=np.float64)


@dataclass(frozen=True)
class _Frame:
    """One recorded step: the vehicles drawn, the plans, and the plotted values."""

    step: int
    t: float
    rows: tuple[VehicleRow, ...]
    plan_x_m: FloatArray  # TCAV, k = 0..Np (0: the current position)
    plan_y_m: FloatArray
    chdv_plan_x_m: dict[str, FloatArray]  # role -> k = 0..Np


@dataclass(frozen=True)
class ViewBounds:
    """What the road views frame [m, road coordinates]: the run's extent and the spread around the TCAV."""

    x_min_m: float
    x_max_m: float
    ahead_m: float  # half-width of the TCAV-following view
    lanes: int
    lane_width_m: float


def blueprint(b: ViewBounds, plots: str = "margins") -> rrb.Blueprint:
    """The viewer layout: the road in the TCAV's frame, the whole road, plots by kind (the tab ``plots``
    in front, see ``SERIES_GROUPS``), events, documents."""
    import rerun.blueprint as rrb

    w = b.lane_width_m
    y_range = (-(b.lanes - 0.5) * w - 1.0, 0.5 * w + 1.0)  # view y (lane 0 at the bottom)
    follow = rrb.Spatial2DView(
        origin=RELATIVE,
        name="Road in the TCAV's frame (x − x_TCAV)",
        visual_bounds=rrb.VisualBounds2D(x_range=(-b.ahead_m, b.ahead_m), y_range=y_range),
    )
    whole = rrb.Spatial2DView(
        origin=WORLD,
        name="Road, whole run",
        visual_bounds=rrb.VisualBounds2D(x_range=(b.x_min_m, b.x_max_m), y_range=y_range),
    )
    tabs = []
    for group, names in SERIES_GROUPS:
        views = [
            rrb.TimeSeriesView(
                origin=f"{PLOTS}/{n}",
                name=SERIES[n][0],
                plot_legend=rrb.PlotLegend(rrb.Corner2D.LeftTop if i == 0 else None, visible=i == 0),
            )
            for i, n in enumerate(names)
        ]
        tabs.append(rrb.Grid(*views, grid_columns=len(views) if len(views) < 4 else 2, name=group))
    side = rrb.Vertical(
        rrb.TextLogView(
            origin=EVENTS,
            name="Events",
            columns=rrb.TextLogColumns(
                text_log_columns=[rrb.encodings.TextLogColumn(k) for k in ("LogLevel", "Body")],
            ),
        ),
        rrb.Tabs(
            rrb.TextDocumentView(origin=f"{DOCS}/scenario", name="Scenario"),
            rrb.TextDocumentView(origin=f"{DOCS}/versions", name="Versions"),
        ),
        row_shares=[1.0, 1.0],
    )
    return rrb.Blueprint(
        rrb.Vertical(
            follow,
            whole,
            rrb.Horizontal(
                rrb.Tabs(*tabs, active_tab=[g for g, _ in SERIES_GROUPS].index(plots)), side, column_shares=[3.0, 1.4]
            ),
            row_shares=[1.25, 0.85, 3.9],
        ),
        rrb.TimePanel(timeline="sim_time", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


@functools.cache
def versions() -> dict[str, str]:
    """Versions of what made a recording."""
    out = {"cavlc": "", "python": platform.python_version()}
    for dist in ("cavlc", "numpy", "rerun-sdk", "piqp", "qpsolvers"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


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

    def __init__(self, scenario: Scenario, path: str | Path) -> None:
        self.scenario = scenario
        self.path = Path(path)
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
    def frames(self, result: RunResult | None = None) -> list[_Frame]:
        """The recorded steps; with ``result``, also its final state (the rows after the last step)."""
        out = []
        for r in self._steps:
            tcav = next(row for row in r.rows if row.role == "TCAV")
            px = np.concatenate([[tcav.x], r.plan_x_m])
            py = np.concatenate([[tcav.y], r.plan_y_m])
            chdv = {
                row.role: np.concatenate([[row.x], r.chdv_plan_x_m[row.role]])
                for row in r.rows
                if row.role in r.chdv_plan_x_m
            }
            out.append(_Frame(r.step, r.t, r.rows, px, py, chdv))
        if result is not None:
            last = _final_rows(result)
            if last and (not out or last[0].step > out[-1].step):
                empty = np.zeros(0)
                out.append(_Frame(last[0].step, last[0].t, last, empty, empty, {}))
        return out

    def finish(self, result: RunResult | None = None) -> Path:
        """Write the recording (the run's final state too, given ``result``) and move it into place."""
        if self._done:
            raise RecordingError(f"{self.path}: the recording was already written")
        self._done = True
        frames = self.frames(result)
        bounds = self.bounds(frames)
        target = self.path
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
            os.close(fd)
        except OSError as exc:
            raise RecordingError(f"{target}: cannot write the recording there ({exc.strerror or exc})") from None
        tmp = Path(tmp_name)
        try:
            self._write(tmp, frames, bounds)
            publish(tmp, target)  # only a complete file (flushed, footer written) gets the target's name
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise RecordingError(f"{target}: cannot write the recording ({exc.strerror or exc})") from None
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return target

    def _write(self, path: Path, frames: Sequence[_Frame], bounds: ViewBounds) -> None:
        import rerun as rr

        rec = rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_id)
        rec.set_log_time_enabled(False)
        rec.save(path, default_blueprint=blueprint(bounds))
        rec.send_recording_name(self.scenario.name)
        _log_documents(rec, self.scenario)
        _log_road_views(rec, self.scenario, frames, bounds)
        _log_series(rec, self.scenario, frames)
        _log_events(rec, self._events)
        rec.flush()
        rec.disconnect()

    def bounds(self, frames: Sequence[_Frame]) -> ViewBounds:
        """Frames of the road views: every vehicle's position over the run, plus room for the circles."""
        sc = self.scenario
        R = sc.vehicle.buffer_radius_m
        xs = [row.x for f in frames for row in f.rows] or [0.0]
        spread = [abs(row.x - _tcav(f.rows).x) for f in frames for row in f.rows] or [0.0]
        pad = R + 2.0
        ahead = min(max(max(spread) + pad, 30.0), 150.0)
        return ViewBounds(min(xs) - pad, max(xs) + pad, ahead, sc.road.lanes, sc.road.lane_width_m)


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


def _tcav(rows: Sequence[VehicleRow]) -> VehicleRow:
    return next(r for r in rows if r.role == "TCAV")


def _ns(t_s: Sequence[float]) -> NDArray[np.timedelta64]:
    """Times [s] as nanosecond durations (one array: Rerun converts a list element by element)."""
    return np.round(np.asarray(t_s, dtype=np.float64) * 1e9).astype("timedelta64[ns]")


def _times(frames: Sequence[_Frame]) -> list[Any]:
    import rerun as rr

    steps = np.array([f.step for f in frames], dtype=np.int64)
    return [rr.TimeColumn("step", sequence=steps), rr.TimeColumn("sim_time", duration=_ns([f.t for f in frames]))]


def _colours(scenario: Scenario) -> dict[str, tuple[int, int, int]]:
    """Road-view colour of each vehicle id: the TCAV's, or its cooperation's (Figure 2)."""
    out = {scenario.cav.id: TCAV_COLOUR}
    for lc in scenario.lane_changes:
        for c in lc.chdvs:
            out[c.id] = ACTIVE_COLOUR if c.cooperation == "active" else INACTIVE_COLOUR
    return out


def _log_documents(rec: Any, scenario: Scenario) -> None:
    import rerun as rr
    import yaml

    from cavlc.scenario import to_document

    dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)  # libyaml when there, ten times faster
    text = yaml.dump(to_document(scenario), Dumper=dumper, sort_keys=False, allow_unicode=True)
    md = rr.MediaType.MARKDOWN
    rec.log(f"{DOCS}/scenario", rr.TextDocument(f"```yaml\n{text}```\n", media_type=md), static=True)
    table = "\n".join(f"| {k} | {v} |" for k, v in versions().items())
    rec.log(
        f"{DOCS}/versions",
        rr.TextDocument(f"| package | version |\n| --- | --- |\n{table}\n", media_type=md),
        static=True,
    )


def _dividers(x0: float, x1: float, b: ViewBounds) -> FloatArray:
    """Centres of the dashes between lanes over ``[x0, x1]`` (in phase with x = 0), shape (n, 2)."""
    w = b.lane_width_m
    start = math.floor(x0 / _DASH_PERIOD_M) * _DASH_PERIOD_M
    xs = start + _DASH_M / 2.0 + _DASH_PERIOD_M * np.arange(math.ceil((x1 - start) / _DASH_PERIOD_M))
    ys = road_y((np.arange(1, b.lanes) - 0.5) * w)
    return np.column_stack([np.tile(xs, len(ys)), np.repeat(ys, len(xs))])


def _log_road(rec: Any, root: str, x0: float, x1: float, b: ViewBounds, *, label_x: float | None = None) -> None:
    """Static road under ``root`` over ``[x0, x1]``: edges, lane centres (and lane labels at ``label_x``).

    The dashes between lanes are boxes of zero height (``markings/lanes``), logged by the caller."""
    import rerun as rr

    w = b.lane_width_m
    lo, hi = float(road_y(-0.5 * w)), float(road_y((b.lanes - 0.5) * w))
    edges = np.array([[(x0, lo), (x1, lo)], [(x0, hi), (x1, hi)]])
    rec.log(
        f"{root}/markings/edges", rr.LineStrips2D(edges, colors=MARKING_COLOUR, radii=0.12, draw_order=1.0), static=True
    )
    c0 = x0 if label_x is None else label_x + 8.0  # the centre lines start after the labels
    ys = road_y(np.arange(b.lanes) * w)
    centres = np.stack([np.column_stack([[c0, x1], [y, y]]) for y in ys])
    rec.log(
        f"{root}/markings/centres",
        rr.LineStrips2D(centres, colors=CENTRE_COLOUR, radii=0.04, draw_order=0.5),
        static=True,
    )
    rec.log(
        f"{root}/markings/lanes",
        rr.Boxes2D.from_fields(half_sizes=(_DASH_M / 2.0, 0.0), colors=MARKING_COLOUR, radii=0.1, draw_order=1.0),
        static=True,
    )
    if label_x is not None:
        labels = [f"lane {i}" for i in range(b.lanes)]
        rec.log(
            f"{root}/markings/lane_labels",
            rr.Points2D(
                np.column_stack([np.full(b.lanes, label_x), ys]), radii=0.01, labels=labels, colors=CENTRE_COLOUR
            ),
            static=True,
        )


@dataclass(frozen=True)
class _Scene:
    """Everything the road views draw, as flat arrays in road view coordinates (x, -y), per step."""

    times: list[Any]
    tcav_x: FloatArray  # per step
    centres: FloatArray  # (vehicles over all steps, 2)
    centre_step: NDArray[np.int64]  # step index (into frames) of each centre
    counts: list[int]
    colours: NDArray[np.uint32]  # packed 0xRRGGBBAA (Rerun's own encoding: no conversion)
    labels: list[str]
    plans: FloatArray  # (steps with a plan, Np + 1, 2)
    plan_counts: list[int]
    preds: FloatArray  # (CHDV predictions, Np + 1, 2)
    pred_step: NDArray[np.int64]
    pred_counts: list[int]
    pred_colours: NDArray[np.uint32]
    points: FloatArray  # predicted positions k = 1..Np of the TCAV and the CHDVs
    point_step: NDArray[np.int64]
    point_counts: list[int]


def _scene(scenario: Scenario, frames: Sequence[_Frame]) -> _Scene:
    colour = _colours(scenario)
    rows = [r for f in frames for r in f.rows]
    counts = [len(f.rows) for f in frames]
    centres = np.array([(r.x, -r.y) for r in rows]).reshape(-1, 2)
    plans, pred, pred_step, pred_colours, pred_counts, plan_counts = [], [], [], [], [], []
    points, point_step, point_counts = [], [], []
    for i, f in enumerate(frames):
        n_points = 0
        if len(f.plan_x_m):
            plans.append(np.column_stack([f.plan_x_m, -f.plan_y_m]))
            points.append(plans[-1][1:])
            n_points += len(plans[-1]) - 1
        plan_counts.append(1 if len(f.plan_x_m) else 0)
        k = 0
        for r in f.rows:
            xs = f.chdv_plan_x_m.get(r.role)
            if xs is not None:
                pred.append(np.column_stack([xs, np.full(len(xs), -r.y)]))
                pred_colours.append((*colour.get(r.vehicle, INACTIVE_COLOUR), PREDICTION_ALPHA))
                points.append(pred[-1][1:])
                n_points += len(xs) - 1
                k += 1
        pred_step += [i] * k
        pred_counts.append(k)
        point_step += [i] * n_points
        point_counts.append(n_points)
    return _Scene(
        times=_times(frames),
        tcav_x=np.array([_tcav(f.rows).x for f in frames]),
        centres=centres,
        centre_step=np.repeat(np.arange(len(frames)), counts),
        counts=counts,
        colours=_packed([(*colour.get(r.vehicle, INACTIVE_COLOUR), 255) for r in rows]),
        labels=[r.vehicle for r in rows],
        plans=_stack(plans),
        plan_counts=plan_counts,
        preds=_stack(pred),
        pred_step=np.array(pred_step, dtype=np.int64),
        pred_counts=pred_counts,
        pred_colours=_packed(pred_colours),
        points=np.concatenate(points) if points else np.zeros((0, 2)),
        point_step=np.array(point_step, dtype=np.int64),
        point_counts=point_counts,
    )


def _packed(rgba: Sequence[tuple[int, int, int, int]]) -> NDArray[np.uint32]:
    """Colours as packed ``0xRRGGBBAA`` (what Rerun stores: it sends these as they are)."""
    c = np.asarray(rgba, dtype=np.uint32).reshape(-1, 4)
    out = (c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | c[:, 3]
    return out.astype(np.uint32)


def _stack(strips: list[FloatArray]) -> Any:
    """Strips of one length as one (n, k, 2) array (Rerun's fast path), else the list."""
    if not strips:
        return np.zeros((0, 2, 2))
    return np.stack(strips) if len({len(s) for s in strips}) == 1 else strips


def _shift(a: Any, dx: FloatArray) -> Any:
    """``a`` with ``dx`` (one per strip or point) taken from its x."""
    if isinstance(a, list):
        return [s - np.array([d, 0.0]) for s, d in zip(a, dx, strict=True)]
    out = np.array(a, dtype=np.float64, copy=True)
    out[..., 0] -= dx.reshape((-1,) + (1,) * (out.ndim - 2)) if out.ndim > 2 else dx
    return out


def _log_scene(rec: Any, root: str, scenario: Scenario, sc: _Scene, offset_m: FloatArray | None) -> None:
    """Per step under ``root``: boxes, buffer circles, the TCAV's plan, the CHDVs' predictions, the
    predicted points; every x less ``offset_m`` of its step (None: the road; x_TCAV: the TCAV's frame)."""
    import rerun as rr

    def shifted(a: Any, step_of: NDArray[np.int64]) -> Any:
        return a if offset_m is None or len(step_of) == 0 else _shift(a, offset_m[step_of])

    half = (scenario.vehicle.length_m / 2.0, scenario.vehicle.width_m / 2.0)
    R = scenario.vehicle.buffer_radius_m
    centres = shifted(sc.centres, sc.centre_step)
    n = len(centres)
    rec.send_columns(
        f"{root}/vehicles",
        indexes=sc.times,
        columns=rr.Boxes2D.columns(
            centers=centres, half_sizes=np.tile(half, (n, 1)), colors=sc.colours, labels=sc.labels
        ).partition(sc.counts),
    )
    rec.log(f"{root}/vehicles", rr.Boxes2D.from_fields(show_labels=True, draw_order=30.0, radii=0.06), static=True)
    rec.send_columns(
        f"{root}/buffer_circles",
        indexes=sc.times,
        columns=rr.Ellipses2D.columns(centers=centres, half_sizes=np.full((n, 2), R), colors=sc.colours).partition(
            sc.counts
        ),
    )
    rec.log(f"{root}/buffer_circles", rr.Ellipses2D.from_fields(line_radii=0.05, draw_order=20.0), static=True)
    plan_step = np.repeat(np.arange(len(sc.plan_counts)), sc.plan_counts)
    rec.send_columns(
        f"{root}/tcav_plan",
        indexes=sc.times,
        columns=rr.LineStrips2D.columns(strips=shifted(sc.plans, plan_step)).partition(sc.plan_counts),
    )
    rec.log(
        f"{root}/tcav_plan", rr.LineStrips2D.from_fields(colors=TCAV_COLOUR, radii=0.15, draw_order=25.0), static=True
    )
    rec.send_columns(
        f"{root}/chdv_predictions",
        indexes=sc.times,
        columns=rr.LineStrips2D.columns(strips=shifted(sc.preds, sc.pred_step), colors=sc.pred_colours).partition(
            sc.pred_counts
        ),
    )
    rec.log(f"{root}/chdv_predictions", rr.LineStrips2D.from_fields(radii=0.12, draw_order=24.0), static=True)
    rec.send_columns(
        f"{root}/horizon_points",
        indexes=sc.times,
        columns=rr.Points2D.columns(positions=shifted(sc.points, sc.point_step)).partition(sc.point_counts),
    )
    rec.log(
        f"{root}/horizon_points",
        rr.Points2D.from_fields(radii=0.3, colors=HORIZON_COLOUR, draw_order=26.0),
        static=True,
    )


def _log_road_views(rec: Any, scenario: Scenario, frames: Sequence[_Frame], b: ViewBounds) -> None:
    """The road twice: as it is (``/road/world``) and in the TCAV's frame (``/road/relative``)."""
    import rerun as rr

    x0, x1 = b.x_min_m - _DASH_PERIOD_M, b.x_max_m + _DASH_PERIOD_M
    _log_road(rec, WORLD, x0, x1, b)
    rec.log(f"{WORLD}/markings/lanes", rr.Boxes2D.from_fields(centers=_dividers(x0, x1, b)), static=True)
    lo, hi = -b.ahead_m - _DASH_PERIOD_M, b.ahead_m + _DASH_PERIOD_M
    _log_road(rec, RELATIVE, lo, hi, b, label_x=-b.ahead_m + 4.0)
    if not frames:
        return
    sc = _scene(scenario, frames)
    _log_scene(rec, WORLD, scenario, sc, None)
    _log_scene(rec, RELATIVE, scenario, sc, sc.tcav_x)
    # in the TCAV's frame the dashes move backwards, so the road is seen to go by
    dashes = [_dividers(xt + lo, xt + hi, b) - np.array([xt, 0.0]) for xt in sc.tcav_x]
    rec.send_columns(
        f"{RELATIVE}/markings/lanes",
        indexes=sc.times,
        columns=rr.Boxes2D.columns(centers=np.concatenate(dashes)).partition([len(d) for d in dashes]),
    )


def _log_series(rec: Any, scenario: Scenario, frames: Sequence[_Frame]) -> None:
    """Per kind, one entity for the TCAV and one per lane change (``/plots/<kind>/TCAV``,
    ``/plots/<kind>/lane_change_<j>``) whose instances are that lane change's CHDVs, rear to front,
    each a series named by its vehicle id. Grouping keeps the file and the write small (a handful
    of entities instead of one per vehicle and kind) without padding: a lane change's CHDVs all
    have a value at each of its steps.

    Built with numpy per group (steps x vehicles), the margins vectorized (same formulas as
    :func:`margins`): one ``send_columns`` and one static style per entity.
    """
    import rerun as rr

    l1, l2 = scenario.safety.l1_m, scenario.safety.l2_m
    two_r = 2.0 * scenario.vehicle.buffer_radius_m
    # group -> per frame (its rows of that group, the frame's rows by role)
    groups: dict[str, list[tuple[_Frame, list[VehicleRow], dict[str, VehicleRow]]]] = {}
    for f in frames:
        by_role = {r.role: r for r in f.rows}
        mine: dict[str, list[VehicleRow]] = {}
        for r in f.rows:
            mine.setdefault("TCAV" if r.role == "TCAV" else f"lane_change_{r.lane_change}", []).append(r)
        for group, mine_rows in mine.items():
            groups.setdefault(group, []).append((f, mine_rows, by_role))
    for group, entries in groups.items():
        vehicles = [r.vehicle for r in entries[0][1]]
        roles = [r.role for r in entries[0][1]]
        entries = [e for e in entries if [r.vehicle for r in e[1]] == vehicles]  # always all, in a run
        names = [v if v.endswith(role) else f"{v} ({role})" for v, role in zip(vehicles, roles, strict=True)]
        style = rr.SeriesLines(
            colors=[ROLE_COLOURS.get(role, INACTIVE_COLOUR) for role in roles], names=names, widths=1.5
        )
        n = len(vehicles)
        is_tcav = group == "TCAV"

        steps = np.array([e[0].step for e in entries], dtype=np.int64)
        times = _ns([e[0].t for e in entries])
        send = functools.partial(_send_series, rec, group, style, steps, times, n)
        everything = list(range(len(entries)))
        per_step = [e[1] for e in entries]
        send("x", everything, np.array([[r.x for r in rs] for rs in per_step], dtype=np.float64))
        send("v", everything, np.array([[r.v for r in rs] for rs in per_step], dtype=np.float64))
        # nothing was solved or applied at the final state / a release
        live = [i for i, rs in enumerate(per_step) if all(r.phase not in ("final", "released") for r in rs)]
        lrows = [per_step[i] for i in live]
        send("status", live, np.array([[float(status_code(r)) for r in rs] for rs in lrows], dtype=np.float64))
        send("a", live, np.array([[r.a for r in rs] for rs in lrows], dtype=np.float64))
        send("jerk", live, np.array([[r.jerk for r in rs] for rs in lrows], dtype=np.float64))
        if is_tcav:
            continue
        send("velocity_slack", live, np.array([[r.slack for r in rs] for rs in lrows], dtype=np.float64))
        # margins against each CHDV's reference, where every CHDV of the group has its reference
        ref_roles = [REFERENCE[role] for role in roles]
        both = [i for i in live if all(rr_ in entries[i][2] for rr_ in ref_roles)]
        if not both:
            continue
        me = [[(r.x, r.y, r.v) for r in per_step[i]] for i in both]
        ref = [[(entries[i][2][q].x, entries[i][2][q].y, entries[i][2][q].v) for q in ref_roles] for i in both]
        m, rf = np.array(me, dtype=np.float64), np.array(ref, dtype=np.float64)  # (steps, n, 3)
        s = np.array([1.0 if role.startswith("F") else -1.0 for role in roles])
        gap_l = np.array([l1 if q == "TCAV" else l2 for q in ref_roles])
        d = rf - m
        send("gap_margin", both, s * d[..., 0] - gap_l)
        send("circle_margin", both, np.hypot(d[..., 0], d[..., 1]) - two_r)
        send("velocity_margin", both, s * d[..., 2])


def _send_series(
    rec: Any,
    group: str,
    style: Any,
    steps: NDArray[np.int64],
    times: NDArray[np.timedelta64],
    n: int,
    kind: str,
    sel: list[int],
    values: FloatArray,
) -> None:
    """``/plots/<kind>/<group>``: its style (static) and its values (``len(sel)`` rows of ``n`` instances)."""
    import rerun as rr

    if not sel:
        return
    path = f"{PLOTS}/{kind}/{group}"
    rec.log(path, style, static=True)
    rec.send_columns(
        path,
        indexes=[rr.TimeColumn("step", sequence=steps[sel]), rr.TimeColumn("sim_time", duration=times[sel])],
        columns=rr.Scalars.columns(scalars=values.reshape(-1)).partition(np.full(len(sel), n)),
    )


def _log_events(rec: Any, events: Sequence[Event]) -> None:
    """The loop's events as a text log with levels (one row each, in order)."""
    import rerun as rr

    if not events:
        return
    levels = {"info": rr.TextLogLevel.INFO, "warn": rr.TextLogLevel.WARN, "error": rr.TextLogLevel.ERROR}
    rec.send_columns(
        EVENTS,
        indexes=[
            rr.TimeColumn("step", sequence=[e.step for e in events]),
            rr.TimeColumn("sim_time", duration=_ns([e.t for e in events])),
        ],
        columns=rr.TextLog.columns(text=[event_text(e) for e in events], level=[levels[e.level] for e in events]),
    )


def event_text(e: Event) -> str:
    """How an event reads in the recording's log: ``kind: message [lane change j, vehicle]``."""
    where = ", ".join(x for x in (f"lane change {e.lane_change}" if e.lane_change >= 0 else "", e.vehicle) if x)
    return f"{e.kind}: {e.message}" + (f" [{where}]" if where else "")
