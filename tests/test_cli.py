"""The command line: start-up weight, exit codes, the schema command."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
HEAVY = ("numpy", "scipy", "rerun", "piqp", "qpsolvers", "daqp", "pyarrow", "dask", "cavlc.core")

PROBE = """
import sys
from cavlc.cli import app
try:
    app(sys.argv[1:], standalone_mode=False)
except SystemExit:
    pass
# the model's configuration (cavlc.core.config, pure dataclasses) is light; the rest of the core is not
core = {m for m in sys.modules if m.startswith('cavlc.core.') and m != 'cavlc.core.config'}
heavy = sorted(({m.split('.')[0] for m in sys.modules} | ({'cavlc.core'} if core else set())) & set(HEAVY))
print('HEAVY=' + ','.join(heavy))
"""


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cavlc", *args], capture_output=True, text=True, cwd=ROOT, timeout=120)


@pytest.mark.parametrize("args", [["--help"], ["validate", "scenarios/single.yaml"], ["schema"]])
def test_light_commands_import_no_heavy_module(args: list[str]) -> None:
    code = f"HEAVY = {HEAVY!r}\n" + PROBE
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    line = [x for x in out.stdout.splitlines() if x.startswith("HEAVY=")][-1]
    assert line == "HEAVY=", f"{args} imported {line[6:]}"


def test_schema_command_prints_the_shipped_schema() -> None:
    out = run_cli("schema")
    assert out.returncode == 0
    assert json.loads(out.stdout) == json.loads((ROOT / "schemas" / "scenario.schema.json").read_text())


def test_validate_reports_every_error_with_position_and_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "timing:\n  step: 0.2 kg\n  max_wiat: 2 s\nlane_changes:\n  - target_lane: 2\n"
        "    chdvs:\n      FHDV1: {cooperation: activ}\n"
    )
    out = run_cli("validate", str(bad), "scenarios/single.yaml")
    assert out.returncode == 2
    assert "Traceback" not in out.stderr + out.stdout
    lines = out.stderr.strip().splitlines()
    assert [line.split(": error: ")[0] for line in lines] == [
        f"{bad}:2:9",
        f"{bad}:3:3",
        f"{bad}:5:18",
        f"{bad}:7:28",
    ]
    assert "did you mean 'max_wait'?" in lines[1]
    assert "did you mean 'active'?" in lines[3]
    # The valid file given alongside is still summarised.
    assert "scenarios/single.yaml: ok" in out.stdout


def test_validate_missing_file_is_bad_input(tmp_path: Path) -> None:
    out = run_cli("validate", str(tmp_path / "nope.yaml"))
    assert out.returncode == 2
    assert "nope.yaml:1:1: error" in out.stderr
    assert "Traceback" not in out.stderr


def test_usage_error_exits_2() -> None:
    out = run_cli("validate")
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
