"""The far CHDV in the near CHDVs' secondary-collision rows (``controller.far_rows``, docs/model.md 3.6),
in the closed loop: with ``physical`` the far CHDVs' cooperation plays no part, with ``planned`` an active
far CHDV makes room; and the same-lane rows keep FHDV1 out of a held-up PHDV1's buffer (3.7)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from cavlc.core.config import Scenario
from cavlc.core.loop import run_batch
from cavlc.core.safety import check_trace
from cavlc.experiments.plan import plan_sweep, sample_scenario
from cavlc.experiments.readings import apply_readings, preset
from cavlc.experiments.report import quick
from cavlc.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent


def samples(sweep: str, ids: list[str], **changes: object) -> list[Scenario]:
    """The samples ``ids`` of a shipped sweep's quick grid under the paper-literal preset (where they were
    found), with ``changes`` (``section__field``) applied."""
    key = {"fig9_bilane.yaml": "fig9", "fig10_location.yaml": "fig10"}[sweep]
    base = apply_readings(quick(load_scenario(ROOT / "scenarios" / sweep)), key, dict(preset("paper-literal").choices))
    for key, value in changes.items():
        section, name = key.split("__")
        base = dataclasses.replace(base, **{section: dataclasses.replace(getattr(base, section), **{name: value})})
    plan = plan_sweep(base)
    return [sample_scenario(plan, plan.spec_by_id(i)) for i in ids]


def test_far_cooperation_acts_only_when_the_far_chdvs_plan_enters_the_near_rows() -> None:
    """Figure 9's quick cell c0-2, sample 02 (found by running the quick grid): the same traffic under
    50/50, 50/100 and 100/100. With ``physical`` the bi-lane change takes the same time under all three;
    with ``planned`` more active far CHDVs give a shorter one."""
    ids = [f"c0-2.v{v}.s02" for v in (1, 2, 3)]  # 50/50, 50/100, 100/100
    physical = run_batch(samples("fig9_bilane.yaml", ids, controller__far_rows="physical"), events=False)
    planned = run_batch(samples("fig9_bilane.yaml", ids, controller__far_rows="planned"), events=False)
    assert all(r.completed for r in physical + planned)
    t_physical = [r.outcomes[-1].end_t_s for r in physical]
    t_planned = [r.outcomes[-1].end_t_s for r in planned]
    assert t_physical[0] == t_physical[1] == t_physical[2]
    assert t_planned[0] > t_planned[1] > t_planned[2]
    assert t_planned[2] == t_physical[2]  # every CHDV active: the readings agree


def test_fhdv1_does_not_close_into_a_held_up_phdv1() -> None:
    """Figure 10's quick c2-3.v0.s07 with safe traffic and ``planned`` rows: PHDV1, 10 m behind a slower
    inactive PHDV2, cannot keep its half of the same-lane rows; a faster FHDV1 that kept only its own
    half touched its buffer (5.93 m < 2R at 5 s). The run must pass the independent check."""
    (sc,) = samples(
        "fig10_location.yaml",
        ["c2-3.v0.s07"],
        controller__far_rows="planned",
        traffic__generator="safe_following",
    )
    (result,) = run_batch([sc], events=False)
    report = check_trace(result.trace_columns(), sc)
    assert report.steps_checked > 0
    assert report.ok, report.summary()
