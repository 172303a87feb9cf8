"""What a run reports: the per-lane-change summary, as a table or as JSON,
and the trace metadata the independent safety check needs; both with the
run's provenance (:func:`run_provenance`, :mod:`cavlc.provenance`).

Pure formatting of :class:`cavlc.core.loop.RunResult`; no files, no CLI.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cavlc.core import config
from cavlc.core.config import ROLES
from cavlc.core.records import RunResult
from cavlc.core.safety import SafetyReport
from cavlc.core.ssm import pet, run_measures
from cavlc.core.traffic import draw_speeds
from cavlc.provenance import document_hash, provenance

#: Trace metadata keys (SI) -> how to read them from / put them into a scenario.
TRACE_META_FIELDS = ("vehicle_length_m", "vehicle_width_m", "buffer_radius_m", "lane_width_m", "l1_m", "l2_m", "step_s")


def scenario_hash(scenario: config.Scenario) -> str:
    """SHA-256 of the loaded scenario: :func:`cavlc.provenance.document_hash` of its SI document
    (``cavlc.scenario.to_document``). The hash of every provenance and of a sweep's ``sweep.json``."""
    from cavlc.scenario import to_document

    return document_hash(to_document(scenario))


def run_provenance(scenario: config.Scenario) -> dict[str, Any]:
    """The provenance of an output of ``scenario`` (:func:`cavlc.provenance.provenance`, with its hash)."""
    return provenance(scenario_hash(scenario))


def trace_metadata(scenario: config.Scenario) -> dict[str, Any]:
    """Geometry and gaps of ``scenario``: enough to check its trace alone; and the run's provenance
    (``provenance``; traces written before it have none, and need none to be checked)."""
    from cavlc._version import __version__

    return {
        "scenario": scenario.name,
        "cavlc_version": __version__,
        "vehicle_length_m": scenario.vehicle.length_m,
        "vehicle_width_m": scenario.vehicle.width_m,
        "buffer_radius_m": scenario.vehicle.buffer_radius_m,
        "lane_width_m": scenario.road.lane_width_m,
        "l1_m": scenario.safety.l1_m,
        "l2_m": scenario.safety.l2_m,
        "step_s": scenario.timing.step_s,
        "provenance": run_provenance(scenario),
    }


def scenario_from_metadata(meta: dict[str, Any]) -> config.Scenario:
    """A scenario holding just the geometry and gaps recorded in a trace."""
    missing = [k for k in TRACE_META_FIELDS if not isinstance(meta.get(k), int | float)]
    if missing:
        raise KeyError(", ".join(missing))
    return config.Scenario(
        name=str(meta.get("scenario", "trace")),
        lane_changes=(),
        road=config.Road(lane_width_m=float(meta["lane_width_m"])),
        timing=config.Timing(step_s=float(meta["step_s"])),
        vehicle=config.VehicleGeometry(
            length_m=float(meta["vehicle_length_m"]),
            width_m=float(meta["vehicle_width_m"]),
            buffer_radius_m=float(meta["buffer_radius_m"]),
        ),
        safety=config.Safety(l1_m=float(meta["l1_m"]), l2_m=float(meta["l2_m"])),
    )


def _num(value: float) -> float | None:
    """JSON has no NaN: a missing number is null."""
    return None if math.isnan(value) else float(value)


def _finite(value: float) -> float | None:
    """JSON has no NaN and no infinity: a measure that is undefined (or infinite) is null."""
    return float(value) if math.isfinite(value) else None


def safety_measures_dict(scenario: config.Scenario, result: RunResult) -> dict[str, Any]:
    """The run's surrogate safety measures (:func:`cavlc.core.ssm.run_measures`, null where undefined),
    their thresholds (``scenario.safety_measures``) and each lane change's merge (:func:`cavlc.core.ssm.pet`)."""
    columns = result.trace_columns()
    m = run_measures(columns, scenario)
    thr = scenario.safety_measures
    return {
        "min_ttc_s": _finite(m.min_ttc_s),
        "min_thw_s": _finite(m.min_thw_s),
        "max_drac_mps2": _finite(m.max_drac_mps2),
        "min_pet_s": _finite(m.min_pet_s),
        "ttc_below_s": m.ttc_below_s,
        "thw_below_s": m.thw_below_s,
        "drac_above_s": m.drac_above_s,
        "pet_below": m.pet_below,
        "thresholds": {"ttc_s": thr.ttc_s, "thw_s": thr.thw_s, "drac_mps2": thr.drac_mps2, "pet_s": thr.pet_s},
        "merges": [
            {
                "lane_change": p.lane_change,
                "t_merge_s": _finite(p.t_merge_s),
                "x_merge_m": _finite(p.x_merge_m),
                "pet_s": _finite(p.pet_s),
                "pet_phdv1_s": _finite(p.phdv1_s),
                "pet_fhdv1_s": _finite(p.fhdv1_s),
            }
            for p in pet(columns, scenario)
        ],
    }


