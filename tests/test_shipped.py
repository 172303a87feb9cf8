"""The shipped scenarios as a user outside the repository meets them: by name, listed, copied with a modeline
that resolves where they are copied; and the wheel holds them beside the schema."""

from __future__ import annotations

import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cavlc.cli import app
from cavlc.scenario import load_scenario
from cavlc.scenario.schema import schema_text
from cavlc.scenario.shipped import copy_to, resolve, shipped, shipped_dir

ROOT = Path(__file__).resolve().parent.parent
runner = CliRunner()


def test_the_shipped_scenarios_are_the_repositorys() -> None:
    assert [p.name for p in shipped()] == sorted(p.name for p in (ROOT / "scenarios").glob("*.yaml"))
    assert {p.stem for p in shipped()} >= {"bilane", "single", "fig7_feasibility", "fig9_bilane", "fig10_location"}


def test_a_name_is_a_shipped_scenario_and_a_file_wins(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert resolve(Path("bilane")) == shipped_dir() / "bilane.yaml"
    assert resolve(Path("bilane.yaml")) == shipped_dir() / "bilane.yaml"
    (tmp_path / "bilane.yaml").write_text("name: mine\n")
    assert resolve(Path("bilane.yaml")) == Path("bilane.yaml")  # a file of that name in the working directory
    assert resolve(Path("nope")) == Path("nope")  # neither: the loader says it cannot read it
    assert resolve(Path("sub/bilane.yaml")) == Path("sub/bilane.yaml")  # a path is never a name


def test_commands_take_a_shipped_scenario_by_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    listed = runner.invoke(app, ["scenarios"])
    assert listed.exit_code == 0
    assert re.search(r"^bilane: scenario 'bilane', 2 lane change", listed.stdout, re.MULTILINE)
    assert runner.invoke(app, ["validate", "single", "fig7_feasibility"]).exit_code == 0
    ran = runner.invoke(app, ["run", "single", "--no-record"])
    assert ran.exit_code == 0, ran.output
    assert "safety check: ok" in ran.stdout
    missing = runner.invoke(app, ["run", "no_such_scenario", "--no-record"])
    assert missing.exit_code == 2 and "no_such_scenario" in missing.output


def test_copied_scenarios_name_the_schema_beside_them(tmp_path: Path) -> None:
    out = tmp_path / "mine"
    copied = runner.invoke(app, ["scenarios", "--copy", str(out)])
    assert copied.exit_code == 0, copied.output
    assert (out / "scenario.schema.json").read_text() == schema_text()
    for path in shipped():
        copy = out / path.name
        line = copy.read_text().splitlines()[0]
        ref = re.fullmatch(r"# yaml-language-server: \$schema=(\S+)", line)
        assert ref is not None and (copy.parent / ref.group(1)).resolve() == (out / "scenario.schema.json").resolve()
        assert load_scenario(copy) == load_scenario(path)  # the same scenario
    again = runner.invoke(app, ["scenarios", "--copy", str(out)])  # nothing overwritten
    assert again.exit_code == 2 and "expected no files of these names" in again.output
    with pytest.raises(Exception, match="expected no files"):
        copy_to(out, schema_text())


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX paths")
def test_the_wheel_ships_scenarios_beside_the_schema_their_modelines_name(tmp_path: Path) -> None:
    """Built offline (no build isolation) with the hatchling that the test environment has, if it has one."""
    pytest.importorskip("hatchling")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), ROOT],
        check=True,
    )
    (wheel,) = tmp_path.glob("cavlc-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {"cavlc/schemas/scenario.schema.json", "cavlc/py.typed"} <= names
    for path in shipped():
        member = f"cavlc/scenarios/{path.name}"
        assert member in names
        ref = zipfile.ZipFile(wheel).read(member).decode().splitlines()[0].split("$schema=")[1]
        assert str(Path("cavlc/scenarios") / ref).replace("cavlc/scenarios/../", "cavlc/") in names
