"""Room for the near CHDVs between the TCAV and the far ones (docs/model.md 3.21): a TCAV that would squeeze
PHDV1 against a much slower PHDV2 does not start, and says why."""

from __future__ import annotations

from core_helpers import lane_change

from cavlc.core.config import CavStart, Scenario
from cavlc.core.loop import run_scenario
from cavlc.core.safety import check_trace


def slow_phdv2(v2: float) -> Scenario:
    """Every CHDV active at 25 m/s, 15 m from the TCAV (FHDV2, PHDV2 25 m further), but PHDV2 at ``v2``."""
    over = {
        "FHDV2": {"position_m": -40.0, "speed_mps": 25.0},
        "FHDV1": {"position_m": -15.0, "speed_mps": 25.0},
        "PHDV1": {"position_m": 15.0, "speed_mps": 25.0},
        "PHDV2": {"position_m": 40.0, "speed_mps": v2},
    }
    lc = lane_change(0, 1, "active", **over)
    return Scenario(name="slow", lane_changes=(lc,), cav=CavStart(speed_mps=25.0))


def test_no_start_that_squeezes_phdv1_against_a_slow_phdv2() -> None:
    """PHDV2 3 m/s slower leaves room: a first-try start. 10 m/s slower: the near QPs, which see 1 s ahead,
    could start, but the TCAV could not match PHDV2's speed at its braking rate with room left for PHDV1:
    it waits (the reason in its events), and the run is safe whatever the outcome."""
    roomy = run_scenario(slow_phdv2(22.0))
    assert roomy.outcomes[0].feasible_first_try and roomy.outcomes[0].status == "completed"
    sc = slow_phdv2(15.0)
    squeezed = run_scenario(sc)
    assert not squeezed.outcomes[0].feasible_first_try
    first = next(e for e in squeezed.events if e.kind == "infeasible_start")
    assert first.step == 0 and "no room for a near CHDV by a far one" in first.message
    for run, s in ((roomy, slow_phdv2(22.0)), (squeezed, sc)):
        report = check_trace(run.trace_columns(), s)
        assert report.steps_checked > 0 and report.ok, report.summary()
