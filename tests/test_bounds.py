"""Every quantity has physical bounds, stated in the schema and applied by the loader, to a scenario and
to every variant and grid value of a sweep; a run that would allocate beyond the documented sizes is
refused up front with the reason (issue 16, points 1 and 6)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import cavlc
from cavlc.scenario.bounds import BOUNDS, MAX_STEPS, MAX_SWEEP_RUNS, MAX_TRACE_ROWS, Bound
from cavlc.scenario.schema import schema

ROOT = Path(__file__).resolve().parent.parent
BASE = "name: bounded\ntiming: {max_wait: 0.4 s, max_time: 1 s}\nlane_changes:\n  - target_lane: 1\n"


def schema_node(path: str) -> dict[str, Any]:
    """The schema's property for a bound's path (``*``: a list's items, a mapping's values)."""
    s = schema()
    node: dict[str, Any] = s
    for part in path.split("."):
        while "$ref" in node:
            node = s["$defs"][node["$ref"].split("/")[-1]]
        if part == "*":
            node = node["items"] if node.get("type") == "array" else node["additionalProperties"]
        else:
            node = node["properties"][part]
    return node


def schema_nodes(path: str) -> list[dict[str, Any]]:
    if path == "weights.*":
        return list(schema()["properties"]["weights"]["properties"].values())
    if path.startswith("lane_changes.*.chdvs.*."):
        return [schema()["$defs"]["chdv"]["properties"][path.rsplit(".", 1)[1]]]
    return [schema_node(path)]


@pytest.mark.parametrize("path", sorted(BOUNDS))
def test_the_schema_states_each_bound(path: str) -> None:
    bound = BOUNDS[path]
    for node in schema_nodes(path):
        stated = node["x-cavlc-bounds"]
        assert (stated["min"], stated["max"]) == (bound.lo, bound.hi), path
        assert "Bounds: " in node["description"]
        if node.get("type") in ("integer", "number"):  # an editor checks plain numbers itself
            assert (node["minimum"], node["maximum"]) >= (bound.lo, bound.hi) or node["maximum"] == bound.hi


#: The bounds a value can be drawn for directly (a single field, with its YAML unit).
SCALAR = sorted(p for p in BOUNDS if "*" not in p and not p.startswith("sweep."))
UNIT = {"length": "m", "speed": "m/s", "duration": "s", "acceleration": "m/s^2", "jerk": "m/s^3"}


def literal(path: str, value: float) -> Any:
    """``value`` as an override of ``path`` writes it: an integer field an int, a quantity with its SI unit."""
    node = schema_node(path)
    if node.get("type") == "integer":
        return int(value)
    stated = node.get("x-cavlc-bounds", {})
    return f"{value!r} {stated['unit']}" if "unit" in stated else value


def values_at_and_beyond(bound: Bound, integer: bool) -> st.SearchStrategy[tuple[float, bool]]:
    """``(value, inside)``: the bounds themselves, values between, just beyond and far beyond."""
    lo, hi = bound.lo, bound.hi
    assert lo is not None and hi is not None
    step = 1.0 if integer else max(1e-3, (hi - lo) * 0.01)
    inside = st.sampled_from([lo, hi]) | (st.integers(int(lo), int(hi)) if integer else st.floats(lo, hi))
    beyond = st.sampled_from([lo - step, hi + step, hi * 1e6 + 1e6, -abs(hi) * 1e6 - 1e6])
    return inside.map(lambda v: (float(v), True)) | beyond.map(lambda v: (float(v), False))


@st.composite
def bounded_cases(draw: st.DrawFn) -> tuple[str, float, bool]:
    path = draw(st.sampled_from(SCALAR))
    integer = schema_node(path).get("type") == "integer"
    value, inside = draw(values_at_and_beyond(BOUNDS[path], integer))
    return path, value, inside


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(bounded_cases())
def test_at_and_beyond_each_bound_a_run_or_a_clean_error(case: tuple[str, float, bool]) -> None:
    """Beyond its bound a value is always a ScenarioError naming the field; at or inside it, the scenario
    loads and runs (unless another rule refuses the combination, again a ScenarioError): never another
    exception."""
    path, value, inside = case
    try:
        scenario = cavlc.load_scenario(BASE, overrides={path: literal(path, value)})
    except cavlc.ScenarioError as exc:
        text = str(exc)
        if not inside:
            assert path in text, text
        return
    assert inside, f"{path} = {value} loaded"
    if path == "timing.step" and value < 0.01:
        return  # loads; a run of 1,000 steps at 1 ms is left to the slow test below
    run = cavlc.run(scenario)
    assert len(run.outcomes) == 1


@pytest.mark.slow
@pytest.mark.parametrize("path", SCALAR)
def test_each_bound_runs_at_both_ends(path: str) -> None:
    bound = BOUNDS[path]
    for value in (bound.lo, bound.hi):
        assert value is not None
        try:
            scenario = cavlc.load_scenario(BASE, overrides={path: literal(path, value)})
        except cavlc.ScenarioError:
            continue  # another rule refuses this end alone (e.g. a lane change longer than max_time)
        assert len(cavlc.run(scenario).outcomes) == 1


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cavlc", *args], capture_output=True, text=True, cwd=ROOT, timeout=120)


@pytest.mark.parametrize(
    ("sets", "message"),
    [
        (["timing.step=1 ms", "timing.max_time=3600 s"], f"expected at most {MAX_STEPS} steps (max_time / step)"),
        (["timing.step=0.04 s", "timing.max_time=3600 s", "lane_changes[0].target_lane=1"], ""),
        (["timing.prediction_horizon=100000", "timing.control_horizon=99999"], "expected a value from 1 to 50"),
    ],
    ids=["steps", "fits", "horizon"],
)
def test_sizes_beyond_memory_are_refused_up_front(tmp_path: Path, sets: list[str], message: str) -> None:
    args = [a for s in sets for a in ("--set", s)]
    out = cli("validate", "bilane", *args)
    if not message:
        assert out.returncode == 0, out.stderr
        return
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert message in out.stderr


def test_a_trace_beyond_its_bound_is_refused(tmp_path: Path) -> None:
    changes = "".join(f"  - target_lane: {(i + 1) % 2}\n" for i in range(20))
    f = tmp_path / "long.yaml"
    f.write_text(f"name: long\nroad: {{lanes: 2}}\ntiming: {{max_time: 3000 s}}\nlane_changes:\n{changes}")
    out = cli("validate", str(f))
    assert out.returncode == 2, out.stderr
    assert f"a trace of at most {MAX_TRACE_ROWS} rows" in out.stderr
    assert "15001 steps x 81 vehicles" in out.stderr


def test_a_sweep_beyond_its_bound_is_refused_before_anything_runs(tmp_path: Path) -> None:
    out = cli("sweep", "fig9_bilane", "--set", "sweep.samples=100000", "--out", str(tmp_path / "never"))
    assert out.returncode == 2, out.stderr
    # (cells x variants = 256) x 100,000 samples
    assert f"a sweep of at most {MAX_SWEEP_RUNS} runs, found 25600000 runs" in out.stderr
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize(
    ("sweep", "where", "what"),
    [
        ("sweep: {samples: 1, grid: {traffic.speed_std: [1 m/s, 25 m/s]}}", "sweep.grid.traffic.speed_std[1]",
         "traffic.speed_std, with traffic.speed_std = 25"),
        ("sweep: {samples: 1, variants: [{name: ok, set: {}}, {name: fast, set: {cav.speed: 120 m/s}}]}",
         "sweep.variants[1].set", "cav.speed in variant 'fast'"),
        ("sweep: {samples: 1, grid: {timing.step: [0.2 s, 0.3 s]}, variants: [{name: v, set: {}}]}",
         "sweep.grid.timing.step[1]", "timing.max_wait, with timing.step = 0.3, in variant 'v'"),
    ],
    ids=["grid-value", "variant", "grid-under-variant"],
)  # fmt: skip
def test_validate_names_the_cell_and_variant_a_sweep_cannot_run(
    tmp_path: Path, sweep: str, where: str, what: str
) -> None:
    f = tmp_path / "sweep.yaml"
    f.write_text(BASE + sweep + "\n")
    out = cli("validate", str(f))
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr
    lines = [x for x in out.stderr.splitlines() if where in x]
    assert any(what in x for x in lines), lines


def test_a_sweep_built_in_python_is_checked_too() -> None:
    import dataclasses

    from cavlc.experiments.plan import SweepError, plan_sweep

    s = cavlc.load_scenario("fig10_location")
    assert s.sweep is not None
    axes = tuple(dataclasses.replace(a, values=(-5.0,)) if a.field == "traffic.speed_std" else a for a in s.sweep.axes)
    bad = dataclasses.replace(s, sweep=dataclasses.replace(s.sweep, axes=axes))
    with pytest.raises(SweepError, match=r"traffic\.speed_std"):
        plan_sweep(bad)


def test_no_shipped_scenario_is_near_a_bound() -> None:
    """The shipped scenarios sit well inside the bounds (a bound is physics, not a tuning knob)."""
    from cavlc.scenario.bounds import bound_problems, size_problems
    from cavlc.scenario.shipped import shipped

    for path in shipped():
        s = cavlc.load_scenario(path)
        assert bound_problems(s) == [] and size_problems(s) == [], path
    assert json.dumps({p: (b.lo, b.hi) for p, b in BOUNDS.items()})  # JSON-ready, as the schema states them
    assert all(b.lo is None or b.hi is None or b.lo < b.hi for b in BOUNDS.values())
    assert not any(math.isinf(b.hi or 0) for b in BOUNDS.values())
