"""The readings of the paper and the presets (cavlc.experiments.readings), and the sensitivity study that
moves one reading at a time (cavlc reproduce --sensitivity)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cavlc.cli import app
from cavlc.core.config import Scenario
from cavlc.core.loop import run_scenario
from cavlc.core.safety import check_trace
from cavlc.experiments.plan import SweepError, plan_sweep, sample_scenario
from cavlc.experiments.readings import (
    DEFAULT_PRESET,
    PRESETS,
    READINGS,
    SWEEP_KEYS,
    apply_choice,
    apply_readings,
    parse_readings,
    preset,
)
from cavlc.experiments.report import SWEEPS, quick
from cavlc.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = {key: load_scenario(ROOT / "scenarios" / file) for key, file in SWEEPS}


def test_the_default_preset_is_what_the_shipped_sweeps_are() -> None:
    """Answering every reading as the default preset does changes none of the three shipped sweeps: the
    presets' first-release reading and the defaults are one."""
    chosen = dict(preset(DEFAULT_PRESET).choices)
    assert set(chosen) == {r.name for r in READINGS}
    for key, sweep in SHIPPED.items():
        assert apply_readings(sweep, key, chosen) == sweep, key


def test_every_preset_answers_every_reading_with_one_of_its_choices() -> None:
    for p in PRESETS:
        assert [name for name, _ in p.choices] == [r.name for r in READINGS], p.name
        for r in READINGS:
            r.choice(p.choice_of(r.name))


@pytest.mark.parametrize("r", READINGS, ids=lambda r: r.name)
def test_every_other_choice_changes_the_sweeps_it_concerns(r: object) -> None:
    from cavlc.experiments.readings import Reading

    assert isinstance(r, Reading)
    assert set(r.sweeps) <= set(SWEEP_KEYS)
    for key in r.sweeps:
        sweep: Scenario = SHIPPED[key]
        assert apply_choice(sweep, r, r.choices[0]) == sweep, (r.name, key)  # the shipped choice is the file's
        for c in r.choices[1:]:
            assert apply_choice(sweep, r, c) != sweep, (r.name, c.name, key)


def test_fifty_percent_readings_are_figure_7s_patterns() -> None:
    from cavlc.experiments.plan import plan_sweep, sample_scenario
    from cavlc.experiments.readings import reading

    r = reading("fifty_percent")
    sweep = apply_choice(SHIPPED["fig9"], r, r.choice("FHDVs"))
    assert sweep.sweep is not None and [v.name for v in sweep.sweep.variants] == ["0/0", "50/50", "50/100", "100/100"]
    plan = plan_sweep(sweep)
    fifty = sample_scenario(plan, plan.spec_by_id("c0-0.v1.s00"))
    for lc in fifty.lane_changes:
        assert {c.role: c.cooperation for c in lc.chdvs} == {
            "FHDV1": "active", "FHDV2": "active", "PHDV1": "inactive", "PHDV2": "inactive"
        }  # fmt: skip


def test_bad_readings_say_what_was_expected() -> None:
    with pytest.raises(SweepError, match="expected a reading among fig7_wait"):
        parse_readings(["waiting=2 s"])
    with pytest.raises(
        SweepError, match=r"reading 'fig7_wait': expected one of '20 steps \(4 s\)', '2 s', found '3 s'"
    ):
        parse_readings(["fig7_wait=3 s"])
    with pytest.raises(SweepError, match="expected --reading NAME=CHOICE"):
        parse_readings(["fig7_wait"])
    result = CliRunner().invoke(app, ["reproduce", "--quick", "--reading", "fig7_wait=3 s"])
    assert result.exit_code == 2 and "found '3 s'" in result.output
    result = CliRunner().invoke(app, ["reproduce", "--quick", "--preset", "paper"])
    assert result.exit_code == 2 and "expected a preset among plausible, paper-literal" in result.output


def test_readings_command_lists_readings_and_presets() -> None:
    result = CliRunner().invoke(app, ["readings"])
    assert result.exit_code == 0
    for r in READINGS:
        assert f"{r.name}: " in result.output
    assert f"preset {DEFAULT_PRESET} (the defaults)" in result.output and "preset paper-literal:" in result.output


@pytest.fixture
def tiny_grid(monkeypatch: pytest.MonkeyPatch) -> None:
    from cavlc.experiments import report

    monkeypatch.setattr(report, "QUICK_MEANS_MPH", (65.0,))
    monkeypatch.setattr(report, "QUICK_STDS_MPH", (3.0,))
    monkeypatch.setattr(report, "QUICK_SAMPLES", 2)


