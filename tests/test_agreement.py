"""The JSON Schema and the loader's own checks agree, on generated documents.

A strategy builds scenario documents that are valid by construction (random
sections, numbers or unit strings, cooperation patterns, 1-3 adjacent lane
changes, optional sweeps) and then applies 0-2 mutations, each a genuine
mistake. For each document:

* the loader (converter + semantic checks, without the schema) rejects
  everything the schema rejects;
* an unmutated document is accepted by both;
* a mutated document is rejected by the loader, and by the schema too when
  the mutation is one the schema can express;
* the loader only ever raises :class:`ScenarioError`, and what it accepts
  dumps to a schema-valid document that loads back equal.
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass, field
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from jsonschema import Draft202012Validator

from cavlc.core import config
from cavlc.errors import ScenarioError
from cavlc.scenario import load_source, solver_options, to_document
from cavlc.scenario.schema import schema
from cavlc.scenario.units import UNITS
from cavlc.scenario.yamlsource import Source, parse_source

#: Documents here are written in SI numbers (to_document), bare speeds included: the warning a user
#: gets for a bare speed (tests/test_cli_honesty.py) is not what these tests are about.
pytestmark = pytest.mark.filterwarnings("ignore::cavlc.errors.ScenarioWarning")

VALIDATOR = Draft202012Validator(schema())
SOLVER_OPTIONS = solver_options()
OPTION_SPECS = {
    rule["if"]["properties"]["backend"]["const"]: rule["then"]["properties"]["options"]["properties"]
    for rule in schema()["properties"]["solver"]["allOf"]
}
KINDS = tuple(UNITS)

Path_ = tuple[str | int, ...]


@dataclass
class Meta:
    """Where the generated document holds what, for the mutations."""

    #: quantity fields the schema checks (path -> kind)
    quantities: dict[Path_, str] = field(default_factory=dict)
    #: quantities only the loader checks (grid values, override values)
    loose_quantities: dict[Path_, str] = field(default_factory=dict)
    #: enum-valued leaves
    enums: list[Path_] = field(default_factory=list)
    #: integer or number leaves with a schema minimum
    minimums: list[Path_] = field(default_factory=list)
    #: the lane the TCAV is on before each lane change
    lanes_before: list[int] = field(default_factory=list)
    lanes: int = 3
    profiles: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------- valid documents


#: Text without control characters or line separators: PyYAML does not dump every
#: one of them so that it reads back (NEL, U+0085, comes back as a space).
TEXT = st.characters(blacklist_categories=("Cs", "Cc", "Zl", "Zp"))


def finite(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(min_value=lo, max_value=hi, allow_nan=False, allow_infinity=False)


def quantity(draw: st.DrawFn, kind: str, si: float) -> float | str:
    """``si`` as an SI number or as a string in a random unit of ``kind``."""
    if draw(st.booleans()):
        return si
    unit = draw(st.sampled_from(list(UNITS[kind])))
    spacing = draw(st.sampled_from([" ", "", "  "]))
    return f"{si / UNITS[kind][unit]!r}{spacing}{unit}"


@st.composite
def documents(draw: st.DrawFn) -> tuple[dict[str, Any], Meta]:
    meta = Meta()
    doc: dict[str, Any] = {}

    def put_q(section: dict[str, Any], key: str, path: Path_, kind: str, si: float) -> None:
        section[key] = quantity(draw, kind, si)
        meta.quantities[path] = kind

    if draw(st.booleans()):
        doc["name"] = draw(st.from_regex(r"\A[A-Za-z_][A-Za-z0-9_.-]{0,10}\Z"))
    if draw(st.booleans()):
        doc["description"] = draw(st.text(TEXT, max_size=20))

    lanes = 3
    if draw(st.booleans()):
        road: dict[str, Any] = {}
        if draw(st.booleans()):
            lanes = draw(st.integers(2, 5))
            road["lanes"] = lanes
            meta.minimums.append(("road", "lanes"))
        if draw(st.booleans()):
            put_q(road, "lane_width", ("road", "lane_width"), "length", draw(finite(2.5, 5.0)))
        doc["road"] = road
    meta.lanes = lanes

    if draw(st.booleans()):
        timing: dict[str, Any] = {}
        step = 0.2
        if draw(st.booleans()):
            step, text = draw(st.sampled_from([(0.1, "100 ms"), (0.2, "0.2 s"), (0.25, 0.25), (0.5, "500ms")]))
            timing["step"] = text
            meta.quantities[("timing", "step")] = "duration"
        np_ = draw(st.integers(2, 9))
        if draw(st.booleans()):
            timing["prediction_horizon"] = np_
            meta.minimums.append(("timing", "prediction_horizon"))
            if np_ <= config.Timing.control_horizon or draw(st.booleans()):
                timing["control_horizon"] = draw(st.integers(1, np_ - 1))
                meta.minimums.append(("timing", "control_horizon"))
        elif draw(st.booleans()):
            timing["control_horizon"] = draw(st.integers(1, 4))
        # The defaults (max_wait, max_time) are multiples of every step drawn here.
        wait = config.Timing.max_wait_s
        if draw(st.booleans()):
            wait = draw(st.integers(0, 40)) * step
            timing["max_wait"] = quantity(draw, "duration", wait)
            meta.quantities[("timing", "max_wait")] = "duration"
        if draw(st.booleans()):
            total = (round(wait / step) + draw(st.integers(1, 200))) * step
            timing["max_time"] = quantity(draw, "duration", total)
            meta.quantities[("timing", "max_time")] = "duration"
        doc["timing"] = timing

    length, radius = 4.0, 3.0
    if draw(st.booleans()):
        length, radius = draw(finite(3.0, 6.0)), draw(finite(1.0, 3.5))
        vehicle: dict[str, Any] = {}
        put_q(vehicle, "length", ("vehicle", "length"), "length", length)
        put_q(vehicle, "buffer_radius", ("vehicle", "buffer_radius"), "length", radius)
        if draw(st.booleans()):
            put_q(vehicle, "width", ("vehicle", "width"), "length", draw(finite(1.5, 2.5)))
        doc["vehicle"] = vehicle

    if draw(st.booleans()):
        limits: dict[str, Any] = {}
        for key, lo, hi in (("d_max", -9.0, -5.1), ("a_max", 5.1, 9.0), ("a_max_lane_change", 1.0, 5.0)):
            if draw(st.booleans()):
                put_q(limits, key, ("limits", key), "acceleration", draw(finite(lo, hi)))
        if draw(st.booleans()):
            put_q(limits, "a_lat_max", ("limits", "a_lat_max"), "acceleration", draw(finite(2.0, 9.0)))
        doc["limits"] = limits

    if draw(st.booleans()):
        doc["safety"] = {}
        for key in draw(st.lists(st.sampled_from(["l1", "l2"]), unique=True)):
            put_q(doc["safety"], key, ("safety", key), "length", draw(finite(1.0, 20.0)))

    if draw(st.booleans()):
        doc["weights"] = {}
        for key in draw(st.lists(st.sampled_from(["Q", "R", "P", "jerk"]), unique=True)):
            doc["weights"][key] = draw(st.one_of(st.integers(0, 100), finite(0.0, 100.0)))
            meta.minimums.append(("weights", key))

    profiles = ["active", "inactive"]
    if draw(st.booleans()):
        coop: dict[str, Any] = {}
        names = draw(
            st.lists(
                st.one_of(st.sampled_from(["active", "inactive"]), st.from_regex(r"\Ap_[a-z0-9]{1,6}\Z")),
                unique=True,
                max_size=3,
            )
        )
        for name in names:
            body: dict[str, Any] = {}
            if draw(st.booleans()):
                body["velocity"] = draw(st.sampled_from(["hard", "soft"]))
                meta.enums.append(("cooperation", name, "velocity"))
            if draw(st.booleans()):
                put_q(body, "d_max", ("cooperation", name, "d_max"), "acceleration", draw(finite(-5.08, -0.1)))
            if draw(st.booleans()):
                put_q(body, "a_max", ("cooperation", name, "a_max"), "acceleration", draw(finite(0.1, 5.08)))
            if draw(st.booleans()):
                body["slack_weight"] = draw(finite(0.0, 50.0))
                meta.minimums.append(("cooperation", name, "slack_weight"))
            coop[name] = body
            if name not in profiles:
                profiles.append(name)
        doc["cooperation"] = coop
    meta.profiles = profiles

    if draw(st.booleans()):
        backend = draw(st.sampled_from(sorted(SOLVER_OPTIONS)))
        solver: dict[str, Any] = {"backend": backend}
        meta.enums.append(("solver", "backend"))
        allowed = SOLVER_OPTIONS[backend]
        if allowed and draw(st.booleans()):
            options: dict[str, Any] = {}
            for name in draw(st.lists(st.sampled_from(sorted(allowed)), unique=True, max_size=3)):
                kind = allowed[name]
                if kind == "boolean":
                    options[name] = draw(st.booleans())
                elif kind == "integer":
                    options[name] = draw(st.integers(0, 10_000))
                    meta.minimums.append(("solver", "options", name))
                else:  # as the schema bounds it
                    spec = OPTION_SPECS[backend][name]
                    lower = 1e-9 if "exclusiveMinimum" in spec else spec.get("minimum", -10.0)
                    options[name] = draw(finite(lower, 10.0))
                    if "exclusiveMinimum" in spec or "minimum" in spec:
                        meta.minimums.append(("solver", "options", name))
            solver["options"] = options
        doc["solver"] = solver

    if draw(st.booleans()):
        controller: dict[str, Any] = {}
        if draw(st.booleans()):
            controller["tcav_accel"] = draw(st.one_of(st.none(), st.just("0.1 g"), finite(0.1, 5.0)))
        if draw(st.booleans()):
            controller["abort_on_infeasible"] = draw(st.booleans())
        doc["controller"] = controller

    if draw(st.booleans()):
        traffic: dict[str, Any] = {}
        if draw(st.booleans()):
            put_q(traffic, "speed_mean", ("traffic", "speed_mean"), "speed", draw(finite(5.0, 40.0)))
        if draw(st.booleans()):
            put_q(traffic, "speed_std", ("traffic", "speed_std"), "speed", draw(finite(0.0, 5.0)))
        if draw(st.booleans()):
            traffic["seed"] = draw(st.integers(0, 2**31))
            meta.minimums.append(("traffic", "seed"))
        if draw(st.booleans()):
            headway: dict[str, Any] = {}
            if draw(st.booleans()):
                headway["policy"] = draw(st.sampled_from(["time_gap", "constant"]))
                meta.enums.append(("traffic", "headway", "policy"))
            if draw(st.booleans()):
                put_q(headway, "time_gap", ("traffic", "headway", "time_gap"), "duration", draw(finite(0.0, 3.0)))
            if draw(st.booleans()):
                standstill = max(0.5, 2 * radius - length) + draw(finite(0.5, 5.0))
                put_q(headway, "standstill", ("traffic", "headway", "standstill"), "length", standstill)
            traffic["headway"] = headway
        doc["traffic"] = traffic
    if 3.0 + length <= 2 * radius + 0.01:  # the default standstill gap would let buffer circles overlap
        traffic = doc.setdefault("traffic", {})
        headway = traffic.setdefault("headway", {})
        if "standstill" not in headway:
            headway["standstill"] = max(0.5, 2 * radius - length) + 1.0

    lane = 0
    if draw(st.booleans()):
        cav: dict[str, Any] = {}
        if draw(st.booleans()):
            lane = draw(st.integers(0, lanes - 1))
            cav["lane"] = lane
            meta.minimums.append(("cav", "lane"))
        if draw(st.booleans()):
            cav["id"] = "ego"
        if draw(st.booleans()):
            put_q(cav, "speed", ("cav", "speed"), "speed", draw(finite(1.0, 40.0)))
        if draw(st.booleans()):
            put_q(cav, "offset", ("cav", "offset"), "length", draw(finite(-5.0, 5.0)))
        doc["cav"] = cav

    changes = []
    for k in range(draw(st.integers(1, 3))):
        meta.lanes_before.append(lane)
        options_ = [x for x in (lane - 1, lane + 1) if 0 <= x < lanes]
        lane = draw(st.sampled_from(options_))
        lc: dict[str, Any] = {"target_lane": lane}
        meta.minimums.append(("lane_changes", k, "target_lane"))
        if draw(st.booleans()):
            gap = 2 * radius
            spots = {"FHDV1": -(gap + draw(finite(0.5, 20.0))), "PHDV1": gap + draw(finite(0.5, 20.0))}
            spots["FHDV2"] = spots["FHDV1"] - gap - draw(finite(0.5, 20.0))
            spots["PHDV2"] = spots["PHDV1"] + gap + draw(finite(0.5, 20.0))
            chdvs: dict[str, Any] = {}
            for role in draw(st.lists(st.sampled_from(config.ROLES), unique=True)):
                body = {}
                if draw(st.booleans()):
                    body["cooperation"] = draw(st.sampled_from(profiles))
                if draw(st.booleans()):
                    body["id"] = f"v{k}_{role}"
                if draw(st.booleans()):
                    put_q(body, "position", ("lane_changes", k, "chdvs", role, "position"), "length", spots[role])
                if draw(st.booleans()):
                    path = ("lane_changes", k, "chdvs", role, "speed")
                    put_q(body, "speed", path, "speed", draw(finite(1.0, 40.0)))
                chdvs[role] = body
            lc["chdvs"] = chdvs
        changes.append(lc)
    doc["lane_changes"] = changes

    if draw(st.booleans()):
        doc["sweep"] = draw(sweeps(len(changes), profiles, meta))
    return doc, meta


#: Numeric fields a grid may sweep: path -> kind (None: a plain number), integer?, and the range of its
#: values (SI) whose every cell is valid whatever else the document holds: the loader checks each grid
#: value's run against the rules and the bounds (cavlc.scenario.checks.sweep_cell_problems), so a
#: valid document's grid must stay inside them (a max_wait grid not on the step, a horizon at or below
#: the control horizon, a std above 20 m/s: each a mistake the loader names).
AXES: dict[str, tuple[str | None, bool, float, float]] = {
    "traffic.speed_mean": ("speed", False, 0.5, 30.0),
    "traffic.speed_std": ("speed", False, 0.5, 15.0),
    "safety.l1": ("length", False, 0.5, 30.0),
    "limits.a_max_lane_change": ("acceleration", False, 0.5, 15.0),
    "weights.Q": (None, False, 0.5, 30.0),
    "traffic.seed": (None, True, 1, 30),
    "lane_changes.*.chdvs.FHDV?.speed": ("speed", False, 0.5, 30.0),
}


@st.composite
def sweeps(draw: st.DrawFn, n_changes: int, profiles: list[str], meta: Meta) -> dict[str, Any]:
    sweep: dict[str, Any] = {}
    if draw(st.booleans()):
        sweep["samples"] = draw(st.integers(1, 100))
        meta.minimums.append(("sweep", "samples"))
    if draw(st.booleans()):
        sweep["seed"] = draw(st.integers(0, 10_000))
        meta.minimums.append(("sweep", "seed"))
    if draw(st.booleans()):
        grid: dict[str, Any] = {}
        for name in draw(st.lists(st.sampled_from(sorted(AXES)), unique=True, min_size=1, max_size=3)):
            kind, integer, low, high = AXES[name]

            def value(x: float, kind: str | None = kind, integer: bool = integer) -> Any:
                if integer:
                    return round(x)
                return quantity(draw, kind, x) if kind else x

            span = high - low
            lo = draw(st.integers(int(low), int(low + span / 3))) if integer else draw(finite(low, low + span / 3))
            more = draw(st.integers(0, int(span / 3))) if integer else draw(finite(0.5, span / 3))
            hi = lo + more  # unit rounding: from < to
            shape = draw(st.sampled_from(["list", "step", "num"]))
            path: Path_ = ("sweep", "grid", name)
            if shape == "list":
                extra = st.integers(int(low), int(high)) if integer else finite(low, high)
                values = [lo, *draw(st.lists(extra, max_size=3))]
                grid[name] = [value(v) for v in values]
                if kind:
                    meta.loose_quantities[(*path, 0)] = kind
            elif shape == "step":
                step = draw(st.integers(1, 3)) if integer else draw(finite(0.5, 5.0))
                grid[name] = {"from": value(lo), "to": value(hi), "step": value(step)}
                if kind:
                    meta.loose_quantities[(*path, "from")] = kind
            else:
                num = draw(st.integers(1, 5))
                if integer:  # integer fields take integer ranges only
                    hi = lo + (num - 1) * draw(st.integers(0, 3))
                grid[name] = {"from": value(lo), "to": value(hi), "num": num}
                meta.minimums.append((*path, "num"))
        sweep["grid"] = grid
    if draw(st.booleans()):
        variants = []
        names = draw(st.lists(st.text(TEXT, min_size=1, max_size=8), unique=True, min_size=1, max_size=3))
        for i, name in enumerate(names):
            overrides: dict[str, Any] = {}
            pool = {
                "lane_changes.*.chdvs.FHDV?.cooperation": lambda: draw(st.sampled_from(profiles)),
                f"lane_changes.{n_changes - 1}.chdvs.*.cooperation": lambda: draw(st.sampled_from(profiles)),
                "traffic.seed": lambda: draw(st.integers(0, 1000)),
                "controller.abort_on_infeasible": lambda: draw(st.booleans()),
                "traffic.speed_mean": lambda: quantity(draw, "speed", draw(finite(5.0, 40.0))),
                "traffic.headway.policy": lambda: draw(st.sampled_from(["time_gap", "constant"])),
            }
            for key in draw(st.lists(st.sampled_from(sorted(pool)), unique=True, max_size=3)):
                overrides[key] = pool[key]()
                if key == "traffic.speed_mean":
                    meta.loose_quantities[("sweep", "variants", i, "set", key)] = "speed"
            variant: dict[str, Any] = {"name": name}
            if overrides or draw(st.booleans()):
                variant["set"] = overrides
            variants.append(variant)
        sweep["variants"] = variants
    if draw(st.booleans()):
        sweep["report"] = draw(st.lists(st.sampled_from(config.OUTCOMES), unique=True, min_size=1))
        meta.enums += [("sweep", "report", i) for i in range(len(sweep["report"]))]
    return sweep


# --------------------------------------------------------------------------- mutations


def get(doc: Any, path: Path_) -> Any:
    for part in path:
        doc = doc[part]
    return doc


def exists(doc: Any, path: Path_) -> bool:
    try:
        get(doc, path)
    except (KeyError, IndexError, TypeError):
        return False
    return True


def nodes(doc: Any, path: Path_ = ()) -> list[Path_]:
    """Every path in ``doc`` except the root."""
    out: list[Path_] = []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    for key, value in items:
        out.append((*path, key))
        out += nodes(value, (*path, key))
    return out


def mappings(doc: Any, path: Path_ = ()) -> list[Path_]:
    out = [path] if isinstance(doc, dict) else []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    for key, value in items:
        out += mappings(value, (*path, key))
    return out


def loose(path: Path_) -> bool:
    """Whether a mapping's keys or a value are checked by the loader only (grid and override paths)."""
    return len(path) >= 2 and path[0] == "sweep" and (path[1] == "grid" or (len(path) >= 4 and path[3] == "set"))


