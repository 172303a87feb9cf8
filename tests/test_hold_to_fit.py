"""``controller.hold_to_fit`` (docs/model.md 3.9): where the lane change's acceleration takes every end point
out of the near CHDVs' window, the TCAV may start holding its speed if that end point fits."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from cavlc.core.loop import run_batch
from cavlc.core.safety import check_trace
from cavlc.experiments.plan import plan_sweep, sample_scenario
from cavlc.experiments.readings import apply_readings, preset
from cavlc.experiments.report import quick
from cavlc.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent


def test_holding_its_speed_the_tcav_fits_a_short_gap_at_the_first_try() -> None:
    """Figure 10's 45 mph, 1 mph cell under the defaults: accelerating at 2 m/s^2 the TCAV's end point leaves
    the 17.5 m gap's window, so it waits; holding its speed it starts at t = 0 and completes, safely."""
    base = apply_readings(
        quick(load_scenario(ROOT / "scenarios" / "fig10_location.yaml")), "fig10", dict(preset("plausible").choices)
    )
    assert base.controller.hold_to_fit is False  # the default
    plan = plan_sweep(base)
    spec = plan.spec_by_id("c0-0.v0.s00")
    waits = sample_scenario(plan, spec)
    holds = dataclasses.replace(waits, controller=dataclasses.replace(waits.controller, hold_to_fit=True))
    waited, held = run_batch([waits, holds])
    first = next(e for e in waited.events if e.kind == "infeasible_start")
    assert first.step == 0 and "window empty" in first.message
    assert not waited.outcomes[0].feasible_first_try
    assert held.outcomes[0].feasible_first_try and held.completed
    started = next(e for e in held.events if e.kind == "lane_change_started")
    assert started.step == 0 and started.message.endswith("at 0 m/s^2")
    tcav = held.trace_columns()
    a = tcav["a"][tcav["vehicle"] == "TCAV"]
    assert (a[: int(held.outcomes[0].duration_s / waits.timing.step_s)] == 0.0).all()  # it holds its speed
    assert not check_trace(tcav, holds).violations
    # the accelerating start is the one the waiting TCAV makes once the gap has opened
    later = [e for e in waited.events if e.kind == "lane_change_started"]
    assert not later or later[0].message.endswith("at 2 m/s^2")
