"""Samples of the full shipped sweeps whose near CHDVs were squeezed between the TCAV and a far CHDV (found by
the independent check in the full reproduction under the defaults; docs/model.md 3.21): safe now."""

from __future__ import annotations

from pathlib import Path

import pytest

from cavlc.core.loop import run_scenario
from cavlc.core.safety import check_trace
from cavlc.experiments.plan import plan_sweep, sample_scenario
from cavlc.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent

#: (sweep, sample, what the check found before): PHDV1 between the TCAV and a slow PHDV2, the TCAV too late
#: to brake (the room ahead); an aborting TCAV between a braking PHDV1 and an FHDV1 whose fallback input
#: accelerated away from FHDV2 into it (the fallback's order of clearances).
FOUND = [
    ("fig7_feasibility.yaml", "c1-7.v0.s21", "28 violations, TCAV-PHDV1 down to 4.37 m"),
    ("fig9_bilane.yaml", "c0-7.v1.s16", "buffer contact down to 3.70 m"),
    ("fig10_location.yaml", "c0-3.v0.s28", "20 violations down to 4.35 m"),
    ("fig7_feasibility.yaml", "c0-6.v0.s13", "aborting TCAV, 4 violations"),
]


@pytest.mark.parametrize(("sweep", "sample", "before"), FOUND, ids=[f[1] for f in FOUND])
def test_a_squeezed_sample_is_safe(sweep: str, sample: str, before: str) -> None:
    plan = plan_sweep(load_scenario(ROOT / "scenarios" / sweep))
    sc = sample_scenario(plan, plan.spec_by_id(sample))
    report = check_trace(run_scenario(sc).trace_columns(), sc)
    assert report.steps_checked > 0 and report.ok, f"{sample} (before: {before}): {report.summary()}"