@dataclass
class Mutation:
    name: str
    schema_rejects: bool  # a mistake the schema can express


def mutate(draw: st.DrawFn, doc: dict[str, Any], meta: Meta) -> Mutation | None:
    kind = draw(
        st.sampled_from(
            [
                "wrong_unit",
                "unknown_key",
                "enum_typo",
                "remove_required",
                "below_minimum",
                "non_numeric_axis",
                "wrong_scalar_type",
                "wrong_type",
                *SEMANTIC,
            ]
        )
    )
    if kind == "wrong_type":
        path = draw(st.sampled_from(nodes(doc)))
        parent, key = get(doc, path[:-1]), path[-1]
        old = parent[key]
        parent[key] = {"x": 1} if isinstance(old, list) else [[1]]
        return Mutation(f"wrong_type {path}", True)
    if kind == "wrong_scalar_type":
        candidates = [p for p in nodes(doc) if type(get(doc, p)) in (int, float, bool)]
        if not candidates:
            return None
        path = draw(st.sampled_from(candidates))
        old = get(doc, path)
        parent = get(doc, path[:-1])
        parent[path[-1]] = "plenty" if not isinstance(old, bool) else 1
        in_schema = not loose(path) or path[-1] == "num"  # grid and override values may be strings
        return Mutation(f"wrong_scalar_type {path}", in_schema)
    if kind == "wrong_unit":
        table = {**meta.quantities, **meta.loose_quantities}
        candidates = sorted((p for p in table if exists(doc, p)), key=repr)
        if not candidates:
            return None
        path = draw(st.sampled_from(candidates))
        q = table[path]
        unit = draw(st.sampled_from(["kg", "mps", "MPH", *(u for k in KINDS if k != q for u in UNITS[k])]))
        if unit in UNITS[q]:  # 'm' is a length unit and also a prefix of others: skip shared spellings
            return None
        get(doc, path[:-1])[path[-1]] = f"1.5 {unit}"
        return Mutation(f"wrong_unit {path} {unit}", path in meta.quantities)
    if kind == "unknown_key":
        path = draw(st.sampled_from(mappings(doc)))
        target = get(doc, path)
        near = [k for k in target if isinstance(k, str)]
        is_near = bool(near) and path != ("cooperation",) and draw(st.booleans())
        if is_near:
            key = draw(st.sampled_from(near)) + "x"
            if key in target:
                return None
            target[key] = copy.deepcopy(target[key[:-1]])
        else:
            key = "colour"
            if key in target:
                return None
            target[key] = 1
        # keys of a grid and of a variant's set are paths: the schema only checks their spelling
        keys_are_paths = path == ("sweep", "grid") or (len(path) == 4 and path[:2] == ("sweep", "variants"))
        return Mutation(f"unknown_key {(*path, key)}", not (keys_are_paths and (is_near or path[-1] == "set")))
    if kind == "enum_typo":
        candidates = [p for p in meta.enums if exists(doc, p) and isinstance(get(doc, p), str)]
        if not candidates:
            return None
        path = draw(st.sampled_from(candidates))
        old = get(doc, path)
        get(doc, path[:-1])[path[-1]] = draw(st.sampled_from([old[:-1], old + old[-1], old.upper(), old[1:] + "x"]))
        return Mutation(f"enum_typo {path}", True)
    if kind == "remove_required":
        candidates: list[Path_] = [("lane_changes",)]
        candidates += [
            p for p in nodes(doc) if p[-1] == "target_lane" or (p[:2] == ("sweep", "variants") and p[-1] == "name")
        ]
        present = [p for p in candidates if exists(doc, p)]
        if not present:  # an earlier mutation removed them all
            return None
        path = draw(st.sampled_from(present))
        del get(doc, path[:-1])[path[-1]]
        return Mutation(f"remove_required {path}", True)
    if kind == "below_minimum":
        candidates = [p for p in meta.minimums if exists(doc, p) and type(get(doc, p)) in (int, float)]
        if not candidates:
            return None
        path = draw(st.sampled_from(candidates))
        minimum_one = path[-1] in ("lanes", "prediction_horizon", "control_horizon", "samples", "num")
        get(doc, path[:-1])[path[-1]] = draw(st.integers(-5, 0 if minimum_one else -1))
        return Mutation(f"below_minimum {path}", True)
    if kind == "non_numeric_axis":
        name = draw(st.sampled_from(["traffic.headway.policy", "cav.id", "controller.abort_on_infeasible"]))
        sweep = doc.setdefault("sweep", {})
        if not isinstance(sweep, dict):
            return None
        grid = sweep.setdefault("grid", {})
        if not isinstance(grid, dict):
            return None
        grid[name] = [1, 2]
        return Mutation(f"non_numeric_axis {name}", False)
    return semantic(draw, doc, meta, kind)


