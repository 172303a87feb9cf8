"""``cavlc export`` (issue 15, point 2): results that outside tools can check.

SUMO floating car data, checked with the standard library on a hand-made trace (structure, times,
ids, speeds, the front-bumper conversion) and read back with SUMO's own ``sumolib`` on a run of
``scenarios/bilane.yaml``; a CommonRoad scenario, read back with ``commonroad-io`` and checked for
collisions by CommonRoad's drivability checker, a second check independent of cavlc's
(``cavlc.core.safety``), which must find the overlap of a hand-made trace. The outside tools are
imported with ``pytest.importorskip``: without them those tests skip. Bad input exits 2 with one
line, and leaves no file.
"""

from __future__ import annotations

import math
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from cavlc.outputs.export import LANELET_ID, OBSTACLE_ID, front_bumper, read_run, sumo_angle
from cavlc.outputs.tracefile import read_trace, write_trace

ROOT = Path(__file__).resolve().parent.parent
L, W, LANE, TAU = 4.0, 1.8, 3.7, 0.5
META = {
    "scenario": "handmade",
    "vehicle_length_m": L,
    "vehicle_width_m": W,
    "buffer_radius_m": 3.0,
    "lane_width_m": LANE,
    "l1_m": 5.0,
    "l2_m": 10.0,
    "step_s": TAU,
}
NAMES = ("step", "t", "vehicle", "role", "lane_change", "lane", "phase", "x", "y", "v", "a", "jerk", "heading",
         "slack", "status")  # fmt: skip
#: (step, vehicle, role, lane, x, y, v, a, heading): a TCAV turning left (then back, heading < 0), an FHDV1
#: in lane 1 and a PHDV1 in lane 2 that enters at step 1 (as a later lane change's CHDVs do)
HANDMADE = [
    (0, "TCAV", "TCAV", 0, 0.0, 0.0, 30.0, 0.0, 0.0),
    (0, "lc0.FHDV1", "FHDV1", 1, -20.0, 3.7, 31.0, -0.5, 0.0),
    (1, "TCAV", "TCAV", 0, 15.0, 0.5, 30.0, 1.0, 0.1),
    (1, "lc0.FHDV1", "FHDV1", 1, -4.5, 3.7, 30.75, -0.5, 0.0),
    (1, "lc1.PHDV1", "PHDV1", 2, 40.0, 7.4, 29.0, 0.0, 0.0),
    (2, "TCAV", "TCAV", 0, 30.25, 2.0, 30.5, 0.0, -0.05),
    (2, "lc0.FHDV1", "FHDV1", 1, 10.875, 3.7, 30.5, 0.0, 0.0),
    (2, "lc1.PHDV1", "PHDV1", 2, 54.5, 7.4, 29.0, 0.0, 0.0),
]


def columns_of(rows: Sequence[tuple[Any, ...]], extra: bool = False) -> dict[str, list[Any]]:
    cols: dict[str, list[Any]] = {n: [] for n in NAMES}
    for step, vehicle, role, lane, x, y, v, a, heading in rows:
        for name, value in zip(
            NAMES,
            (step, step * TAU, vehicle, role, 0, lane, "changing", x, y, v, a, 0.0, heading, 0.0, "solved"),
            strict=True,
        ):
            cols[name].append(value)
    if extra:  # columns another change adds to the trace: an export leaves them out, and does not fail on them
        n = len(rows)
        cols.update(thw_s=[1.5] * n, ttc_s=[math.inf] * n, drac_mps2=[0.0] * n)
    return cols


def handmade(path: Path, rows: Sequence[tuple[Any, ...]] = HANDMADE, extra: bool = False) -> Path:
    write_trace(path, columns_of(rows, extra), META)
    return path


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cavlc", *args], capture_output=True, text=True, cwd=ROOT, timeout=300)


def export(trace: Path, fmt: str, out: Path) -> subprocess.CompletedProcess[str]:
    done = cli("export", str(trace), "--to", fmt, str(out))
    assert "Traceback" not in done.stdout + done.stderr, done.stderr
    return done


