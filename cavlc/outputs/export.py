"""Exports of a trace that outside tools can read and check: SUMO's floating car data and CommonRoad.

``cavlc export TRACE --to FORMAT OUT.xml`` reads a trace (:func:`cavlc.outputs.tracefile.read_trace`),
checks that it holds what the format needs, and writes ``OUT.xml`` through a temporary file and a
rename (:func:`cavlc.outputs.tracefile.atomic_write_bytes`): an export that fails leaves no file, and
an older ``OUT.xml`` as it was. ``docs/export.md`` says what each format holds and what it leaves out.

Both formats place the road as the trace does: along x, lane ``k`` centred at ``y = k * w`` (``w`` the
lane width), lane 0 the rightmost in the direction of travel (y points left of it), as SUMO's lane
index 0 and CommonRoad's right-hand lanelet are. The road runs from ``x_start`` (the rearmost rear
bumper of the run, in whole metres) to ``x_end`` (the foremost front bumper), with as many lanes as the
run uses.

- ``sumo-fcd``: SUMO's ``--fcd-output`` format (``<fcd-export><timestep time><vehicle .../>``), the
  attributes SUMO writes by default, in its order: ``id``, ``x``, ``y`` of the *front bumper's centre*
  (SUMO's reference point; cavlc's is the vehicle's centre: ``x + L/2 cos(psi)``,
  ``y + L/2 sin(psi)``), ``angle`` in degrees clockwise from north (y), so ``90 - degrees(psi)`` for
  cavlc's heading ``psi`` (counterclockwise from x, in rad), ``type`` (the role), ``speed`` (the
  magnitude of the velocity, ``v / cos(psi)``: the trace's ``v`` is ``dx/dt``), ``pos`` (the front
  bumper's distance from the road's start), ``lane`` (``road_k``, the lane whose centre is nearest the
  vehicle's centre) and ``slope`` (0: the road is flat). No network file comes with it.
- ``commonroad``: a CommonRoad scenario (format 2020a, written by ``commonroad-io``, the extra
  ``cavlc[commonroad]``): one straight lanelet per lane (id ``100 + k``), every vehicle a dynamic
  obstacle (id ``1000 + i``, ``i`` its order of first appearance in the trace) with a rectangle of the
  vehicle's size centred at the trace's position, its orientation the heading, and the TCAV's task as
  the planning problem the format requires.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np
from numpy.typing import NDArray

from cavlc.errors import CavlcError
from cavlc.outputs.tracefile import TraceFileError, atomic_write_bytes, check_trace_values, read_trace

#: The formats of ``cavlc export --to``, and what each is.
FORMATS: Mapping[str, str] = {
    "sumo-fcd": "SUMO floating car data (the --fcd-output format)",
    "commonroad": "a CommonRoad scenario (needs the extra cavlc[commonroad])",
}
#: The trace columns an export reads (a trace may have more; they are left out).
COLUMNS = ("step", "t", "vehicle", "role", "x", "y", "v", "a", "heading")
#: SUMO's edge of the road: its lanes are ``road_0``, ``road_1``, ...
SUMO_EDGE = "road"
#: CommonRoad ids: lane ``k`` is lanelet ``LANELET_ID + k``, the ``i``-th vehicle (in order of first
#: appearance in the trace) obstacle ``OBSTACLE_ID + i``; the TCAV's task is planning problem 1.
LANELET_ID = 100
OBSTACLE_ID = 1000
PLANNING_PROBLEM_ID = 1
_DECIMALS = 6  # written values are rounded to a micrometre (SUMO itself writes centimetres)


class ExportError(CavlcError):
    """A trace that cannot be exported, an unknown format, an output that cannot be written."""


FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class Track:
    """One vehicle's rows of a trace, in step order (SI units, cavlc's frame: centre positions)."""

    vehicle: str
    role: str
    step: IntArray
    t: FloatArray  # [s]
    x: FloatArray  # centre, along the road [m]
    y: FloatArray  # centre, across it [m]
    v: FloatArray  # dx/dt [m/s]
    a: FloatArray  # d v / dt applied over [t, t + tau] [m/s^2]
    heading: FloatArray  # psi, counterclockwise from x [rad]

    @property
    def speed(self) -> FloatArray:
        """The magnitude of the velocity, ``v / cos(psi)`` (the path's ``dy/dx = tan(psi)``) [m/s]."""
        return self.v / np.cos(self.heading)


@dataclass(frozen=True)
class Road:
    """The straight road both formats describe: ``lanes`` lanes along x from ``x_start_m`` to ``x_end_m``."""

    lanes: int
    lane_width_m: float
    x_start_m: float
    x_end_m: float

    def lane_of(self, y: FloatArray) -> IntArray:
        """The lane whose centre (``k * w``) is nearest to each ``y``."""
        return np.clip(np.rint(y / self.lane_width_m), 0, self.lanes - 1).astype(np.int64)


@dataclass(frozen=True)
class ExportedRun:
    """What an export reads from a trace: the tracks, the geometry, the road."""

    trace: str  # the trace's path, as given
    scenario: str
    step_s: float  # [s]
    length_m: float
    width_m: float
    road: Road
    tracks: tuple[Track, ...]  # in order of first appearance
    steps: IntArray  # every step of the trace, ascending
    times: FloatArray  # the time of each step [s]


def front_bumper(x: FloatArray, y: FloatArray, heading: FloatArray, length_m: float) -> tuple[FloatArray, FloatArray]:
    """The centre of the front bumper of a vehicle centred at ``(x, y)`` heading ``psi`` (SUMO's reference point)."""
    half = 0.5 * length_m
    return x + half * np.cos(heading), y + half * np.sin(heading)


def sumo_angle(heading: FloatArray) -> FloatArray:
    """SUMO's angle [deg], clockwise from north (+y) in [0, 360), of a heading counterclockwise from +x [rad]."""
    return np.mod(90.0 - np.degrees(heading), 360.0)


# --------------------------------------------------------------------------- reading


def read_run(path: str | Path) -> ExportedRun:
    """The trace at ``path``, checked for what an export needs; :class:`ExportError` (or
    :class:`~cavlc.outputs.tracefile.TraceFileError`) naming the file, and the row and column, otherwise."""
    columns, meta = read_trace(path)
    check_trace_values(path, columns, meta)  # what ``cavlc check`` needs, an export needs too
    missing = [c for c in COLUMNS if c not in columns]
    if missing:
        raise ExportError(f"{path}: expected the trace columns {', '.join(missing)}, found none of that name")
    if not columns["step"]:
        raise ExportError(f"{path}: expected at least one row, found none")

    def where(i: int, name: str) -> str:  # as check_trace_values names a value
        return f"{path}: row {i + 1}, column {name}"

    step = np.asarray(columns["step"], dtype=np.int64)
    numbers = {c: _finite(columns[c], c, where) for c in ("t", "x", "y", "v", "a", "heading")}
    vehicle = [str(v) for v in columns["vehicle"]]
    role = [str(r) for r in columns["role"]]
    if (numbers["v"] < 0).any():
        i = int(np.flatnonzero(numbers["v"] < 0)[0])
        raise ExportError(f"{where(i, 'v')}: expected a speed >= 0, found {numbers['v'][i]!r}")
    if (np.abs(numbers["heading"]) >= 0.5 * math.pi).any():
        i = int(np.flatnonzero(np.abs(numbers["heading"]) >= 0.5 * math.pi)[0])
        raise ExportError(
            f"{where(i, 'heading')}: expected |heading| < pi/2 (along the road), found {numbers['heading'][i]!r}"
        )

    length, width, lane_width = (float(meta[k]) for k in ("vehicle_length_m", "vehicle_width_m", "lane_width_m"))
    lane_index = np.rint(numbers["y"] / lane_width).astype(np.int64)
    if (lane_index < 0).any():
        i = int(np.flatnonzero(lane_index < 0)[0])
        raise ExportError(
            f"{where(i, 'y')}: expected a position on the road (lane 0 is centred at y = 0, lane k at "
            f"k * {lane_width:g} m), found {numbers['y'][i]!r}"
        )

    steps, first = np.unique(step, return_index=True)
    times = numbers["t"][first]
    for k, s in enumerate(steps):
        at = np.flatnonzero(step == s)
        off = at[numbers["t"][at] != times[k]]
        if off.size:
            raise ExportError(f"{where(int(off[0]), 't')}: expected {times[k]!r}, the time of step {s}'s other rows")

    order: dict[str, list[int]] = {}
    for i, name in enumerate(vehicle):
        order.setdefault(name, []).append(i)
    tracks = []
    for name, rows in order.items():
        idx = np.array(rows, dtype=np.int64)
        idx = idx[np.argsort(step[idx], kind="stable")]
        twice = np.flatnonzero(np.diff(step[idx]) == 0)
        if twice.size:
            raise ExportError(f"{where(int(idx[twice[0] + 1]), 'step')}: expected one row per vehicle and step, "
                              f"found a second row of {name} at step {step[idx[twice[0]]]}")  # fmt: skip
        roles = {role[i] for i in idx}
        if len(roles) > 1:
            raise ExportError(
                f"{where(int(idx[0]), 'role')}: expected one role per vehicle, found {sorted(roles)} for {name}"
            )
        tracks.append(
            Track(name, role[int(idx[0])], step[idx], *(numbers[c][idx] for c in ("t", "x", "y", "v", "a", "heading")))
        )

    lanes = max(int(lane_index.max()), max(columns["lane"])) + 1  # a CHDV's lane, the TCAV's lane of origin
    road = Road(
        lanes=lanes,
        lane_width_m=lane_width,
        x_start_m=float(math.floor(float(numbers["x"].min()) - 0.5 * length)),
        x_end_m=float(math.ceil(float(numbers["x"].max()) + 0.5 * length)),
    )
    return ExportedRun(
        trace=str(path),
        scenario=str(meta.get("scenario", "trace")),
        step_s=float(meta["step_s"]),
        length_m=length,
        width_m=width,
        road=road,
        tracks=tuple(tracks),
        steps=steps.astype(np.int64),
        times=times,
    )


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _finite(values: Sequence[Any], name: str, where: Callable[[int, str], str]) -> FloatArray:
    for i, v in enumerate(values):
        if not _is_number(v):
            raise ExportError(f"{where(i, name)}: expected a finite number, found {v!r}")
    return np.asarray(values, dtype=np.float64)


# --------------------------------------------------------------------------- SUMO FCD


def sumo_fcd(run: ExportedRun) -> bytes:
    """The run as SUMO floating car data: per step a ``<timestep time>``, per vehicle present a
    ``<vehicle id x y angle type speed pos lane slope/>`` (one a line, SUMO's attribute order, as
    ``sumolib.xml.parse_fast_nested`` reads it)."""
    road = run.road
    rows: list[tuple[int, int, str]] = []  # (step, order of the vehicle, the element)
    for order, tr in enumerate(run.tracks):
        xf, yf = front_bumper(tr.x, tr.y, tr.heading, run.length_m)
        angle, speed, lane = sumo_angle(tr.heading), tr.speed, road.lane_of(tr.y)
        for j in range(len(tr.step)):
            rows.append((int(tr.step[j]), order, (
                f'        <vehicle id={quoteattr(tr.vehicle)} x="{_f(xf[j])}" y="{_f(yf[j])}" '
                f'angle="{_f(angle[j])}" type={quoteattr(tr.role)} speed="{_f(speed[j])}" '
                f'pos="{_f(xf[j] - road.x_start_m)}" lane="{SUMO_EDGE}_{lane[j]}" slope="0.00"/>'
            )))  # fmt: skip
    rows.sort(key=lambda r: (r[0], r[1]))
    note = (
        f"exported by cavlc {_version()} from {run.trace} (scenario {run.scenario}); no network file: "
        f"edge '{SUMO_EDGE}' runs along x from x = {road.x_start_m:g} m to {road.x_end_m:g} m, "
        f"{road.lanes} lane(s) {SUMO_EDGE}_0..{SUMO_EDGE}_{road.lanes - 1}, lane k centred at y = k * "
        f"{road.lane_width_m:g} m; x, y: the front bumper's centre; vehicles {run.length_m:g} m x {run.width_m:g} m"
    )
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f"<!-- {_comment(note)} -->",
        '<fcd-export xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" '
        'xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/fcd_file.xsd">',
    ]
    at = 0
    for k, s in enumerate(run.steps):
        out.append(f'    <timestep time="{_f(run.times[k])}">')
        while at < len(rows) and rows[at][0] == s:
            out.append(rows[at][2])
            at += 1
        out.append("    </timestep>")
    out.append("</fcd-export>")
    return ("\n".join(out) + "\n").encode("utf-8")