SEMANTIC = ("horizons", "adjacent", "profile", "duplicate_id", "wait", "negative_step")


def semantic(draw: st.DrawFn, doc: dict[str, Any], meta: Meta, which: str) -> Mutation | None:
    """Mistakes only the semantic checks can see."""
    changes = doc.get("lane_changes")
    if which == "horizons":
        timing = doc.setdefault("timing", {})
        if not isinstance(timing, dict):
            return None
        np_ = timing.get("prediction_horizon", 5)
        if not isinstance(np_, int) or np_ < 1:
            return None
        timing["control_horizon"] = np_ + draw(st.integers(0, 2))
    elif which == "wait":
        timing = doc.setdefault("timing", {})
        if not isinstance(timing, dict):
            return None
        timing["max_wait"], timing["max_time"] = "4 s", "4 s"
        timing["step"] = "0.2 s"
    elif which == "negative_step":
        timing = doc.setdefault("timing", {})
        if not isinstance(timing, dict):
            return None
        timing["step"] = "-0.2 s"
    else:
        if not isinstance(changes, list) or not changes or not all(isinstance(c, dict) for c in changes):
            return None
        k = draw(st.integers(0, len(changes) - 1))
        lc = changes[k]
        if which == "adjacent":
            if not isinstance(lc.get("target_lane"), int) or lc["target_lane"] < 0:
                return None
            before = meta.lanes_before[k] if k < len(meta.lanes_before) else 0
            lc["target_lane"] = draw(st.sampled_from([before, before + 2, before + 3]))
        else:
            chdvs = lc.setdefault("chdvs", {})
            if not isinstance(chdvs, dict) or any(not isinstance(v, dict) for v in chdvs.values()):
                return None
            if which == "profile":
                role = draw(st.sampled_from(config.ROLES))
                chdvs.setdefault(role, {})["cooperation"] = "nobody"
            else:
                a, b = draw(st.lists(st.sampled_from(config.ROLES), unique=True, min_size=2, max_size=2))
                chdvs.setdefault(a, {})["id"] = "twin"
                chdvs.setdefault(b, {})["id"] = "twin"
    return Mutation(f"semantic {which}", False)


