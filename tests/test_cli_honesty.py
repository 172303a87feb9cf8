"""Exit codes a script can trust, JSON where a script reads, ``--set`` overrides checked as the file is, and
messages that say what the user wrote (issue 14, points 3, 5 and 6)."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import cavlc
from cavlc.errors import ScenarioWarning
from cavlc.scenario.units import MPS_PER_MPH

ROOT = Path(__file__).resolve().parent.parent

#: A sample that the paper-literal preset (no safety layer, the first release's traffic) runs into buffer
#: contact: the safety check of its run finds violations (docs/experiments.md: paper-literal has violating
#: samples; the shipped defaults have none).
VIOLATING = ("fig7_feasibility", "--preset", "paper-literal", "--sample", "c1-5.v1.s01")


def cli(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cavlc", *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def no_traceback(out: subprocess.CompletedProcess[str]) -> None:
    assert "Traceback" not in out.stdout + out.stderr, out.stderr


# --------------------------------------------------------------------------- exit codes and JSON


def test_run_exits_1_when_its_safety_check_finds_a_violation(tmp_path: Path) -> None:
    trace = tmp_path / "v.csv"
    out = cli("run", *VIOLATING, "--no-record", "--trace", str(trace))
    no_traceback(out)
    assert out.returncode == 1, out.stderr
    assert "safety check: VIOLATIONS" in out.stdout
    assert "(exit 1)" in out.stderr
    # the same trace, checked alone, is unsafe too: the two agree
    checked = cli("check", str(trace), "--json")
    assert checked.returncode == 1
    doc = json.loads(checked.stdout)
    assert doc["ok"] is False and doc["violations"]
    assert {"step", "t_s", "kind", "vehicles", "value_m", "limit_m"} <= set(doc["violations"][0])
    assert all(v["value_m"] < v["limit_m"] for v in doc["violations"])


def test_run_json_stays_one_document_under_a_violation() -> None:
    out = cli("run", *VIOLATING, "--no-record", "--json")
    assert out.returncode == 1
    doc = json.loads(out.stdout)
    assert doc["safety"]["ok"] is False


def test_a_safe_run_exits_0_and_check_json_says_ok(tmp_path: Path) -> None:
    trace = tmp_path / "ok.parquet"
    out = cli("run", "single", "--no-record", "--trace", str(trace))
    assert out.returncode == 0, out.stderr
    checked = cli("check", str(trace), "--json")
    assert checked.returncode == 0
    doc = json.loads(checked.stdout)
    assert doc == {"trace": str(trace), "ok": True, "summary": doc["summary"], "violations": []}
    assert doc["summary"].startswith("safe")


def test_check_of_a_file_that_is_no_trace_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("step,t\n0,0\n")
    out = cli("check", str(bad), "--json")
    no_traceback(out)
    assert out.returncode == 2
    assert out.stdout == ""
    assert str(bad) in out.stderr


def test_validate_json_reports_each_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("lane_changes:\n  - target_lane: 1\ntiming:\n  step: 0.2 kg\n")
    out = cli("validate", "--json", "bilane", str(bad))
    assert out.returncode == 2
    assert out.stderr == ""
    doc = json.loads(out.stdout)
    assert doc["ok"] is False
    good, wrong = doc["files"]
    assert good["ok"] is True and good["scenario"]["name"] == "bilane"
    assert good["scenario"]["lanes"] == [0, 1, 2]
    assert wrong["ok"] is False
    (problem,) = wrong["problems"]
    assert (problem["line"], problem["path"], problem["found"]) == (4, "timing.step", "'0.2 kg'")
    assert problem["message"].startswith(f"{bad}:4:")
    ok = cli("validate", "--json", "single")
    assert ok.returncode == 0 and json.loads(ok.stdout)["ok"] is True


def test_version_and_completion() -> None:
    out = cli("--version")
    assert (out.returncode, out.stdout.strip()) == (0, f"cavlc {cavlc.__version__}")
    assert "--install-completion" in cli("--help").stdout


@pytest.mark.parametrize("command", ["run", "sweep", "validate", "check", "calibrate", "reproduce", "scenarios"])
def test_help_is_plain_text(command: str) -> None:
    text = cli(command, "--help").stdout
    assert "Usage: " in text and " [OPTIONS]" in text
    for markup in ("{SCENARIO}", "{SWEEP}", "<list", "<path>", "``"):
        assert markup not in text, (command, markup)


# --------------------------------------------------------------------------- --set


def test_set_takes_a_quantity_with_its_unit() -> None:
    base = cavlc.load_scenario("bilane")
    s = cavlc.load_scenario("bilane", overrides={"traffic.speed_mean": "75 mph", "lane_changes[1].target_lane": 2})
    assert s.traffic.speed_mean_mps == pytest.approx(75 * MPS_PER_MPH)
    assert s.lane_changes == base.lane_changes
    out = cli("validate", "bilane", "--set", "traffic.speed_mean=75 mph", "--set", "road.lanes=4")
    assert out.returncode == 0, out.stderr


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("traffic.speed_mean=75 furlongs", "--set traffic.speed_mean: error: expected a speed"),
        ("traffic.nope=1", "--set traffic.nope: error: expected one of the keys"),
        ("traffic.speed_mean", "--set traffic.speed_mean: error: expected PATH=VALUE"),
        ("lane_changes[5].target_lane=1", "--set lane_changes[5].target_lane: error: expected an index below 2"),
        ("lane_changes.*.target_lane=1", "--set lane_changes.*.target_lane: error: expected a path naming one field"),
        ("traffic.speed_std=-3 mph", "found -3 mph (-1.34112 m/s)"),
    ],
)
def test_a_bad_override_is_bad_input_naming_it(override: str, message: str) -> None:
    for command in (["validate", "bilane"], ["run", "bilane", "--no-record"], ["sweep", "fig10_location"]):
        out = cli(*command, "--set", override)
        no_traceback(out)
        assert out.returncode == 2, (command, out.stderr)
        assert message in out.stderr, (command, out.stderr)
        assert out.stdout == ""


def test_an_override_wins_over_the_preset() -> None:
    literal = cavlc.load_scenario("bilane", preset="paper-literal")
    assert literal.traffic.headway.time_gap_s == pytest.approx(0.075)
    mine = cavlc.load_scenario("bilane", preset="paper-literal", overrides=[("traffic.headway.time_gap", "0.8 s")])
    assert mine.traffic.headway.time_gap_s == pytest.approx(0.8)
    assert mine.traffic.generator == literal.traffic.generator  # the rest of the preset holds


def test_api_override_values_need_not_be_strings() -> None:
    s = cavlc.load_scenario("bilane", overrides={"road.lanes": 4, "traffic.speed_std": 0})
    assert (s.road.lanes, s.traffic.speed_std_mps) == (4, 0.0)
    with pytest.raises(cavlc.ScenarioError) as info:
        cavlc.load_scenario("bilane", overrides={"road.lanes": "four"})
    assert info.value.diagnostics[0].format().startswith("--set road.lanes: error: expected an integer")


# --------------------------------------------------------------------------- messages


def test_errors_come_in_line_order(tmp_path: Path) -> None:
    """A schema error late in the file and a semantic one early: reported top to bottom."""
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "timing:\n  prediction_horizon: 3\n  control_horizon: 5\n"
        "lane_changes:\n  - target_lane: 1\ntraffic:\n  speed_mean: 60 mph\n  colour: red\n"
    )
    out = cli("validate", str(bad))
    assert out.returncode == 2
    lines = [int(line.split(":")[1]) for line in out.stderr.strip().splitlines()]
    assert lines == sorted(lines) and len(lines) == 2, out.stderr


def test_a_name_error_states_the_rule(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: slow inactive\nlane_changes:\n  - target_lane: 1\n")
    out = cli("validate", str(bad))
    assert out.returncode == 2
    assert "expected a name: a letter or underscore, then letters, digits" in out.stderr
    assert "expected a string" not in out.stderr


def test_a_lane_out_of_the_road_hints_at_road_lanes() -> None:
    out = cli("validate", "bilane", "--set", "lane_changes[1].target_lane=3")
    assert out.returncode == 2
    assert "road.lanes is 3, so the lanes are 0 to 2" in out.stderr


def test_a_bare_speed_is_read_in_mps_and_warned_of(tmp_path: Path) -> None:
    f = tmp_path / "bare.yaml"
    f.write_text("name: bare\ntraffic:\n  speed_mean: 45\nlane_changes:\n  - target_lane: 1\n")
    out = cli("validate", str(f))
    assert out.returncode == 0, out.stderr
    assert out.stderr.strip() == (
        f"{f}:3:15: warning: traffic.speed_mean: the bare number 45 is read in m/s (100.7 mph, 162 km/h); "
        "write '45 m/s' to say so, or '45 mph' or '45 km/h'"
    )
    with pytest.warns(ScenarioWarning, match="bare number 45 is read in m/s"):
        s = cavlc.load_scenario(f)
    assert s.traffic.speed_mean_mps == 45.0
    f.write_text("name: unit\ntraffic:\n  speed_mean: 45 m/s\nlane_changes:\n  - target_lane: 1\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScenarioWarning)
        cavlc.load_scenario(f)  # a unit written: no warning


def test_the_shipped_scenarios_load_without_warnings() -> None:
    from cavlc.scenario.shipped import shipped

    with warnings.catch_warnings():
        warnings.simplefilter("error", ScenarioWarning)
        for path in shipped():
            cavlc.load_scenario(path)


def test_the_trace_csv_reads_as_documented(tmp_path: Path) -> None:
    """README, "The trace": the metadata line starts with '#'; the rest is plain CSV."""
    import csv

    trace = tmp_path / "t.csv"
    assert cli("run", "single", "--no-record", "--trace", str(trace)).returncode == 0
    with trace.open() as f:
        meta = json.loads(f.readline().split(" ", 2)[2])
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    assert meta["l2_m"] > 0 and "provenance" in meta
    assert rows and {"step", "vehicle", "x", "v"} <= set(rows[0])
    pandas = pytest.importorskip("pandas")
    assert len(pandas.read_csv(trace, comment="#")) == len(rows)


def test_set_path_takes_units_and_refuses_what_the_field_cannot_hold() -> None:
    """``set_path(s, "traffic.speed_mean", "75 mph")`` was accepted, and the run then failed on the string."""
    from cavlc.scenario.fields import FieldValueError, set_path

    s = cavlc.load_scenario("bilane")
    fast, n = set_path(s, "traffic.speed_mean", "75 mph")
    assert n == 1 and fast.traffic.speed_mean_mps == pytest.approx(75 * MPS_PER_MPH)
    assert cavlc.run(fast).safety.ok
    for path, bad, expected in [
        ("traffic.speed_mean", "75 furlongs", "traffic.speed_mean: expected a speed"),
        ("road.lanes", 2.5, "road.lanes: expected an integer, found 2.5"),
        ("traffic.generator", "chaotic", "traffic.generator: expected one of"),
    ]:
        with pytest.raises(FieldValueError, match=expected):
            set_path(s, path, bad)
    assert set_path(s, "road.lanes", 4.0)[0].road.lanes == 4  # a grid axis's float, as an integer
