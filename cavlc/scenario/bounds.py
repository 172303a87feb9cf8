"""Physical bounds of every quantity, and the sizes that keep a run within memory.

A value the schema's types accept can still be one the model cannot run (a weight of 1e300, a step of
1e-9 s, a horizon of 100,000) or one no road has (a speed of 500 m/s). Each numeric field has bounds
here, in SI units, with the reason; :func:`bound_problems` finds every value outside them, and the
sizes a run allocates (:func:`size_problems`): the trace holds (steps + 1) x vehicles rows, the QPs are
of the prediction horizon's size, a sweep's plan is of its number of runs. The JSON Schema states the
same bounds (``x-cavlc-bounds`` and the descriptions; ``tests/test_bounds.py`` holds the two together),
so that an editor shows them; the loader applies them to the scenario, and to every variant and grid
value of a sweep (:func:`cavlc.scenario.checks.check_semantics`).

Pure: works on :mod:`cavlc.core.config` objects and YAML paths only.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from dataclasses import dataclass
from fnmatch import fnmatchcase
from typing import Any

from cavlc.core import config
from cavlc.scenario.fields import KEYED, public_fields
from cavlc.scenario.units import SI_UNIT, kind_of_field

#: Largest number of steps of a run (max_time / step): 100,000 steps is 5.6 hours at 0.2 s.
MAX_STEPS = 100_000
#: Largest trace of a run [rows = (steps + 1) x vehicles]: about 200 MB in memory.
MAX_TRACE_ROWS = 1_000_000
#: Longest lane-change sequence.
MAX_LANE_CHANGES = 50
#: Most runs in a sweep (cells x variants x samples).
MAX_SWEEP_RUNS = 10_000_000


@dataclass(frozen=True)
class Bound:
    """``lo <= value <= hi`` (SI units; None: unbounded on that side), and why."""

    lo: float | None
    hi: float | None
    why: str

    def holds(self, value: float) -> bool:
        return math.isfinite(value) and (self.lo is None or value >= self.lo) and (self.hi is None or value <= self.hi)

    def text(self, unit: str) -> str:
        u = f" {unit}" if unit else ""
        if self.lo is not None and self.hi is not None:
            return f"from {self.lo:g} to {self.hi:g}{u}"
        if self.lo is not None:
            return f">= {self.lo:g}{u}"
        return f"<= {self.hi:g}{u}"


_SPEED = Bound(0.0, 100.0, "a road vehicle's speed (100 m/s is 224 mph)")
_ACCEL = Bound(0.0, 15.0, "a road vehicle's acceleration (15 m/s^2 is 1.5 g)")
_DECEL = Bound(-15.0, 0.0, "a road vehicle's braking (15 m/s^2 is 1.5 g)")
_WEIGHT = Bound(0.0, 1e9, "a finite QP weight (the solvers lose precision beyond)")
_POSITION = Bound(-1000.0, 1000.0, "a vehicle within a kilometre of the TCAV")
_GAP = Bound(0.0, 200.0, "a gap between two vehicles of one manoeuvre")
_SSM_TIME = Bound(0.0, 60.0, "a surrogate safety threshold in seconds")

#: Bounds by YAML path (``*`` matches a list index or a mapping key, as in sweep variants' paths).
BOUNDS: dict[str, Bound] = {
    "road.lanes": Bound(1, 10, "a road of 1 to 10 lanes"),
    "road.lane_width": Bound(2.0, 6.0, "a lane's width"),
    "timing.step": Bound(0.001, 1.0, "a control step from 1 ms to 1 s"),
    "timing.prediction_horizon": Bound(1, 50, "a QP of at most 50 steps ahead"),
    "timing.control_horizon": Bound(1, 49, "fewer control steps than prediction steps"),
    "timing.max_wait": Bound(0.0, 600.0, "a wait of at most 10 minutes"),
    "timing.max_time": Bound(0.0, 3600.0, "a run of at most an hour"),
    "vehicle.length": Bound(1.0, 30.0, "a road vehicle's length"),
    "vehicle.width": Bound(0.5, 5.0, "a road vehicle's width"),
    "vehicle.buffer_radius": Bound(0.5, 30.0, "a buffer circle about a vehicle"),
    "limits.d_max": _DECEL,
    "limits.a_max": _ACCEL,
    "limits.a_max_lane_change": _ACCEL,
    "limits.a_lat_max": _ACCEL,
    "safety.l1": _GAP,
    "safety.l2": _GAP,
    "safety_measures.ttc": _SSM_TIME,
    "safety_measures.thw": _SSM_TIME,
    "safety_measures.pet": _SSM_TIME,
    "safety_measures.drac": _ACCEL,
    "weights.*": _WEIGHT,
    "cooperation.*.d_max": _DECEL,
    "cooperation.*.a_max": _ACCEL,
    "cooperation.*.slack_weight": _WEIGHT,
    "cooperation.*.compliance": Bound(0.0, 1.0, "a share of the advice"),
    "cooperation.*.reaction_time": Bound(0.0, 5.0, "a driver's reaction time"),
    "cooperation.*.execution_noise": Bound(0.0, 5.0, "a driver's input noise"),
    "cooperation.*.comfort_accel": _ACCEL,
    "cooperation.*.comfort_jerk": Bound(0.0, 100.0, "a jerk a driver accepts"),
    "controller.tcav_accel": _ACCEL,
    "controller.circle_margin": Bound(0.0, 10.0, "a margin between buffer circles"),
    "controller.tracking_extra_gap": Bound(0.0, 50.0, "an extra tracking gap"),
    "controller.gap_slack_weight": Bound(0.0, 1e12, "a finite QP weight"),
    "drivers.time_gap": Bound(0.0, 10.0, "a driver's time gap"),
    "drivers.accel": _ACCEL,
    "drivers.decel": _ACCEL,
    "drivers.jam_distance": Bound(0.0, 50.0, "a driver's jam distance"),
    "drivers.exponent": Bound(1.0, 10.0, "the IDM's acceleration exponent"),
    "traffic.speed_mean": _SPEED,
    "traffic.speed_std": Bound(0.0, 20.0, "a spread of speeds on one road"),
    "traffic.headway.time_gap": Bound(0.0, 10.0, "a time gap in traffic"),
    "traffic.headway.standstill": Bound(0.0, 50.0, "a standstill gap"),
    "traffic.min_time_gap": Bound(0.0, 10.0, "a time gap in traffic"),
    "traffic.seed": Bound(0, 2**63 - 1, "a seed of numpy's generator"),
    "cav.speed": _SPEED,
    "cav.offset": _POSITION,
    "lane_changes.*.chdvs.*.position": _POSITION,
    "lane_changes.*.chdvs.*.speed": _SPEED,
    "sweep.samples": Bound(1, 100_000, "samples a cell"),
    "sweep.seed": Bound(0, 2**63 - 1, "a seed of numpy's generator"),
}


def bound_of(path: str) -> Bound | None:
    """The bound of the field at a dotted YAML path (``traffic.speed_mean``, ``lane_changes.0.chdvs.FHDV1.speed``,
    a sweep's pattern ``lane_changes.*.chdvs.FHDV?.speed``); None for a field without one."""
    for pattern, bound in BOUNDS.items():
        if fnmatchcase(path, pattern) or fnmatchcase(pattern, path):
            return bound
    return None


def unit_of(name: str) -> str:
    kind = kind_of_field(name)
    return SI_UNIT[kind] if kind else ""


def numeric_fields(obj: Any, prefix: tuple[str | int, ...] = ()) -> Iterator[tuple[tuple[str | int, ...], str, float]]:
    """Every int or float field of a scenario (not ``sweep``): its YAML path, its field name, its value."""
    for key, f in public_fields(type(obj)).items():
        if not prefix and key == "sweep":
            continue
        value = getattr(obj, f.name)
        path = (*prefix, key)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            yield from numeric_fields(value, path)
        elif isinstance(value, tuple) and value and dataclasses.is_dataclass(value[0]):
            key_field = KEYED.get((type(obj), f.name))
            for index, item in enumerate(value):
                yield from numeric_fields(item, (*path, str(getattr(item, key_field)) if key_field else index))
        elif isinstance(value, int | float) and not isinstance(value, bool):
            yield path, f.name, float(value)


def bound_problems(s: config.Scenario) -> list[tuple[tuple[str | int, ...], str, str]]:
    """``(path, expected, found)`` of every value of ``s`` outside its bound."""
    out = []
    for path, name, value in numeric_fields(s):
        bound = bound_of(".".join(str(p) for p in path))
        if bound is not None and not bound.holds(value):
            unit = unit_of(name)
            out.append((path, f"a value {bound.text(unit)} ({bound.why})", f"{value:g}{' ' + unit if unit else ''}"))
    return out


def run_steps(s: config.Scenario) -> int:
    """How many steps a run of ``s`` may take (max_time / step, rounded up)."""
    t = s.timing
    if not (t.step_s > 0 and math.isfinite(t.max_time_s / t.step_s)):
        return 0
    return math.ceil(t.max_time_s / t.step_s - 1e-9)


def size_problems(s: config.Scenario) -> list[tuple[tuple[str | int, ...], str, str]]:
    """``(path, expected, found)`` where a run of ``s`` would allocate beyond the documented bounds."""
    out: list[tuple[tuple[str | int, ...], str, str]] = []
    n = len(s.lane_changes)
    if n > MAX_LANE_CHANGES:
        out.append((("lane_changes",), f"at most {MAX_LANE_CHANGES} lane changes", f"{n}"))
    steps = run_steps(s)
    if steps > MAX_STEPS:
        out.append((("timing", "max_time"), f"at most {MAX_STEPS} steps (max_time / step)", f"{steps} steps"))
    rows = (steps + 1) * (1 + 4 * n)
    if steps <= MAX_STEPS and rows > MAX_TRACE_ROWS:
        out.append(
            (
                ("timing", "max_time"),
                f"a trace of at most {MAX_TRACE_ROWS} rows ((max_time / step + 1) x vehicles, about 200 MB)",
                f"{rows} rows ({steps + 1} steps x {1 + 4 * n} vehicles)",
            )
        )
    if s.sweep is not None:
        runs = s.sweep.samples * max(1, len(s.sweep.variants))
        for axis in s.sweep.axes:
            runs *= len(axis.values)
        if runs > MAX_SWEEP_RUNS:
            out.append((("sweep",), f"a sweep of at most {MAX_SWEEP_RUNS} runs", f"{runs} runs"))
    return out
