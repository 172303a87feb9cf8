"""Each step reports, per CHDV, the QPs its controller solved (count, iterations, wall time)."""

from __future__ import annotations

from core_helpers import scenario

from cavlc.core.loop import run_scenario
from cavlc.core.records import StepRecord


class _Steps:
    def __init__(self) -> None:
        self.steps: list[StepRecord] = []

    def on_step(self, record: StepRecord) -> None:
        self.steps.append(record)

    def on_event(self, event: object) -> None:
        return None


def test_qp_effort_adds_up_to_the_outcome_counters() -> None:
    obs = _Steps()
    result = run_scenario(scenario(), obs)
    assert obs.steps
    qps = sum(e.qps for s in obs.steps for e in s.qp_effort.values())
    assert qps == sum(o.qp_solved + o.qp_failed for o in result.outcomes)
    for s in obs.steps:
        # the four CHDVs each solve at least one QP every step (near and far MPCs)
        assert set(s.qp_effort) == {"FHDV1", "PHDV1", "FHDV2", "PHDV2"}
        for e in s.qp_effort.values():
            assert e.qps >= 1
            assert e.iterations >= e.qps  # PIQP takes at least one iteration per QP
            assert e.solve_time_s > 0.0
