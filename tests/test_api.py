"""The Python API (docs/api.md): every example of the page runs, and the API agrees with the command line."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

import cavlc
from cavlc.cli import app

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "api.md").read_text(), re.DOTALL)


def test_the_page_has_examples() -> None:
    assert len(EXAMPLES) >= 4


@pytest.mark.parametrize("code", EXAMPLES, ids=[f"example{i}" for i in range(len(EXAMPLES))])
def test_every_example_of_docs_api_runs(code: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "docs/api.md", "exec"), {"__name__": "__docs__"})


def test_import_cavlc_is_light_and_lists_the_api() -> None:
    code = "import sys, cavlc; print(sorted(m for m in ('numpy', 'piqp', 'rerun', 'pyarrow') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    assert {"load_scenario", "run", "sweep", "read_results", "ScenarioError", "__version__"} <= set(dir(cavlc))
    with pytest.raises(AttributeError):
        cavlc.no_such_name  # noqa: B018


def test_the_api_run_is_the_command_lines(tmp_path: Path) -> None:
    """``cavlc run --json`` prints the summary of the run the API makes (one engine, one summary)."""
    cli = CliRunner().invoke(app, ["run", "single", "--json", "--no-record"])
    assert cli.exit_code == 0, cli.output
    api = cavlc.run(cavlc.load_scenario("single")).summary()
    assert json.loads(cli.stdout) == json.loads(json.dumps(api))


def test_unknown_preset_sample_and_results_are_user_errors(tmp_path: Path) -> None:
    with pytest.raises(cavlc.CavlcError, match="preset"):
        cavlc.load_scenario("single", preset="nope")
    with pytest.raises(cavlc.CavlcError, match="c9-9"):
        cavlc.load_scenario("fig7_feasibility", sample="c9-9.v0.s00")
    with pytest.raises(cavlc.CavlcError, match=r"results\.parquet"):
        cavlc.read_results(tmp_path)
    with pytest.raises(cavlc.ScenarioError):
        cavlc.load_scenario(tmp_path / "missing.yaml")