def _f(value: float) -> str:
    text = f"{float(value):.{_DECIMALS}f}"
    return "0." + "0" * _DECIMALS if text.lstrip("-") == "0." + "0" * _DECIMALS else text  # no "-0.000000"


def _comment(text: str) -> str:
    """Text an XML comment may hold (no ``--``)."""
    while "--" in text:
        text = text.replace("--", "- -")
    return text.rstrip("-")


def _version() -> str:
    from cavlc._version import __version__

    return __version__


# --------------------------------------------------------------------------- CommonRoad


def commonroad_xml(run: ExportedRun) -> bytes:
    """The run as a CommonRoad scenario (XML, format 2020a), written by ``commonroad-io``.

    Time step ``k`` is the trace's ``k``-th step (``dt`` its ``step_s``). Each vehicle is a dynamic
    obstacle (type car, a ``length x width`` rectangle) whose initial state is at its first step and
    whose trajectory holds the steps after it (CommonRoad's convention: the trajectory starts one
    step after the initial state); each state has the centre ``position``, ``orientation`` = the
    heading, ``velocity`` = the speed along it (``v / cos(psi)``) and ``acceleration`` = the trace's
    ``a``. The planning problem is the TCAV's: from its first state to its final lane.
    """
    try:
        from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
        from commonroad.common.util import Interval
        from commonroad.geometry.shape import Rectangle
        from commonroad.planning.goal import GoalRegion
        from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
        from commonroad.prediction.prediction import TrajectoryPrediction
        from commonroad.scenario.lanelet import Lanelet, LaneletNetwork, LaneletType, LineMarking
        from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType
        from commonroad.scenario.scenario import Location, Scenario, ScenarioID, Tag
        from commonroad.scenario.state import CustomState, InitialState
        from commonroad.scenario.trajectory import Trajectory
    except ImportError as exc:
        raise ExportError(f'{_without_commonroad(exc)}: pip install "cavlc[commonroad]"') from None

    road = run.road
    k_of = {int(s): k for k, s in enumerate(run.steps)}
    for tr in run.tracks:
        ks = np.array([k_of[int(s)] for s in tr.step])
        if (np.diff(ks) != 1).any():
            gap = int(tr.step[int(np.flatnonzero(np.diff(ks) != 1)[0])])
            raise ExportError(
                f"{run.trace}: expected each vehicle in consecutive steps (a CommonRoad trajectory has no gaps), "
                f"found {tr.vehicle} missing after step {gap}"
            )
        if len(tr.step) < 2:
            raise ExportError(
                f"{run.trace}: expected each vehicle in two steps at least (a CommonRoad trajectory has one state "
                f"after the initial one), found {tr.vehicle} in step {int(tr.step[0])} alone"
            )
    expected = run.times[0] + (run.steps - run.steps[0]) * run.step_s
    off = np.flatnonzero(~np.isclose(run.times, expected, rtol=0.0, atol=1e-6 * max(1.0, run.step_s)))
    if off.size:
        k = int(off[0])
        raise ExportError(
            f"{run.trace}: t: expected the steps {run.step_s:g} s apart (CommonRoad's time step), found step "
            f"{int(run.steps[k])} at t = {run.times[k]!r}"
        )

    scenario = Scenario(
        dt=run.step_s,
        scenario_id=ScenarioID(
            country_id="ZAM",  # CommonRoad's code for an artificial map
            map_name="".join(c for c in run.scenario.title() if c.isalnum()) or "Cavlc",
            map_id=1,
            obstacle_behavior="T",  # trajectories
            prediction_id=1,
        ),
    )
    xs = np.array([road.x_start_m, road.x_end_m])
    w = road.lane_width_m
    lanelets = []
    for k in range(road.lanes):
        lanelets.append(
            Lanelet(
                left_vertices=np.column_stack([xs, np.full(2, (k + 0.5) * w)]),
                center_vertices=np.column_stack([xs, np.full(2, k * w)]),
                right_vertices=np.column_stack([xs, np.full(2, (k - 0.5) * w)]),
                lanelet_id=LANELET_ID + k,
                adjacent_left=LANELET_ID + k + 1 if k + 1 < road.lanes else None,
                adjacent_left_same_direction=True if k + 1 < road.lanes else None,
                adjacent_right=LANELET_ID + k - 1 if k > 0 else None,
                adjacent_right_same_direction=True if k > 0 else None,
                line_marking_left_vertices=LineMarking.DASHED if k + 1 < road.lanes else LineMarking.SOLID,
                line_marking_right_vertices=LineMarking.DASHED if k > 0 else LineMarking.SOLID,
                lanelet_type={LaneletType.UNKNOWN},  # the scenario does not say which kind of road
            )
        )
    scenario.add_objects(LaneletNetwork.create_from_lanelet_list(lanelets))

    shape = Rectangle(length=run.length_m, width=run.width_m)
    tcav: Track | None = None
    for i, tr in enumerate(run.tracks):
        k0 = k_of[int(tr.step[0])]
        speed = tr.speed

        def state(j: int, tr: Track = tr, speed: FloatArray = speed) -> dict[str, Any]:
            return {
                "position": np.array([tr.x[j], tr.y[j]]),
                "orientation": float(tr.heading[j]),
                "velocity": float(speed[j]),
                "acceleration": float(tr.a[j]),
            }

        initial = InitialState(**state(0), yaw_rate=_yaw_rate(tr, run.step_s), slip_angle=0.0, time_step=k0)
        states = [CustomState(**state(j), time_step=k0 + j) for j in range(1, len(tr.step))]
        prediction = TrajectoryPrediction(Trajectory(k0 + 1, states), shape)
        scenario.add_objects(DynamicObstacle(OBSTACLE_ID + i, ObstacleType.CAR, shape, initial, prediction))
        if tcav is None and tr.role == "TCAV" and k0 == 0:
            tcav = tr

    problems = []
    if tcav is not None:
        final_lane = int(road.lane_of(tcav.y[-1:])[0])
        goal_lanelet = lanelets[final_lane]
        goal = GoalRegion(
            [CustomState(time_step=Interval(0, len(run.steps) - 1), position=goal_lanelet.polygon)],
            lanelets_of_goal_position={0: [goal_lanelet.lanelet_id]},
        )
        initial = InitialState(
            position=np.array([tcav.x[0], tcav.y[0]]),
            orientation=float(tcav.heading[0]),
            velocity=float(tcav.speed[0]),
            acceleration=float(tcav.a[0]),
            yaw_rate=_yaw_rate(tcav, run.step_s),
            slip_angle=0.0,
            time_step=0,
        )
        problems.append(PlanningProblem(PLANNING_PROBLEM_ID, initial, goal))

    lanes_tag = {1: Tag.SINGLE_LANE, 2: Tag.TWO_LANE}.get(road.lanes, Tag.MULTI_LANE)
    writer = CommonRoadFileWriter(
        scenario,
        PlanningProblemSet(problems),
        author=f"cavlc {_version()}",
        affiliation="cavlc: cooperative CAV lane change in mixed traffic",
        source=f"cavlc trace {Path(run.trace).name} (scenario {run.scenario})",
        tags={Tag.SIMULATED, Tag.LANE_CHANGE, Tag.NO_ONCOMING_TRAFFIC, lanes_tag},
        location=Location(),
        decimal_precision=_DECIMALS,
    )
    with tempfile.TemporaryDirectory(prefix="cavlc-commonroad-") as tmp:
        target = Path(tmp) / "scenario.xml"
        writer.write_to_file(str(target), OverwriteExistingFile.ALWAYS)
        return target.read_bytes()