@pytest.mark.usefixtures("tiny_grid")
def test_reproduce_with_a_preset_says_which_readings_it_ran(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app, ["reproduce", "--quick", "--preset", "paper-literal", "--reading", "far_rows=cooperation", "--out",
              str(tmp_path), "-j", "1"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    doc = json.loads((tmp_path / "summary.json").read_text())
    want = {**dict(preset("paper-literal").choices), "far_rows": "cooperation"}
    assert doc["preset"] == "paper-literal" and doc["readings"] == want
    text = (tmp_path / "report.md").read_text()
    assert (
        "**Readings** (preset `paper-literal`" in text
        and "| `far_rows` |" in text
        and "| cooperation | planned |" in text
    )
    # the calibration was made for the shipped readings: under others, no row claims to be fitted
    assert "0% *calibrated*" not in text and "50/50 *reading chosen by fit*" not in text
    assert "this run answers `headway`, `inactive_range`, `fifty_percent` otherwise" in text


@pytest.mark.usefixtures("tiny_grid")
def test_sensitivity_moves_one_reading_at_a_time(tmp_path: Path) -> None:
    """Figure 7's wait at 2 s against the shipped 4 s: only Figure 7 runs again; the bi-lane and location
    numbers are the baseline's, feasibility within a shorter wait is no higher."""
    result = CliRunner().invoke(
        app, ["reproduce", "--quick", "--sensitivity", "--vary", "fig7_wait", "--out", str(tmp_path), "-j", "1"]
    )
    assert result.exit_code == 0, result.output
    doc = json.loads((tmp_path / "sensitivity.json").read_text())
    base, moved = doc["rows"]
    assert base["baseline"] and (moved["reading"], moved["choice"]) == ("fig7_wait", "2 s")
    assert (tmp_path / "fig7_wait" / "2-s" / "fig7" / "results.parquet").exists()
    assert not (tmp_path / "fig7_wait" / "2-s" / "fig9").exists()
    for key in ("bilane over 10 s 0/0", "location within 10 s near"):
        assert moved[key] == base[key]
    for name in ("0%", "100%"):
        assert moved[f"feasibility {name}"] <= base[f"feasibility {name}"]
        assert moved[f"first try {name}"] == base[f"first try {name}"]  # the first check does not wait
    assert doc["paper"]["feasibility 0%"] == 0.35
    assert (tmp_path / "sensitivity.png").stat().st_size > 0 and (tmp_path / "sensitivity.svg").exists()
    table = (tmp_path / "sensitivity.md").read_text()
    assert "| paper | |" in table and "| `fig7_wait` | 2 s |" in table and "**baseline**" in table
    bad = CliRunner().invoke(app, ["reproduce", "--quick", "--sensitivity", "--vary", "nope", "--out", str(tmp_path)])
    assert bad.exit_code == 2 and "expected a reading among" in bad.output


@pytest.mark.parametrize("flags", [[], ["--preset", "plausible"]], ids=["defaults", "preset"])
def test_the_readmes_run_is_a_healthy_run(flags: list[str]) -> None:
    """The README's bi-lane scenario with the defaults (the plausible preset): both lane changes complete, no
    QP fails, no fallback, every CHDV's |jerk| within the drivers' 2.5 m/s^3, and the independent check is
    clean; under paper-literal the same file starts with fallback inputs and jerks far past it."""
    result = CliRunner().invoke(app, ["run", str(ROOT / "scenarios" / "bilane.yaml"), "--no-record", "--json",
                                      *flags])  # fmt: skip
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["completed"] and doc["safety"]["ok"]
    for lc in doc["lane_changes"]:
        assert lc["status"] == "completed" and lc["qp_failed"] == 0 and lc["fallbacks"] == 0
        assert lc["max_abs_jerk_mps3"] <= 2.5 + 1e-9
    literal = CliRunner().invoke(app, ["run", str(ROOT / "scenarios" / "bilane.yaml"), "--no-record", "--json",
                                       "--preset", "paper-literal"])  # fmt: skip
    lcs = json.loads(literal.stdout)["lane_changes"]
    assert max(lc["max_abs_jerk_mps3"] for lc in lcs) > 10.0 and sum(lc["fallbacks"] for lc in lcs) > 0
    bad = CliRunner().invoke(app, ["run", str(ROOT / "scenarios" / "bilane.yaml"), "--no-record", "--preset", "x"])
    assert bad.exit_code == 2 and "expected a preset among" in bad.output


# The samples the independent check found violating before the MPCs predicted their drivers (quick grids):
# an inactive PHDV1 who follows half the advice and his own car-following brakes hard for a slow PHDV2 in
# front of the accelerating TCAV (fig7, 4 buffer contacts); an inactive PHDV1 whose safety layer brakes for
# PHDV2 on the second lane (fig9, 1 contact).
#: (found under the plausible preset of then: the first inactive range, eq. 3's TCAV, the near pair)
THEN = {"inactive_range": "1.156 (first calibration)", "tcav_accel": "eq. 3 cap", "fifty_percent": "near pair"}
FOUND = [
    ("fig7", "c0-2.v0.s07", {**THEN, "inactive_compliance": "0.5"}),
    ("fig9", "c3-3.v0.s06", THEN),
    # a TCAV slower than the traffic it merges into (the sensitivity study's 1 m/s^2): an active FHDV1 5.5 m/s
    # faster, 9 m behind, kept l1 over the near QP's 1 s but not after (gap_l1 4.93 m); a bi-lane 0/0 whose
    # near CHDVs ran out of room the same way (buffer contact down to 3.72 m; docs/model.md 3.21)
    ("fig7", "c1-2.v1.s01", {"tcav_accel": "1 m/s^2"}),
    ("fig9", "c2-3.v0.s03", {"tcav_accel": "1 m/s^2"}),
]


@pytest.mark.parametrize(("key", "sample", "readings"), FOUND, ids=[f[1] for f in FOUND])
def test_samples_where_the_drivers_did_not_do_as_planned_are_safe(
    key: str, sample: str, readings: dict[str, str]
) -> None:
    """docs/model.md 3.20: the MPCs plan what the drivers apply."""
    chosen = {**dict(preset("plausible").choices), **readings}
    sweep = apply_readings(quick(load_scenario(ROOT / "scenarios" / dict(SWEEPS)[key])), key, chosen)
    plan = plan_sweep(sweep)
    sc = sample_scenario(plan, plan.spec_by_id(sample))
    run = run_scenario(sc)
    report = check_trace(run.trace_columns(), sc)
    assert report.steps_checked > 0 and report.violations == ()