@st.composite
def cases(draw: st.DrawFn) -> tuple[dict[str, Any], list[Mutation]]:
    doc, meta = draw(documents())
    mutations = []
    for _ in range(draw(st.sampled_from([1, 0, 2, 0, 1]))):
        m = mutate(draw, doc, meta)
        if m is not None:
            mutations.append(m)
    return doc, mutations


# --------------------------------------------------------------------------- the property


class Yaml12Dumper(yaml.SafeDumper):
    """PyYAML's SafeDumper quotes strings that YAML 1.1 would read as something else;
    this one also quotes those that YAML 1.2 (cavlc's reader) would: ``1e3``, ``0o17``."""


Yaml12Dumper.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?$"),
    list("-+0123456789."),
)
Yaml12Dumper.add_implicit_resolver("tag:yaml.org,2002:int", re.compile(r"^(?:0o[0-7]+|0x[0-9a-fA-F]+)$"), ["0"])


def to_source(doc: dict[str, Any]) -> Source:
    text = yaml.dump(doc, Dumper=Yaml12Dumper, sort_keys=False, allow_unicode=True)
    source = parse_source(text.encode(), "agree.yaml")
    assert source.data == doc  # the YAML layer reads back exactly what was written
    return source


def attempt(source: Source, *, use_schema: bool) -> config.Scenario | ScenarioError:
    try:
        return load_source(source, use_schema=use_schema)
    except ScenarioError as exc:
        assert exc.diagnostics
        return exc


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(cases())
def test_schema_and_loader_agree(case: tuple[dict[str, Any], list[Mutation]]) -> None:
    doc, mutations = case
    source = to_source(doc)
    schema_errors = [f"{list(e.absolute_path)}: {e.message}" for e in VALIDATOR.iter_errors(source.data)]
    schema_ok = not schema_errors
    loaded = attempt(source, use_schema=False)
    loader_ok = not isinstance(loaded, ScenarioError)
    report = f"mutations {[m.name for m in mutations]}\nschema: {schema_errors}\nloader: {loaded}"

    if not schema_ok:
        assert not loader_ok, "the schema rejects a document the loader accepts\n" + report
    if not mutations:
        assert schema_ok, "a valid document rejected by the schema\n" + report
        assert loader_ok, "a valid document rejected by the loader\n" + report
    else:
        assert not loader_ok, "the loader accepts a mistake\n" + report
        # A later mutation may overwrite an earlier one's mistake, never the last one's.
        if mutations[-1].schema_rejects:
            assert not schema_ok, "the schema accepts a mistake it can express\n" + report

    full = attempt(source, use_schema=True)
    assert isinstance(full, ScenarioError) == (not (schema_ok and loader_ok)), report

    if loader_ok:
        assert isinstance(loaded, config.Scenario)
        dumped = to_document(loaded)
        problems = [f"{list(e.absolute_path)}: {e.message}" for e in VALIDATOR.iter_errors(dumped)]
        assert not problems, report
        assert load_source(to_source(dumped)) == loaded
