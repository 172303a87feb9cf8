"""Semantic checks of a loaded scenario: what the JSON Schema cannot express.

Each problem is a :class:`~cavlc.errors.Diagnostic` at the file, line and
field it concerns; :func:`check_semantics` returns all of them at once.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import itertools
from typing import Any

from cavlc.core import config
from cavlc.errors import Diagnostic
from cavlc.scenario.bounds import bound_problems, size_problems
from cavlc.scenario.fields import FieldValueError, set_path
from cavlc.scenario.schema import did_you_mean
from cavlc.scenario.yamlsource import Path_, Source, display_path


def check_semantics(s: config.Scenario, source: Source) -> list[Diagnostic]:
    """Checks that the schema cannot express; every problem is returned."""
    out: list[Diagnostic] = []

    def bad(path: Path_, expected: str, found: str, hint: str = "", *, key: bool = False, written: bool = True) -> None:
        out.append(source.diagnostic(path, expected, found, hint=hint, key=key, written=written))

    def positive(path: Path_, value: float, unit: str) -> None:
        if not value > 0:
            bad(path, "a positive value", f"{value:g} {unit}")

    t = s.timing
    positive(("road", "lane_width"), s.road.lane_width_m, "m")
    if s.road.lanes < 1:
        bad(("road", "lanes"), "at least 1 lane", str(s.road.lanes))
    positive(("timing", "step"), t.step_s, "s")
    if t.prediction_horizon < 1:
        bad(("timing", "prediction_horizon"), "an integer >= 1", str(t.prediction_horizon))
    if t.control_horizon < 1:
        bad(("timing", "control_horizon"), "an integer >= 1", str(t.control_horizon))
    elif t.control_horizon >= t.prediction_horizon >= 1:
        bad(
            ("timing", "control_horizon"),
            f"a control horizon Nc < prediction horizon Np = {t.prediction_horizon} (paper: Np = Nc + 1)",
            str(t.control_horizon),
        )
    if t.step_s > 0:
        for key, value in (("max_wait", t.max_wait_s), ("max_time", t.max_time_s)):
            steps = value / t.step_s
            if value < 0 or abs(steps - round(steps)) > 1e-6 * max(1.0, steps):
                bad(("timing", key), f"a non-negative multiple of the step ({t.step_s:g} s)", f"{value:g} s")
        if t.max_time_s <= t.max_wait_s:
            bad(("timing", "max_time"), f"more than max_wait ({t.max_wait_s:g} s)", f"{t.max_time_s:g} s")
    v = s.vehicle
    for key, value in (("length", v.length_m), ("width", v.width_m), ("buffer_radius", v.buffer_radius_m)):
        positive(("vehicle", key), value, "m")
    lim = s.limits
    if not lim.d_max_mps2 < 0:
        bad(("limits", "d_max"), "a negative deceleration", f"{lim.d_max_mps2:g} m/s^2")
    for key, value in (
        ("a_max", lim.a_max_mps2),
        ("a_max_lane_change", lim.a_max_lane_change_mps2),
        ("a_lat_max", lim.a_lat_max_mps2),
    ):
        positive(("limits", key), value, "m/s^2")
    for key, value in (("l1", s.safety.l1_m), ("l2", s.safety.l2_m)):
        positive(("safety", key), value, "m")
    sm = s.safety_measures
    for key, value, unit in (
        ("ttc", sm.ttc_s, "s"),
        ("thw", sm.thw_s, "s"),
        ("drac", sm.drac_mps2, "m/s^2"),
        ("pet", sm.pet_s, "s"),
    ):
        positive(("safety_measures", key), value, unit)
    for f in dataclasses.fields(s.weights):
        if getattr(s.weights, f.name) < 0:
            bad(("weights", f.metadata.get("key", f.name)), "a value >= 0", f"{getattr(s.weights, f.name):g}")
    for p in s.cooperation:
        if not p.d_max_mps2 < 0:
            bad(("cooperation", p.name, "d_max"), "a negative deceleration", f"{p.d_max_mps2:g} m/s^2")
        if not p.a_max_mps2 > 0:
            bad(("cooperation", p.name, "a_max"), "a positive acceleration", f"{p.a_max_mps2:g} m/s^2")
        if p.d_max_mps2 < lim.d_max_mps2 or p.a_max_mps2 > lim.a_max_mps2:
            bad(
                ("cooperation", p.name),
                f"an input range inside the limits [{lim.d_max_mps2:g}, {lim.a_max_mps2:g}] m/s^2",
                f"[{p.d_max_mps2:g}, {p.a_max_mps2:g}] m/s^2",
            )
        if p.slack_weight < 0:
            bad(("cooperation", p.name, "slack_weight"), "a value >= 0", f"{p.slack_weight:g}")
        for key, value, unit in (
            ("reaction_time", p.reaction_time_s, "s"),
            ("execution_noise", p.execution_noise_mps2, "m/s^2"),
        ):
            if value < 0:
                bad(("cooperation", p.name, key), "a value >= 0", f"{value:g} {unit}")
        for key, limit, unit in (
            ("comfort_accel", p.comfort_accel_mps2, "m/s^2"),
            ("comfort_jerk", p.comfort_jerk_mps3, "m/s^3"),
        ):
            if limit is not None and not limit > 0:
                bad(("cooperation", p.name, key), "a positive value, or null for none", f"{limit:g} {unit}")
    dr = s.drivers
    for key, value, unit in (("accel", dr.accel_mps2, "m/s^2"), ("decel", dr.decel_mps2, "m/s^2")):
        positive(("drivers", key), value, unit)
    for key, maybe, unit in (("time_gap", dr.time_gap_s, "s"), ("jam_distance", dr.jam_distance_m, "m")):
        if maybe is not None and maybe < 0:
            bad(("drivers", key), "a value >= 0, or null for the traffic's" if key == "time_gap" else "a value >= 0",
                f"{maybe:g} {unit}")  # fmt: skip
    tr = s.traffic
    positive(("traffic", "speed_mean"), tr.speed_mean_mps, "m/s")
    if tr.speed_std_mps < 0:
        bad(("traffic", "speed_std"), "a value >= 0", f"{tr.speed_std_mps:g} m/s")
    if tr.seed < 0:
        bad(("traffic", "seed"), "an integer >= 0", str(tr.seed))
    if tr.headway.time_gap_s < 0:
        bad(("traffic", "headway", "time_gap"), "a value >= 0", f"{tr.headway.time_gap_s:g} s")
    if tr.min_time_gap_s < 0:
        bad(("traffic", "min_time_gap"), "a value >= 0", f"{tr.min_time_gap_s:g} s")
    centre_gap = tr.headway.standstill_m + v.length_m
    if centre_gap <= 2 * v.buffer_radius_m:
        bad(
            ("traffic", "headway", "standstill"),
            f"a standstill gap of more than {2 * v.buffer_radius_m - v.length_m:g} m, so that generated "
            "vehicles' buffer circles do not overlap",
            f"{tr.headway.standstill_m:g} m",
        )
    if s.controller.tcav_accel_mps2 is not None and not s.controller.tcav_accel_mps2 > 0:
        bad(("controller", "tcav_accel"), "a positive acceleration or null", f"{s.controller.tcav_accel_mps2:g}")
    ctl = s.controller
    for key, value, unit in (
        ("circle_margin", ctl.circle_margin_m, " m"),
        ("tracking_extra_gap", ctl.tracking_extra_gap_m, " m"),
        ("gap_slack_weight", ctl.gap_slack_weight, ""),
    ):
        if value < 0:
            bad(("controller", key), "a value >= 0", f"{value:g}{unit}")
    _check_vehicles(s, bad)
    reported = {d.path for d in out}
    for path, expected, found in [*bound_problems(s), *size_problems(s)]:
        if display_path(path) not in reported:  # one message a field: the rule above, or its bound
            bad(path, expected, found)
    if s.sweep is not None:
        _check_sweep(s, source, bad)
    return out


def cell_problems(s: config.Scenario) -> list[tuple[str, str, str]]:
    """``(field, expected, found)`` of every problem of one run of ``s`` (its sweep section left out): the
    semantic rules and the bounds, as :func:`check_semantics` finds them."""
    alone = dataclasses.replace(s, sweep=None)
    return [(d.path, d.expected, d.found) for d in check_semantics(alone, Source(file="", data={}))]


def sweep_cell_problems(s: config.Scenario) -> list[tuple[Path_, str, str, str]]:
    """``(where, expected, found, what)`` of each variant, and each grid value under each variant, that makes
    a run of the sweep ``s`` invalid where the base is not: ``where`` is the variant's ``set`` or the grid
    value, ``what`` names the field, the variant and the value. Grid axes are taken one at a time (each
    value with the other axes at their first), so the checks grow with the sum of the axes' lengths, not
    their product."""
    assert s.sweep is not None
    sw = s.sweep
    base = set(cell_problems(s))
    out: list[tuple[Path_, str, str, str]] = []
    variants: list[tuple[int, config.Variant | None]] = [*enumerate(sw.variants)] or [(0, None)]
    for i, variant in variants:
        v = s
        for o in variant.overrides if variant is not None else ():
            try:
                v, _ = set_path(v, o.path, o.value)
            except FieldValueError as exc:
                out.append((("sweep", "variants", i, "set", o.path), "a value the field holds", str(exc), ""))
        named = f"in variant {variant.name!r}" if variant is not None else ""
        own = set(cell_problems(v)) - base
        for field, expected, found in sorted(own):
            out.append((("sweep", "variants", i, "set"), expected, found, f"{field} {named}".strip()))
        for axis in sw.axes:
            for j, value in enumerate(axis.values):
                try:
                    cell, _ = set_path(v, axis.field, value)
                except FieldValueError as exc:
                    out.append((("sweep", "grid", axis.field, j), "a value the field holds", str(exc), ""))
                    continue
                for field, expected, found in sorted(set(cell_problems(cell)) - base - own):
                    what = f"{field}, with {axis.field} = {value:g}" + (f", {named}" if named else "")
                    out.append((("sweep", "grid", axis.field, j), expected, found, what))
    return out


def _check_vehicles(s: config.Scenario, bad: Any) -> None:
    lanes = s.road.lanes
    lanes_hint = f"road.lanes is {lanes}, so the lanes are 0 to {lanes - 1}; raise road.lanes for more"
    if not 0 <= s.cav.lane < lanes:
        bad(("cav", "lane"), f"a lane from 0 to {lanes - 1}", str(s.cav.lane), lanes_hint)
    if s.cav.speed_mps is not None and not s.cav.speed_mps > 0:
        bad(("cav", "speed"), "a positive speed", f"{s.cav.speed_mps:g} m/s")
    ids: dict[str, Path_] = {s.cav.id: ("cav", "id")}
    names = {p.name for p in s.cooperation}
    lane = s.cav.lane
    for k, lc in enumerate(s.lane_changes):
        base: Path_ = ("lane_changes", k)
        if not 0 <= lc.target_lane < lanes:
            bad((*base, "target_lane"), f"a lane from 0 to {lanes - 1}", str(lc.target_lane), lanes_hint)
        elif abs(lc.target_lane - lane) != 1:
            bad((*base, "target_lane"), f"a lane adjacent to lane {lane}, where the TCAV is then", str(lc.target_lane))
        lane = lc.target_lane
        positioned = []
        for c in lc.chdvs:
            cpath: Path_ = (*base, "chdvs", c.role)
            if c.id in ids:
                bad((*cpath, "id"), "a vehicle id used once", repr(c.id), f"also the id of {display_path(ids[c.id])}")
            else:
                ids[c.id] = (*cpath, "id")
            if c.cooperation not in names:
                bad(
                    (*cpath, "cooperation"),
                    "the name of a cooperation profile: " + ", ".join(sorted(names)),
                    repr(c.cooperation),
                    did_you_mean(c.cooperation, sorted(names)),
                )
            if c.speed_mps is not None and not c.speed_mps > 0:
                bad((*cpath, "speed"), "a positive speed", f"{c.speed_mps:g} m/s")
            if c.position_m is not None:
                positioned.append(c)
        # Required order along the lane, and no overlapping buffer circles (same lane).
        for rear, front in itertools.pairwise(positioned):
            assert rear.position_m is not None and front.position_m is not None
            path = (*base, "chdvs", front.role, "position")
            if front.position_m <= rear.position_m:
                bad(
                    path,
                    f"{front.role} ahead of {rear.role} (order FHDV2 < FHDV1 < PHDV1 < PHDV2)",
                    f"{front.position_m:g} m against {rear.role} at {rear.position_m:g} m",
                )
            elif front.position_m - rear.position_m <= 2 * s.vehicle.buffer_radius_m:
                bad(
                    path,
                    f"more than {2 * s.vehicle.buffer_radius_m:g} m from {rear.role}, so that their "
                    "buffer circles do not overlap",
                    f"{front.position_m - rear.position_m:g} m",
                )
        for c in positioned:
            assert c.position_m is not None
            behind = c.role.startswith("F")
            if (behind and c.position_m >= 0) or (not behind and c.position_m <= 0):
                side = "behind (negative)" if behind else "ahead of (positive)"
                bad(
                    (*base, "chdvs", c.role, "position"),
                    f"a position {side} the TCAV for {c.role}",
                    f"{c.position_m:g} m",
                )


def _check_sweep(s: config.Scenario, source: Source, bad: Any) -> None:
    assert s.sweep is not None
    sw = s.sweep
    if sw.samples < 1:
        bad(("sweep", "samples"), "an integer >= 1", str(sw.samples))
    if sw.seed < 0:
        bad(("sweep", "seed"), "an integer >= 0", str(sw.seed))
    seen: set[str] = set()
    names = {p.name for p in s.cooperation}
    for i, variant in enumerate(sw.variants):
        if variant.name in seen:
            bad(("sweep", "variants", i, "name"), "a variant name used once", repr(variant.name))
        seen.add(variant.name)
        for o in variant.overrides:
            path = ("sweep", "variants", i, "set", o.path)
            _, count = set_path(s, o.path, o.value)
            if count == 0:
                bad(path, "a path that matches a field of this scenario", repr(o.path), "it matches nothing", key=True)
            if o.path.endswith(".cooperation") and o.value not in names:
                bad(path, "the name of a cooperation profile: " + ", ".join(sorted(names)), repr(o.value))
    for axis in sw.axes:
        _, count = set_path(s, axis.field, axis.values[0])
        if count == 0:
            bad(
                ("sweep", "grid", axis.field),
                "a path that matches a field of this scenario",
                repr(axis.field),
                "it matches nothing",
                key=True,
            )
    for where, expected, found, what in sweep_cell_problems(s):
        bad(where, expected, found, what, written=False)  # the value found is of another field than ``where``


# --------------------------------------------------------------------------- dumping


#: The Python module each QP backend of the schema needs (qpsolvers' backends, and the two cavlc calls itself).
BACKEND_MODULES = {
    "piqp": "piqp",
    "daqp": "daqp",
    "osqp": "osqp",
    "proxqp": "proxsuite",
    "quadprog": "quadprog",
    "clarabel": "clarabel",
    "cvxopt": "cvxopt",
    "highs": "highspy",
    "ecos": "ecos",
    "scs": "scs",
    "qpalm": "qpalm",
}


def environment_problems(s: config.Scenario, source: Source) -> list[Diagnostic]:
    """What keeps a valid scenario from running on this machine: its QP backend is not installed.

    Not part of :func:`check_semantics` (a document's validity does not depend on the machine); the
    commands that run a scenario ask for it. Found without importing the backend, so it stays quick.
    """
    module = BACKEND_MODULES.get(s.solver.backend)
    if module is None or importlib.util.find_spec(module) is not None:
        return []
    installed = [b for b, m in BACKEND_MODULES.items() if importlib.util.find_spec(m) is not None]
    expected = f"an installed QP backend ({', '.join(installed)})"
    return [source.diagnostic(("solver", "backend"), expected, repr(s.solver.backend), hint=f"pip install {module}")]
