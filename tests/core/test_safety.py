"""The independent safety check finds what it must, and only that."""

from __future__ import annotations

from core_helpers import scenario

from cavlc.core.records import STATE_COLUMNS
from cavlc.core.safety import check_trace

SC = scenario()


def trace(rows: list[dict]) -> dict[str, list]:  # type: ignore[type-arg]
    base = {
        "lane_change": 0,
        "lane": 1,
        "phase": "changing",
        "v": 30.0,
        "a": 0.0,
        "jerk": 0.0,
        "heading": 0.0,
        "slack": 0.0,
        "status": "x",
        "t": 0.0,
    }
    full = [{**base, **r} for r in rows]
    return {c: [r[c] for r in full] for c in STATE_COLUMNS}  # the check needs no safety measures


def vehicle(step: int, vid: str, role: str, x: float, y: float, **kw: object) -> dict:  # type: ignore[type-arg]
    return {"step": step, "vehicle": vid, "role": role, "x": x, "y": y, **kw}


def test_clean_trace_is_ok() -> None:
    rows = [
        vehicle(0, "T", "TCAV", 0.0, 1.0, lane=0),
        vehicle(0, "F", "FHDV1", -8.0, 3.7),
        vehicle(0, "P", "PHDV1", 8.0, 3.7),
        vehicle(0, "F2", "FHDV2", -20.0, 3.7),
        vehicle(0, "P2", "PHDV2", 20.0, 3.7),
    ]
    assert check_trace(trace(rows), SC).ok


def test_finds_overlap_contact_and_gaps() -> None:
    rows = [
        vehicle(0, "T", "TCAV", 0.0, 3.0, lane=0),
        vehicle(0, "F", "FHDV1", -3.0, 3.7),
        vehicle(0, "P", "PHDV1", 8.0, 3.7),
        vehicle(0, "F2", "FHDV2", -9.0, 3.7),
        vehicle(0, "P2", "PHDV2", 20.0, 3.7),
    ]
    rep = check_trace(trace(rows), SC)
    assert {v.kind for v in rep.violations} == {"overlap", "buffer_contact", "gap_l1", "gap_l2"}
    assert any(v.vehicles == ("F", "T") and v.kind == "gap_l1" for v in rep.violations)
    assert any(set(v.vehicles) == {"T", "F"} and v.kind == "overlap" for v in rep.violations)
    assert any(v.vehicles == ("F2", "F") and v.kind == "gap_l2" for v in rep.violations)


def test_touching_circles_are_a_violation() -> None:
    rows = [vehicle(0, "A", "FHDV2", 0.0, 3.7, phase="waiting"), vehicle(0, "B", "FHDV1", 6.0, 3.7, phase="waiting")]
    rep = check_trace(trace(rows), SC)
    assert [v.kind for v in rep.violations] == ["buffer_contact"]


def test_side_by_side_on_adjacent_lanes_is_not_buffer_contact() -> None:
    rows = [
        vehicle(0, "T", "TCAV", 0.0, 0.0, lane=0, phase="waiting"),
        vehicle(0, "F", "FHDV1", -4.0, 3.7, phase="waiting"),
    ]
    assert check_trace(trace(rows), SC).ok
