"""A sweep's results directory holds the sweep exactly as it ran (``sweep.yaml``), so that every sample ID
of its ``results.parquet`` replays that sample (issue 14, point 3): a reduced grid (``--quick``), a preset
and an override included, where the shipped file's ID would name another cell."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import pytest
from typer.testing import CliRunner

import cavlc
from cavlc.cli import app
from cavlc.errors import ScenarioWarning
from cavlc.experiments.plan import plan_sweep, with_reduced_grid
from cavlc.experiments.report import quick
from cavlc.experiments.results import sweep_hash
from cavlc.scenario.units import MPS_PER_MPH


@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, object]]]:
    base = cavlc.load_scenario(
        "fig10_location", preset="paper-literal", overrides={"timing.max_time": "16 s"}
    )  # a preset and an override: both must be in the file
    small = with_reduced_grid(
        quick(base), values={"traffic.speed_mean": (50 * MPS_PER_MPH, 70 * MPS_PER_MPH)}, samples=2
    )
    out = tmp_path_factory.mktemp("sweep")
    table = cavlc.sweep(small, out, figures=False)
    return out, table.to_pylist()


def test_the_sweep_file_is_the_sweep_that_ran(swept: tuple[Path, list[dict[str, object]]]) -> None:
    out, _rows = swept
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScenarioWarning)  # speeds are written with their unit
        again = cavlc.load_scenario(out / "sweep.yaml")
    assert sweep_hash(again) == json.loads((out / "sweep.json").read_text())["sweep_hash"]
    assert again.timing.max_time_s == 16.0
    assert again.sweep is not None and again.sweep.samples == 2
    shipped = plan_sweep(cavlc.load_scenario("fig10_location"))
    assert plan_sweep(again).shape != shipped.shape  # the shipped file's IDs name other cells


def test_every_sample_id_replays_its_row(swept: tuple[Path, list[dict[str, object]]]) -> None:
    out, rows = swept
    runner = CliRunner()
    for row in rows[:: max(1, len(rows) // 4)]:
        result = runner.invoke(
            app, ["run", str(out / "sweep.yaml"), "--sample", str(row["id"]), "--json", "--no-record"]
        )
        assert result.exit_code in (0, 1), result.output  # 1: the safety check found a violation (paper-literal)
        alone = json.loads(result.stdout)
        lcs = alone["lane_changes"]
        assert [lc["status"] for lc in lcs] == list(row["lc_status"])  # type: ignore[call-overload]
        assert [lc["waited_s"] for lc in lcs] == list(row["lc_waited_s"])  # type: ignore[call-overload]
        assert alone["steps"] == row["steps"]
        assert (not alone["safety"]["ok"]) == (int(row["safety_violations"]) > 0)  # type: ignore[call-overload]
