"""`cavlc run` and `cavlc check` end to end: summaries, traces, exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cavlc.cli import app
from cavlc.core.records import STATE_COLUMNS, TRACE_COLUMNS
from cavlc.outputs.tracefile import read_trace, write_trace

ROOT = Path(__file__).resolve().parent.parent
SINGLE = str(ROOT / "scenarios" / "single.yaml")
BILANE = str(ROOT / "scenarios" / "bilane.yaml")
REQUIRED = ("step", "t", "vehicle", "role", "lane_change", "x", "y", "v", "a", "jerk", "slack", "status")


def cavlc(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cavlc", *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_run_json_summary_per_lane_change(tmp_path: Path) -> None:
    out = cavlc(tmp_path, "run", BILANE, "--json")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout[out.stdout.index("{") : out.stdout.rindex("}") + 1])
    assert summary["scenario"] == "bilane"
    lanes = summary["lane_changes"]
    assert [(lc["from_lane"], lc["target_lane"]) for lc in lanes] == [(0, 1), (1, 2)]
    for lc in lanes:
        assert lc["status"] in ("completed", "failed", "aborted", "not_attempted")
        for key in (
            "waited_s",
            "duration_s",
            "feasible_first_try",
            "min_center_distance_m",
            "max_abs_jerk_mps3",
            "qp_solved",
            "qp_failed",
        ):
            assert key in lc
    assert summary["safety"]["ok"] is True


def test_run_table_names_the_columns(tmp_path: Path) -> None:
    out = cavlc(tmp_path, "run", SINGLE)
    assert out.returncode == 0, out.stderr
    for header in ("waited [s]", "duration [s]", "first try", "min d FHDV1 [m]", "max |jerk| [m/s^3]", "QPs failed"):
        assert header in out.stdout
    assert "safety check: ok" in out.stdout


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_trace_has_one_row_per_vehicle_per_step_and_checks_safe(tmp_path: Path, suffix: str) -> None:
    trace = tmp_path / f"trace{suffix}"
    out = cavlc(tmp_path, "run", SINGLE, "--trace", str(trace))
    assert out.returncode == 0, out.stderr
    columns, meta = read_trace(trace)
    assert set(REQUIRED) <= set(columns) and list(columns) == list(TRACE_COLUMNS)
    assert meta["scenario"] == "single" and meta["buffer_radius_m"] == 3.0
    rows = list(zip(columns["step"], columns["vehicle"], strict=True))
    assert len(rows) == len(set(rows)), "a vehicle appears twice in one step"
    stepping = [v for s, v in rows if s == 0]
    assert sorted(stepping) == sorted(["TCAV", "lc0.FHDV2", "lc0.FHDV1", "lc0.PHDV1", "lc0.PHDV2"])
    check = cavlc(tmp_path, "check", str(trace))
    assert check.returncode == 0, check.stdout + check.stderr
    assert "safe" in check.stdout


def test_check_reports_an_overlap_and_exits_1(tmp_path: Path) -> None:
    trace = tmp_path / "crash.csv"
    base = {
        "lane_change": 0,
        "lane": 1,
        "phase": "changing",
        "v": 30.0,
        "a": 0.0,
        "jerk": 0.0,
        "heading": 0.0,
        "slack": 0.0,
        "status": "solved",
    }
    rows = [
        {**base, "step": 0, "t": 0.0, "vehicle": "TCAV", "role": "TCAV", "lane": 0, "x": 0.0, "y": 3.0},
        {**base, "step": 0, "t": 0.0, "vehicle": "lc0.FHDV1", "role": "FHDV1", "x": -2.0, "y": 3.7},
    ]
    columns = {c: [r[c] for r in rows] for c in STATE_COLUMNS}  # a trace of before the safety measures
    meta = {
        "vehicle_length_m": 4.0,
        "vehicle_width_m": 1.8,
        "buffer_radius_m": 3.0,
        "lane_width_m": 3.7,
        "l1_m": 5.0,
        "l2_m": 10.0,
        "step_s": 0.2,
        "scenario": "crash",
    }
    write_trace(trace, columns, meta)
    out = cavlc(tmp_path, "check", str(trace))
    assert out.returncode == 1
    assert "overlap" in out.stdout and "buffer_contact" in out.stdout and "gap_l1" in out.stdout
    assert "TCAV" in out.stdout and "lc0.FHDV1" in out.stdout


def test_bad_trace_name_is_bad_input_and_writes_nothing(tmp_path: Path) -> None:
    out = cavlc(tmp_path, "run", SINGLE, "--trace", str(tmp_path / "trace.xlsx"))
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "trace.xlsx").exists()


def test_bad_scenario_is_bad_input(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("lane_changes:\n  - target_lane: 3\n")
    out = cavlc(tmp_path, "run", str(bad), "--trace", str(tmp_path / "t.csv"))
    assert out.returncode == 2
    assert f"{bad}:2:18: error: lane_changes[0].target_lane" in out.stderr
    assert not (tmp_path / "t.csv").exists()


def test_check_rejects_a_file_that_is_not_a_trace(tmp_path: Path) -> None:
    path = tmp_path / "x.csv"
    path.write_text("a,b\n1,2\n")
    out = cavlc(tmp_path, "check", str(path))
    assert out.returncode == 2
    assert "Traceback" not in out.stderr and "x.csv:1:1" in out.stderr


def test_a_backend_that_is_not_installed_is_bad_input(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A valid scenario whose QP backend this machine lacks: run and sweep exit 2 with file:line, nothing written."""
    from cavlc.scenario import checks

    monkeypatch.setitem(checks.BACKEND_MODULES, "ecos", "cavlc_no_such_module")
    path = tmp_path / "ecos.yaml"
    path.write_text("name: t\nsolver: {backend: ecos}\nlane_changes:\n  - target_lane: 1\nsweep: {samples: 2}\n")
    runner = CliRunner()
    for args in (["run", str(path), "--no-record"], ["sweep", str(path), "--out", str(tmp_path / "out"), "-j", "1"]):
        result = runner.invoke(app, args)
        assert result.exit_code == 2, result.output
        assert f"{path}:2:19: error: solver.backend: expected an installed QP backend" in result.output
        assert "found 'ecos'" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "out").exists()
    assert runner.invoke(app, ["validate", str(path)]).exit_code == 0  # the document itself is valid