def _yaw_rate(track: Track, step_s: float) -> float:
    """The yaw rate at the track's first step, by the forward difference of the heading [rad/s]."""
    return float(track.heading[1] - track.heading[0]) / step_s if len(track.heading) > 1 else 0.0


# --------------------------------------------------------------------------- the command


WRITERS: Mapping[str, Callable[[ExportedRun], bytes]] = {"sumo-fcd": sumo_fcd, "commonroad": commonroad_xml}


def check_format(fmt: str) -> None:
    """An unknown format is bad input; so is ``commonroad`` without its extra installed."""
    if fmt not in FORMATS:
        raise ExportError(f"--to: expected {' or '.join(FORMATS)}, found {fmt!r}")
    if fmt == "commonroad":
        try:  # the modules commonroad-io 2026.1 moved (commonroad_xml imports more)
            import commonroad.geometry.shape
            import commonroad.scenario.state  # noqa: F401
        except ImportError as exc:
            raise ExportError(f'{_without_commonroad(exc)}: pip install "cavlc[commonroad]"') from None


def _without_commonroad(exc: ImportError) -> str:
    """What is wrong when commonroad-io's modules do not import: it is not installed, or it is a version
    without them (the handlers add how to install the right one)."""
    import importlib.metadata
    import importlib.util

    try:
        present = importlib.util.find_spec("commonroad") is not None
    except ValueError:  # None in sys.modules: as if not installed
        present = False
    if not present:
        return "--to commonroad needs commonroad-io, which is not installed"
    try:
        found = f"found {importlib.metadata.version('commonroad-io')}"
    except importlib.metadata.PackageNotFoundError:
        found = "found another distribution of the module commonroad"
    return f"--to commonroad needs commonroad-io >=2024.3,<2026, {found} (it has no {exc.name})"


