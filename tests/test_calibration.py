"""Calibration of the two free parameters: the search logic, and a real run on a tiny sweep."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cavlc.cli import app
from cavlc.experiments import calibration
from cavlc.experiments.calibration import TARGET_0, TARGET_100, bisect, calibrate, feasibility
from cavlc.experiments.plan import SweepError
from cavlc.scenario import load_scenario

TINY = """\
name: tiny_calibration
timing: {max_wait: 1 s, max_time: 8 s}
lane_changes:
  - target_lane: 1
sweep:
  samples: 4
  seed: 5
  grid:
    traffic.speed_mean: [60 mph]
    traffic.speed_std: [2 mph, 6 mph]
  variants:
    - name: "0%"
      set: {lane_changes.*.chdvs.*.cooperation: inactive}
    - name: "100%"
      set: {lane_changes.*.chdvs.*.cooperation: active}
"""


def test_bisect_finds_the_crossing_of_an_increasing_step_function() -> None:
    def rate(x: float) -> tuple[float, int]:
        return min(1.0, max(0.0, round(x, 2))), 100  # a step function, like a Monte Carlo estimate

    value, got, seen = bisect(rate, 0.0, 1.0, 0.35, iterations=10)
    assert got == pytest.approx(0.35, abs=0.01) and value == pytest.approx(0.35, abs=0.01)
    assert [e.value for e in seen[:3]] == [0.0, 1.0, 0.5]


def test_bisect_outside_the_bracket_returns_the_closest_end() -> None:
    value, got, seen = bisect(lambda x: (0.5 + 0.1 * x, 10), 0.0, 1.0, 0.9, iterations=5)
    assert (value, got, len(seen)) == (1.0, pytest.approx(0.6), 2)


def test_calibrate_picks_the_pair_closest_to_both_targets(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """With a synthetic feasibility: F100 = T (independent of r), F0 = T * r."""
    calls: list[tuple[str, dict[str, float]]] = []

    def fake(sweep: object, variant: str, overrides: dict[str, float], **_: object) -> tuple[float, int]:
        calls.append((variant, overrides))
        t = overrides["traffic.headway.time_gap"]
        if variant == "100%":
            assert "cooperation.inactive.a_max" not in overrides  # F100 needs no inactive range
            return t, 100
        r = overrides["cooperation.inactive.a_max"]
        assert overrides["cooperation.inactive.d_max"] == -r
        return t * r, 100

    monkeypatch.setattr(calibration, "feasibility", fake)
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    result = calibrate(
        load_scenario(path), time_gaps_s=(0.5, 0.94, 1.2), inactive_ranges_mps2=(0.2, 0.4, 0.8), refine_iterations=8
    )
    assert result.bracketed and result.misses() == ()
    assert result.time_gap_s == 0.94 and result.f100_rate == pytest.approx(TARGET_100)
    # refined by bisection between the grid neighbours: 0.94 * r = 0.35
    assert result.inactive_range_mps2 == pytest.approx(TARGET_0 / 0.94, abs=0.01)
    assert result.f0_rate == pytest.approx(TARGET_0, abs=0.01)
    assert result.overrides() == {
        "traffic.headway.time_gap": 0.94,
        "cooperation.inactive.a_max": result.inactive_range_mps2,
        "cooperation.inactive.d_max": -result.inactive_range_mps2,
    }


def test_a_grid_that_does_not_bracket_a_target_says_so(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """F100 = 0.97 + T / 100 never comes down to 0.94 on the T grid, and F0 = r / 10 never up to 0.35 on
    the r grid: the grid edges come back marked as such, not as a calibration; no bisection is run."""

    def fake(sweep: object, variant: str, overrides: dict[str, float], **_: object) -> tuple[float, int]:
        t = overrides["traffic.headway.time_gap"]
        return (0.97 + t / 100, 100) if variant == "100%" else (overrides["cooperation.inactive.a_max"] / 10, 100)

    monkeypatch.setattr(calibration, "feasibility", fake)
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    result = calibrate(load_scenario(path), time_gaps_s=(0.5, 1.0), inactive_ranges_mps2=(0.5, 1.0))
    assert not result.bracketed and not result.f100_bracketed and not result.f0_bracketed
    assert result.time_gap_s == 0.5 and result.inactive_range_mps2 == 1.0 and result.refinement == ()
    f100_miss, f0_miss = result.misses()
    assert "F100 = 0.94 is not bracketed" in f100_miss and "T = 0.5 s is the closest grid value" in f100_miss
    assert "F0 = 0.35 is not bracketed" in f0_miss and "0.050..0.100" in f0_miss


def test_calibrate_refuses_time_gaps_outside_the_plausible_band(tmp_path: Path) -> None:
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    with pytest.raises(SweepError, match=r"plausible band 0.5..2 s, found 0.075 s"):
        calibrate(load_scenario(path), time_gaps_s=(0.075, 0.5), inactive_ranges_mps2=(0.5,))
    with pytest.raises(SweepError, match=r"inactive ranges in \(0, 5.08\] m/s\^2"):
        calibrate(load_scenario(path), time_gaps_s=(0.5,), inactive_ranges_mps2=(0.0, 6.0))


def test_feasibility_of_a_real_tiny_sweep_grows_with_cooperation(tmp_path: Path) -> None:
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    sweep = load_scenario(path)
    dense = {"traffic.headway.time_gap": 0.2}
    f0, n0 = feasibility(
        sweep,
        "0%",
        {**dense, "cooperation.inactive.a_max": 0.1, "cooperation.inactive.d_max": -0.1},
        samples=4,
        workers=1,
    )
    f100, n100 = feasibility(sweep, "100%", dense, samples=4, workers=1)
    assert n0 == n100 == 8
    assert 0.0 <= f0 <= f100 <= 1.0
    # the same seeds every time: a repeatable estimate
    assert feasibility(sweep, "100%", dense, samples=4, workers=1) == (f100, n100)


def test_calibrate_command_on_a_tiny_sweep(tmp_path: Path) -> None:
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    out = tmp_path / "calibration.json"
    result = CliRunner().invoke(app, ["calibrate", str(path), "--quick", "-j", "1", "--json", str(out)])
    doc = json.loads(out.read_text())
    assert doc["time_gap_s"] in (0.5, 0.8, 1.2) and doc["cells"] == 2 and doc["samples"] == 3
    assert len(doc["f100"]) == 3 and len(doc["f0"]) == 9
    f100 = [e["rate"] for e in doc["f100"]]
    assert doc["bracketed"] == (min(f100) <= TARGET_100 <= max(f100) and doc["f0_bracketed"])
    if doc["bracketed"]:
        assert result.exit_code == 0, result.output
        assert "calibrated: time_gap T =" in result.output and "as YAML:" in result.output
    else:  # a grid edge is never given as a calibration
        assert result.exit_code == 1, result.output
        assert "not calibrated" in result.output and "as YAML:" not in result.output
        assert len(doc["misses"]) >= 1 and all("not bracketed" in m for m in doc["misses"])


def test_calibrate_command_rejects_a_single_scenario() -> None:
    result = CliRunner().invoke(app, ["calibrate", str(Path(__file__).parent.parent / "scenarios" / "single.yaml")])
    assert result.exit_code == 2 and "expected a sweep" in result.output


def test_the_defaults_are_the_recorded_calibration() -> None:
    from cavlc.core import config
    from cavlc.experiments.calibration import CALIBRATED

    by_name = {str(c["parameter"]).split(" ")[0]: c["value"] for c in CALIBRATED}
    assert by_name["reading"] == "FHDVs"  # Figure 9's '50%' as the shipped sweep has it
    fig9 = (Path(__file__).resolve().parent.parent / "scenarios" / "fig9_bilane.yaml").read_text()
    assert "lane_changes.*.chdvs.FHDV?.cooperation: active" in fig9
    assert config.Headway().time_gap_s == by_name["traffic.headway.time_gap"]
    assert by_name["cooperation.inactive.a_max"] == config.INACTIVE_RANGE_MPS2
    inactive = config.Scenario(name="x", lane_changes=()).profile("inactive")
    assert (inactive.d_max_mps2, inactive.a_max_mps2) == (-config.INACTIVE_RANGE_MPS2, config.INACTIVE_RANGE_MPS2)
