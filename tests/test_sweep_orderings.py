"""The paper's orderings on a quick Figure 7 sweep (the calibrated model, a reduced grid)."""

from __future__ import annotations

from pathlib import Path

import pytest

from cavlc.experiments.executors import run_sweep
from cavlc.experiments.plan import plan_sweep
from cavlc.experiments.report import qualitative_findings, quick, summarize_sweep
from cavlc.scenario import load_scenario

FIG7 = Path(__file__).resolve().parent.parent / "scenarios" / "fig7_feasibility.yaml"


def test_cooperation_raises_and_speed_spread_lowers_feasibility(tmp_path: Path) -> None:
    plan = plan_sweep(quick(load_scenario(FIG7)))  # 4 means x 4 stds x 10 samples, 4 patterns
    run = run_sweep(plan, tmp_path, workers=2)
    assert run.errors == 0
    summary = summarize_sweep(tmp_path, plan, figures=False)
    feas = {v.variant: v.feasible_within_wait.rate for v in summary.variants}
    assert feas["100%"] > feas["50% PHDV"] > feas["0%"]
    assert feas["100%"] > feas["50% FHDV"] > feas["0%"]
    # feasibility falls as the spread of initial speeds grows, for every pattern but the saturated 100%
    found = qualitative_findings(summary, summary)["feasibility"]
    for pattern in ("0%", "50% FHDV", "50% PHDV"):
        by_std = list(found[pattern]["by_std_mph"].values())
        assert found[pattern]["slope_per_mph_of_std"] < 0 and by_std[0] > by_std[-1], (pattern, by_std)


@pytest.mark.slow
def test_full_figure7_sweep_keeps_the_orderings_and_the_calibration(tmp_path: Path) -> None:
    """The shipped Figure 7 sweep in full (7,680 runs, about 90 s on 2 cores): the calibrated numbers
    stay within 0.03 of the paper's, and the cooperation ordering holds."""
    plan = plan_sweep(load_scenario(FIG7))
    run_sweep(plan, tmp_path, workers=2)
    summary = summarize_sweep(tmp_path, plan, figures=False)
    feas = {v.variant: v.feasible_within_wait.rate for v in summary.variants}
    assert abs(feas["0%"] - 0.35) < 0.03 and abs(feas["100%"] - 0.94) < 0.03
    assert feas["100%"] > feas["50% PHDV"] > feas["50% FHDV"] > feas["0%"]