def export_trace(trace: str | Path, fmt: str, out: str | Path) -> list[str]:
    """Write ``trace`` as ``fmt`` to ``out`` (atomically); return what to tell the user, a line each."""
    check_format(fmt)
    target = Path(out)
    if target.suffix.lower() != ".xml":
        raise ExportError(f"{out}: expected an output file name ending in .xml, found {target.suffix or 'none'!r}")
    if target.is_dir():
        raise ExportError(f"{out}: expected an output file, found a directory")
    try:
        run = read_run(trace)
    except TraceFileError as exc:
        raise ExportError(str(exc)) from None
    atomic_write_bytes(target, WRITERS[fmt](run))  # an OutputError (exit 2, or 3 for a full disk) if it cannot
    steps = len(run.steps)
    lines = [
        f"wrote {out} ({fmt}): {len(run.tracks)} vehicles, {steps} steps (t = {run.times[0]:g} to "
        f"{run.times[-1]:g} s), {run.road.lanes} lane(s) from x = {run.road.x_start_m:g} to {run.road.x_end_m:g} m"
    ]
    if fmt == "commonroad":
        ids = ", ".join(f"{OBSTACLE_ID + i} {tr.vehicle}" for i, tr in enumerate(run.tracks))
        lines.append(f"obstacle ids: {ids}")
    return lines