@pytest.fixture(scope="module")
def bilane(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A trace of the shipped bi-lane change (its second lane change's CHDVs enter at its start)."""
    trace = tmp_path_factory.mktemp("bilane") / "bilane.csv"
    done = cli("run", "scenarios/bilane.yaml", "--no-record", "--trace", str(trace))
    assert done.returncode == 0, done.stderr
    return trace


def rows_of(trace: Path) -> Iterator[dict[str, Any]]:
    columns, _ = read_trace(trace)
    for i in range(len(columns["step"])):
        yield {name: values[i] for name, values in columns.items()}


def expected_fcd(row: dict[str, Any], x_start: float) -> dict[str, float]:
    """What SUMO would say of a trace row: the front bumper's centre, the navigational angle, the speed."""
    h = row["heading"]
    return {
        "x": row["x"] + 0.5 * L * math.cos(h),
        "y": row["y"] + 0.5 * L * math.sin(h),
        "angle": 90.0 - math.degrees(h),
        "speed": row["v"] / math.cos(h),
        "pos": row["x"] + 0.5 * L * math.cos(h) - x_start,
    }


# --------------------------------------------------------------------------- SUMO FCD


def test_fcd_has_sumos_structure_times_ids_speeds_and_front_bumpers(tmp_path: Path) -> None:
    trace = handmade(tmp_path / "run.csv")
    out = tmp_path / "run.fcd.xml"
    done = export(trace, "sumo-fcd", out)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"wrote {out} (sumo-fcd): 3 vehicles, 3 steps")
    root = ET.parse(out).getroot()
    assert root.tag == "fcd-export"
    steps = root.findall("timestep")
    assert [float(s.get("time", "nan")) for s in steps] == [0.0, 0.5, 1.0]
    assert [[v.get("id") for v in s.findall("vehicle")] for s in steps] == [
        ["TCAV", "lc0.FHDV1"],
        ["TCAV", "lc0.FHDV1", "lc1.PHDV1"],  # PHDV1 appears when it enters
        ["TCAV", "lc0.FHDV1", "lc1.PHDV1"],
    ]
    x_start = math.floor(-20.0 - L / 2)  # the road starts at the rearmost rear bumper, in whole metres
    for row in rows_of(trace):
        (vehicle,) = [v for v in steps[row["step"]].findall("vehicle") if v.get("id") == row["vehicle"]]
        assert list(vehicle.attrib) == ["id", "x", "y", "angle", "type", "speed", "pos", "lane", "slope"]
        assert vehicle.get("type") == row["role"]
        assert vehicle.get("lane") == f"road_{round(row['y'] / LANE)}"
        assert float(vehicle.get("slope", "nan")) == 0.0
        for name, value in expected_fcd(row, x_start).items():
            assert float(vehicle.get(name, "nan")) == pytest.approx(value, abs=2e-6), (row, name)
    # by hand: the TCAV at step 1, heading 0.1 rad to the left (counterclockwise from x)
    (tcav,) = [v for v in steps[1].findall("vehicle") if v.get("id") == "TCAV"]
    assert float(tcav.get("x", "nan")) == pytest.approx(15.0 + 2.0 * math.cos(0.1), abs=1e-6)  # 16.990008
    assert float(tcav.get("y", "nan")) == pytest.approx(0.5 + 2.0 * math.sin(0.1), abs=1e-6)  # 0.699667
    assert float(tcav.get("angle", "nan")) == pytest.approx(84.270422, abs=1e-6)  # east is 90, north 0
    assert float(tcav.get("speed", "nan")) == pytest.approx(30.150628, abs=1e-6)  # 30 / cos(0.1)
    (tcav,) = [v for v in steps[2].findall("vehicle") if v.get("id") == "TCAV"]
    assert float(tcav.get("angle", "nan")) == pytest.approx(92.864789, abs=1e-6)  # turning right: past east


def test_the_conversions_by_hand() -> None:
    import numpy as np

    xf, yf = front_bumper(np.array([10.0]), np.array([3.7]), np.array([math.pi / 6]), 4.0)
    assert (xf[0], yf[0]) == pytest.approx((10.0 + math.sqrt(3.0), 4.7))
    assert sumo_angle(np.array([0.0, math.pi / 2, -math.pi / 2, math.pi])).tolist() == [90.0, 0.0, 180.0, 270.0]


def test_extra_columns_are_left_out_and_a_parquet_trace_exports_the_same(tmp_path: Path) -> None:
    plain = export(handmade(tmp_path / "a.csv"), "sumo-fcd", tmp_path / "a.xml")
    extra = export(handmade(tmp_path / "b.parquet", extra=True), "sumo-fcd", tmp_path / "b.xml")
    assert plain.returncode == extra.returncode == 0, extra.stderr

    def body(path: Path) -> list[str]:  # all but the comment, which names the trace
        return [line for line in path.read_text().splitlines() if not line.startswith("<!--")]

    assert body(tmp_path / "a.xml") == body(tmp_path / "b.xml")
    assert "thw_s" not in (tmp_path / "b.xml").read_text()


def test_sumolib_reads_the_bilane_export_back(bilane: Path, tmp_path: Path) -> None:
    sumolib_xml = pytest.importorskip("sumolib.xml")
    out = tmp_path / "bilane.fcd.xml"
    assert export(bilane, "sumo-fcd", out).returncode == 0
    attrs = ["id", "x", "y", "angle", "type", "speed", "pos", "lane", "slope"]
    read = {
        (round(float(ts.time), 6), v.id): v
        for ts, v in sumolib_xml.parse_fast_nested(str(out), "timestep", ["time"], "vehicle", attrs)
    }
    rows = list(rows_of(bilane))
    assert len(read) == len(rows) == 119
    run = read_run(bilane)
    assert run.road.lanes == 3
    for row in rows:
        got = read[(round(row["t"], 6), row["vehicle"])]
        want = expected_fcd(row, run.road.x_start_m)
        assert float(got.x) == pytest.approx(want["x"], abs=2e-6)
        assert float(got.y) == pytest.approx(want["y"], abs=2e-6)
        assert float(got.speed) == pytest.approx(want["speed"], abs=2e-6)
        assert float(got.angle) == pytest.approx(want["angle"], abs=2e-6)
        assert float(got.pos) >= L / 2  # SUMO's pos is non-negative: the road starts behind every vehicle
        assert got.type == row["role"]
    # sumolib's tree parser sees the same steps, each with its vehicles
    steps = list(sumolib_xml.parse(str(out), "timestep"))
    assert [round(float(s.time), 6) for s in steps] == [round(0.2 * k, 6) for k in range(23)]
    assert sum(len(s.vehicle) for s in steps) == 119


# --------------------------------------------------------------------------- CommonRoad


def read_commonroad(path: Path) -> Any:
    reader = pytest.importorskip("commonroad.common.file_reader")
    return reader.CommonRoadFileReader(str(path)).open()


def xsd_errors(path: Path) -> list[str]:
    """The problems CommonRoad's XSD (shipped in commonroad-io) finds in a file."""
    etree = pytest.importorskip("lxml.etree")
    commonroad = pytest.importorskip("commonroad")
    xsd = Path(commonroad.__file__).parent / "scenario_definition" / "xml_definition_files" / "XML_commonRoad_XSD.xsd"
    schema = etree.XMLSchema(etree.parse(str(xsd)))
    schema.validate(etree.parse(str(path)))
    return [e.message for e in schema.error_log]


def test_the_commonroad_export_holds_the_lanes_and_every_trajectory(bilane: Path, tmp_path: Path) -> None:
    pytest.importorskip("commonroad")
    out = tmp_path / "bilane.cr.xml"
    done = export(bilane, "commonroad", out)
    assert done.returncode == 0, done.stderr
    assert "obstacle ids: 1000 TCAV, 1001 lc0.FHDV2" in done.stdout
    scenario, problems = read_commonroad(out)
    assert scenario.dt == pytest.approx(0.2)
    lanelets = sorted(scenario.lanelet_network.lanelets, key=lambda la: la.lanelet_id)
    assert [la.lanelet_id for la in lanelets] == [LANELET_ID, LANELET_ID + 1, LANELET_ID + 2]
    rows = list(rows_of(bilane))
    for k, la in enumerate(lanelets):
        assert la.left_vertices[:, 1] == pytest.approx([(k + 0.5) * LANE] * 2)  # the road's lane width
        assert la.right_vertices[:, 1] == pytest.approx([(k - 0.5) * LANE] * 2)
        assert la.left_vertices[0, 0] <= min(r["x"] for r in rows) - L / 2  # covering the run
        assert la.left_vertices[-1, 0] >= max(r["x"] for r in rows) + L / 2
    assert (lanelets[0].adj_left, lanelets[1].adj_right) == (LANELET_ID + 1, LANELET_ID)
    obstacles = {o.obstacle_id: o for o in scenario.dynamic_obstacles}
    names = [r["vehicle"] for r in rows]
    order = list(dict.fromkeys(names))
    assert sorted(obstacles) == [OBSTACLE_ID + i for i in range(len(order))]
    for row in rows:
        obstacle = obstacles[OBSTACLE_ID + order.index(row["vehicle"])]
        assert (obstacle.obstacle_shape.length, obstacle.obstacle_shape.width) == (L, W)
        state = obstacle.state_at_time(row["step"])
        assert state is not None, row
        assert state.position == pytest.approx([row["x"], row["y"]], abs=2e-6)  # the centre, as in the trace
        assert state.orientation == pytest.approx(row["heading"], abs=2e-6)
        assert state.velocity == pytest.approx(row["v"] / math.cos(row["heading"]), abs=2e-6)
    assert obstacles[OBSTACLE_ID + order.index("lc1.FHDV1")].initial_state.time_step == 12  # enters at step 12
    (problem,) = problems.planning_problem_dict.values()
    assert problem.initial_state.position == pytest.approx([0.0, 0.0])  # the TCAV's start
    assert problem.goal.lanelets_of_goal_position == {0: [LANELET_ID + 2]}  # its final lane
    # CommonRoad's XSD wants every obstacle's initial state at time 0: only the late CHDVs break it
    errors = xsd_errors(out)
    assert len(errors) == 4 and all("'12' is greater than the maximum value allowed ('0')" in e for e in errors)


def test_a_commonroad_export_whose_vehicles_all_start_at_step_0_is_valid(tmp_path: Path) -> None:
    pytest.importorskip("commonroad")
    trace = tmp_path / "single.parquet"
    done = cli("run", "scenarios/single.yaml", "--no-record", "--trace", str(trace))
    assert done.returncode == 0, done.stderr
    assert export(trace, "commonroad", tmp_path / "single.xml").returncode == 0
    assert xsd_errors(tmp_path / "single.xml") == []


def collisions(path: Path) -> list[tuple[int, int, int]]:
    """Every (time step, obstacle, obstacle) at which CommonRoad's collision checker finds two of the file's
    obstacles colliding (oriented rectangles)."""
    dispatch = pytest.importorskip("commonroad_dc.collision.collision_detection.pycrcc_collision_dispatch")
    scenario, _ = read_commonroad(path)
    obstacles = sorted(scenario.dynamic_obstacles, key=lambda o: o.obstacle_id)
    objects = [dispatch.create_collision_object(o) for o in obstacles]
    found, checked = [], 0
    for i in range(len(objects)):
        for j in range(i + 1, len(objects)):
            a, b = objects[i], objects[j]
            for k in range(max(a.time_start_idx(), b.time_start_idx()), min(a.time_end_idx(), b.time_end_idx()) + 1):
                checked += 1
                if a.obstacle_at_time(k).collide(b.obstacle_at_time(k)):
                    found.append((k, obstacles[i].obstacle_id, obstacles[j].obstacle_id))
            assert a.collide(b) == any(f[1:] == (obstacles[i].obstacle_id, obstacles[j].obstacle_id) for f in found)
    assert checked > 0
    return found


def test_commonroads_collision_checker_finds_no_collision_in_the_bilane_run(bilane: Path, tmp_path: Path) -> None:
    pytest.importorskip("commonroad_dc")
    out = tmp_path / "bilane.cr.xml"
    assert export(bilane, "commonroad", out).returncode == 0
    assert collisions(out) == []
    assert cli("check", str(bilane)).returncode == 0  # cavlc's own check agrees


def test_commonroads_collision_checker_finds_a_hand_made_overlap(tmp_path: Path) -> None:
    pytest.importorskip("commonroad_dc")
    # the TCAV drifts into lane 1 at step 1, its centre 3 m behind FHDV1's and 1 m to its right
    rows = [
        (0, "TCAV", "TCAV", 0, 0.0, 0.0, 30.0, 0.0, 0.0),
        (0, "lc0.FHDV1", "FHDV1", 1, 10.0, 3.7, 30.0, 0.0, 0.0),
        (1, "TCAV", "TCAV", 0, 12.0, 2.7, 30.0, 0.0, 0.0),
        (1, "lc0.FHDV1", "FHDV1", 1, 15.0, 3.7, 30.0, 0.0, 0.0),
        (2, "TCAV", "TCAV", 0, 18.0, 0.0, 30.0, 0.0, 0.0),
        (2, "lc0.FHDV1", "FHDV1", 1, 30.0, 3.7, 30.0, 0.0, 0.0),
    ]
    trace = handmade(tmp_path / "overlap.csv", rows)
    assert export(trace, "commonroad", tmp_path / "overlap.xml").returncode == 0
    assert collisions(tmp_path / "overlap.xml") == [(1, OBSTACLE_ID, OBSTACLE_ID + 1)]
    checked = cli("check", str(trace))  # cavlc's check finds it too, at the same step
    assert checked.returncode == 1 and "step 1 (t = 0.50 s): overlap TCAV / lc0.FHDV1" in checked.stdout


def test_commonroad_needs_each_vehicle_in_consecutive_steps(tmp_path: Path) -> None:
    pytest.importorskip("commonroad")
    rows = [r for r in HANDMADE if not (r[0] == 1 and r[1] == "lc0.FHDV1")]  # FHDV1 missing at step 1
    trace = handmade(tmp_path / "gap.csv", rows)
    done = export(trace, "commonroad", tmp_path / "gap.xml")
    assert done.returncode == 2
    assert done.stderr.strip() == (
        f"error: {trace}: expected each vehicle in consecutive steps (a CommonRoad trajectory has no gaps), "
        "found lc0.FHDV1 missing after step 0"
    )
    assert not (tmp_path / "gap.xml").exists()
    assert export(trace, "sumo-fcd", tmp_path / "gap.fcd.xml").returncode == 0  # FCD has no such rule


def test_without_the_extra_commonroad_exits_2_naming_it(tmp_path: Path) -> None:
    trace = handmade(tmp_path / "run.csv")
    out = tmp_path / "run.xml"
    code = (
        "import sys\n"
        "sys.modules['commonroad'] = None  # import commonroad: ImportError, as if not installed\n"
        "from cavlc.cli import main\n"
        f"sys.argv = ['cavlc', 'export', {str(trace)!r}, '--to', 'commonroad', {str(out)!r}]\n"
        "main()\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        'error: --to commonroad needs commonroad-io, which is not installed: pip install "cavlc[commonroad]"'
    ]
    assert not out.exists()


# --------------------------------------------------------------------------- bad input


def not_a_trace(path: Path) -> Path:
    path.write_text("step,t\n0,0\n")
    return path


def bad_trace(path: Path) -> Path:
    cols = columns_of(HANDMADE)
    cols["x"][3] = math.nan  # row 4
    write_trace(path, cols, META)
    return path


@pytest.mark.parametrize(
    ("make", "fmt", "out", "message"),
    [
        (handmade, "shapefile", "o.xml", "error: --to: expected sumo-fcd or commonroad, found 'shapefile'"),
        (lambda p: p, "sumo-fcd", "o.xml", "expected a trace file, found no such file"),
        (not_a_trace, "sumo-fcd", "o.xml", "expected a '# cavlc-trace {...}'"),
        (handmade, "sumo-fcd", "o.csv", "o.csv: expected an output file name ending in .xml, found '.csv'"),
        (handmade, "sumo-fcd", "dir.xml", "dir.xml: expected an output file, found a directory"),
        (bad_trace, "sumo-fcd", "o.xml", "t.csv: row 4, column x: expected a finite number, found nothing"),
    ],
    ids=["format", "no-file", "not-a-trace", "suffix", "directory", "nan"],
)
def test_bad_input_exits_2_with_one_line_and_writes_nothing(
    tmp_path: Path, make: Any, fmt: str, out: str, message: str
) -> None:
    trace = make(tmp_path / "t.csv")
    (tmp_path / "dir.xml").mkdir()
    target = tmp_path / out
    done = export(trace, fmt, target)
    assert done.returncode == 2
    assert done.stdout == ""
    (line,) = done.stderr.strip().splitlines()
    assert message in line
    assert {p.name for p in tmp_path.iterdir()} <= {"t.csv", "dir.xml"}  # no output, no temporary file


def test_a_failed_export_leaves_the_old_output_as_it_was(tmp_path: Path) -> None:
    out = tmp_path / "run.xml"
    out.write_text("old\n")
    cols = columns_of(HANDMADE)
    del cols["heading"]
    write_trace(tmp_path / "t.csv", cols, META)
    done = export(tmp_path / "t.csv", "sumo-fcd", out)
    assert done.returncode == 2
    assert "expected the trace columns heading, found none of that name" in done.stderr
    assert out.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.xml", "t.csv"]  # no temporary file left
    ok = export(handmade(tmp_path / "t.csv"), "sumo-fcd", out)  # a good one replaces it
    assert ok.returncode == 0 and out.read_text().startswith("<?xml")


def test_the_help_says_what_each_format_holds_and_leaves_out() -> None:
    text = " ".join(cli("export", "--help").stdout.split())
    assert "export [OPTIONS] TRACE OUT" in text
    for said in ("front bumper", "clockwise from north", "Leaves out: the network (no .net.xml",
                 'pip install "cavlc[commonroad]"', "XSD rejects", "docs/export.md"):  # fmt: skip
        assert said in text, said
    for markup in ("{TRACE}", "<path>", "``"):
        assert markup not in text