def summary_dict(scenario: config.Scenario, result: RunResult, safety: SafetyReport) -> dict[str, Any]:
    """The run's summary as JSON-ready data (SI units, keys name the unit)."""
    lanes = []
    origins = [scenario.cav.lane, *(lc.target_lane for lc in scenario.lane_changes)]
    for o in result.outcomes:
        lanes.append(
            {
                "index": o.index,
                "from_lane": origins[o.index],
                "target_lane": o.target_lane,
                "status": o.status,
                "reason": o.reason,
                "feasible_first_try": o.feasible_first_try,
                "became_feasible": o.became_feasible,
                "waited_s": _num(o.waited_s),
                "duration_s": _num(o.duration_s),
                "min_center_distance_m": {
                    r: _num(o.min_center_distance_m[r]) for r in ROLES if r in o.min_center_distance_m
                },
                "max_abs_jerk_mps3": _num(o.max_abs_jerk_mps3),
                "tcav_max_abs_jerk_mps3": _num(o.tcav_max_abs_jerk_mps3),
                "max_abs_accel_mps2": _num(o.max_abs_accel_mps2),
                "qp_solved": o.qp_solved,
                "qp_failed": o.qp_failed,
                "relaxations": o.relaxations,
                "fallbacks": o.fallbacks,
                "comfort_limited": o.comfort_limited,
                "safety_brakes": o.safety_brakes,
            }
        )
    return {
        "scenario": result.scenario_name,
        "completed": result.completed,
        "traffic": traffic_summary(scenario),
        "steps": result.steps,
        "end_t_s": result.end_t_s,
        "lane_changes": lanes,
        "events": [
            {
                "kind": e.kind,
                "level": e.level,
                "step": e.step,
                "t_s": e.t,
                "lane_change": e.lane_change,
                "vehicle": e.vehicle,
                "message": e.message,
            }
            for e in result.events
        ],
        "safety": {
            "ok": safety.ok,
            "summary": safety.summary(),
            "violations": [
                {
                    "kind": v.kind,
                    "step": v.step,
                    "t_s": v.t,
                    "vehicles": list(v.vehicles),
                    "value_m": v.value,
                    "limit_m": v.limit,
                }
                for v in safety.violations
            ],
        },
        "safety_measures": safety_measures_dict(scenario, result),
        "provenance": run_provenance(scenario),
    }


def traffic_summary(scenario: config.Scenario) -> dict[str, Any]:
    """The initial speeds drawn (those no scenario field sets) beside the requested statistics [m/s]."""
    speeds = draw_speeds(scenario)
    drawn = [] if scenario.cav.speed_mps is not None else [speeds.tcav_mps]
    for lc, row in zip(scenario.lane_changes, speeds.chdvs_mps, strict=True):
        drawn += [v for role, v in zip(config.ROLES, row, strict=True) if lc.chdv(role).speed_mps is None]
    tr = scenario.traffic
    return {
        "generator": tr.generator,
        "speed_mean_requested_mps": tr.speed_mean_mps,
        "speed_std_requested_mps": tr.speed_std_mps,
        "speeds_drawn": len(drawn),
        "speed_mean_drawn_mps": float(np.mean(drawn)) if drawn else None,
        "speed_std_drawn_mps": float(np.std(drawn, ddof=1)) if len(drawn) > 1 else None,
    }


def _cell(value: Any, digits: int = 2) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def summary_table(summary: dict[str, Any]) -> str:
    """A plain-text table, one row per lane change, then the safety verdict."""
    headers = [
        "#",
        "lanes",
        "outcome",
        "waited [s]",
        "duration [s]",
        "first try",
        *(f"min d {r} [m]" for r in ROLES),
        "max |jerk| [m/s^3]",
        "QPs solved",
        "QPs failed",
    ]
    rows = []
    for lc in summary["lane_changes"]:
        rows.append(
            [
                str(lc["index"]),
                f"{lc['from_lane']}->{lc['target_lane']}",
                lc["status"] + (f" ({lc['reason']})" if lc["reason"] else ""),
                _cell(lc["waited_s"]),
                _cell(lc["duration_s"]),
                _cell(lc["feasible_first_try"]),
                *(_cell(lc["min_center_distance_m"].get(r)) for r in ROLES),
                _cell(lc["max_abs_jerk_mps3"]),
                str(lc["qp_solved"]),
                str(lc["qp_failed"]),
            ]
        )
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]
    lines = [f"scenario {summary['scenario']}: {summary['steps']} steps, {summary['end_t_s']:.2f} s simulated"]
    lines.append("  ".join(h.rjust(w) for h, w in zip(headers, widths, strict=True)))
    lines.extend("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows)
    tr = summary["traffic"]
    lines.append(
        f"traffic ({tr['generator']}): {tr['speeds_drawn']} speeds drawn, mean {_cell(tr['speed_mean_drawn_mps'])} "
        f"m/s (requested {tr['speed_mean_requested_mps']:.2f}), std {_cell(tr['speed_std_drawn_mps'])} m/s "
        f"(requested {tr['speed_std_requested_mps']:.2f})"
    )
    safety = summary["safety"]
    lines.append(f"safety check: {'ok' if safety['ok'] else 'VIOLATIONS'}: {safety['summary']}")
    lines.append(safety_measures_line(summary["safety_measures"]))
    return "\n".join(lines)


def safety_measures_line(ssm: dict[str, Any]) -> str:
    """One line of the surrogate safety measures (:func:`safety_measures_dict`) against their thresholds."""
    thr = ssm["thresholds"]
    merges = len(ssm["merges"])
    return (
        f"safety measures: min TTC {_cell(ssm['min_ttc_s'])} s (threshold {thr['ttc_s']:g} s, "
        f"{ssm['ttc_below_s']:.1f} s below), min THW {_cell(ssm['min_thw_s'])} s (threshold {thr['thw_s']:g} s, "
        f"{ssm['thw_below_s']:.1f} s below), max DRAC {_cell(ssm['max_drac_mps2'])} m/s^2 (threshold "
        f"{thr['drac_mps2']:g} m/s^2, {ssm['drac_above_s']:.1f} s above), min PET {_cell(ssm['min_pet_s'])} s "
        f"(threshold {thr['pet_s']:g} s, {ssm['pet_below']} of {merges} lane changes below)"
    )
